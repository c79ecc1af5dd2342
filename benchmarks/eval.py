"""KITTI evaluation speed: full AP40 (2D, BEV, 3D, AOS; Car, Pedestrian, Cyclist; 3 difficulties).

Run: .venv/bin/python benchmarks/eval.py [--frames 5000]
Generates frames with about 15 ground truths and 12 predictions each (all three classes, varied
size, occlusion and truncation; predictions are noisy copies of most objects plus false positives),
then times ``charm3r.eval.evaluate``. "cold" includes loading numba's compiled kernels from its
cache (or compiling them, the first time ever); "warm" is a second call in the same process.
Target: under 6 s on a 2-core laptop (the C++ devkit takes about 130 s).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from charm3r.data import Object3D
from charm3r.geometry import box2d_of_corners, box3d_corners

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
MEANS = {"Car": (1.53, 1.63, 3.88), "Pedestrian": (1.76, 0.66, 0.84), "Cyclist": (1.74, 0.6, 1.76)}


def make_object(rng, cls, loc, dims, ry, score=None, occ=0, trunc=0.0):
    corners = box3d_corners(loc[None], dims[None], np.array([ry]))
    box, _ = box2d_of_corners(corners, K, image_size_wh=(1242, 375))
    return Object3D(cls, trunc, occ, ry - math.atan2(loc[0], loc[2]), box[0], dims, loc, ry, score=score)


def make_frames(n_frames: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    gts, dts = [], []
    for _ in range(n_frames):
        gt, dt = [], []
        for _ in range(int(rng.integers(10, 21))):
            cls = rng.choice(["Car", "Car", "Car", "Pedestrian", "Cyclist", "Van", "DontCare"])
            base = MEANS.get(cls, MEANS["Car"])
            dims = np.array(base) * rng.uniform(0.9, 1.1, 3)
            loc = np.array([rng.uniform(-15, 15), 1.65, rng.uniform(5, 60)])
            ry = rng.uniform(-math.pi, math.pi)
            gt.append(make_object(rng, cls, loc, dims, ry, occ=int(rng.integers(0, 3)), trunc=float(rng.uniform(0, 0.4))))
            if cls != "DontCare" and rng.random() < 0.7:
                noisy = loc + rng.normal(0, [0.2, 0.05, 0.03 * loc[2]])
                dcls = "Car" if cls == "Van" else cls
                dt.append(make_object(rng, dcls, noisy, dims * rng.uniform(0.95, 1.05, 3),
                                      ry + rng.normal(0, 0.1), score=float(rng.uniform(0.05, 1.0))))
        for _ in range(int(rng.integers(2, 5))):  # false positives
            cls = rng.choice(["Car", "Pedestrian", "Cyclist"])
            loc = np.array([rng.uniform(-15, 15), 1.65, rng.uniform(5, 60)])
            dt.append(make_object(rng, cls, loc, np.array(MEANS[cls]), rng.uniform(-math.pi, math.pi),
                                  score=float(rng.uniform(0.0, 0.6))))
        gts.append(gt)
        dts.append(dt)
    return gts, dts


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=5000)
    args = ap.parse_args()
    gts, dts = make_frames(args.frames)
    n_gt, n_dt = sum(map(len, gts)), sum(map(len, dts))
    print(f"{args.frames} frames, {n_gt / args.frames:.1f} GT and {n_dt / args.frames:.1f} predictions per frame")
    from charm3r.eval import evaluate

    t0 = time.perf_counter()
    doc = evaluate(gts, dts)
    t1 = time.perf_counter()
    evaluate(gts, dts)
    t2 = time.perf_counter()
    r = doc["results"]
    print(f"Car AP40 moderate: 2D {r['Car']['2d']['moderate']:.2f}  BEV {r['Car']['bev']['moderate']:.2f}  "
          f"3D {r['Car']['3d']['moderate']:.2f}  AOS {r['Car']['aos']['moderate']:.2f}")
    print(f"evaluate, cold: {t1 - t0:.2f} s   warm: {t2 - t1:.2f} s")


if __name__ == "__main__":
    main()
