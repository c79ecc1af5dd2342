"""Hand-worked KITTI AP scenarios.

How the devkit picks score thresholds matters for every expected value here. With n ground truths,
the TP scores sorted high to low, and ``cur`` the recall reached so far, score i (0-based) becomes a
threshold unless ``(i+2)/n - cur < cur - (i+1)/n`` (and it is not the last); each threshold adds
1/40 to ``cur``. With n = 80 all found, that keeps scores 0, 1, 3, 5, ..., 79: 41 thresholds, so
position p (0..40) is the threshold at TP number k_p = 0, 1, 3, ..., 2p - 1. With n = 40 all 40
are kept: positions 0..39 are filled and position 40 stays 0, so a perfect AP40 is 39/40.
AP40 = mean of positions 1..40; AP11 = mean of positions 0, 4, ..., 40.
"""

import math

import numpy as np
import pytest

from charm3r.data import Object3D
from charm3r.eval import KittiEvaluator, evaluate

N = 80


def car(z, score=None, *, cls="Car", h2d=50.0, occ=0, trunc=0.0, alpha=0.3, y=1.5, box=None, x=0.0):
    b = box if box is not None else [100.0, 100.0, 160.0, 100.0 + h2d]
    return Object3D(cls, trunc, occ, alpha, b, [1.5, 1.6, 4.0], [x, y, z], alpha + math.atan2(x, z), score=score)


def perfect(n=N, **kw):
    gt = [[car(10 + f)] for f in range(n)]
    dt = [[car(10 + f, 1.0 - f / 100, **kw)] for f in range(n)]
    return gt, dt


def table(gt, dt, **kw):
    return KittiEvaluator(gt, dt).evaluate(**kw)["Car"]


def test_perfect_detections_score_100():
    r = table(*perfect())
    for m in ("2d", "bev", "3d", "aos"):
        for d in ("easy", "moderate", "hard"):
            assert r[m][d] == pytest.approx(100.0)


def test_perfect_with_only_40_gt_is_39_of_40_as_in_the_devkit():
    gt, dt = perfect(40)
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(97.5)
    # AP11 reads positions 0, 4, ..., 40: ten ones and the empty position 40
    assert table(gt, dt, metric="ap11")["3d"]["moderate"] == pytest.approx(1000 / 11)


def test_false_positive_above_every_true_positive():
    gt, dt = perfect()
    dt[0].append(car(60.0, 1.5, x=20.0, box=[300, 100, 360, 150]))  # overlaps nothing
    # at position p the threshold admits k_p + 1 TPs and the FP: precision 2p / (2p + 1) rising
    # with p, so the running maximum from the right is 80 / 81 everywhere
    r = table(gt, dt)
    assert r["3d"]["moderate"] == pytest.approx(100 * 80 / 81)
    assert r["2d"]["moderate"] == pytest.approx(100 * 80 / 81)


def test_duplicate_detection():
    gt, dt = perfect()
    dt[0].append(car(10.0, 0.5))  # same box as frame 0's TP, lower score: a duplicate, so an FP
    # thresholds s_k = 1 - k/100; the duplicate counts from s_k <= 0.5, i.e. k >= 51, p >= 26:
    # positions 1..25 have precision 1, positions 26..40 the running max 80/81
    expected = 100 * (25 + 15 * 80 / 81) / 40
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(expected)


def test_van_is_ignored_for_car():
    gt, dt = perfect()
    gt[0].append(car(30.0, cls="Van", x=8.0, box=[400, 100, 460, 150]))  # a detection calls it a Car
    dt[0].append(car(30.0, 1.5, x=8.0, box=[400, 100, 460, 150]))
    gt[1].append(car(35.0, cls="Van", x=-8.0, box=[10, 100, 70, 150]))  # missed: no FN either
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(100.0)
    # as another class (Truck) the same detection is a false positive
    gt[0][-1].cls = "Truck"
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(100 * 80 / 81)


