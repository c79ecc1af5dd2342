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
        ratios = (y - horizon) / x
        H = float(np.median(ratios))
        spread = _MAD_TO_SIGMA * float(np.median(np.abs(ratios - H)))
        inl = np.abs(ratios - H) <= INLIER_SIGMAS * spread if spread > 0 else np.ones(len(x), bool)
        H = float(np.mean(ratios[inl]))
        se = float(np.std(ratios[inl], ddof=1) / math.sqrt(inl.sum())) if inl.sum() > 1 else float("nan")
        return HeightEstimate(H, float(horizon), se, 0.0, len(v), int(inl.sum()))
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
