"""KITTI 3D object detection AP, with exactly the official devkit's rules.

AP40 (default) or AP11 for the 2D, BEV and 3D boxes and AOS; classes Car, Pedestrian, Cyclist;
Easy / Moderate / Hard. Ground truth outside a difficulty is ignored (neither TP nor FN, and a
detection matched to it is no FP), as are detections below the minimum height; neighbouring classes
(Van for Car, Person_sitting for Pedestrian) are ignored; an unmatched 2D detection overlapping a
DontCare region is no FP; greedy matching by score; precision at a recall position is the maximum
precision at that or any higher recall; score thresholds chosen as the devkit chooses them (41
recall positions). Class names other than those play no part, as in the devkit.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..data.kitti import DETECTION_CLASSES, Object3D
from ..errors import ConfigError
from . import _match
from .iou import box2d_iou_pairs, iou_3d_pairs

CLASSES = DETECTION_CLASSES
NEIGHBOURS = {"Car": "Van", "Pedestrian": "Person_sitting"}
DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
METRICS = ("2d", "bev", "3d", "aos")


def within_difficulty(obj, difficulty: str = "moderate") -> bool:
    """Whether a GT object meets a KITTI difficulty's rules (box height, occlusion, truncation).

    >>> from charm3r.data import Object3D
    >>> within_difficulty(Object3D("Car", truncated=0.2, occluded=1, box2d=[0, 0, 50, 30]))
    True
    >>> within_difficulty(Object3D("Car", truncated=0.2, occluded=1, box2d=[0, 0, 50, 30]), "easy")
    False
    """
    k = DIFFICULTIES.index(difficulty)
    return bool(obj.box2d[3] - obj.box2d[1] >= MIN_HEIGHT[k] and obj.occluded <= MAX_OCCLUSION[k]
                and obj.truncated <= MAX_TRUNCATION[k])
# IoU thresholds per class for (2d, bev, 3d); "loose" is the devkit's second set (Car 0.5 in BEV/3D)
IOU_PRESETS = {
    "strict": {"Car": (0.7, 0.7, 0.7), "Pedestrian": (0.5, 0.5, 0.5), "Cyclist": (0.5, 0.5, 0.5)},
    "loose": {"Car": (0.7, 0.5, 0.5), "Pedestrian": (0.5, 0.25, 0.25), "Cyclist": (0.5, 0.25, 0.25)},
}


def resolve_iou(iou) -> dict[str, tuple[float, float, float]]:
    """``"strict"``, ``"loose"`` or a dict ``{class: float | (2d, bev, 3d)}`` over the strict preset."""
    if isinstance(iou, str):
        if iou not in IOU_PRESETS:
            raise ConfigError(f"unknown IoU preset {iou!r}; choose from {sorted(IOU_PRESETS)} or give per-class values")
        return dict(IOU_PRESETS[iou])
    out = dict(IOU_PRESETS["strict"])
    for cls, v in dict(iou).items():
        vals = (float(v),) * 3 if np.isscalar(v) else tuple(float(x) for x in v)
        if len(vals) != 3 or not all(0 < x < 1 for x in vals):
            raise ConfigError(f"IoU thresholds for {cls} must be 1 or 3 numbers in (0, 1), got {v!r}")
        out[cls] = vals
    return out


@dataclass
class BoxSet:
    """Objects of many frames, concatenated; frame ``f`` owns rows ``offsets[f]:offsets[f + 1]``."""

    offsets: np.ndarray
    cls: np.ndarray
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    box2d: np.ndarray
    dims_hwl: np.ndarray
    location: np.ndarray
    rotation_y: np.ndarray
    score: np.ndarray

    @classmethod
    def from_frames(cls, frames: list[list[Object3D]]) -> "BoxSet":
        objs = [o for frame in frames for o in frame]
        n = len(objs)
        offsets = np.zeros(len(frames) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum([len(f) for f in frames])

        def arr(fn, width=None):
            if n == 0:
                return np.zeros((0, width) if width else 0)
            return np.array([fn(o) for o in objs], dtype=np.float64)

        return cls(offsets=offsets, cls=np.array([o.cls for o in objs], dtype=object),
                   truncated=arr(lambda o: o.truncated), occluded=arr(lambda o: o.occluded),
                   alpha=arr(lambda o: o.alpha), box2d=arr(lambda o: o.box2d, 4),
                   dims_hwl=arr(lambda o: o.dims_hwl, 3), location=arr(lambda o: o.location, 3),
                   rotation_y=arr(lambda o: o.rotation_y),
                   score=arr(lambda o: 1.0 if o.score is None else o.score))

    def to_frames(self, *, scores: bool = True) -> list[list[Object3D]]:
        """Back to one list of objects per frame (``scores=False``: ground truth, no score)."""
        objs = [Object3D(str(self.cls[k]), float(self.truncated[k]), int(self.occluded[k]), float(self.alpha[k]),
                         self.box2d[k], self.dims_hwl[k], self.location[k], float(self.rotation_y[k]),
                         float(self.score[k]) if scores else None) for k in range(len(self))]
        return [objs[a:b] for a, b in zip(self.offsets[:-1], self.offsets[1:])]

    @classmethod
    def of(cls, frames) -> "BoxSet":
        """``frames`` as a BoxSet: one already is, a list of per-frame object lists is converted."""
        return frames if isinstance(frames, BoxSet) else cls.from_frames(frames)

    def subset(self, keep: np.ndarray) -> "BoxSet":
        """The rows where ``keep`` (a bool mask) holds, frame by frame, in order."""
        frame = np.repeat(np.arange(self.n_frames), np.diff(self.offsets))
        offsets = np.zeros_like(self.offsets)
        offsets[1:] = np.cumsum(np.bincount(frame[keep], minlength=self.n_frames))
        return BoxSet(offsets, *(getattr(self, f.name)[keep] for f in dataclasses.fields(self)[1:]))

    @property
    def n_frames(self) -> int:
        return len(self.offsets) - 1

    def __len__(self) -> int:
        return len(self.cls)

    @property
    def height_px(self) -> np.ndarray:
        return self.box2d[:, 3] - self.box2d[:, 1] if len(self) else np.zeros(0)

    def boxes3d(self) -> np.ndarray:
        """``(N, 7)`` ``(x, y, z, h, w, l, ry)``."""
        if not len(self):
            return np.zeros((0, 7))
        return np.concatenate([self.location, self.dims_hwl, self.rotation_y[:, None]], axis=1)


def frame_pairs(gt: BoxSet, dt: BoxSet):
    """Every (detection, ground truth) pair within a frame, in the layout of :mod:`._match`."""
    n_gt, n_dt = np.diff(gt.offsets), np.diff(dt.offsets)
    sizes = n_gt * n_dt
    ov_off = np.zeros(len(sizes) + 1, dtype=np.int64)
    ov_off[1:] = np.cumsum(sizes)
    frame = np.repeat(np.arange(len(sizes)), sizes)
    local = np.arange(ov_off[-1]) - ov_off[frame]
    ng = n_gt[frame]
    j = dt.offsets[frame] + local // np.maximum(ng, 1)
    i = gt.offsets[frame] + local % np.maximum(ng, 1)
    return ov_off, j, i


class KittiEvaluator:
    """Holds one dataset's ground truth and detections with their overlaps, and computes AP.

    Args:
        gt_frames: per frame, the ground-truth objects (any class names; DontCare used as such),
            or a :class:`BoxSet` of them.
        dt_frames: per frame (same order), the detections with scores, or a :class:`BoxSet`.
    """

    def __init__(self, gt_frames: list[list[Object3D]] | BoxSet, dt_frames: list[list[Object3D]] | BoxSet):
        self.gt, self.dt = BoxSet.of(gt_frames), BoxSet.of(dt_frames)
        if self.gt.n_frames != self.dt.n_frames:
            raise ConfigError(f"{self.gt.n_frames} ground-truth frames but {self.dt.n_frames} detection frames")
        self.n_frames = self.gt.n_frames
        self.ov_off, pj, pi = frame_pairs(self.gt, self.dt)
        d, g = self.dt, self.gt
        # overlaps only of the pairs the matching may read: a detection and a ground truth of its
        # class or of the neighbouring one, and a detection too small for some difficulty (it takes
        # part in every class's matching, as an ignored one) with any ground truth; the DontCare
        # regions are matched apart; 0 elsewhere
        read = (d.height_px < max(MIN_HEIGHT))[pj]
        for name in set(d.cls.tolist()):
            read |= (d.cls == name)[pj] & ((g.cls == name) | (g.cls == NEIGHBOURS.get(name)))[pi]
        pj, pi = pj[read], pi[read]
        self.ov = {m: np.zeros(len(read)) for m in ("2d", "bev", "3d")}
        self.ov["2d"][read] = box2d_iou_pairs(d.box2d[pj], g.box2d[pi])
        # BEV and 3D overlaps only where the footprints' circumscribed circles meet (0 elsewhere)
        half_diag_d, half_diag_g = (0.5 * np.hypot(b.dims_hwl[:, 2], b.dims_hwl[:, 1]) for b in (d, g))
        reach = half_diag_d[pj] + half_diag_g[pi]
        dx = d.location[:, 0][pj] - g.location[:, 0][pi]
        dz = d.location[:, 2][pj] - g.location[:, 2][pi]
        near = np.flatnonzero(dx * dx + dz * dz <= reach * reach)
        at = np.flatnonzero(read)[near]
        self.ov["bev"][at], self.ov["3d"][at] = iou_3d_pairs(d.boxes3d()[pj[near]], g.boxes3d()[pi[near]])
        dc = self.gt.cls == "DontCare"
        frame_of_gt = np.repeat(np.arange(self.n_frames), np.diff(self.gt.offsets))
        counts = np.bincount(frame_of_gt[dc], minlength=self.n_frames)
        self.dc_off = np.zeros(self.n_frames + 1, dtype=np.int64)
        self.dc_off[1:] = np.cumsum(counts)
        self.dc_box = self.gt.box2d[dc] if len(dc) else np.zeros((0, 4))
        self.empty_dc_off = np.zeros(self.n_frames + 1, dtype=np.int64)

    def _class_mask(self, boxes: BoxSet, name: str | None) -> np.ndarray:
        """Cached ``boxes.cls == name`` (string comparison over object arrays is slow)."""
        key = (id(boxes), name)
        cache = self.__dict__.setdefault("_cls_masks", {})
        if key not in cache:
            cache[key] = boxes.cls == name if name is not None else np.zeros(len(boxes), dtype=bool)
        return cache[key]

    def ignore_flags(self, cls: str, difficulty: int, gt_ignore=None, dt_ignore=None):
        """The devkit's ``clean_data``: 0 counted, 1 ignored, -1 not this class.

        ``gt_ignore`` / ``dt_ignore`` (bool masks) mark more boxes as ignored (e.g. outside a
        distance bin), as the difficulty filter does.
        """
        if gt_ignore is None and dt_ignore is None:  # the same for every metric: kept
            cache = self.__dict__.setdefault("_ignore_cache", {})
            if (cls, difficulty) not in cache:
                cache[(cls, difficulty)] = self._ignore_flags(cls, difficulty, None, None)
            return cache[(cls, difficulty)]
        return self._ignore_flags(cls, difficulty, gt_ignore, dt_ignore)

    def _ignore_flags(self, cls, difficulty, gt_ignore, dt_ignore):
        gt, dt = self.gt, self.dt
        valid = np.where(self._class_mask(gt, cls), 1, np.where(self._class_mask(gt, NEIGHBOURS.get(cls)), 0, -1))
        ignore = ((gt.occluded > MAX_OCCLUSION[difficulty]) | (gt.truncated > MAX_TRUNCATION[difficulty])
                  | (gt.height_px <= MIN_HEIGHT[difficulty]))
        if gt_ignore is not None:
            ignore = ignore | gt_ignore
        ign_gt = np.where((valid == 1) & ~ignore, 0, np.where((valid == 0) | ((valid == 1) & ignore), 1, -1))
        ign_dt = np.where(dt.height_px < MIN_HEIGHT[difficulty], 1, np.where(self._class_mask(dt, cls), 0, -1))
        if dt_ignore is not None:
            ign_dt = np.where((ign_dt == 0) & dt_ignore, 1, ign_dt)
        return ign_gt.astype(np.int64), ign_dt.astype(np.int64)

    def curves(self, cls: str, metric: str, difficulty: int, min_overlap: float, *, gt_ignore=None,
               dt_ignore=None):
        """Precision, recall and (for ``metric="aos"``) orientation similarity at 41 positions.

        The 2D and AOS curves come from one matching (the same 2D overlaps, thresholds and counts;
        AOS adds the similarity): without extra ignore masks it is kept and serves both."""
        ov_key = "2d" if metric == "aos" else metric
        if ov_key != "2d" or gt_ignore is not None or dt_ignore is not None:
            return self._curves(cls, ov_key, difficulty, min_overlap, gt_ignore, dt_ignore, metric == "aos")
        key = (cls, difficulty, float(min_overlap))
        cache = self.__dict__.setdefault("_curves_2d", {})
        if key not in cache:
            cache[key] = self._curves(cls, "2d", difficulty, min_overlap, None, None, True)
        return cache[key]

    def _curves(self, cls, ov_key, difficulty, min_overlap, gt_ignore, dt_ignore, with_aos):
        ign_gt, ign_dt = self.ignore_flags(cls, difficulty, gt_ignore, dt_ignore)
        n_valid = int((ign_gt == 0).sum())
        prec, rec, aos = np.zeros(41), np.zeros(41), np.zeros(41)
        if n_valid == 0:
            return prec, rec, aos, n_valid
        dc_off = self.dc_off if ov_key == "2d" else self.empty_dc_off
        args = (self.ov[ov_key], self.ov_off, self.gt.offsets, self.dt.offsets, ign_gt, ign_dt,
                self.dt.score, self.gt.alpha, self.dt.alpha, self.dt.box2d.reshape(-1, 4),
                self.dc_box.reshape(-1, 4), dc_off, float(min_overlap))
        scores = _match.collect_tp_scores(self.n_frames, *args)
        thresholds = _match.get_thresholds(scores, n_valid)
        if len(thresholds) == 0:
            return prec, rec, aos, n_valid
        pr = _match.precision_recall(self.n_frames, thresholds, *args[:-1], float(min_overlap), with_aos)
        T = len(thresholds)
        prec[:T] = pr[:, 0] / np.maximum(pr[:, 0] + pr[:, 1], 1e-12)
        rec[:T] = pr[:, 0] / (pr[:, 0] + pr[:, 2])
        aos[:T] = pr[:, 3] / np.maximum(pr[:, 0] + pr[:, 1], 1e-12)
        # the maximum at this or any higher recall (later thresholds)
        prec = np.maximum.accumulate(prec[::-1])[::-1]
        rec = np.maximum.accumulate(rec[::-1])[::-1]
        aos = np.maximum.accumulate(aos[::-1])[::-1]
        return prec, rec, aos, n_valid

    def ap(self, cls: str, metric: str, difficulty: int, min_overlap: float, *, ap: str = "ap40", **kw) -> float:
        """One AP (percent)."""
        prec, _, aos, _ = self.curves(cls, metric, difficulty, min_overlap, **kw)
        return average_precision(aos if metric == "aos" else prec, ap)

    def evaluate(self, *, classes=CLASSES, metric: str = "ap40", iou="strict", gt_ignore=None,
                 dt_ignore=None) -> dict:
        """``{cls: {"2d"|"bev"|"3d"|"aos": {"easy"|"moderate"|"hard": AP %}}}``."""
        thr = resolve_iou(iou)
        out = {}
        for cls in classes:
            if cls not in thr:
                raise ConfigError(f"no IoU threshold for class {cls!r}")
            t2d, tbev, t3d = thr[cls]
            out[cls] = {m: {d: self.ap(cls, m, k, {"2d": t2d, "aos": t2d, "bev": tbev, "3d": t3d}[m], ap=metric,
                                       gt_ignore=gt_ignore, dt_ignore=dt_ignore)
                            for k, d in enumerate(DIFFICULTIES)} for m in METRICS}
        return out


def average_precision(curve: np.ndarray, ap: str = "ap40") -> float:
    """AP40: mean of positions 1..40 (recall 1/40 .. 1); AP11: mean of positions 0, 4, ..., 40.

    >>> import numpy as np
    >>> round(average_precision(np.ones(41)), 4), round(average_precision(np.r_[np.ones(21), np.zeros(20)]), 4)
    (100.0, 50.0)
    """
    if ap == "ap40":
        return float(curve[1:].sum() / 40 * 100)
    if ap == "ap11":
        return float(curve[::4].sum() / 11 * 100)
    raise ConfigError(f"metric must be ap40 or ap11, got {ap!r}")
