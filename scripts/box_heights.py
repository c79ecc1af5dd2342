"""How tall and wide a model's Car 2D boxes are against the GT's, from a test's KITTI files.

    .venv/bin/python scripts/box_heights.py TEST_DIR [TEST_DIR ...] --labels DIR [--max-depth 40]

TEST_DIR holds ``data/*.txt`` (a ``charm3r test`` output, e.g. runs/study-ablation/tests/
charm3r_official-s0/height0); ``--labels`` the GT labels of the same frames. Each GT Car up to
``--max-depth`` m is paired with the predicted Car whose box centre column is nearest (within 5 px);
prints the pairs' median ratios of 2D box height, 2D box width and depth (prediction / GT).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from charm3r.data import read_label


def cars(path: Path) -> np.ndarray:
    """(N, 5): x1, y1, x2, y2, z of the file's Cars."""
    rows = [[*o.box2d, o.location[2]] for o in read_label(path) if o.cls == "Car"]
    return np.array(rows, np.float64).reshape(-1, 5)


def ratios(test_dir: Path, labels: Path, max_depth: float) -> np.ndarray:
    out = []
    for p in sorted((test_dir / "data").glob("*.txt")):
        pred, gt = cars(p), cars(labels / p.name)
        for g in gt[gt[:, 4] <= max_depth] if len(pred) else ():
            gap = np.abs((pred[:, 0] + pred[:, 2]) - (g[0] + g[2])) / 2
            i = int(np.argmin(gap))
            if gap[i] < 5:
                out.append([(pred[i, 3] - pred[i, 1]) / (g[3] - g[1]), (pred[i, 2] - pred[i, 0]) / (g[2] - g[0]),
                            pred[i, 4] / g[4]])
    return np.array(out).reshape(-1, 3)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tests", nargs="+", type=Path)
    p.add_argument("--labels", required=True, type=Path)
    p.add_argument("--max-depth", type=float, default=40.0)
    args = p.parse_args()
    for t in args.tests:
        r = ratios(t, args.labels, args.max_depth)
        h, w, z = np.median(r, 0) if len(r) else (float("nan"),) * 3
        print(f"{t}: {len(r)} pairs; median h2d ratio {h:.3f}, w2d ratio {w:.3f}, z ratio {z:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
