"""How exact the image row is as a depth cue in a rendered training split (README, "What the misses
come from").

For each labelled Car, a depth read from its bottom centre's row on the calib's ground plane is
``z H / y`` (y: the label's bottom-centre height below the camera, H: the calib's camera height),
so ``H / y`` is that reading over the true depth: exactly 1 on flat ground, spread on rolling
ground (``charm3r generate --terrain``). Prints its 10/25/50/75/90th percentiles by GT depth.

    .venv/bin/python scripts/row_cue.py data/study-terrain1 --height 0
"""

from __future__ import annotations

import argparse

import numpy as np

from charm3r.data import MultiHeightDataset

BINS = ((0, 15), (15, 30), (30, 45), (45, 1000))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--height", type=int, default=0, help="height change in inches (default 0)")
    ap.add_argument("--split", default="train", choices=["train", "val"])
    args = ap.parse_args()
    ratio, depth = [], []
    for s in MultiHeightDataset(args.data, split=args.split, dh_inches=args.height):
        for o in s.objects:
            if o.cls == "Car" and o.location[1] > 0.05:  # below the camera: the row meets the plane ahead
                ratio.append(s.cam_height_m / o.location[1])
                depth.append(o.location[2])
    ratio, depth = np.array(ratio), np.array(depth)
    print(f"{args.data} {args.split} at {args.height:+d} in: {len(ratio)} cars; row reading / true depth (H / y)")
    print("| GT depth | cars | p10 | p25 | median | p75 | p90 |\n| --- | --- | --- | --- | --- | --- | --- |")
    for lo, hi in BINS:
        m = (depth >= lo) & (depth < hi)
        if m.any():
            q = np.percentile(ratio[m], [10, 25, 50, 75, 90])
            name = f"{lo}-{hi} m" if hi < 1000 else f"{lo}+ m"
            print(f"| {name} | {int(m.sum())} | " + " | ".join(f"{v:.3f}" for v in q) + " |")


if __name__ == "__main__":
    main()
