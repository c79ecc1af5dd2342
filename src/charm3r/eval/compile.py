"""Compile the evaluation's numba kernels into numba's on-disk cache.

``make`` runs ``python -m charm3r.eval.compile`` once after installing, so that the first
``charm3r evaluate`` loads the compiled kernels instead of compiling them (several seconds). It
evaluates a few synthetic frames through every kernel and every argument layout that
``charm3r evaluate`` and the training's tests use, and prints how long that took.
"""

from __future__ import annotations

import time

import numpy as np


def warm_up() -> None:
    """One evaluation of two synthetic frames, from label folders' arrays and from object lists."""
    from ..data.kitti import Object3D
    from . import evaluate
    from .kitti_ap import BoxSet

    def car(x, z, score=None, cls="Car"):
        return Object3D(cls, 0.0, 0, -1.57, np.array([100.0 + 10 * x, 150, 160 + 10 * x, 200]),
                        np.array([1.5, 1.6, 3.9]), np.array([x, 1.6, z]), 0.1, score=score)

    gt = [[car(0, 10), car(3, 20), car(-2, 15, cls="DontCare")], [car(1, 12), car(2, 30, cls="Pedestrian")]]
    dt = [[car(0.1, 10.2, 0.9), car(3, 25, 0.4)], [car(1, 12.1, 0.8)]]
    evaluate(gt, dt)
    evaluate(BoxSet.from_frames(gt), BoxSet.from_frames(dt), metric="ap11", iou="loose")


def main() -> None:
    t0 = time.perf_counter()
    warm_up()
    print(f"charm3r.eval kernels compiled (or loaded from numba's cache) in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
