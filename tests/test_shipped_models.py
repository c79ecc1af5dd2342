"""The trained models committed under ``models/`` (issue 13): from a clean clone, ``charm3r predict``
runs the humps study's Source and CHARM3R on freshly rendered streets with the same humps (not the
study's scenes) and they find the cars."""
from pathlib import Path

import numpy as np
import pytest

from charm3r.cli import main
from charm3r.data import read_calib, read_label
from charm3r.eval.kitti_ap import within_difficulty
from charm3r.eval.metrics import depth_errors

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = ("source-humps015-s0", "charm3r-humps015-s0")  # configs/studies/humps015.yaml's, run below
# every file of models/, each with its card: the humps study's and the recipe study's (models/*-cpu-*)
CARDED = SHIPPED + ("charm3r-humps015row-s0", "source-cpu-s0", "charm3r-cpu-s0", "ground-cpu-s0", "ground-cpu-s1",
                     "ground-cpu-s2")
HEIGHTS = (0, 30)


@pytest.fixture(scope="module")
def fresh_scenes(tmp_path_factory):
    """Twelve validation scenes at dH = 0 and +30 in, with the study's humps (0.15 m, 20 to 40 m
    long), from a seed no dataset of the study uses."""
    from charm3r.synth import GenerateConfig, generate

    root = tmp_path_factory.mktemp("fresh")
    generate(root, GenerateConfig(train_scenes=0, val_scenes=12, val_heights=HEIGHTS, seed=2027, terrain_m=0.15,
                                  terrain_wavelength_m=(20, 40)), workers=1, progress=False)
    return root


def _predict(name: str, root: Path, dh: int, out: Path):
    """``charm3r predict models/NAME.pt --images --calib --camera-height`` at one height: (GT, predictions)."""
    split = root / f"height{dh}" / "validation"
    stems = sorted(p.stem for p in (split / "image").glob("*.png"))
    height = read_calib(split / "calib" / f"{stems[0]}.txt").cam_height_m()
    assert main(["predict", str(MODELS / f"{name}.pt"), "--images", str(split / "image"), "--calib",
                 str(split / "calib"), "--camera-height", f"{height:.4f}", "--out", str(out), "--quiet"]) == 0
    gt = [read_label(split / "label" / f"{s}.txt") for s in stems]
    dt = [read_label(out / "data" / f"{s}.txt", with_score=True) for s in stems]
    return gt, dt


@pytest.fixture(scope="module")
def predictions(fresh_scenes, tmp_path_factory):
    out = tmp_path_factory.mktemp("pred")
    return {(name, dh): _predict(name, fresh_scenes, dh, out / f"{name}_{dh}") for name in SHIPPED for dh in HEIGHTS}


def test_every_model_in_models_has_its_card():
    assert sorted(p.stem for p in MODELS.glob("*.pt")) == sorted(CARDED)
    for name in CARDED:
        card = (MODELS / f"{name}.md").read_text()
        assert "not a model for real KITTI images" in card
        assert (MODELS / f"{name}.pt").stat().st_size <= 15 * 2**20


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_model_finds_the_cars_at_the_training_height(predictions, name):
    gt, dt = predictions[name, 0]
    moderate = sum(within_difficulty(o) for f in gt for o in f if o.cls == "Car")
    assert moderate >= 20  # enough cars for the recall to mean something
    # Car detections of score >= 0.2 on a Car's 2D box (IoU >= 0.7) for at least half the Moderate
    # cars (the humps study's AP2D@0.7 at dH = 0 is 75 to 90), their depths within 5 % (its MDE there
    # is -0.12 to +0.02 m)
    err, z = depth_errors(gt, dt, min_iou=0.7)
    assert len(err) >= 0.5 * moderate
    assert np.median(np.abs(err) / z) < 0.05


@pytest.mark.slow
def test_the_shipped_charm3r_keeps_its_depth_where_source_loses_it(predictions):
    """At +30 in the regressed depth alone is biased short (Source); CHARM3R's ground branch, given
    the camera height, corrects most of it (the paper's claim, on the shipped files)."""
    bias = {name: np.median(depth_errors(*predictions[name, 30], min_iou=0.5)[0]) for name in SHIPPED}
    assert bias["source-humps015-s0"] < -1.0
    assert abs(bias["charm3r-humps015-s0"]) < 0.5 * abs(bias["source-humps015-s0"])
