"""The two factors of the detection score, per model and height (README, "What the misses come
from").

A detection's score is its heatmap peak (``score2d``) times ``exp(-sigma)``, sigma the predicted
depth's standard deviation (:meth:`charm3r.model.Detector.detect_dense`). For the Car peaks whose
heatmap is at least ``--min-heatmap`` on a validation split, prints how many there are and the mean
of each factor, so that a fall in the score can be put on one of them.

    .venv/bin/python scripts/score_parts.py source_humps=runs/why/source-humps/model.pt \\
        charm3r_humps=runs/why/charm3r-humps/model.pt --data data/study --heights=-27,0,30
"""

from __future__ import annotations

import argparse

import numpy as np

from charm3r.data import MultiHeightDataset
from charm3r.data.kitti import DETECTION_CLASSES
from charm3r.engine.inference import predict_samples
from charm3r.errors import ConfigError
from charm3r.train.loop import model_from_checkpoint

CAR = DETECTION_CLASSES.index("Car")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="+", metavar="NAME=CHECKPOINT")
    ap.add_argument("--data", default="data/study")
    ap.add_argument("--heights", default="-27,0,30", help="inches, comma-separated (--heights=-27,0,30)")
    ap.add_argument("--min-heatmap", type=float, default=0.3)
    args = ap.parse_args()
    print("| model | dH | Car peaks | mean heatmap | mean exp(-sigma) |\n| --- | --- | --- | --- | --- |")
    for pair in args.models:
        name, sep, ckpt = pair.partition("=")
        if not sep:
            raise ConfigError(f"expected NAME=CHECKPOINT, got {pair!r}")
        model, cfg = model_from_checkpoint(ckpt)
        for h in (int(v) for v in args.heights.split(",")):
            ds = MultiHeightDataset(args.data, split="val", dh_inches=h)
            heat, conf = [], []
            for _, _, det in predict_samples(model, (ds[i] for i in range(len(ds))), input_wh=cfg.data.input_wh,
                                             score_threshold=0.0, extras=True):
                keep = (det["cls"] == CAR) & (det["score2d"] >= args.min_heatmap)
                heat += det["score2d"][keep].tolist()
                conf += (det["score"][keep] / det["score2d"][keep]).tolist()
            print(f"| {name} | {h:+d} | {len(heat)} | {np.mean(heat):.3f} | {np.mean(conf):.3f} |", flush=True)


if __name__ == "__main__":
    main()
