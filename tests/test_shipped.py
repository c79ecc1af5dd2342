"""Shipped models (``charm3r ship``): the half-precision file, its model card, the height table."""

import csv

import pytest
import torch
from test_inference import _predict_inputs, checkpoint  # noqa: F401 (the module's trained checkpoint fixture)

from charm3r.cli import main
from charm3r.data import read_label
from charm3r.study.recipe import compare_models, parse_named
from charm3r.study.shipped import height_table, ship_model
from charm3r.train.loop import load_checkpoint, model_from_checkpoint


@pytest.fixture(scope="module")
def shipped(small_dataset, checkpoint, tmp_path_factory):  # noqa: F811
    root, _ = small_dataset
    out = tmp_path_factory.mktemp("models") / "tiny-s0.pt"
    return ship_model(checkpoint, out, data_root=root, command="charm3r train tiny.yaml", title="A tiny model",
                      work=out.parent / "work", device="cpu", progress=False)


def test_half_precision_file_loads_into_the_float32_model(checkpoint, shipped):  # noqa: F811
    pt, _ = shipped
    full, half = load_checkpoint(checkpoint), load_checkpoint(pt)
    assert half["config"] == full["config"] and half["input_focal_px"] == full["input_focal_px"]
    assert half["shipped"]["dtype"] == "float16"
    for k, v in full["model"].items():
        assert half["model"][k].dtype == (torch.float16 if v.is_floating_point() else v.dtype), k
    assert pt.stat().st_size < 0.6 * checkpoint.stat().st_size
    model, _ = model_from_checkpoint(pt)
    for k, v in model.state_dict().items():  # float32 again, each weight its float16 rounding
        want = full["model"][k]
        assert v.dtype == want.dtype, k
        torch.testing.assert_close(v, want.half().to(want.dtype) if want.is_floating_point() else want,
                                   rtol=0, atol=0)


def test_card_reports_the_shipped_files_numbers(small_dataset, checkpoint, shipped, tmp_path):  # noqa: F811
    root, _ = small_dataset
    pt, card = shipped
    text = card.read_text()
    assert text.startswith("# A tiny model\n") and "charm3r train tiny.yaml" in text
    assert "not a model for real KITTI images" in text
    # the training data's render command, from its generate.json (conftest's small_dataset)
    assert (f"charm3r generate --out {root} --preset cpu --train-scenes 3 --val-scenes 2 --frames-per-scene 1 "
            "--val-frames-per-scene 1 --train-heights=0,30 --val-heights=-27,-24,-18,-12,-6,0,6,12,18,24,30 --seed 7\n"
            ) in text
    # measured again, apart from the card's cache: the same numbers at dH = 0 for both weights
    for which, path in (("float16 (this file)", pt), ("float32 (as trained)", checkpoint)):
        row = compare_models(parse_named([f"m={path}"]), root, tmp_path / f"{which[:7]}.csv", tmp_path / which[:7],
                             progress=False)[0]
        line = f"| {which} | +0 | {row['ap2d_70']} | {row['ap3d_50']} | {row['ap3d_70']} | " \
               f"{row['mde_mean']} ({row['mde_n']}) |"
        assert line in text


def test_height_table_and_predict_with_a_shipped_model(small_dataset, checkpoint, shipped, tmp_path, capsys):  # noqa: F811
    root, _ = small_dataset
    pt, _ = shipped
    rows = height_table({"half": pt, "full": checkpoint}, root, tmp_path / "t", heights=[-27, 0, 30], device="cpu",
                        progress=False)
    assert [(r["method"], r["dh_inches"]) for r in rows] == [(m, h) for m in ("half", "full") for h in (-27, 0, 30)]
    saved = list(csv.DictReader(open(tmp_path / "t" / "results.csv")))
    assert [r["ap3d_50"] for r in saved] == [r["ap3d_50"] for r in rows]
    by = (tmp_path / "t" / "by_height.md").read_text()
    assert "| method | -27 | 0 | +30 |" in by and "| half |" in by and "| full |" in by
    assert (tmp_path / "t" / "mde.png").stat().st_size > 0
    with pytest.raises(Exception, match="no validation frames at heights \\[99\\]"):
        height_table({"half": pt}, root, tmp_path / "u", heights=[99], progress=False)
    # `charm3r heights` (what make demo runs) prints the same table, reusing the cached tests
    assert main(["heights", f"half={pt}", f"full={checkpoint}", "--data", str(root), "--heights=-27,0,30",
                 "--out", str(tmp_path / "t"), "--quiet"]) == 0
    assert capsys.readouterr().out.startswith(by)
    # the shipped file runs in `charm3r predict` like any checkpoint
    images, calibs = _predict_inputs(small_dataset, tmp_path)
    assert main(["predict", str(pt), "--images", str(images), "--calib", str(calibs), "--out", str(tmp_path / "p"),
                 "--score-threshold", "0", "--quiet"]) == 0
    stems = sorted(p.stem for p in images.iterdir())
    assert sorted(p.stem for p in (tmp_path / "p" / "data").glob("*.txt")) == stems
    assert all(len(read_label(tmp_path / "p" / "data" / f"{s}.txt", with_score=True)) == 50 for s in stems)
