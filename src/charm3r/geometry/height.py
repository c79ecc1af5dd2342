"""The camera's height and horizon from objects standing on the ground (single-view metrology).

An object of 3D height ``h3d`` standing on the ground at depth ``z`` in front of a level camera of
height ``H`` spans the rows ``v_bottom = v_h + f H / z`` and ``v_top = v_h + f (H - h3d) / z``, with
``v_h`` the horizon row. Its image height is ``h2d = f h3d / z``, so (Hoiem, Efros and Hebert,
"Putting Objects in Perspective", 2006)::

    v_bottom = v_h + H * (h2d / h3d)

a straight line in ``x = h2d / h3d`` (pixels per metre at the object) whose slope is the camera
height and whose intercept is the horizon row. :func:`fit_camera_height` fits it robustly over many
objects (Theil-Sen's median of pairwise slopes, then least squares on the objects within 3.5 robust
standard deviations of that line); with ``horizon`` given (a level camera: the principal point's
row) only the slope is fitted, ``H = median((v_bottom - v_h) / x)``, far steadier on the few
objects of one image. The horizon gives the pitch: ``pitch = atan((cy - v_h) / fy)`` (positive
looking down). For a pitched camera the line holds to first order in the pitch.

A 2D box is not a vertical segment: it bounds the projected 3D box, whose nearest bottom corner
sets its bottom edge. :func:`box_camera_heights` is exact for such boxes seen by a level camera.
With ``e`` the half extent of the object's footprint along the optical axis (``l/2 |sin ry| +
w/2 |cos ry|``), ``b`` and ``t`` the box's bottom and top rows below the horizon and ``f`` the focal
length: the bottom edge is the near corners' ``b = f H / (z - e)``. The top edge is the far top
corners' ``t = f (H - h3d) / (z + e)`` when the camera is above the object, and the near ones'
when it is below; eliminating ``z``::

    H = h3d b / (b - t)                           (camera below the top: the segment's formula)
    H = (2 e t + f h3d) b / (f (b - t))           (camera above it)

Inverted, a box and a camera height give the object's 3D height (:func:`implied_object_heights`,
affine in ``H``). :func:`fit_box_camera_height` takes the ``H`` at which these implied heights
average to the priors ``h3d`` (in relative terms): their mean is the true heights' mean, so the
scatter of the true heights about a class prior averages out. The horizon, unless given, is where
the implied heights differ least from the priors; the segment line's intercept, which the depth
extent and the priors' scatter bias, starts the search. With class priors that search is weak:
the horizon shows only in how the differences trend with distance, which the priors' scatter
hides, so a level camera's known horizon gives a far better height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_MAD_TO_SIGMA = 1.4826  # the median absolute deviation of a normal sample, in standard deviations
INLIER_SIGMAS = 3.5


@dataclass(frozen=True)
class HeightEstimate:
    """A fitted camera height (metres) and horizon row (pixels), with their standard errors.

    ``fallback`` is True where too few objects were given and ``height_m`` is the default, with
    ``reason`` saying why; ``n_used`` counts the objects behind the fit (its inliers)."""

    height_m: float
    horizon_v: float
    height_se_m: float
    horizon_se_px: float
    n_objects: int
    n_used: int
    fallback: bool = False
    reason: str = ""

    def pitch_rad(self, fy: float, cy: float) -> float:
        """The camera's pitch (positive looking down) from the horizon row, for intrinsics ``fy, cy``."""
        return math.atan2(cy - self.horizon_v, fy)


