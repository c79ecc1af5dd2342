"""Reading ground truth and prediction folders for evaluation.

:func:`load_label_boxes` reads a whole folder into one :class:`~.kitti_ap.BoxSet` with numpy (one
read per file, every file's lines parsed in one ``numpy.loadtxt`` call, no object per line): what
``charm3r evaluate`` runs. Any file the fast path cannot vouch for (a line with another number of
fields, a word where a number belongs, NaN) sends the folder to the line-by-line reader of
:mod:`charm3r.data.kitti`, whose error names the file and line. :func:`load_label_dirs` gives the
same frames as lists of :class:`~charm3r.data.Object3D`.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured

from ..data.datasets import read_image_set
from ..data.kitti import read_label
from ..errors import DataFormatError
from .kitti_ap import BoxSet

_CLASS_CHARS = 32  # the fast path's room for a class name


def _frame_ids(gt_dir: Path, pred_dir: Path, split_file) -> list[str]:
    for name, d in (("ground-truth", gt_dir), ("prediction", pred_dir)):
        if not d.is_dir():
            raise DataFormatError(f"{name} folder not found", path=d)
    ids = read_image_set(split_file) if split_file else sorted(
        e.name[:-4] for e in os.scandir(gt_dir) if e.name.endswith(".txt") and not e.name.startswith("."))
    if not ids:
        raise DataFormatError("no frames to evaluate: " + ("the split file lists none" if split_file
                                                           else "the ground-truth folder has no .txt labels"),
                              path=split_file or gt_dir)
    return ids


def _read_bytes(path: str, *, missing_ok: bool = False) -> bytes | None:
    """The file's bytes; None for a missing file where ``missing_ok``."""
    try:
        with open(path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        if missing_ok:
            return None
        raise DataFormatError("label file not found", path=path) from None


def _fast_boxes(texts: list[bytes], width: int) -> BoxSet | None:
    """The frames of ``texts`` (one label file each, ``width`` fields a line) as a BoxSet, or None
    where the fast path cannot vouch for them: a blank line, a lone carriage return, a line with
    another number of fields, a number that does not parse or is not finite, a long class name."""
    # each non-empty file without its final newline, one line per object; numpy's parser skips a
    # blank line, so a blank line anywhere shows as fewer rows than lines (and goes to the line parser)
    lines = [t[:-2] if t.endswith(b"\r\n") else t[:-1] if t.endswith(b"\n") else t for t in texts]
    big = b"\n".join(t for t in lines if t)
    if not big:  # no objects at all: the line parser has nothing to read either
        return None
    if b"\r" in big:
        big = big.replace(b"\r\n", b"\n")
        if b"\r" in big:  # a lone carriage return: a line break to some readers, not to the count below
            return None
    per_file = np.array([t.count(b"\n") + 1 if t else 0 for t in lines])
    dtype = np.dtype([("cls", f"U{_CLASS_CHARS}")] + [(f"v{k}", "f8") for k in range(width - 1)])
    try:
        table = np.loadtxt(io.BytesIO(big), dtype=dtype, comments=None, ndmin=1)
    except ValueError:
        return None
    nums = structured_to_unstructured(table[list(dtype.names[1:])])
    if len(table) != per_file.sum() or not np.isfinite(nums).all() \
            or (np.char.str_len(table["cls"]) >= _CLASS_CHARS).any():
        return None
    offsets = np.zeros(len(texts) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum(per_file)
    col = [np.ascontiguousarray(nums[:, k]) for k in (0, 1, 2, 13)]  # each column laid out as from_frames lays it
    return BoxSet(offsets=offsets, cls=table["cls"].astype(object), truncated=col[0], occluded=np.round(col[1]),
                  alpha=col[2], box2d=nums[:, 3:7].copy(), dims_hwl=nums[:, 7:10].copy(),
                  location=nums[:, 10:13].copy(), rotation_y=col[3],
                  score=nums[:, 14].copy() if width == 16 else np.ones(len(nums)))


def read_label_folder(paths: list[Path | None], *, with_score: bool) -> BoxSet:
    """Label files as one BoxSet, frame ``f`` from ``paths[f]`` (None: a frame with no objects).

    ``with_score``: 16 fields a line (predictions) or 15 (ground truth). A malformed file raises
    the :class:`DataFormatError` of :func:`charm3r.data.kitti.read_label`, naming file and line.
    """
    return _read_folder(paths, [b"" if p is None else _read_bytes(p) for p in paths], with_score)


def _read_folder(paths, texts, with_score: bool) -> BoxSet:
    boxes = _fast_boxes(texts, 16 if with_score else 15)
    if boxes is None:  # the reader of record finds the bad line (or, if none, reads every line)
        boxes = BoxSet.from_frames([[] if p is None else read_label(p, with_score=with_score, known_classes=None)
                                    for p in paths])
    return boxes


def load_label_boxes(gt_dir, pred_dir, *, split_file=None):
    """Frames to evaluate: ids from ``split_file`` or every GT label file.

    Returns ``(ids, gt, pred, missing)``, ``gt`` and ``pred`` as :class:`BoxSet`: a frame whose
    prediction file is missing has no detections and is counted in ``missing``. Predictions need
    16 fields (with a score); GT classes outside KITTI's play no part in AP, as in the devkit.
    """
    gt_dir, pred_dir = Path(gt_dir), Path(pred_dir)
    ids = _frame_ids(gt_dir, pred_dir, split_file)
    gt_paths = [os.path.join(gt_dir, fid + ".txt") for fid in ids]
    pred_texts = [_read_bytes(os.path.join(pred_dir, fid + ".txt"), missing_ok=True) for fid in ids]
    pred_paths = [None if t is None else os.path.join(pred_dir, fid + ".txt") for fid, t in zip(ids, pred_texts)]
    gt = read_label_folder(gt_paths, with_score=False)
    pred = _read_folder(pred_paths, [b"" if t is None else t for t in pred_texts], True)
    return ids, gt, pred, sum(t is None for t in pred_texts)


def load_label_dirs(gt_dir, pred_dir, *, split_file=None):
    """:func:`load_label_boxes`, each frame a list of :class:`~charm3r.data.Object3D`."""
    ids, gt, pred, missing = load_label_boxes(gt_dir, pred_dir, split_file=split_file)
    return ids, gt.to_frames(scores=False), pred.to_frames(), missing
