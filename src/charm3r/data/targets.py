"""Training targets of the GUP-style detector from KITTI-format objects of one (augmented) image.

Kept objects follow the paper's recipe: classes Car, Pedestrian, Cyclist, 2D height >= 25 px,
truncation <= 0.5, occlusion <= 2, depth >= 2 m, at most 50 per image. GUP applies these rules to
the **original** labels, before augmentation (``filter_on: original``, the default): an object
that a crop shrinks below 25 px stays a positive. The caller filters first
(:func:`keep_for_training`) and :func:`build_targets` then drops only what the warp put out of
view (``off_map: drop``). The heatmap peaks at the projected 3D centre (``heatmap_centre: 3d``,
the authors' CARLA configs' ``use_3d_center``) or at the 2D box centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import check_choice
from ..geometry import box3d_center, heading_bin, project_points
from .kitti import DETECTION_CLASSES, Object3D

TARGET_CLASSES = DETECTION_CLASSES


FILTER_ON = ("original", "augmented")
HEATMAP_CENTRES = ("3d", "2d")
OFF_MAP = ("drop", "clip")


@dataclass(frozen=True)
class TargetConfig:
    """``filter_on``: apply the label rules to the original labels (GUP) or to the augmented ones
    (this toolkit's earlier behaviour, for the ablation); ``heatmap_centre``: ``3d`` or ``2d``;
    ``off_map``: an object whose 2D box has no area or whose heatmap centre lies outside the map is
    dropped (``drop``), or kept with its centre clipped to the map's edge cell (``clip``: this
    toolkit's behaviour before issue 12, which the cpu-era study files set back)."""

    stride: int = 4
    max_objects: int = 50
    min_height_px: float = 25.0
    max_truncation: float = 0.5
    max_occlusion: int = 2
    min_depth_m: float = 2.0
    filter_on: str = "original"
    heatmap_centre: str = "3d"
    off_map: str = "drop"

    def __post_init__(self):
        check_choice("filter_on", self.filter_on, FILTER_ON)
        check_choice("heatmap_centre", self.heatmap_centre, HEATMAP_CENTRES)
        check_choice("off_map", self.off_map, OFF_MAP)


def gaussian_radius(h: float, w: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius: the largest corner shift keeping IoU >= ``min_overlap`` (smallest of 3 cases)."""
    a1, b1, c1 = 1, h + w, w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1 ** 2 - 4 * a1 * c1)) / 2
    a2, b2, c2 = 4, 2 * (h + w), (1 - min_overlap) * w * h
    r2 = (b2 + math.sqrt(b2 ** 2 - 4 * a2 * c2)) / 2
    a3, b3, c3 = 4 * min_overlap, -2 * min_overlap * (h + w), (min_overlap - 1) * w * h
    r3 = (b3 + math.sqrt(b3 ** 2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def draw_gaussian(heatmap: np.ndarray, cx: int, cy: int, radius: int) -> None:
    """Max-blend a Gaussian of ``sigma = (2 radius + 1) / 6`` centred at integer (cx, cy)."""
    d = 2 * radius + 1
    sigma = d / 6
    ys, xs = np.ogrid[-radius:radius + 1, -radius:radius + 1]
    g = np.exp(-(xs * xs + ys * ys) / (2 * sigma * sigma))
    H, W = heatmap.shape
    x0, x1 = max(0, cx - radius), min(W, cx + radius + 1)
    y0, y1 = max(0, cy - radius), min(H, cy + radius + 1)
    if x0 >= x1 or y0 >= y1:
        return
    patch = g[y0 - cy + radius:y1 - cy + radius, x0 - cx + radius:x1 - cx + radius]
    np.maximum(heatmap[y0:y1, x0:x1], patch, out=heatmap[y0:y1, x0:x1])


def keep_for_training(o: Object3D, cfg: TargetConfig) -> bool:
    return (o.cls in TARGET_CLASSES and o.box2d[3] - o.box2d[1] >= cfg.min_height_px
            and o.truncated <= cfg.max_truncation and o.occluded <= cfg.max_occlusion
            and o.location[2] >= cfg.min_depth_m)


def build_targets(objects: list[Object3D], K: np.ndarray, image_hw, cfg: TargetConfig = TargetConfig(), *,
                  filtered: bool = False) -> dict:
    """Dense and per-object targets; per-object arrays are padded to ``max_objects`` with ``mask``.

    ``filtered``: the objects already passed :func:`keep_for_training` (on the original labels);
    otherwise the rules are applied here, to ``objects`` as given. Either way an object is dropped
    when its 2D box has no area in the image or its heatmap centre lies outside the map, unless
    ``cfg.off_map`` is ``clip``: its centre then goes to the nearest edge cell (truncated toward 0).

    Per object: ``box2d`` (px), ``cls``, ``index`` (flat stride-``s`` cell of the heatmap centre),
    ``offset2d`` (2D box centre minus that cell, in cells), ``size2d`` (w, h px), ``offset3d``
    (projected 3D centre minus 2D centre, over the 2D size), ``center3d`` (the projected 3D centre,
    px), ``depth_m``, ``dims_hwl``,
    ``heading_bin``/``heading_res`` (alpha), ``bottom_v`` (row of the projected bottom centre, px).
    """
    H, W = image_hw
    h, w = H // cfg.stride, W // cfg.stride
    n = cfg.max_objects
    t = {"heatmap": np.zeros((len(TARGET_CLASSES), h, w), np.float32), "mask": np.zeros(n, bool),
         "box2d": np.zeros((n, 4), np.float32), "cls": np.zeros(n, np.int64), "index": np.zeros(n, np.int64),
         "offset2d": np.zeros((n, 2), np.float32), "size2d": np.zeros((n, 2), np.float32),
         "offset3d": np.zeros((n, 2), np.float32), "center3d": np.zeros((n, 2), np.float32),
         "depth_m": np.zeros(n, np.float32),
         "dims_hwl": np.zeros((n, 3), np.float32), "heading_bin": np.zeros(n, np.int64),
         "heading_res": np.zeros(n, np.float32), "bottom_v": np.zeros(n, np.float32)}
    kept = objects if filtered else [o for o in objects if keep_for_training(o, cfg)]
    k = 0
    for o in kept:
        if k == n:
            break
        x1, y1, x2, y2 = o.box2d
        bw, bh = x2 - x1, y2 - y1
        c2d = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
        c3d = project_points(box3d_center(o.location, o.dims_hwl), K)
        centre = (c3d if cfg.heatmap_centre == "3d" else c2d) / cfg.stride
        if cfg.off_map == "clip":  # before issue 12: truncation toward 0, then the map's edge
            ci = np.clip(centre.astype(np.int64), [0, 0], [w - 1, h - 1])
        elif bw <= 0 or bh <= 0 or not (0 <= centre[0] < w and 0 <= centre[1] < h):
            continue  # cropped out of view, or its peak would fall off the map
        else:
            ci = np.floor(centre).astype(np.int64)
        ci_cls = TARGET_CLASSES.index(o.cls)
        r = max(0, int(gaussian_radius(bh / cfg.stride, bw / cfg.stride)))
        draw_gaussian(t["heatmap"][ci_cls], int(ci[0]), int(ci[1]), r)
        hb, hr = heading_bin(np.array([o.alpha]))
        t["mask"][k] = True
        t["box2d"][k] = o.box2d
        t["cls"][k] = ci_cls
        t["index"][k] = ci[1] * w + ci[0]
        t["offset2d"][k] = c2d / cfg.stride - ci
        t["size2d"][k] = (bw, bh)
        t["offset3d"][k] = (c3d - c2d) / np.maximum([bw, bh], 1.0)
        t["center3d"][k] = c3d
        t["depth_m"][k] = o.location[2]
        t["dims_hwl"][k] = o.dims_hwl
        t["heading_bin"][k], t["heading_res"][k] = hb[0], hr[0]
        t["bottom_v"][k] = project_points(np.asarray(o.location, np.float64), K)[1]
        k += 1
    return t
