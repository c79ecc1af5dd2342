"""3D boxes in the KITTI camera frame: corners, their 2D box, and the alpha / rotation_y relation.

Corner order of :func:`box3d_corners` (object frame: x along the length, y down, z across)::

        7 -------- 4          bottom face (y = 0, on the ground): 0 1 2 3
       /|         /|          top face    (y = -h):               4 5 6 7
      6 -------- 5 .          0 = (+l/2, 0, +w/2)   1 = (+l/2, 0, -w/2)
      | |        | |          2 = (-l/2, 0, -w/2)   3 = (-l/2, 0, +w/2)
      . 3 -------- 0          i + 4 is corner i lifted by h
      |/         |/
      2 -------- 1            the object's front (+x before rotation) is the face 0-1-5-4
"""

from __future__ import annotations

import math

import numpy as np

from . import _backend as B
from .camera import project_points

_X = np.array([0.5, 0.5, -0.5, -0.5, 0.5, 0.5, -0.5, -0.5])
_Y = np.array([0.0, 0.0, 0.0, 0.0, -1.0, -1.0, -1.0, -1.0])
_Z = np.array([0.5, -0.5, -0.5, 0.5, 0.5, -0.5, -0.5, 0.5])
# the 12 edges as corner index pairs
BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                      [0, 4], [1, 5], [2, 6], [3, 7]])


def box3d_corners(location, dims_hwl, rotation_y):
    """Corners of 3D boxes.

    Args:
        location: ``(*, 3)`` bottom centre, metres, camera frame.
        dims_hwl: ``(*, 3)`` height, width, length in metres.
        rotation_y: ``(*)`` yaw about the camera y axis, radians.

    Returns:
        ``(*, 8, 3)`` corners in the order drawn in the module docstring.

    >>> import numpy as np
    >>> c = box3d_corners(np.array([[0.0, 1.5, 10.0]]), np.array([[1.5, 1.8, 4.0]]), np.array([0.0]))
    >>> c.shape, float(c[..., 1].min()), float(c[..., 1].max())
    ((1, 8, 3), 0.0, 1.5)
    """
    h, w, l = dims_hwl[..., 0:1], dims_hwl[..., 1:2], dims_hwl[..., 2:3]
    xo = l * B.asarray(_X, like=l)
    yo = h * B.asarray(_Y, like=h)
    zo = w * B.asarray(_Z, like=w)
    c = B.cos(rotation_y)[..., None]
    s = B.sin(rotation_y)[..., None]
    # R_y = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    x = c * xo + s * zo + location[..., 0:1]
    y = yo + location[..., 1:2]
    z = -s * xo + c * zo + location[..., 2:3]
    return B.stack([x, y, z], axis=-1)


def box3d_center(location, dims_hwl):
    """Geometric centre of boxes: the bottom centre lifted by h/2 (y is down).

    >>> import numpy as np
    >>> box3d_center(np.array([2.0, 1.5, 10.0]), np.array([1.6, 1.8, 4.0])).tolist()
    [2.0, 0.7, 10.0]
    """
    return B.stack([location[..., 0], location[..., 1] - dims_hwl[..., 0] / 2, location[..., 2]], axis=-1)


def box2d_of_corners(corners_cam, P, *, image_size_wh=None, near_m: float = 0.1):
    """The 2D box enclosing projected 3D boxes, clipped at the near plane and optionally the image.

    Parts of a box behind ``z = near_m`` are cut away first, so boxes that straddle the camera
    plane get a finite, correct 2D box.

    Args:
        corners_cam: ``(N, 8, 3)`` numpy, metres, camera frame.
        P: ``(3, 3)`` or ``(3, 4)`` projection.
        image_size_wh: ``(W, H)``; when given the box is clipped to ``[0, W-1] x [0, H-1]``.

    Returns:
        ``(N, 4)`` boxes ``(x1, y1, x2, y2)`` and ``(N,)`` bool, False where the box lies wholly
        behind the near plane (its row is then zeros).
    """
    corners_cam = np.asarray(corners_cam, dtype=np.float64)
    p0 = corners_cam[:, BOX_EDGES[:, 0]]  # (N, 12, 3)
    p1 = corners_cam[:, BOX_EDGES[:, 1]]
    z0, z1 = p0[..., 2], p1[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((near_m - z0) / (z1 - z0), 0.0, 1.0)
    cut = p0 + t[..., None] * (p1 - p0)
    a = np.where((z0 < near_m)[..., None], cut, p0)
    b = np.where((z1 < near_m)[..., None], cut, p1)
    edge_ok = (z0 >= near_m) | (z1 >= near_m)
    pts = np.concatenate([a, b], axis=1)  # (N, 24, 3)
    ok = np.concatenate([edge_ok, edge_ok], axis=1)
    pts = np.where(ok[..., None], pts, np.array([0.0, 0.0, 1.0]))
    uv = project_points(pts, np.asarray(P, dtype=np.float64))
    big = np.inf
    x1 = np.where(ok, uv[..., 0], big).min(axis=1)
    y1 = np.where(ok, uv[..., 1], big).min(axis=1)
    x2 = np.where(ok, uv[..., 0], -big).max(axis=1)
    y2 = np.where(ok, uv[..., 1], -big).max(axis=1)
    boxes = np.stack([x1, y1, x2, y2], axis=1)
    valid = ok.any(axis=1)
    boxes[~valid] = 0.0
    if image_size_wh is not None:
        W, H = image_size_wh
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, W - 1)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, H - 1)
    return boxes, valid


def alpha_from_rotation_y(rotation_y, x, z):
    """Observation angle ``alpha = ry - atan2(x, z)``, wrapped to [-pi, pi).

    >>> import math
    >>> round(float(alpha_from_rotation_y(0.0, 10.0, 10.0)), 6) == round(-math.pi / 4, 6)
    True
    """
    return B.wrap_angle(rotation_y - B.atan2(x, z))


def rotation_y_from_alpha(alpha, x, z):
    """Yaw ``ry = alpha + atan2(x, z)``, wrapped to [-pi, pi).

    >>> round(float(rotation_y_from_alpha(alpha_from_rotation_y(0.3, 4.0, 20.0), 4.0, 20.0)), 6)
    0.3
    """
    return B.wrap_angle(alpha + B.atan2(x, z))


def heading_bin(angle, num_bins: int = 12):
    """Split an angle in [-pi, pi) into a bin index and a residual to the bin centre (GUP's coding).

    Bin ``k`` is centred at ``k * 2 pi / num_bins`` (angle first mapped to [0, 2 pi)).

    >>> k, r = heading_bin(0.6)
    >>> int(k), round(float(heading_from_bin(k, r)), 6)
    (1, 0.6)
    """
    width = 2 * math.pi / num_bins
    a = angle % (2 * math.pi)
    shifted = (a + width / 2) % (2 * math.pi)
    k = np.floor(shifted / width).astype(np.int64) if not B.is_torch(a) else (shifted // width).long()
    residual = a - k * width
    residual = B.wrap_angle(residual)
    return k, residual


def heading_from_bin(k, residual, num_bins: int = 12):
    """Inverse of :func:`heading_bin`, result wrapped to [-pi, pi)."""
    width = 2 * math.pi / num_bins
    return B.wrap_angle(k * width + residual)
