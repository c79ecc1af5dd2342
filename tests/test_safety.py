"""Checkpoints are read as data: a crafted pickle cannot run code."""

import pytest
import torch

from charm3r.errors import ConfigError
from charm3r.train.loop import model_from_checkpoint


class _Payload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_a_crafted_checkpoint_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"model": {}, "config": {}, "x": _Payload(str(marker))}, tmp_path / "evil.pt")
    with pytest.raises(ConfigError, match="evil.pt: not a charm3r checkpoint"):
        model_from_checkpoint(tmp_path / "evil.pt")
    assert not marker.exists()


# ---- paths -------------------------------------------------------------------------------------

@pytest.mark.parametrize("fid", ["../../../../x", "..", ".", "a/b", "/etc/passwd", "a\\b"])
def test_a_frame_id_that_leaves_its_folder_is_refused(tmp_path, fid):
    from charm3r.data import read_image_set
    from charm3r.errors import DataFormatError

    listing = tmp_path / "val.txt"
    listing.write_text(f"000000\n{fid}\n")
    with pytest.raises(DataFormatError, match=r"val\.txt:2: bad frame id"):
        read_image_set(listing)


def _tiny_checkpoint(root, path, *, config=None, state=None):
    from charm3r.model import Detector
    from charm3r.train import load_config
    from test_train import tiny_overrides

    cfg = load_config("configs/cpu.yaml", tiny_overrides(root))
    state = Detector(config=cfg.model).state_dict() if state is None else state
    torch.save({"model": state, "config": (config or cfg).to_dict()}, path)
    return state


def test_test_command_writes_nothing_outside_out_for_a_hostile_split(small_dataset, tmp_path):
    import shutil

    from charm3r.cli import main

    root = tmp_path / "a" / "b" / "ds"
    shutil.copytree(small_dataset[0], root)
    (root / "ImageSets" / "val.txt").write_text("000000\n../../../../escaped\n")
    _tiny_checkpoint(small_dataset[0], tmp_path / "m.pt")
    before = set(tmp_path.rglob("*"))
    assert main(["test", str(tmp_path / "m.pt"), "--data", str(root), "--height", "0", "--out",
                 str(tmp_path / "a" / "T"), "--quiet"]) != 0
    assert set(tmp_path.rglob("*")) == before


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_respect_the_umask(tmp_path, umask, mode):
    import os

    from charm3r._io import atomic_write_text

    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "out.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "out.txt").stat().st_mode & 0o777 == mode


# ---- numbers -----------------------------------------------------------------------------------

def test_1e_minus_3_is_a_number():
    from charm3r.train import load_config

    assert load_config("configs/cpu.yaml", ["optim.lr=1e-3"]).optim.lr == 1e-3
    assert load_config("configs/cpu.yaml", ["loss.bottom_weight=2E+1"]).loss.bottom_weight == 20.0


@pytest.mark.parametrize("item, says", [
    ("optim.lr=.inf", "optim.lr: expected a finite number, got inf"),
    ("optim.lr=-1", "lr must be > 0, got -1.0"),
    ("optim.lr=0", "lr must be > 0"),
    ("train.workers=-3", "workers must be >= 0, got -3"),
    ("data.max_frames=0", "max_frames must be >= 1, got 0"),
    ("optim.batch_size=0", "batch_size must be >= 1"),
    ("optim.lr=abc", "expected a number, got 'abc'"),
])
def test_a_bad_set_is_named_and_leaves_nothing_behind(tmp_path, item, says):
    from charm3r.cli import main
    from charm3r.train import load_config

    with pytest.raises(ConfigError) as err:
        load_config("configs/cpu.yaml", ["optim.epochs=2", item])
    assert str(err.value).startswith(f"--set {item}: ") and says in str(err.value)
    assert main(["train", "configs/cpu.yaml", "--set", item, "--out", str(tmp_path / "run")]) != 0
    assert not (tmp_path / "run").exists()


def test_a_bad_file_value_blames_the_file(tmp_path):
    from charm3r.train import load_config

    bad = tmp_path / "bad.yaml"
    bad.write_text("optim:\n  lr: -1\n")
    with pytest.raises(ConfigError, match=r"^.*bad\.yaml: optim: lr must be > 0"):
        load_config(bad, ["optim.epochs=2"])


def test_training_stops_before_a_non_finite_step(small_dataset, tmp_path):
    from charm3r.errors import NonFiniteError
    from charm3r.train import load_config, train
    from charm3r.train.loop import load_checkpoint
    from test_train import tiny_overrides

    cfg = load_config("configs/cpu.yaml", tiny_overrides(small_dataset[0], **{"optim.lr": 1e30, "optim.warmup_epochs": 0,
                                                                             "loss.htl": "false"}))
    with pytest.raises(NonFiniteError, match="before the optimiser step, so no weight changed") as err:
        train(cfg, tmp_path / "run", device="cpu", progress=False)
    assert "Lower optim.lr" in str(err.value)
    assert not (tmp_path / "run" / "model.pt").exists()
    if (tmp_path / "run" / "last.pt").exists():  # the last checkpoint holds the last finite weights
        state = load_checkpoint(tmp_path / "run" / "last.pt")["model"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_inference_refuses_non_finite_weights(small_dataset, tmp_path):
    from charm3r.errors import NonFiniteError
    from charm3r.train.loop import model_from_checkpoint

    state = _tiny_checkpoint(small_dataset[0], tmp_path / "ok.pt")
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name] = state[name] * float("nan")
    _tiny_checkpoint(small_dataset[0], tmp_path / "nan.pt", state=state)
    with pytest.raises(NonFiniteError, match=rf"nan\.pt: 1 of {len(state)} tensors hold NaN or inf \(first: {name}\)"):
        model_from_checkpoint(tmp_path / "nan.pt")


def test_a_checkpoint_that_does_not_fit_its_config_is_an_error(small_dataset, tmp_path):
    from charm3r.train import load_config
    from charm3r.train.loop import model_from_checkpoint

    _tiny_checkpoint(small_dataset[0], tmp_path / "other.pt", config=load_config("configs/cpu.yaml"))
    with pytest.raises(ConfigError, match=r"other\.pt: its weights do not fit the model its config describes"):
        model_from_checkpoint(tmp_path / "other.pt")
