"""Exact box overlaps on the CPU: 2D IoU, rotated bird's-eye-view IoU and 3D IoU.

BEV boxes are ``(x, z, l, w, ry)`` in the KITTI camera frame (the footprint of
:func:`charm3r.geometry.box3d_corners`); 3D boxes are ``(x, y, z, h, w, l, ry)`` with (x, y, z) the
bottom centre and y down. The rotated intersection is the exact area of the intersection polygon of
two rectangles: the corners of each inside the other plus the edge crossings, ordered by angle and
summed with the shoelace formula, vectorised over all candidate pairs. Pairs whose circumscribed
circles do not touch are skipped (their overlap is exactly 0).
"""

from __future__ import annotations

import numpy as np

_SIGNS = np.array([[0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]])
_EPS = 1e-9


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """``(N, 5)`` BEV boxes to ``(N, 4, 2)`` (x, z) corners, same rotation as ``box3d_corners``."""
    x, z, l, w, ry = (boxes[:, i] for i in range(5))
    c, s = np.cos(ry), np.sin(ry)
    dx = _SIGNS[None, :, 0] * l[:, None]
    dz = _SIGNS[None, :, 1] * w[:, None]
    cx = c[:, None] * dx + s[:, None] * dz + x[:, None]
    cz = -s[:, None] * dx + c[:, None] * dz + z[:, None]
    return np.stack([cx, cz], axis=-1)


