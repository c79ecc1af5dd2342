"""Reading ground truth and prediction folders for evaluation."""

from __future__ import annotations

from pathlib import Path

from ..data.datasets import read_image_set
from ..data.kitti import read_label
from ..errors import DataFormatError


def load_label_dirs(gt_dir, pred_dir, *, split_file=None):
    """Frames to evaluate: ids from ``split_file`` or every GT label file.

    Returns ``(ids, gt_frames, pred_frames, missing)``: a frame whose prediction file is missing
    has no detections and is counted in ``missing``. Predictions need 16 fields (with a score);
    GT classes outside KITTI's play no part in AP, as in the devkit.
    """
    gt_dir, pred_dir = Path(gt_dir), Path(pred_dir)
    for name, d in (("ground-truth", gt_dir), ("prediction", pred_dir)):
        if not d.is_dir():
            raise DataFormatError(f"{name} folder not found", path=d)
    ids = read_image_set(split_file) if split_file else sorted(p.stem for p in gt_dir.glob("*.txt"))
    if not ids:
        raise DataFormatError("no frames to evaluate: " + ("the split file lists none" if split_file
                                                           else "the ground-truth folder has no .txt labels"),
                              path=split_file or gt_dir)
    gt, pred, missing = [], [], 0
    for fid in ids:
        gt.append(read_label(gt_dir / f"{fid}.txt", with_score=False, known_classes=None))
        p = pred_dir / f"{fid}.txt"
        if p.is_file():
            pred.append(read_label(p, with_score=True, known_classes=None))
        else:
            pred.append([])
            missing += 1
    return ids, gt, pred, missing