def test_dontcare_region_suppresses_2d_false_positive_only():
    gt, dt = perfect()
    gt[0].append(Object3D("DontCare", -1, -1, -10, [290, 90, 380, 170], [-1, -1, -1], [-1000, -1000, -1000], -10))
    dt[0].append(car(60.0, 1.5, x=20.0, box=[300, 100, 360, 150]))  # inside the DontCare box
    r = table(gt, dt)
    assert r["2d"]["moderate"] == pytest.approx(100.0)
    assert r["3d"]["moderate"] == pytest.approx(100 * 80 / 81)


def test_ground_truth_outside_moderate_is_ignored():
    gt, dt = perfect()
    for f in range(40, N):  # half of the cars are occluded (level 2): Hard only
        gt[f][0].occluded = 2
    r = table(gt, dt)
    assert r["3d"]["hard"] == pytest.approx(100.0)
    # moderate: 40 GT, all found; detections on the Hard-only cars are not false positives
    assert r["3d"]["moderate"] == pytest.approx(97.5)
    assert r["3d"]["easy"] == pytest.approx(97.5)


def test_detection_below_min_height_is_ignored():
    gt, dt = perfect()
    dt[0].append(car(60.0, 1.5, x=20.0, h2d=20.0, box=[300, 100, 360, 120]))  # 20 px < 25
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(100.0)
    dt[0][-1].box2d = np.array([300.0, 100.0, 360.0, 130.0])  # 30 px: counted at Moderate, not Easy
    r = table(gt, dt)
    assert r["3d"]["moderate"] == pytest.approx(100 * 80 / 81)
    assert r["3d"]["easy"] == pytest.approx(100.0)


def test_aos_heading_off_by_pi_and_by_half_pi():
    gt, dt = perfect()
    for f in range(N):
        dt[f][0].alpha += math.pi
    r = table(gt, dt)
    assert r["2d"]["moderate"] == pytest.approx(100.0) and r["aos"]["moderate"] == pytest.approx(0.0, abs=1e-9)
    for f in range(N):
        dt[f][0].alpha -= math.pi / 2  # now off by pi/2: similarity (1 + cos) / 2 = 1/2
    assert table(gt, dt)["aos"]["moderate"] == pytest.approx(50.0)


def test_box_shifted_in_height_only():
    gt, dt = perfect()
    for f in range(N):
        dt[f][0].location[1] += 0.3  # 3D IoU = (1.5 - 0.3) / (1.5 + 0.3) = 2/3, BEV IoU = 1
    r = table(gt, dt)
    assert r["bev"]["moderate"] == pytest.approx(100.0)
    assert r["3d"]["moderate"] == pytest.approx(0.0)
    assert table(gt, dt, iou="loose")["3d"]["moderate"] == pytest.approx(100.0)
    assert table(gt, dt, iou={"Car": 0.66})["3d"]["moderate"] == pytest.approx(100.0)


def test_empty_prediction_set():
    gt, _ = perfect()
    r = table(gt, [[] for _ in gt])
    assert all(r[m][d] == 0.0 for m in r for d in r[m])


def test_half_the_cars_found():
    gt, dt = perfect()
    for f in range(40, N):
        dt[f] = []
    # n = 80, 40 TPs: thresholds at TP 0, 1, 3, ..., 39 -> 21 positions of precision 1
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(50.0)


def test_unknown_gt_class_plays_no_part():
    gt, dt = perfect()
    gt[0].append(car(30.0, cls="Bus", x=8.0, box=[400, 100, 460, 150]))
    assert table(gt, dt)["3d"]["moderate"] == pytest.approx(100.0)  # not a missed car


def test_pedestrian_and_cyclist_tables_and_json_layout():
    gt, dt = perfect()
    for f in range(N):
        gt[f].append(car(20 + f * 0.1, cls="Pedestrian", x=-5.0, box=[10, 100, 40, 160]))
        dt[f].append(car(20 + f * 0.1, 0.9, cls="Pedestrian", x=-5.0, box=[10, 100, 40, 160]))
    doc = evaluate(gt, dt)
    assert set(doc["results"]) == {"Car", "Pedestrian", "Cyclist"}
    assert doc["results"]["Pedestrian"]["3d"]["moderate"] == pytest.approx(100.0)
    assert doc["results"]["Cyclist"]["3d"]["moderate"] == 0.0
    assert doc["metric"] == "ap40" and doc["iou"] == "strict"