def _theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Median of the pairwise slopes (pairs with distinct x), and the median intercept."""
    i, j = np.triu_indices(len(x), k=1)
    dx = x[j] - x[i]
    ok = dx != 0
    slope = float(np.median((y[j] - y[i])[ok] / dx[ok]))
    return slope, float(np.median(y - slope * x))


def _robust_mean(values: np.ndarray) -> tuple[float, float, int]:
    """The mean of the values within ``INLIER_SIGMAS`` robust deviations of their median, its
    standard error and how many values it holds."""
    med = float(np.median(values))
    spread = _MAD_TO_SIGMA * float(np.median(np.abs(values - med)))
    inl = np.abs(values - med) <= INLIER_SIGMAS * spread if spread > 0 else np.ones(len(values), bool)
    se = float(np.std(values[inl], ddof=1) / math.sqrt(inl.sum())) if inl.sum() > 1 else float("nan")
    return float(np.mean(values[inl])), se, int(inl.sum())


def footprint_half_depth(dims_hwl, rotation_y) -> np.ndarray:
    """``(N,)`` half the extent along the optical axis of boxes' footprints, ``l/2 |sin ry| +
    w/2 |cos ry|`` (metres), from ``(N, 3)`` height, width, length and ``(N,)`` yaws.

    >>> float(footprint_half_depth([[1.5, 1.8, 4.0]], [0.0])[0])  # heading along x: the width is seen
    0.9
    """
    d = np.asarray(dims_hwl, dtype=np.float64).reshape(-1, 3)
    ry = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
    return d[:, 2] / 2 * np.abs(np.sin(ry)) + d[:, 1] / 2 * np.abs(np.cos(ry))


def box_camera_heights(b, t, h3d, half_depth_m, fy: float) -> np.ndarray:
    """Per object, the height of a level camera from its 2D box (module docstring).

    Args:
        b, t: ``(N,)`` the box's bottom and top rows minus the horizon row, pixels.
        h3d: ``(N,)`` the objects' 3D heights, metres.
        half_depth_m: ``(N,)`` half the extent of each footprint along the optical axis, metres
            (0: a vertical segment, the formula of :func:`fit_camera_height`).
        fy: the focal length, pixels.

    >>> import numpy as np
    >>> # a 1.5 m tall car 2 m deep (e = 1), its near corners at 9 m, the camera 2 m up, f = 100 px
    >>> b, t = 100 * 2.0 / 9, 100 * (2.0 - 1.5) / 11
    >>> float(box_camera_heights(b, t, 1.5, 1.0, 100.0)[0])  # doctest: +ELLIPSIS
    2.0000...
    >>> round(float(box_camera_heights(b, t, 1.5, 0.0, 100.0)[0]), 3)  # the segment's formula is short
    1.886
    """
    b, t, h, e = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (b, t, h3d, half_depth_m))
    segment = h * b / (b - t)
    above = (2 * e * t + fy * h) * b / (fy * (b - t))
    return np.where(segment > h, above, segment)


def implied_object_heights(b, t, height_m: float, half_depth_m, fy: float) -> np.ndarray:
    """Per object, the 3D height its 2D box implies for a level camera of height ``height_m``: the
    inverse of :func:`box_camera_heights`, ``h = H (b - t) / b - 2 e max(t, 0) / f``, affine in
    ``H`` (arguments as there).

    >>> b, t = 100 * 2.0 / 9, 100 * (2.0 - 1.5) / 11  # the car of box_camera_heights' example
    >>> round(float(implied_object_heights(b, t, 2.0, 1.0, 100.0)[0]), 9)
    1.5
    """
    b, t, e = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (b, t, half_depth_m))
    slope, offset = _implied_height_terms(b, t, e, fy)
    return height_m * slope - offset


def _implied_height_terms(b, t, e, fy: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`implied_object_heights` as ``H * slope - offset``: ``slope = (b - t) / b``, ``offset =
    2 e max(t, 0) / f``."""
    return (b - t) / b, 2 * e * np.maximum(t, 0.0) / fy


def _height_of_least_residual(b, t, h3d, e, fy: float) -> tuple[float, float, int, float]:
    """The camera height at which the boxes' implied object heights (:func:`implied_object_heights`,
    ``H a_i - c_i`` with ``a_i = (b_i - t_i) / b_i`` and ``c_i = 2 e_i max(t_i, 0) / f``) average to
    the priors ``h3d``, each object weighted by ``1 / h3d`` (a relative residual): ``H = sum((h_i +
    c_i) / h_i) / sum(a_i / h_i)``. A moment estimate rather than least squares, because ``a_i``
    holds the object's true height: its scatter about a class prior would shrink a least-squares
    slope, while the mean of the implied heights is the mean of the true ones. Objects beyond
    ``INLIER_SIGMAS`` robust deviations of the relative residual are left out (up to five rounds).
    Returns the height, its standard error, the inliers and their mean squared relative residual."""
    slope, offset = _implied_height_terms(b, t, e, fy)
    a, c = slope / h3d, 1.0 + offset / h3d  # relative: H a - c = (implied height - prior) / prior
    keep = np.ones(len(a), bool)
    H = float(c.sum() / a.sum())
    for _ in range(5):
        r = H * a - c
        med = float(np.median(r))
        spread = _MAD_TO_SIGMA * float(np.median(np.abs(r - med)))
        new = np.abs(r - med) <= INLIER_SIGMAS * spread if spread > 0 else np.ones(len(a), bool)
        if (new == keep).all():
            break
        keep = new
        H = float(c[keep].sum() / a[keep].sum())
    n = int(keep.sum())
    r = H * a[keep] - c[keep]
    mse = float((r ** 2).mean())
    # the delta method on the ratio of means: var(H) = var(H a - c) / (n mean(a)^2)
    se = float(np.std(r, ddof=1) / (math.sqrt(n) * a[keep].mean())) if n > 1 else float("nan")
    return H, se, n, mse


