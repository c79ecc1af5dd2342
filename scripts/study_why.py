"""Why the study's regressed depth moves with the camera height as much as it does (issue 13).

    .venv/bin/python scripts/study_why.py [--runs runs/study] [--data data/study]
        [--out docs/results/study/why.md] [--methods source-s0,charm3r-s0]

For each tested model of the study, the Car detections (score >= 0.2) matched to the ground truth
at 2D IoU >= 0.7, at every height: how many, their mean GT depth, the MDE, and the median ratio
``z_pred / z_gt``, overall and per GT-depth bin.

A depth read from the object's row alone (the ground plane at the training height, Lemma 2 with H0)
gives ``z_pred / z_gt = H0 / H`` at camera height H; a depth read from the object's apparent size
alone does not move with H. If the regressed depth is the product ``size^(1-w) * row^w`` of the two
readings, ``ln(z_pred / z_gt) = w ln(H0 / H) + c``; the least-squares slope of the per-height median
log ratio against ``ln(H0 / H)`` is ``w``, the share of the row cue in the depth. The paper's Source
(its Table 3 MDE) sits at a small ``w``; a larger one is what makes Source's MDE larger.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from charm3r.data import available_heights, read_calib, read_label
from charm3r.eval.io import load_label_boxes
from charm3r.eval.metrics import depth_errors
from charm3r.geometry import BASE_HEIGHT_M, dh_inches_to_m
from charm3r._io import atomic_write_text

BINS = ((0, 15), (15, 30), (30, 45), (45, np.inf))


def matched(runs: Path, data: Path, model: str, dh: int):
    """(z_pred - z_gt, z_gt) of the matched Car detections of ``model`` at height ``dh``."""
    _, gt, dt, _ = load_label_boxes(data / f"height{dh}" / "validation" / "label",
                                    runs / "tests" / model / f"height{dh}" / "data")
    return depth_errors(gt, dt, min_iou=0.7)


def size_reading(data: Path, dh: int) -> float:
    """The median over the Moderate GT cars of ``f h3d / h2d / z``: what a depth read from the GT
    box's height alone gives, relative to the true depth (the 2D box of a car grows as the camera
    rises above its roof and sees its top, so the size cue itself moves with H a little)."""
    from charm3r.eval.kitti_ap import within_difficulty

    split = data / f"height{dh}" / "validation"
    ratios = []
    for lab in sorted((split / "label").glob("*.txt")):
        f = read_calib(split / "calib" / lab.name).K[0, 0]
        for o in read_label(lab):
            if o.cls == "Car" and within_difficulty(o):
                ratios.append(f * o.dims_hwl[0] / (o.box2d[3] - o.box2d[1]) / o.location[2])
    return float(np.median(ratios))


def _bin_cell(err, z, lo, hi) -> str:
    m = (z >= lo) & (z < hi)
    if not m.any():
        return "-"
    return f"{np.median((err[m] + z[m]) / z[m]):.3f} ({int(m.sum())})"


def model_table(runs: Path, data: Path, model: str, sizes: dict[int, float]) -> tuple[list[str], float]:
    """The model's rows and its ``w``; ``sizes``: the size reading per height, relative to dH = 0."""
    rows, xs, ys = [], [], []
    for dh, rel in sizes.items():
        size = f"{rel:.3f}"
        err, z = matched(runs, data, model, dh)
        if len(err) == 0:
            rows.append(f"| {dh:+d} | 0 | - | - | - | {size} | " + " | ".join("-" for _ in BINS) + " |")
            continue
        ratio = (err + z) / z
        xs.append(np.log(BASE_HEIGHT_M / (BASE_HEIGHT_M + dh_inches_to_m(dh))))
        ys.append(np.median(np.log(ratio)))
        rows.append(f"| {dh:+d} | {len(err)} | {z.mean():.1f} | {err.mean():+.3f} | {np.median(ratio):.3f} | {size} | "
                    + " | ".join(_bin_cell(err, z, lo, hi) for lo, hi in BINS) + " |")
    w = float(np.polyfit(xs, ys, 1)[0]) if len(xs) >= 2 else float("nan")
    return rows, w


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs/study"))
    ap.add_argument("--data", type=Path, default=Path("data/study"))
    ap.add_argument("--out", type=Path, default=Path("docs/results/study/why.md"))
    ap.add_argument("--methods", default=None, help="test folders under RUNS/tests (default: all)")
    args = ap.parse_args(argv)
    tests = args.runs / "tests"
    models = args.methods.split(",") if args.methods else sorted(p.name for p in tests.iterdir() if p.is_dir())
    heights = available_heights(args.data)
    bins = " | ".join(f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f"{lo:g}+ m" for lo, hi in BINS)
    lines = ["# The regressed depth against the camera height", "",
             f"`scripts/study_why.py` on `{args.runs}` and `{args.data}`: Car detections with score >= 0.2 matched at "
             "2D IoU >= 0.7. Columns: matches, their mean GT depth (m), the MDE (m), the median `z_pred / z_gt`, "
             "the same ratio for a depth read from the GT 2D box's height alone (`f h / h2d`, the Moderate GT "
             "cars, relative to its value at dH = 0), and the first median per GT-depth bin (matches). A depth read from the row alone gives `H0 / H` "
             "(0.665 at +30, 1.829 at -27); one read from the size alone gives 1. `w`: the share of the row "
             "cue, the slope of the per-height median log ratio against `ln(H0 / H)`.", ""]
    size0 = size_reading(args.data, 0)
    sizes = {h: size_reading(args.data, h) / size0 for h in heights}  # the GT's, the same for every model
    for model in models:
        if not all((tests / model / f"height{h}" / "metrics.json").is_file() for h in heights):
            print(f"{model}: not tested at every height, skipped", file=sys.stderr)
            continue
        rows, w = model_table(args.runs, args.data, model, sizes)
        lines += [f"## {model}: w = {w:.3f}", "",
                  f"| dH | n | mean z_gt | MDE | z_pred / z_gt | size reading | {bins} |",
                  "| --- | --- | --- | --- | --- | --- | " + " | ".join("---" for _ in BINS) + " |", *rows, ""]
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
