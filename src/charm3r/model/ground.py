"""CHARM3R's ground branch and the depth fusions (SPEC section 4), as plain torch functions.

Everything is in one pixel frame: the network's input image after augmentation, whose intrinsics
``K'`` (and camera height) come with each sample. The authors' code mixes feature-map and image
pixels when it forms the bottom centre; here the caller converts feature-map coordinates first.
"""

from __future__ import annotations

import torch

from ..geometry import ground_disparity_lemma2

DEPTH_MODES = ("regress", "charm3r", "charm3r_official", "learned", "ground")
ALPHA_MODES = ("product", "sum")
# the modes whose depth fuses a regressed and a ground branch
FUSED_DEPTH_MODES = ("charm3r", "charm3r_official", "learned")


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


def ground_depth(v_b, fy, cy, cam_height_m, *, relu: bool = True, far_depth_m: float = 200.0):
    """Depth where the ray through row ``v_b`` meets the ground (Lemma 2), via the disparity.

    ``disparity = (v_b - cy) / (fy H) = 1 / z``. With ``relu`` a non-positive disparity (a row at or
    above the horizon) maps to ``far_depth_m``; without it the sign is kept and only its magnitude is
    floored at ``1 / far_depth_m``, so depths may be negative but never inf or NaN.
    """
    disparity = ground_disparity_lemma2(v_b, fy, cy, cam_height_m)
    floor = 1.0 / far_depth_m
    if relu:
        disparity = torch.clamp(torch.relu(disparity), min=floor)
    else:
        sign = torch.where(disparity >= 0, torch.ones_like(disparity), -torch.ones_like(disparity))
        disparity = sign * torch.clamp(disparity.abs(), min=floor)
    return 1.0 / disparity


def fuse_depth(mode: str, *, z_geo, z_res, z_ground, lam=None):
    """Final depth of each object for a depth mode.

    regress: ``z_geo + z_res``; ground: ``z_ground``; charm3r: the average of the regressed and the
    ground depth; charm3r_official: ``z_geo + (z_ground - 1) / 2 + z_res / 2`` (the authors' code);
    learned: ``lam z_reg + (1 - lam) z_ground`` with ``lam`` in [0.01, 0.99].
    """
    z_reg = z_geo + z_res
    if mode == "regress":
        return z_reg
    if mode == "ground":
        return z_ground
    if mode == "charm3r":
        return (z_reg + z_ground) / 2
    if mode == "charm3r_official":
        return z_geo + (z_ground - 1) / 2 + z_res / 2
    if mode == "learned":
        if lam is None:
            raise ValueError("depth mode 'learned' needs lam")
        lam = torch.clamp(lam, 0.01, 0.99)
        return lam * z_reg + (1 - lam) * z_ground
    raise ValueError(f"depth mode must be one of {DEPTH_MODES}, got {mode!r}")


def fit_alpha(v_b, v_c, v_c2d, h2d, *, mode: str = "product"):
    """The alpha for which :func:`bottom_centre_v` returns ``v_b`` (for tests and analysis)."""
    if mode == "product":
        return (v_b - v_c - h2d / 2) / (v_c - v_c2d)
    return v_b - v_c - h2d / 2
