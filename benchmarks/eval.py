"""KITTI evaluation speed, as a user meets it: ``charm3r evaluate`` as a whole process.

Run: .venv/bin/python benchmarks/eval.py [--frames 5000] [--runs 3] [--against OTHER_CHECKOUT/src]

Writes frames with about 15 ground truths and 12 predictions each (all three classes, varied size,
occlusion and truncation; predictions are noisy copies of most objects plus false positives) as
label folders, then times ``charm3r evaluate --gt GT --pred PRED`` (full AP40 table: 2D, BEV, 3D,
AOS; Car, Pedestrian, Cyclist; 3 difficulties; and the MDE), each a new process:
- "first run after install": a fresh numba cache that ``python -m charm3r.eval.compile`` (what
  ``make`` runs after installing) has filled, then one evaluation;
- "no compiled cache": a fresh, empty numba cache, so the process compiles every kernel (a first
  run had the install step been skipped);
- "warm": the median of ``--runs`` more runs.
It also prints the library call (``charm3r.eval.evaluate``) in this process, warm.
Targets (issue "Speed where users wait"): <= 1.6 s warm and <= 3 s first run after install, on
5,000 frames; the official C++ devkit took 82.7 s and 131 s on this case here.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


def _timed(cmd, env) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--runs", type=int, default=3, help="warm runs (the median is printed)")
    ap.add_argument("--against", metavar="SRC", default=None,
                    help="another checkout's src folder (e.g. an older version's), timed warm alternately with "
                         "this one, so that drift in the machine's speed hits both alike")
    args = ap.parse_args()
    gts, dts = make_frames(args.frames)
    n_gt, n_dt = sum(map(len, gts)), sum(map(len, dts))
    print(f"{args.frames} frames, {n_gt / args.frames:.1f} GT and {n_dt / args.frames:.1f} predictions per frame")
    from charm3r.data.kitti import write_label_folder
    from charm3r.eval import evaluate

    exe = str(Path(sys.executable).with_name("charm3r"))
    with tempfile.TemporaryDirectory() as tmp:
        gt_dir, pred_dir = Path(tmp) / "gt", Path(tmp) / "pred"
        write_label_folder(gt_dir, [(f"{i:06d}", g) for i, g in enumerate(gts)])
        write_label_folder(pred_dir, [(f"{i:06d}", d) for i, d in enumerate(dts)])
        cmd = [exe, "evaluate", "--gt", str(gt_dir), "--pred", str(pred_dir)]
        installed = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "cache-installed"))
        subprocess.run([sys.executable, "-m", "charm3r.eval.compile"], env=installed, check=True,
                       stdout=subprocess.DEVNULL)
        first = _timed(cmd, installed)
        bare = _timed(cmd, dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "cache-empty")))
        runs, other = [], []
        for _ in range(args.runs):
            runs.append(_timed(cmd, installed))
            if args.against:
                other.append(_timed(cmd, dict(installed, PYTHONPATH=str(Path(args.against).resolve()))))
        warm = statistics.median(runs)
        table = subprocess.run(cmd, env=installed, check=True, capture_output=True, text=True).stdout
        print("\n".join(table.splitlines()[1:6]))  # Car's rows
    evaluate(gts, dts)
    t0 = time.perf_counter()
    evaluate(gts, dts)
    lib = time.perf_counter() - t0
    print(f"charm3r evaluate (whole process): first run after install {first:.2f} s, "
          f"no compiled cache {bare:.2f} s, warm {warm:.2f} s (median of {args.runs})")
    print(f"charm3r.eval.evaluate in this process, warm: {lib:.2f} s")
    if other:
        print(f"{args.against}, warm, alternating with the runs above: median {statistics.median(other):.2f} s "
              f"(range {min(other):.2f}-{max(other):.2f} s)")


if __name__ == "__main__":
    main()
