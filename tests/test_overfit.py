"""The detector (CHARM3R fusion, cpu recipe) overfits a handful of rendered frames."""

import pytest

from charm3r.data import MultiHeightDataset
from charm3r.study import evaluate_checkpoint
from charm3r.train import load_config, train

from test_train import REPO

# batches of 4 over the 16 frames, 4 steps an epoch: 800 optimiser steps (README, "make test": timings)
EPOCHS = 200
# the learning-rate steps at the cpu recipe's fractions of the run (22 and 27 of its 30 epochs)
LR_STEPS = [round(EPOCHS * 22 / 30), round(EPOCHS * 27 / 30)]


def moderate_cars(sample) -> int:
    from charm3r.eval.kitti_ap import within_difficulty

    return sum(1 for o in sample.objects if o.cls == "Car" and within_difficulty(o, "moderate"))


@pytest.mark.slow
def test_overfits_a_handful_of_frames(tmp_path):
    from charm3r.synth import GenerateConfig, generate

    root = tmp_path / "data"
    generate(root, GenerateConfig(train_scenes=40, val_scenes=1, val_heights=(0,), seed=0), workers=2, progress=False)
    ds = MultiHeightDataset(root, split="train", dh_inches=0)
    # the 16 frames with the most Moderate cars: the devkit's AP40 cannot reach 80 on fewer than 32
    frames = sorted(ds, key=lambda s: (-moderate_cars(s), s.frame_id))[:16]
    ids = sorted(s.frame_id for s in frames)
    assert sum(moderate_cars(s) for s in frames) >= 40
    (tmp_path / "ids.txt").write_text("\n".join(ids) + "\n")
    cfg = load_config(REPO / "configs" / "cpu.yaml", [
        f"data.root={root}", f"data.image_set={tmp_path / 'ids.txt'}", "optim.batch_size=4", f"optim.epochs={EPOCHS}",
        "optim.lr=2.5e-3", "optim.warmup_epochs=5", f"optim.lr_steps={LR_STEPS}", "augment.flip_prob=0.0",
        "augment.crop_prob=0.0", "loss.htl=false", "train.workers=0"])
    ckpt = train(cfg, tmp_path / "run", progress=False)
    doc = evaluate_checkpoint(ckpt, root, 0, split="train", frame_ids=ids, device="cpu", progress=False)
    car = doc["results"]["Car"]
    print(f"Car Moderate AP2D {car['2d']['moderate']:.2f}, AP3D {car['3d']['moderate']:.2f}")  # shown by pytest -rP
    assert car["2d"]["moderate"] >= 90, car
    assert car["3d"]["moderate"] >= 80, car
