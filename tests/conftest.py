import numpy as np
import pytest

from charm3r.synth.presets import PRESETS


@pytest.fixture
def K_cpu() -> np.ndarray:
    return PRESETS["cpu"].K


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A rendered dataset: 3 train scenes at 0 and 30 in, 2 val scenes at all 11 heights."""
    from charm3r.synth import GenerateConfig, generate

    root = tmp_path_factory.mktemp("ds")
    cfg = GenerateConfig(train_scenes=3, val_scenes=2, train_heights=(0, 30), seed=7)
    generate(root, cfg, workers=1, progress=False)
    return root, cfg
