"""Does the 3D score's depth-confidence factor push a model's detections under the test's score
threshold? For each height: Car AP2D@0.7 / AP3D@0.5 with the checkpoint's own threshold (on
``score = heatmap x exp(-sigma)``), with none, and with none and the detections ranked by their
heatmap score alone; and the median sigma (m) of the top-50 peaks whose heatmap score is at least
0.3 (the confident 2D detections); the MDE (score >= 0.2, matched at 2D IoU >= 0.7) with the
test's scores and with the heatmap's.

    .venv/bin/python scripts/score_floor.py CHECKPOINT --data DIR [--heights -27,0,30] [--split val]

A model whose AP2D rises to about its dH = 0 value, ranked by the heatmap, loses its cars at that
height to its depth uncertainty (the threshold and the ranking), not to its 2D head.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from charm3r.data import MultiHeightDataset
from charm3r.engine.evaluation import Predictions, evaluate_predictions
from charm3r.engine.inference import predict_samples
from charm3r.train import model_from_checkpoint


def _mde(m: dict) -> str:
    """``mean, median (n)`` of an MDE entry; ``- (0)`` where nothing matched."""
    return f"{m['mean']:+.2f}, {m['median']:+.2f} ({m['count']})" if m["count"] else "- (0)"


def rankings(model, ds, cfg, floor: float) -> tuple[dict[str, Predictions], np.ndarray]:
    """One pass over ``ds`` without a threshold: the predictions kept by the test's threshold, all
    of them, and all of them ranked by the heatmap score alone (``score2d``); and the depth
    standard deviations (m) of the confident 2D peaks (heatmap score >= 0.3)."""
    base, kept, heat, sig = Predictions(), [], [], []
    for sample, objects, det in predict_samples(model, iter(ds), input_wh=cfg.data.input_wh, device="cpu",
                                                batch_size=cfg.test.batch_size, topk=cfg.test.topk,
                                                score_threshold=0.0, extras=True):
        base.ids.append(sample.frame_id)
        base.gt.append(sample.objects)
        base.cam_heights.append(sample.cam_height_m)
        base.pred.append(objects)
        kept.append([o for o in objects if o.score > floor])  # the rule of Detector.detect's threshold
        heat.append([replace(o, score=s) for o, s in zip(objects, det["score2d"].tolist())])
        confident = det["score2d"] >= 0.3
        sig.append(torch.log(det["score2d"][confident] / det["score"][confident]).numpy())
    preds = {"threshold": replace(base, pred=kept), "none": base, "heatmap": replace(base, pred=heat)}
    return preds, np.concatenate(sig) if sig else np.zeros(0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--heights", default="-27,0,30", help="comma-separated height changes in inches")
    p.add_argument("--split", default="val", choices=("train", "val"))
    args = p.parse_args()
    model, cfg = model_from_checkpoint(args.checkpoint, device="cpu")
    floor = cfg.test.score_threshold
    print(f"{args.checkpoint} (depth mode {cfg.model.depth_mode}, test threshold {floor})")
    print("| dH (in) | AP2D@0.7: threshold / none / heatmap-ranked | AP3D@0.5: the same | "
          "MDE mean, median (m) (n): threshold / heatmap-ranked | median sigma (m), p75, n |")
    print("| --- | --- | --- | --- | --- |")
    for h in (int(v) for v in args.heights.split(",")):
        ds = MultiHeightDataset(args.data, split=args.split, dh_inches=h, base_height_m=cfg.data.base_height_m)
        preds, s = rankings(model, ds, cfg, floor)
        docs = {k: evaluate_predictions(v) for k, v in preds.items()}
        cm = {k: d["car_moderate"] for k, d in docs.items()}
        mde = " / ".join(_mde(d["mde"]["all"]) for k, d in docs.items() if k != "none")
        med, p75 = (np.median(s), np.percentile(s, 75)) if len(s) else (float("nan"),) * 2
        cells = [" / ".join(f"{cm[k][key]:.2f}" for k in preds) for key in ("ap2d_70", "ap3d_50")]
        print(f"| {h:+d} | {cells[0]} | {cells[1]} | {mde} | {med:.2f}, {p75:.2f}, {len(s)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
