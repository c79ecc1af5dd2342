"""How a model's Car AP3D@0.5 at one height moves when it is given a camera height off the true one.

    .venv/bin/python scripts/height_sensitivity.py MODEL --data ROOT --dh 6 --offsets-cm=-0.83,0,0.83

For each offset the validation frames at ``--dh`` are tested with every camera at the true height
plus the offset (:func:`charm3r.engine.height.with_heights`). Prints one line per offset (AP3D@0.5
and AP3D@0.7, Car AP40 Moderate), and the median ratio of the detections' depths to those at offset
0 on the first ``--frames-depth`` frames, to show how far the offset moves a depth. Issue 16: how
close a height estimate must come for its AP to stay within 1 AP of the true height's.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from charm3r.data import MultiHeightDataset
from charm3r.engine import predict_samples, run_test
from charm3r.engine.height import with_heights
from charm3r.train import load_checkpoint, model_from_checkpoint


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="a checkpoint (e.g. runs/study/models/charm3r-s0/model.pt)")
    p.add_argument("--data", required=True, help="a multi-height dataset root (e.g. data/study)")
    p.add_argument("--dh", type=int, required=True, help="the height change of the validation folder, inches")
    p.add_argument("--offsets-cm", required=True, help="comma-separated offsets from the true height, cm")
    p.add_argument("--frames-depth", type=int, default=16, help="frames for the depth ratio (default 16)")
    args = p.parse_args()
    try:
        offsets = [float(x) for x in args.offsets_cm.split(",")]
    except ValueError:
        p.error(f"--offsets-cm: not a comma-separated list of numbers: {args.offsets_cm!r}")
    model, cfg = model_from_checkpoint(args.model, loaded=load_checkpoint(args.model))
    samples = list(MultiHeightDataset(args.data, split="val", dh_inches=args.dh))
    H = samples[0].cam_height_m
    kw = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=cfg.test.score_threshold)
    base = [o.location[2] for _, objs in predict_samples(model, samples[:args.frames_depth], **kw) for o in objs]
    print(f"{args.model} at dH = {args.dh:+d} in (H = {H:.4f} m), {len(samples)} frames")
    print("offset_cm  ap3d_50  ap3d_70  depth_ratio")
    for d in offsets:
        moved = with_heights(samples, [H + d / 100] * len(samples))
        car = run_test(model, moved, **kw, progress=False)["car_moderate"]
        z = [o.location[2] for _, objs in predict_samples(model, moved[:args.frames_depth], **kw) for o in objs]
        ratio = float(np.median(np.divide(z, base))) if len(z) == len(base) and base else float("nan")
        print(f"{d:+9.2f}  {car['ap3d_50']:7.2f}  {car['ap3d_70']:7.2f}  {ratio:11.5f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