def fit_box_camera_height(v_bottom, v_top, h3d, half_depth_m, fy: float, *, horizon: float | None = None,
                          min_objects: int | None = None, default_height_m: float | None = None,
                          default_horizon: float | None = None) -> HeightEstimate:
    """:func:`fit_camera_height` for 2D boxes of 3D boxes (:func:`box_camera_heights`): the height
    at which the heights the boxes imply (:func:`implied_object_heights`) average to ``h3d``, in
    relative terms (with class priors for ``h3d`` their scatter averages out), at the horizon where
    they match ``h3d`` closest (unless given). ``v_bottom``, ``v_top``: the boxes'
    bottom and top rows, pixels; the rest as :func:`box_camera_heights`; fallbacks as
    :func:`fit_camera_height`."""
    v, top, h3, e = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (v_bottom, v_top, h3d, half_depth_m))
    if not (len(v) == len(top) == len(h3) == len(e)):
        raise ValueError(f"v_bottom, v_top, h3d and half_depth_m differ in length: {len(v)}, {len(top)}, "
                         f"{len(h3)}, {len(e)}")
    line = fit_camera_height(v, v - top, h3, horizon=horizon, min_objects=min_objects,
                             default_height_m=default_height_m, default_horizon=default_horizon)
    if line.fallback:
        return line
    ok = np.isfinite(v) & np.isfinite(top) & np.isfinite(h3) & np.isfinite(e) & (v > top) & (h3 > 0) & (e >= 0)
    v_h = line.horizon_v if horizon is not None else _horizon_of_least_residual(v[ok], top[ok], h3[ok], e[ok], fy,
                                                                                 line.horizon_v)
    ok &= v > v_h + 1.0  # a bottom edge at or above the horizon is not on the ground before the camera
    if ok.sum() < max(2, line.n_used // 2):
        return line
    H, se, n_used, _ = _height_of_least_residual(v[ok] - v_h, top[ok] - v_h, h3[ok], e[ok], fy)
    return HeightEstimate(H, v_h, se, line.horizon_se_px, len(v), n_used)


def _horizon_of_least_residual(v, top, h3d, e, fy: float, start: float, *, reach_px: float = 20.0) -> float:
    """The horizon row at which the boxes' implied heights match ``h3d`` best (the least mean squared
    relative residual of :func:`_height_of_least_residual`), searched on ever finer grids around
    ``start`` (the line fit's horizon, which the boxes' depth extent and the priors' scatter bias).
    At the true horizon of noise-free boxes with their own heights every residual is 0."""
    def loss(v_h):
        ok = v > v_h + 1.0
        if ok.sum() < 2:
            return np.inf
        return _height_of_least_residual(v[ok] - v_h, top[ok] - v_h, h3d[ok], e[ok], fy)[3]

    best, step = start, reach_px / 40
    for _ in range(4):  # 81 points a round, each round 40x finer: 0.5 px, 1/80 px, ...
        grid = best + step * np.arange(-40, 41)
        best = float(grid[int(np.argmin([loss(g) for g in grid]))])
        step /= 40
    return best


def fit_camera_height(v_bottom, h2d, h3d, *, horizon: float | None = None, min_objects: int | None = None,
                      default_height_m: float | None = None, default_horizon: float | None = None) -> HeightEstimate:
    """The camera height (and horizon row, unless ``horizon`` is given) from objects on the ground.

    Args:
        v_bottom: ``(N,)`` the rows of the objects' ground contacts (their 2D boxes' bottom edges,
            or their projected bottom centres), pixels.
        h2d: ``(N,)`` their image heights, pixels. h3d: ``(N,)`` their 3D heights (class priors or
            predicted), metres.
        horizon: the horizon row, when known (a level camera: ``cy``); then only the height is fitted.
        min_objects: fewer objects than this give the default (at least 2 with ``horizon``, 3
            without; defaults 3 and 8).
        default_height_m, default_horizon: what a fallback returns (NaN where not given).

    Objects with a non-positive or non-finite ``h2d`` or ``h3d`` are left out.
    """
    v, h2, h3 = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (v_bottom, h2d, h3d))
    if not (len(v) == len(h2) == len(h3)):
        raise ValueError(f"v_bottom, h2d and h3d differ in length: {len(v)}, {len(h2)}, {len(h3)}")
    ok = np.isfinite(v) & np.isfinite(h2) & np.isfinite(h3) & (h2 > 0) & (h3 > 0)
    x, y = h2[ok] / h3[ok], v[ok]
    need = max(min_objects if min_objects is not None else (3 if horizon is not None else 8),
               2 if horizon is not None else 3)
    if len(x) < need:
        nan = float("nan")
        return HeightEstimate(default_height_m if default_height_m is not None else nan,
                              horizon if horizon is not None else (default_horizon if default_horizon is not None else nan),
                              nan, nan, len(v), 0, fallback=True,
                              reason=f"{len(x)} usable objects, fewer than the {need} a fit needs")
    if horizon is not None:
        H, se, n_used = _robust_mean((y - horizon) / x)
        return HeightEstimate(H, float(horizon), se, 0.0, len(v), n_used)
    slope, icpt = _theil_sen(x, y)
    res = y - (icpt + slope * x)
    spread = _MAD_TO_SIGMA * float(np.median(np.abs(res)))
    inl = np.abs(res) <= INLIER_SIGMAS * spread if spread > 0 else np.ones(len(x), bool)
    xi, yi = x[inl], y[inl]
    A = np.stack([xi, np.ones_like(xi)], axis=1)
    (H, v_h), *_ = np.linalg.lstsq(A, yi, rcond=None)
    dof = len(xi) - 2
    s2 = float(((yi - A @ np.array([H, v_h])) ** 2).sum() / dof) if dof > 0 else float("nan")
    cov = s2 * np.linalg.pinv(A.T @ A)
    return HeightEstimate(float(H), float(v_h), math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0)),
                          len(v), int(inl.sum()))
