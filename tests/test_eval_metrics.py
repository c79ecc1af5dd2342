import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from charm3r.data import Object3D, write_label
from charm3r.errors import ConfigError, DataFormatError
from charm3r.eval import KittiEvaluator, ap_by_distance, ap_by_iou, error_analysis, mean_depth_error, replace_with_gt
from charm3r.eval.io import load_label_dirs


def car(x, z, score=None, *, cls="Car", box=(100.0, 100.0, 160.0, 150.0), dims=(1.5, 1.6, 4.0), ry=0.0):
    return Object3D(cls, 0.0, 0, ry - math.atan2(x, z), list(box), list(dims), [x, 1.5, z], ry, score=score)


def test_mde_by_depth_bin():
    gt = [[car(0, 10), car(5, 30, box=(300, 100, 340, 130))], [car(0, 50)]]
    dt = [[car(0, 10.5, 0.9), car(5, 29.0, 0.8, box=(300, 100, 340, 130))], [car(0, 53.0, 0.5)]]
    m = mean_depth_error(gt, dt)
    assert m["all"]["mean"] == pytest.approx((0.5 - 1.0 + 3.0) / 3)
    assert m["all"]["median"] == pytest.approx(0.5)
    assert m["0-20"]["mean"] == pytest.approx(0.5) and m["20-40"]["mean"] == pytest.approx(-1.0)
    assert m["40+"]["mean"] == pytest.approx(3.0) and m["all"]["count"] == 3


def test_mde_filters_score_iou_and_class():
    gt = [[car(0, 10)]]
    low_score = car(0, 12, 0.1)
    shifted = car(0, 12, 0.9, box=(120, 100, 180, 150))  # 2D IoU 40/80 = 0.5 < 0.7
    ped = car(0, 12, 0.9, cls="Pedestrian")
    m = mean_depth_error(gt, [[low_score, shifted, ped]])
    assert m["all"]["count"] == 0 and math.isnan(m["all"]["mean"])
    # the GT of maximum 2D IoU is the one used
    gt = [[car(0, 10), car(0, 20, box=(105, 100, 165, 150))]]
    m = mean_depth_error(gt, [[car(0, 21, 0.9, box=(104, 100, 164, 150))]])
    assert m["all"]["mean"] == pytest.approx(1.0)


def _frames(zs, found):
    gt = [[car(0, z, box=(100, 100, 160, 150))] for z in zs]
    dt = [[car(0, z, 0.9 - 0.001 * i, box=(100, 100, 160, 150))] if found(z) else [] for i, z in enumerate(zs)]
    return gt, dt


def test_ap_by_distance_known_answers():
    zs = list(np.linspace(1, 14, 80)) + list(np.linspace(16, 29, 80))
    gt, dt = _frames(zs, lambda z: z < 15)  # near cars all found, far ones all missed
    ev = KittiEvaluator(gt, dt)
    r = ap_by_distance(ev)
    assert r["0-15"] == pytest.approx(100.0)
    assert r["15-30"] == 0.0
    assert r["30-45"] == 0.0  # no ground truth there
    # over both bins: 160 GT, the 80 found all rank first -> half recall
    assert ev.ap("Car", "3d", 1, 0.7) == pytest.approx(50.0)


def test_ap_by_iou_threshold_known_answers():
    zs = np.linspace(5, 40, 80)
    gt = [[car(0, z)] for z in zs]
    # every prediction is 1 m too deep; ry = 0 puts the 1.6 m width along z, so the shift leaves
    # an overlap of 0.6 of 1.6: IoU = 0.6 / 2.6 = 0.23
    dt = [[car(0, z + 1.0, 0.9)] for z in zs]
    iou = (1.6 - 1.0) / (1.6 + 1.0)
    r = ap_by_iou(KittiEvaluator(gt, dt))
    for t, ap in r.items():
        assert ap == pytest.approx(100.0 if t < iou else 0.0), t


def test_error_analysis_replacing_depth_recovers_ap():
    zs = np.linspace(5, 40, 80)
    gt = [[car(0, z)] for z in zs]
    dt = [[car(0, z + 1.0, 0.9)] for z in zs]
    r = error_analysis(gt, dt, combos=(("z",), ("x",), ("l", "w", "h")))
    assert r["none"]["3d"] == 0.0
    assert r["z"]["3d"] == pytest.approx(100.0)
    assert r["x"]["3d"] == 0.0 and r["l+w+h"]["3d"] == 0.0


def test_replace_with_gt_respects_distance_and_class():
    gt = [[car(0, 10), car(3, 10, cls="Pedestrian")]]
    dt = [[car(2.0, 10, 0.9, dims=(1, 1, 1)), car(30, 10, 0.9), car(3.5, 11, 0.9, cls="Pedestrian")]]
    out = replace_with_gt(gt, dt, ("x", "h"))[0]
    assert out[0].location[0] == 0.0 and out[0].dims_hwl[0] == 1.5  # nearest Car is 2 m away
    assert out[1].location[0] == 30.0  # no Car within 4 m: unchanged
    assert out[2].location[0] == 3.0  # the Pedestrian GT, not the nearer-class Car
    assert dt[0][0].location[0] == 2.0  # inputs untouched
    with pytest.raises(ConfigError, match="unknown parameters"):
        replace_with_gt(gt, dt, ("depth",))


def test_prediction_with_15_fields_names_file_and_line(tmp_path):
    (tmp_path / "gt").mkdir()
    (tmp_path / "pred").mkdir()
    write_label(tmp_path / "gt" / "000000.txt", [car(0, 10)])
    (tmp_path / "pred" / "000000.txt").write_text(car(0, 10, 0.9).to_line() + "\n" + car(0, 10).to_line() + "\n")
    with pytest.raises(DataFormatError, match=r"pred/000000.txt:2: expected 16 fields, got 15"):
        load_label_dirs(tmp_path / "gt", tmp_path / "pred")
    (tmp_path / "pred" / "000000.txt").write_text(car(0, 10, 0.9).to_line().replace("10.0000", "ten") + "\n")
    with pytest.raises(DataFormatError, match=r"000000.txt:1: non-numeric"):
        load_label_dirs(tmp_path / "gt", tmp_path / "pred")


def test_evaluate_cli_json_and_missing_frames(tmp_path):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    for f in range(80):
        write_label(gt_dir / f"{f:06d}.txt", [car(0, 10 + f * 0.5)])
        if f < 40:
            write_label(pred_dir / f"{f:06d}.txt", [car(0, 10 + f * 0.5, 1.0 - f / 100)])
    out = tmp_path / "r.json"
    exe = Path(sys.executable).with_name("charm3r")
    res = subprocess.run([str(exe), "evaluate", "--gt", str(gt_dir), "--pred", str(pred_dir), "--json", str(out)],
                         capture_output=True, text=True, check=True)
    doc = json.loads(out.read_text())
    assert doc["metric"] == "ap40" and doc["iou"] == "strict"
    assert doc["results"]["Car"]["3d"]["moderate"] == pytest.approx(50.0)
    assert doc["frames_without_predictions"] == 40
    assert "40 without a prediction file" in res.stdout
    assert doc["mde"]["all"]["mean"] == pytest.approx(0.0)
    bad = subprocess.run([str(exe), "evaluate", "--gt", str(tmp_path / "nope"), "--pred", str(pred_dir)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "ground-truth folder not found" in bad.stderr