def _inside(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """``points (P, K, 2)`` inside convex ``quads (P, 4, 2)`` (boundary included) -> ``(P, K)``."""
    e0 = quads
    e1 = np.roll(quads, -1, axis=1)
    edge = e1 - e0  # (P, 4, 2)
    rel = points[:, :, None, :] - e0[:, None, :, :]  # (P, K, 4, 2)
    cross = edge[:, None, :, 0] * rel[..., 1] - edge[:, None, :, 1] * rel[..., 0]
    scale = np.abs(edge).max(axis=-1).max(axis=-1)[:, None, None] + 1.0
    tol = _EPS * scale
    return (cross >= -tol).all(axis=-1) | (cross <= tol).all(axis=-1)


def _pair_intersection_area(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact intersection areas of convex quads ``a, b (P, 4, 2)``, pairwise along P."""
    P = a.shape[0]
    if P == 0:
        return np.zeros(0)
    a0, a1 = a, np.roll(a, -1, axis=1)
    b0, b1 = b, np.roll(b, -1, axis=1)
    da = (a1 - a0)[:, :, None, :]  # (P, 4, 1, 2)
    db = (b1 - b0)[:, None, :, :]  # (P, 1, 4, 2)
    diff = b0[:, None, :, :] - a0[:, :, None, :]  # (P, 4, 4, 2)
    den = da[..., 0] * db[..., 1] - da[..., 1] * db[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (diff[..., 0] * db[..., 1] - diff[..., 1] * db[..., 0]) / den
        u = (diff[..., 0] * da[..., 1] - diff[..., 1] * da[..., 0]) / den
    ok_x = (np.abs(den) > 1e-12) & (t >= -_EPS) & (t <= 1 + _EPS) & (u >= -_EPS) & (u <= 1 + _EPS)
    t = np.where(ok_x, t, 0.0)
    cross_pts = a0[:, :, None, :] + t[..., None] * da  # (P, 4, 4, 2)
    pts = np.concatenate([a, b, cross_pts.reshape(P, 16, 2)], axis=1)  # (P, 24, 2)
    valid = np.concatenate([_inside(a, b), _inside(b, a), ok_x.reshape(P, 16)], axis=1)
    pts = np.where(valid[..., None], pts, 0.0)
    n = valid.sum(axis=1)
    centre = pts.sum(axis=1) / np.maximum(n, 1)[:, None]
    rel = pts - centre[:, None, :]
    ang = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(ang, axis=1, kind="stable")
    pts = np.take_along_axis(pts, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    # invalid slots (sorted last) repeat the first point: they add zero to the shoelace sum
    pts = np.where(valid[..., None], pts, pts[:, :1, :])
    nxt = np.roll(pts, -1, axis=1)
    area = 0.5 * np.abs((pts[..., 0] * nxt[..., 1] - nxt[..., 0] * pts[..., 1]).sum(axis=1))
    return np.where(n >= 3, area, 0.0)


def bev_intersection_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray, *, chunk: int = 65536) -> np.ndarray:
    """``(P,)`` exact intersection areas (m^2) of BEV boxes paired row by row, ``(P, 5)`` each."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 5)
    out = np.zeros(len(a))
    reach = 0.5 * (np.hypot(a[:, 2], a[:, 3]) + np.hypot(b[:, 2], b[:, 3]))
    near = np.nonzero((a[:, 0] - b[:, 0]) ** 2 + (a[:, 1] - b[:, 1]) ** 2 <= reach ** 2)[0]
    for s in range(0, len(near), chunk):
        k = near[s:s + chunk]
        out[k] = _pair_intersection_area(bev_corners(a[k]), bev_corners(b[k]))
    return out


def bev_intersection(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(N, M)`` exact intersection areas (m^2) of BEV boxes ``(N, 5)`` and ``(M, 5)``."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 5)
    i, j = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return bev_intersection_pairs(a[i.ravel()], b[j.ravel()]).reshape(len(a), len(b))


def iou_3d_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-by-row BEV IoU and 3D IoU of ``(P, 7)`` boxes ``(x, y, z, h, w, l, ry)``."""
    inter_bev = bev_intersection_pairs(a[:, [0, 2, 5, 4, 6]], b[:, [0, 2, 5, 4, 6]])
    area_a, area_b = a[:, 5] * a[:, 4], b[:, 5] * b[:, 4]
    u_bev = area_a + area_b - inter_bev
    bev = np.where(u_bev > 0, inter_bev / np.where(u_bev > 0, u_bev, 1.0), 0.0)
    # y is down: a box spans [y - h, y]
    top = np.maximum(a[:, 1] - a[:, 3], b[:, 1] - b[:, 3])
    bottom = np.minimum(a[:, 1], b[:, 1])
    inter = inter_bev * np.clip(bottom - top, 0.0, None)
    union = area_a * a[:, 3] + area_b * b[:, 3] - inter
    return bev, np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def bev_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(N, M)`` rotated BEV IoU of ``(N, 5)`` and ``(M, 5)`` boxes ``(x, z, l, w, ry)``.

    >>> import numpy as np
    >>> a = np.array([[0.0, 0.0, 2.0, 4.0, 0.0]])
    >>> bev_iou(a, a + [[1.0, 0, 0, 0, 0]]).round(4).tolist()
    [[0.3333]]
    """
    inter = bev_intersection(boxes_a, boxes_b)
    area_a = (np.asarray(boxes_a)[:, 2] * np.asarray(boxes_a)[:, 3]).reshape(-1, 1)
    area_b = (np.asarray(boxes_b)[:, 2] * np.asarray(boxes_b)[:, 3]).reshape(1, -1)
    union = area_a + area_b - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(N, M)`` 3D IoU of ``(x, y, z, h, w, l, ry)`` boxes: BEV intersection times height overlap.

    >>> import numpy as np
    >>> a = np.array([[0.0, 1.5, 10.0, 1.5, 2.0, 4.0, 0.0]])
    >>> iou_3d(a, a).round(6).tolist()
    [[1.0]]
    """
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    i, j = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return iou_3d_pairs(a[i.ravel()], b[j.ravel()])[1].reshape(len(a), len(b))


def box2d_iou_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-by-row 2D IoU of ``(P, 4)`` boxes."""
    iw = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = iw * ih
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def box2d_overlap(boxes: np.ndarray, query: np.ndarray, *, criterion: int = -1) -> np.ndarray:
    """``(N, M)`` 2D overlaps of ``(x1, y1, x2, y2)`` boxes, as the KITTI devkit computes them.

    criterion -1: intersection over union; 0: over the area of ``boxes``; 1: over that of ``query``.

    >>> import numpy as np
    >>> box2d_overlap(np.array([[0.0, 0, 10, 10]]), np.array([[5.0, 0, 15, 10]])).round(4).tolist()
    [[0.3333]]
    """
    a = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(query, dtype=np.float64).reshape(-1, 4)
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    area_a = ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]))[:, None]
    area_b = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))[None, :]
    denom = {-1: area_a + area_b - inter, 0: np.broadcast_to(area_a, inter.shape),
             1: np.broadcast_to(area_b, inter.shape)}[criterion]
    return np.where(denom > 0, inter / np.where(denom > 0, denom, 1.0), 0.0)
