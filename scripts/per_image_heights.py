"""Per-image camera-height estimates, each reading calibrated with its own folder calibration.

    .venv/bin/python scripts/per_image_heights.py MODEL --calib-data data/calib --data data/study \
        --out docs/results/deploy/study/per_image.md

Issue 16 asks for the height within 3 cm per image too. For each reading (``class``, ``box``,
``predicted``; :mod:`charm3r.engine.height`) the folder estimates on ``--calib-data`` val at
``--calib-heights`` give a :class:`~charm3r.engine.height.HeightCalibration`
(:func:`~charm3r.engine.height.calibrate_height_estimators`, as ``charm3r calibrate-height`` makes
them, with one pass of the model per height for all readings); then on
``--data`` val at every height each image is fitted alone and mapped back through its reading's
calibration. An image with fewer confident objects than the level fit needs falls back to
``--fallback-height`` (not calibrated). Columns: the median |error| over all images (the issue's
measure) and over the fitted ones only, how many were fitted, the median number of objects behind
a fit, and the calibrated folder estimate's error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from charm3r._io import atomic_write_text
from charm3r.data import MultiHeightDataset
from charm3r.errors import ConfigError
from charm3r.engine import training_label_sizes
from charm3r.engine.height import calibrate_height_estimators, fit_heights, ground_objects
from charm3r.synth import parse_heights
from charm3r.train import load_checkpoint, model_from_checkpoint

READINGS = ("class", "box", "predicted")


def _heights(p, name: str, text: str) -> list[int]:
    try:
        return parse_heights(text)
    except ConfigError as e:
        p.error(f"{name}: {e}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="a checkpoint (e.g. runs/study/models/charm3r-s0/model.pt)")
    p.add_argument("--calib-data", required=True, help="frames at known heights for the calibrations (val split)")
    p.add_argument("--calib-heights", default="-27,-12,0,12,30", help="their heights, inches (default -27,-12,0,12,30)")
    p.add_argument("--data", required=True, help="the multi-height dataset judged (val split)")
    p.add_argument("--heights", default="all", help="'all' (the paper's 11, default) or comma-separated inches")
    p.add_argument("--fallback-height", type=float, default=None, help="default the model's training height")
    p.add_argument("--out", required=True, help="a markdown file")
    args = p.parse_args()
    # in rising order, as a calibration's points are (a higher dH is a higher camera)
    calib_heights = sorted(set(_heights(p, "--calib-heights", args.calib_heights)))
    heights = _heights(p, "--heights", args.heights)
    ckpt = load_checkpoint(args.model)
    model, cfg = model_from_checkpoint(args.model, loaded=ckpt)
    fallback = cfg.data.base_height_m if args.fallback_height is None else args.fallback_height
    sizes = training_label_sizes(ckpt, cfg)
    kw = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk)

    def first_pass(root, dh):
        samples = list(MultiHeightDataset(root, split="val", dh_inches=dh))
        return samples, ground_objects(model, samples, sizes_hwl=sizes, **kw)

    calib_folders = (list(MultiHeightDataset(args.calib_data, split="val", dh_inches=dh)) for dh in calib_heights)
    cals = calibrate_height_estimators(model, calib_folders, priors=READINGS, sizes_hwl=sizes, **kw)
    for i, dh in enumerate(calib_heights):
        print(f"calibration at {dh:+d}: " + ", ".join(f"{r} {cals[r].estimated_m[i]:.4f} m" for r in READINGS),
              file=sys.stderr, flush=True)
    head = ["dH (in)", "objects per image (median)"] + [
        f"{r}: {c}" for r in READINGS for c in ("all images", "fitted images", "fitted", "folder")]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for dh in heights:
        samples, objects = first_pass(args.data, dh)
        H = samples[0].cam_height_m
        cells = [f"{dh:+d}", f"{np.median([len(o['class'][0]) for o in objects]):g}"]
        for r in READINGS:
            image = cals[r].apply(fit_heights(objects, samples, pooled=False, prior=r, fallback_m=fallback))
            fitted = np.array([not e.fallback for e in image])
            err = 100 * np.abs(np.array([e.height_m for e in image]) - H)
            folder = cals[r].apply(fit_heights(objects, samples, prior=r, fallback_m=fallback))[0].height_m
            cells += [f"{np.median(err):.2f}", f"{np.median(err[fitted]):.2f}" if fitted.any() else "-",
                      f"{fitted.sum()} / {len(image)}", f"{100 * (folder - H):+.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    atomic_write_text(Path(args.out), (
        f"Per-image camera-height estimates of {args.model} on {args.data} val, each reading calibrated at "
        f"{args.calib_heights} in on {args.calib_data} val (`scripts/per_image_heights.py`); |error| in cm, "
        f"level horizon, fallback {fallback:.3f} m\n\n" + "\n".join(lines) + "\n"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
