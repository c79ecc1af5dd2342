"""CHARM3R's ground branch and the depth fusions (SPEC section 4), as plain torch functions.

Everything is in one pixel frame: the network's input image after augmentation, whose intrinsics
``K'`` (and camera height) come with each sample. The authors' code mixes feature-map and image
pixels when it forms the bottom centre; here the caller converts feature-map coordinates first.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..geometry import ground_disparity_lemma2, ground_disparity_pitch

ALPHA_MODES = ("product", "sum")


@dataclass(frozen=True)
class DepthMode:
    """How a depth mode makes an object's depth and its log-variance from the branches.

    ``depth(z_geo, z_res, z_ground, lam, lv_reg, lv_ground)``: metres; ``z_geo = f h3d / h2d``,
    ``z_res`` the regressed residual, ``z_ground`` the ground branch's depth, ``lam`` the learned
    mode's weight, ``lv_reg`` and ``lv_ground`` the two branches' log-variances (the precision mode's
    weights).
    ``logvar(lv_geo, lv_res, lv_reg, lv_ground)``: log-variances (m^2) of ``z_geo``, of the residual,
    of ``z_reg = z_geo + z_res`` (their log-sum-exp) and of the ground branch. ``fused``: the depth
    mixes a regressed and a ground branch (each branch's MDE is then reported too)."""

    depth: Callable
    logvar: Callable
    fused: bool


def _learned(z_geo, z_res, z_ground, lam, lv_reg=None, lv_ground=None):
    if lam is None:
        raise ValueError("depth mode 'learned' needs lam")
    lam = torch.clamp(lam, 0.01, 0.99)
    return lam * (z_geo + z_res) + (1 - lam) * z_ground


def _average_logvar(lv_geo, lv_res, lv_reg, lv_ground):
    """The variance of the mean of two independent estimates: (v_reg + v_ground) / 4."""
    return torch.logaddexp(lv_reg, lv_ground) - math.log(4.0)


def _precision(z_geo, z_res, z_ground, lam=None, lv_reg=None, lv_ground=None):
    """The two branches weighted by their predicted precisions: ``w = v_ground / (v_reg + v_ground)``
    on ``z_reg``, ``1 - w`` on ``z_ground``."""
    if lv_reg is None or lv_ground is None:
        raise ValueError("depth mode 'precision' needs lv_reg and lv_ground")
    w_reg = torch.sigmoid(lv_ground - lv_reg)
    return w_reg * (z_geo + z_res) + (1 - w_reg) * z_ground


def _precision_logvar(lv_geo, lv_res, lv_reg, lv_ground):
    """The variance of the precision-weighted mean of two independent estimates:
    ``1 / (1 / v_reg + 1 / v_ground)``."""
    return -torch.logaddexp(-lv_reg, -lv_ground)


# every depth mode, once: the depth and its log-variance. regress: GUP's z_geo + z_res; ground: the
# ground branch alone; charm3r: the paper's average; charm3r_official: the authors' code's
# z_geo + (z_ground - 1) / 2 + z_res / 2 with LSE(u_g / 2, u_r / 2, u_geo); learned:
# lam z_reg + (1 - lam) z_ground, lam = clamp(sigmoid(head), 0.01, 0.99). The learned mode's
# log-variance is the plain average's (it does not follow lam); kept so that trained checkpoints
# score their detections as before. precision (ours): each branch weighted by the other's
# predicted variance, which with model.ground_logvar: row grows for a low camera as z^2 / (f H).
DEPTH_MODE_TABLE: dict[str, DepthMode] = {
    "regress": DepthMode(lambda z_geo, z_res, z_ground, lam, *lv: z_geo + z_res,
                         lambda lv_geo, lv_res, lv_reg, lv_ground: lv_reg, fused=False),
    "charm3r": DepthMode(lambda z_geo, z_res, z_ground, lam, *lv: (z_geo + z_res + z_ground) / 2,
                         _average_logvar, fused=True),
    "charm3r_official": DepthMode(lambda z_geo, z_res, z_ground, lam, *lv: z_geo + (z_ground - 1) / 2 + z_res / 2,
                                  lambda lv_geo, lv_res, lv_reg, lv_ground: torch.logsumexp(
                                      torch.stack([lv_ground / 2, lv_res / 2, lv_geo]), 0), fused=True),
    "learned": DepthMode(_learned, _average_logvar, fused=True),
    "ground": DepthMode(lambda z_geo, z_res, z_ground, lam, *lv: z_ground,
                        lambda lv_geo, lv_res, lv_reg, lv_ground: lv_ground, fused=False),
    "precision": DepthMode(_precision, _precision_logvar, fused=True),
}
DEPTH_MODES = tuple(DEPTH_MODE_TABLE)
# the modes whose depth fuses a regressed and a ground branch
FUSED_DEPTH_MODES = tuple(k for k, m in DEPTH_MODE_TABLE.items() if m.fused)


def depth_mode(name: str) -> DepthMode:
    """The :class:`DepthMode` called ``name``; a ``ValueError`` listing the modes otherwise."""
    if name not in DEPTH_MODE_TABLE:
        raise ValueError(f"depth mode must be one of {DEPTH_MODES}, got {name!r}")
    return DEPTH_MODE_TABLE[name]


def bottom_centre_v(v_c, v_c2d, h2d, alpha, *, mode: str = "product"):
    """Row of the projected 3D box's bottom centre (eq. 4).

    product: ``v_b = v_c + h2d / 2 + alpha (v_c - v_c2d)``; sum: ``v_b = v_c + h2d / 2 + alpha``.
    ``v_c`` is the projected 3D centre's row, ``v_c2d`` the 2D box centre's, ``h2d`` its height (px).
    """
    if mode == "product":
        return v_c + h2d / 2 + alpha * (v_c - v_c2d)
    if mode == "sum":
        return v_c + h2d / 2 + alpha
    raise ValueError(f"alpha mode must be one of {ALPHA_MODES}, got {mode!r}")


def ground_depth(v_b, fy, cy, cam_height_m, *, relu: bool = True, far_depth_m: float = 200.0, pitch_rad=None):
    """Depth where the ray through row ``v_b`` meets the ground (Lemma 2), via the disparity.

    ``disparity = (v_b - cy) / (fy H) = 1 / z``; with ``pitch_rad`` (per object, positive looking
    down) the pitch form's ``(((v_b - cy) / fy) cos d + sin d) / H`` (SPEC section 3). With ``relu`` a
    non-positive disparity (a row at or above the horizon) maps to ``far_depth_m``; without it the
    sign is kept and only its magnitude is floored at ``1 / far_depth_m``, so depths may be negative
    but never inf or NaN.
    """
    if pitch_rad is None:
        disparity = ground_disparity_lemma2(v_b, fy, cy, cam_height_m)
    else:
        disparity = ground_disparity_pitch(v_b, fy, cy, cam_height_m, pitch_rad)
    floor = 1.0 / far_depth_m
    if relu:
        disparity = torch.clamp(torch.relu(disparity), min=floor)
    else:
        sign = torch.where(disparity >= 0, torch.ones_like(disparity), -torch.ones_like(disparity))
        disparity = sign * torch.clamp(disparity.abs(), min=floor)
    return 1.0 / disparity


def fuse_depth(mode: str, *, z_geo, z_res, z_ground, lam=None, lv_reg=None, lv_ground=None):
    """Final depth of each object for a depth mode (:data:`DEPTH_MODE_TABLE`)."""
    return depth_mode(mode).depth(z_geo, z_res, z_ground, lam, lv_reg, lv_ground)


def fit_alpha(v_b, v_c, v_c2d, h2d, *, mode: str = "product"):
    """The alpha for which :func:`bottom_centre_v` returns ``v_b`` (for tests and analysis)."""
    if mode == "product":
        return (v_b - v_c - h2d / 2) / (v_c - v_c2d)
    return v_b - v_c - h2d / 2
