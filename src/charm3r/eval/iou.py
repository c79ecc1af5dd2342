"""Exact box overlaps on the CPU: 2D IoU, rotated bird's-eye-view IoU and 3D IoU.

BEV boxes are ``(x, z, l, w, ry)`` in the KITTI camera frame (the footprint of
:func:`charm3r.geometry.box3d_corners`); 3D boxes are ``(x, y, z, h, w, l, ry)`` with (x, y, z) the
bottom centre and y down. The rotated intersection is the exact area of the intersection polygon of
two rectangles: one rectangle clipped by the four edge lines of the other (Sutherland-Hodgman) and
summed with the shoelace formula, one pair at a time in a numba kernel. Pairs whose circumscribed
circles do not touch are skipped (their overlap is exactly 0). The tests hold the areas to
shapely's.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SIGNS = np.array([[0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]])


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """``(N, 5)`` BEV boxes to ``(N, 4, 2)`` (x, z) corners, same rotation as ``box3d_corners``."""
    x, z, l, w, ry = (boxes[:, i] for i in range(5))
    c, s = np.cos(ry), np.sin(ry)
    dx = _SIGNS[None, :, 0] * l[:, None]
    dz = _SIGNS[None, :, 1] * w[:, None]
    cx = c[:, None] * dx + s[:, None] * dz + x[:, None]
    cz = -s[:, None] * dx + c[:, None] * dz + z[:, None]
    return np.stack([cx, cz], axis=-1)


@njit(cache=True)
def _corners(box, out):
    """One BEV box's corners into ``out (4, 2)``, as :func:`bev_corners`."""
    c, s = math.cos(box[4]), math.sin(box[4])
    for k in range(4):
        dx = _SIGNS[k, 0] * box[2]
        dz = _SIGNS[k, 1] * box[3]
        out[k, 0] = c * dx + s * dz + box[0]
        out[k, 1] = -s * dx + c * dz + box[1]


@njit(cache=True)
def _clipped_area(a, b, poly, nxt):
    """Area of the convex quad ``a`` clipped by the edge lines of the convex quad ``b`` (both
    ``(4, 2)``, either winding); ``poly`` and ``nxt`` are ``(16, 2)`` scratch."""
    wind = 0.0  # twice b's signed area: its sign says which side of each edge is inside
    for k in range(4):
        m = (k + 1) % 4
        wind += b[k, 0] * b[m, 1] - b[m, 0] * b[k, 1]
    if wind == 0.0:
        return 0.0
    sign = 1.0 if wind > 0 else -1.0
    tol = 1e-12 * (abs(wind) + 1.0)
    n = 4
    for k in range(4):
        poly[k, 0], poly[k, 1] = a[k, 0], a[k, 1]
    for e in range(4):
        ex0, ez0 = b[e, 0], b[e, 1]
        dx, dz = b[(e + 1) % 4, 0] - ex0, b[(e + 1) % 4, 1] - ez0
        m = 0
        for k in range(n):
            px, pz = poly[k, 0], poly[k, 1]
            qx, qz = poly[(k + 1) % n, 0], poly[(k + 1) % n, 1]
            sp = sign * (dx * (pz - ez0) - dz * (px - ex0))
            sq = sign * (dx * (qz - ez0) - dz * (qx - ex0))
            if sp >= -tol:
                nxt[m, 0], nxt[m, 1] = px, pz
                m += 1
            if (sp >= -tol) != (sq >= -tol) and abs(sp - sq) > 0.0:  # the edge crosses the line
                t = sp / (sp - sq)
                nxt[m, 0], nxt[m, 1] = px + t * (qx - px), pz + t * (qz - pz)
                m += 1
        n = m
        if n < 3:
            return 0.0
        for k in range(n):
            poly[k, 0], poly[k, 1] = nxt[k, 0], nxt[k, 1]
    area = 0.0
    for k in range(n):
        m = (k + 1) % n
        area += poly[k, 0] * poly[m, 1] - poly[m, 0] * poly[k, 1]
    return 0.5 * abs(area)


@njit(cache=True)
def _intersections(a, b, pairs):
    """``(len(pairs),)`` BEV intersection areas of rows ``pairs`` of the ``(P, 5)`` boxes ``a, b``."""
    out = np.zeros(len(pairs))
    ca, cb = np.empty((4, 2)), np.empty((4, 2))
    poly, nxt = np.empty((16, 2)), np.empty((16, 2))
    for k in range(len(pairs)):
        _corners(a[pairs[k]], ca)
        _corners(b[pairs[k]], cb)
        out[k] = _clipped_area(ca, cb, poly, nxt)
    return out


def bev_intersection_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(P,)`` exact intersection areas (m^2) of BEV boxes paired row by row, ``(P, 5)`` each."""
    a = np.ascontiguousarray(boxes_a, dtype=np.float64).reshape(-1, 5)
    b = np.ascontiguousarray(boxes_b, dtype=np.float64).reshape(-1, 5)
    out = np.zeros(len(a))
    reach = 0.5 * (np.hypot(a[:, 2], a[:, 3]) + np.hypot(b[:, 2], b[:, 3]))
    near = np.nonzero((a[:, 0] - b[:, 0]) ** 2 + (a[:, 1] - b[:, 1]) ** 2 <= reach ** 2)[0]
    out[near] = _intersections(a, b, near)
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
