"""The label-folder reader of ``charm3r evaluate``: numpy's fast path against the line parser."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from charm3r.data import Object3D, read_label, write_label
from charm3r.errors import DataFormatError
from charm3r.eval import KittiEvaluator, mean_depth_error
from charm3r.eval.io import _fast_boxes, load_label_boxes, load_label_dirs, read_label_folder
from charm3r.eval.kitti_ap import BoxSet

FIELDS = ("offsets", "truncated", "occluded", "alpha", "box2d", "dims_hwl", "location", "rotation_y", "score")


def obj(rng, score):
    x1, y1 = rng.uniform(0, 1000), rng.uniform(0, 300)
    return Object3D(str(rng.choice(["Car", "Pedestrian", "Cyclist", "Van", "DontCare", "Misc"])),
                    float(rng.uniform(0, 1)), int(rng.integers(0, 4)), float(rng.uniform(-3, 3)),
                    [x1, y1, x1 + rng.uniform(1, 200), y1 + rng.uniform(1, 100)], rng.uniform(0.5, 5, 3),
                    [rng.uniform(-20, 20), rng.uniform(0, 3), rng.uniform(1, 80)], float(rng.uniform(-3, 3)),
                    score=float(rng.uniform(0, 1)) if score else None)


def assert_same(a: BoxSet, b: BoxSet):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert list(a.cls) == list(b.cls)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scored=st.booleans(), crlf=st.booleans())
def test_fast_reader_equals_the_line_parser(tmp_path_factory, seed, scored, crlf):
    rng = np.random.default_rng(seed)
    d = tmp_path_factory.mktemp("labels")
    paths, blank = [], False
    for f in range(int(rng.integers(1, 6))):
        p = d / f"{f:06d}.txt"
        write_label(p, [obj(rng, scored) for _ in range(int(rng.integers(0, 5)))])
        text = p.read_text()
        if rng.random() < 0.3:  # blank lines and tabs are allowed between objects
            text, blank = "\n" + text.replace(" ", "\t", 3) + "\n  \n", True
        p.write_bytes(text.replace("\n", "\r\n").encode() if crlf else text.encode())
        paths.append(p if rng.random() < 0.8 else None)  # None: a missing prediction file
    ref = BoxSet.from_frames([[] if p is None else read_label(p, with_score=scored, known_classes=None)
                              for p in paths])
    assert_same(read_label_folder(paths, with_score=scored), ref)
    texts = [b"" if p is None else p.read_bytes() for p in paths]
    if ref.cls.size and not blank:
        assert _fast_boxes(texts, 16 if scored else 15) is not None  # no blank line: numpy's path read it


def test_a_bad_line_anywhere_names_its_file_and_line(tmp_path):
    good = Object3D("Car", 0.0, 0, 0.1, [10, 10, 50, 40], [1.5, 1.6, 4.0], [1, 1.5, 10], 0.1, score=0.5)
    for f in range(3):
        write_label(tmp_path / f"{f}.txt", [good, good])
    paths = [tmp_path / f"{f}.txt" for f in range(3)]
    bad = tmp_path / "2.txt"
    for second_line, message in ((good.to_line() + " 7", r"2.txt:2: expected 16 fields, got 17"),
                                 (good.to_line().replace("0.5000", "nan"), r"2.txt:2: NaN or inf"),
                                 (good.to_line().replace("10.0000", "1O.0000"), r"2.txt:2: non-numeric")):
        bad.write_text(good.to_line() + "\n" + second_line + "\n")
        with pytest.raises(DataFormatError, match=message):
            read_label_folder(paths, with_score=True)
    # a 17-field line beside a 15-field one: as many tokens as two good lines, still refused
    bad.write_text(good.to_line() + " 7\n" + good.to_line().rsplit(" ", 1)[0] + "\n")
    with pytest.raises(DataFormatError, match=r"2.txt:1: expected 16 fields, got 17"):
        read_label_folder(paths, with_score=True)


def test_boxes_and_object_lists_evaluate_alike(tmp_path):
    rng = np.random.default_rng(3)
    for f in range(30):
        gt = [obj(rng, False) for _ in range(6)]
        dt = [Object3D(o.cls if o.cls != "Van" else "Car", 0, 0, o.alpha + 0.05, o.box2d + rng.normal(0, 3, 4),
                       o.dims_hwl, o.location + rng.normal(0, 0.3, 3), o.rotation_y, score=float(rng.uniform()))
              for o in gt if o.cls not in ("DontCare", "Misc")]
        write_label(tmp_path / "gt" / f"{f:06d}.txt", gt)
        write_label(tmp_path / "pred" / f"{f:06d}.txt", dt)
    _, gt_boxes, dt_boxes, missing = load_label_boxes(tmp_path / "gt", tmp_path / "pred")
    _, gt_objs, dt_objs, _ = load_label_dirs(tmp_path / "gt", tmp_path / "pred")
    assert missing == 0 and gt_objs[0][0].score is None and dt_objs[0][0].score is not None
    assert KittiEvaluator(gt_boxes, dt_boxes).evaluate() == KittiEvaluator(gt_objs, dt_objs).evaluate()
    by_boxes, by_objs = mean_depth_error(gt_boxes, dt_boxes), mean_depth_error(gt_objs, dt_objs)
    assert by_boxes["all"]["count"] > 10
    assert {k: v for k, v in by_boxes.items() if v["count"]} == {k: v for k, v in by_objs.items() if v["count"]}


def test_depth_errors_take_the_first_of_equal_overlaps():
    from charm3r.eval.metrics import depth_errors

    def car(z, box, score=None):
        return Object3D("Car", 0, 0, 0, box, [1.5, 1.6, 4], [0, 1.5, z], 0, score=score)

    # two GTs with the very same box: the first is the match, as np.argmax picks it
    gt = [[car(10, [0, 0, 50, 50]), car(20, [0, 0, 50, 50])], [car(30, [0, 0, 50, 50])]]
    dt = [[car(11, [0, 0, 50, 50], 0.9), car(99, [0, 0, 50, 50], 0.1)], [car(33, [1, 0, 50, 50], 0.5)]]
    err, z = depth_errors(gt, dt)
    assert err.tolist() == [1.0, 3.0] and z.tolist() == [10.0, 30.0]
    assert math.isnan(mean_depth_error([[]], [[]])["all"]["mean"])


def test_the_overlaps_left_at_zero_are_never_read():
    # the evaluator computes only the pairs the matching may read; with every pair computed, every
    # number must be the same (small detections of other classes take part as ignored ones)
    from charm3r.eval.iou import box2d_iou_pairs, iou_3d_pairs
    from charm3r.eval.kitti_ap import frame_pairs

    rng = np.random.default_rng(7)
    gt, dt = [], []
    for _ in range(60):
        g = [obj(rng, False) for _ in range(8)]
        for o in g:  # boxes 30-80 px high, mostly within Moderate's occlusion and truncation
            o.truncated, o.occluded = float(rng.uniform(0, 0.3)), int(rng.integers(0, 2))
            o.box2d[3] = o.box2d[1] + rng.uniform(30, 80)
        # two detections an object: one of its class, one of any class and often shorter than the
        # object, so that some fall under a minimum height and outscore the first
        d = [Object3D(str(rng.choice(["Car", "Pedestrian", "Cyclist", o.cls, o.cls])), 0, 0, o.alpha,
                      o.box2d * [1, 1, 1, 0] + [0, 0, 0, o.box2d[1] + (o.box2d[3] - o.box2d[1]) * rng.uniform(lo, 1)],
                      o.dims_hwl, o.location + rng.normal(0, 0.2, 3), o.rotation_y, score=float(rng.uniform()))
             for o in g for lo in (0.95, 0.6)]
        gt.append(g)
        dt.append(d)
    ev = KittiEvaluator(gt, dt)
    full = KittiEvaluator(gt, dt)
    _, j, i = frame_pairs(full.gt, full.dt)
    full.ov = {"2d": box2d_iou_pairs(full.dt.box2d[j], full.gt.box2d[i])}
    full.ov["bev"], full.ov["3d"] = iou_3d_pairs(full.dt.boxes3d()[j], full.gt.boxes3d()[i])
    assert (full.ov["2d"] != ev.ov["2d"]).any()  # some pairs were skipped
    for iou in ("strict", "loose"):
        assert ev.evaluate(iou=iou) == full.evaluate(iou=iou)


def test_charm3r_evaluate_does_not_import_torch(tmp_path):
    """The evaluation is numpy and numba alone: ``charm3r evaluate`` never pays for importing torch."""
    import subprocess
    import sys

    car = Object3D("Car", 0.0, 0, 0.0, [10, 10, 60, 50], [1.5, 1.6, 4.0], [0, 1.5, 10], 0.0)
    write_label(tmp_path / "gt" / "000000.txt", [car])
    car.score = 0.9
    write_label(tmp_path / "pred" / "000000.txt", [car])
    code = ("import sys\nfrom charm3r.cli import main\n"
            f"assert main(['evaluate', '--gt', {str(tmp_path / 'gt')!r}, '--pred', {str(tmp_path / 'pred')!r}]) == 0\n"
            "assert 'torch' not in sys.modules and 'charm3r.model' not in sys.modules\n")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert "1 frames; 0 without a prediction file" in out
