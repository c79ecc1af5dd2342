"""The height study's metrics on top of KITTI AP: MDE, AP against distance and IoU threshold, and
the error analysis of the paper's Table 2."""

from __future__ import annotations

import copy

import numpy as np

from ..data.kitti import Object3D
from .iou import box2d_iou_pairs
from .kitti_ap import DIFFICULTIES, BoxSet, KittiEvaluator, frame_pairs

DEPTH_BINS_M = ((0.0, 20.0), (20.0, 40.0), (40.0, float("inf")))
DISTANCE_BINS_M = ((0.0, 15.0), (15.0, 30.0), (30.0, 45.0), (45.0, 60.0))
IOU_SWEEP = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
ERROR_PARAMS = ("x", "y", "z", "l", "w", "h", "ry")


def _bin_name(lo, hi) -> str:
    return f"{lo:g}-{hi:g}" if np.isfinite(hi) else f"{lo:g}+"


def depth_errors(gt_frames, dt_frames, *, cls: str = "Car", min_score: float = 0.2, min_iou: float = 0.7):
    """Signed depth errors ``z_pred - z_gt`` (metres) and the matched GT depths, in detection order.

    Each ``cls`` prediction with score >= ``min_score`` is paired with the ``cls`` ground truth of
    maximum 2D IoU (the first of equals), kept when that IoU >= ``min_iou`` (SPEC section 6).
    Frames: lists of objects per frame, or :class:`~.kitti_ap.BoxSet`.
    """
    gt, dt = BoxSet.of(gt_frames), BoxSet.of(dt_frames)
    gt, dt = gt.subset(gt.cls == cls), dt.subset((dt.cls == cls) & (dt.score >= min_score))
    _, j, i = frame_pairs(gt, dt)
    iou = box2d_iou_pairs(dt.box2d[j], gt.box2d[i])
    # pairs run detection by detection, ground truths in order: the first maximum of each detection
    order = np.lexsort((i, -iou, j))
    first = order[np.r_[True, j[order][1:] != j[order][:-1]]] if len(order) else order
    first = first[iou[first] >= min_iou]
    z_gt = gt.location[i[first], 2]
    return dt.location[j[first], 2] - z_gt, z_gt


def mean_depth_error(gt_frames, dt_frames, *, bins=DEPTH_BINS_M, **kw) -> dict:
    """MDE: ``{"all"|bin: {"mean", "median", "count"}}``; NaN where a bin has no match."""
    errs, depths = depth_errors(gt_frames, dt_frames, **kw)

    def stats(e):
        if len(e) == 0:
            return {"mean": float("nan"), "median": float("nan"), "count": 0}
        return {"mean": float(e.mean()), "median": float(np.median(e)), "count": int(len(e))}

    out = {"all": stats(errs)}
    for lo, hi in bins:
        out[_bin_name(lo, hi)] = stats(errs[(depths >= lo) & (depths < hi)])
    return out


def ap_by_distance(evaluator: KittiEvaluator, *, cls: str = "Car", min_overlap: float = 0.7,
                   bins=DISTANCE_BINS_M, difficulty: str = "moderate", ap: str = "ap40") -> dict:
    """AP3D per distance bin: ground truth and detections outside the bin (by their z) are ignored."""
    k = DIFFICULTIES.index(difficulty)
    gz, dz = evaluator.gt.location[:, 2] if len(evaluator.gt) else np.zeros(0), \
        evaluator.dt.location[:, 2] if len(evaluator.dt) else np.zeros(0)
    out = {}
    for lo, hi in bins:
        out[_bin_name(lo, hi)] = evaluator.ap(cls, "3d", k, min_overlap, ap=ap,
                                              gt_ignore=(gz < lo) | (gz >= hi), dt_ignore=(dz < lo) | (dz >= hi))
    return out


def ap_by_iou(evaluator: KittiEvaluator, *, cls: str = "Car", thresholds=IOU_SWEEP, metric: str = "3d",
              difficulty: str = "moderate", ap: str = "ap40") -> dict:
    """AP (``metric``) at each IoU threshold."""
    k = DIFFICULTIES.index(difficulty)
    return {float(t): evaluator.ap(cls, metric, k, t, ap=ap) for t in thresholds}


def replace_with_gt(gt_frames, dt_frames, params, *, max_dist_m: float = 4.0) -> list[list[Object3D]]:
    """Copies of the detections with ``params`` (subset of x, y, z, l, w, h, ry) taken from the
    nearest same-class ground truth within ``max_dist_m`` (Euclidean, between locations)."""
    params = tuple(params)
    bad = [p for p in params if p not in ERROR_PARAMS]
    if bad:
        from ..errors import ConfigError

        raise ConfigError(f"unknown parameters {bad}; choose from {ERROR_PARAMS}")
    out = []
    for gts, dts in zip(gt_frames, dt_frames):
        frame = []
        for o in dts:
            o = copy.deepcopy(o)
            cands = [g for g in gts if g.cls == o.cls]
            if cands:
                d = np.linalg.norm(np.array([g.location for g in cands]) - o.location, axis=1)
                k = int(d.argmin())
                if d[k] <= max_dist_m:
                    g = cands[k]
                    for p in params:
                        if p in ("x", "y", "z"):
                            o.location["xyz".index(p)] = g.location["xyz".index(p)]
                        elif p in ("h", "w", "l"):
                            o.dims_hwl["hwl".index(p)] = g.dims_hwl["hwl".index(p)]
                        else:
                            o.rotation_y = g.rotation_y
            frame.append(o)
        out.append(frame)
    return out


def error_analysis(gt_frames, dt_frames, combos=(("x",), ("y",), ("z",), ("l", "w", "h"), ("ry",),
                                                   ("x", "y", "z"), ("x", "y", "z", "l", "w", "h", "ry")),
                   *, cls: str = "Car", min_overlap: float = 0.7, ap: str = "ap40") -> dict:
    """Paper Table 2: Car AP3D / APBEV (Moderate) after replacing each parameter combination."""
    def score(dts):
        ev = KittiEvaluator(gt_frames, dts)
        return {"3d": ev.ap(cls, "3d", 1, min_overlap, ap=ap), "bev": ev.ap(cls, "bev", 1, min_overlap, ap=ap)}

    out = {"none": score(dt_frames)}
    for combo in combos:
        out["+".join(combo)] = score(replace_with_gt(gt_frames, dt_frames, combo))
    return out
