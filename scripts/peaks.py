"""The Car peaks of models tested at several heights: the detection score's two factors, and the
ground branch's bottom-centre row against the ground truth's (README, "What the misses come from").

A detection's score is its heatmap peak (``score2d``) times ``exp(-sigma)``, sigma the predicted
depth's standard deviation (:meth:`charm3r.model.Detector.detect_dense`). For the Car peaks whose
heatmap is at least ``--min-heatmap`` on a split (``--split``, validation by default), prints how
many there are and the mean of each factor, so that a fall in the score can be put on one of them.
For fused models it also matches those peaks to the ground-truth Cars (2D IoU >= 0.7) and prints
the median of ``v_b - v_gt`` (px: the model's bottom-centre row, the ground branch's pixel, less
the projected ground-truth bottom centre's; positive is lower in the image) and of
``z_ground / z_gt - 1``. With ``--parts`` it splits the row's error in two: the 2D box's bottom edge
less the ground truth's (``y2 - y2_gt``), and the rest, ``(v_c - v_c2d) (1 + alpha)`` (the 3D
centre's and alpha's share, eq. 4) less the same of the ground truth; and it adds the projected 3D
centre's row error ``v_c - v_c,gt`` and the 2D box's top edge less the ground truth's (``y1 - y1_gt``:
with the bottom edge's, whether the box is shifted or resized). The two parts' medians need not add up to the total's.
With ``--parts`` a model without a ground branch (Source) gets the box edges' and the 3D centre's columns too.

    .venv/bin/python scripts/peaks.py source_humps=runs/why/source-humps/model.pt \\
        charm3r_humps=runs/why/charm3r-humps/model.pt --data data/study --heights=-27,0,30
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torchvision.ops import box_iou

from charm3r.data import MultiHeightDataset
from charm3r.data.kitti import DETECTION_CLASSES
from charm3r.engine.inference import predict_samples
from charm3r.errors import ConfigError
from charm3r.geometry import box3d_center, project_points
from charm3r.study.recipe import parse_named
from charm3r.train.loop import model_from_checkpoint

CAR = DETECTION_CLASSES.index("Car")
MATCH_IOU = 0.7
# --parts' columns, in the order _ground_rows appends them after the row's and the depth's errors
PARTS = ("y2 - y2_gt (px)", "centre-and-alpha term (px)", "v_c - v_c,gt (px)", "y1 - y1_gt (px)")


def _ground_rows(sample, det, keep, matches: list, input_wh) -> None:
    """Append, for each kept peak matched to a GT Car, ``(v_b - v_gt, z_ground / z_gt - 1, y2 - y2_gt,
    centre-and-alpha term less the GT's, v_c - v_c,gt, y1 - y1_gt)`` (rows in px)."""
    h, w = sample.image.shape[:2]
    if (w, h) != tuple(input_wh):  # the detections' pixels are the model input's
        raise ConfigError(f"{sample.image_path}: {w}x{h} is not the model's input size {input_wh[0]}x{input_wh[1]}")
    cars = [o for o in sample.objects if o.cls == "Car"]
    if not cars or not keep.any():
        return
    v_b, z_ground, box, v_c = det["v_b"][keep], det["z_ground"][keep], det["box2d"][keep], det["uv_c"][keep, 1]
    iou = box_iou(box, torch.tensor(np.array([o.box2d for o in cars]), dtype=torch.float32))
    best, j = iou.max(1)
    for i in torch.nonzero(best >= MATCH_IOU).flatten().tolist():
        o = cars[j[i]]
        v_gt = project_points(o.location, sample.camera.K)[1]  # KITTI's location is the bottom centre
        v_c_gt = project_points(box3d_center(o.location, o.dims_hwl), sample.camera.K)[1]
        y2, y2_gt = float(box[i, 3]), float(o.box2d[3])
        rest = float(v_b[i]) - y2  # = (v_c - v_c2d)(1 + alpha)
        matches.append((float(v_b[i]) - v_gt, float(z_ground[i]) / o.location[2] - 1,
                        y2 - y2_gt, rest - (v_gt - y2_gt), float(v_c[i]) - v_c_gt, float(box[i, 1]) - float(o.box2d[1])))


def peak_arguments(description: str, *, data: str) -> argparse.ArgumentParser:
    """The command line of the scripts that read models' Car peaks (this one, ``sigma_parts.py``):
    named checkpoints, the dataset (default ``data``), the heights and the heatmap floor."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("models", nargs="+", metavar="NAME=CHECKPOINT")
    ap.add_argument("--data", default=data)
    ap.add_argument("--heights", default="-27,0,30", help="inches, comma-separated (--heights=-27,0,30)")
    ap.add_argument("--min-heatmap", type=float, default=0.3)
    return ap


def main() -> None:
    ap = peak_arguments(__doc__.split("\n\n")[0], data="data/study")
    ap.add_argument("--split", default="val", choices=("train", "val"), help="the split to read (default val)")
    ap.add_argument("--every", type=int, default=1, help="every N-th frame of the split (default 1: all)")
    ap.add_argument("--parts", action="store_true",
                    help="split the row error: box bottom edge, 3D centre and alpha term, 3D centre row, box top edge")
    args = ap.parse_args()
    if args.every < 1:
        ap.error(f"--every must be >= 1, got {args.every}")
    parts_shown = PARTS if args.parts else ()
    extra = "".join(f" {p} |" for p in parts_shown)
    print("| model | dH | Car peaks | mean heatmap | mean exp(-sigma) | matched | v_b - v_gt (px) | z_ground / z_gt - 1 |"
          + extra + "\n" + "| --- " * (8 + len(parts_shown)) + "|")
    for name, ckpt in parse_named(args.models):
        model, cfg = model_from_checkpoint(ckpt)
        fused = cfg.model.depth_mode != "regress"
        for h in (int(v) for v in args.heights.split(",")):
            ds = MultiHeightDataset(args.data, split=args.split, dh_inches=h)
            heat, conf, matches = [], [], []
            for s, _, det in predict_samples(model, (ds[i] for i in range(0, len(ds), args.every)), input_wh=cfg.data.input_wh,
                                             score_threshold=0.0, extras=True):
                keep = (det["cls"] == CAR) & (det["score2d"] >= args.min_heatmap)
                heat += det["score2d"][keep].tolist()
                conf += (det["score"][keep] / det["score2d"][keep]).tolist()
                if fused or args.parts:
                    _ground_rows(s, det, keep, matches, cfg.data.input_wh)
            if matches:
                med = [f"{m:+.3f}" if k == 1 else f"{m:+.2f}" for k, m in enumerate(np.median(matches, 0))]
                if not fused:  # no ground branch: only the box's and the 3D centre's rows mean anything
                    med[0] = med[1] = med[3] = "-"
                ground = f"{len(matches)} | {med[0]} | {med[1]}" + "".join(f" | {m}" for m in med[2:2 + len(parts_shown)])
            else:
                ground = "- | - | -" + " | -" * len(parts_shown)
            print(f"| {name} | {h:+d} | {len(heat)} | {np.mean(heat):.3f} | {np.mean(conf):.3f} | {ground} |", flush=True)


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
