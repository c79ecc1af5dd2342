"""Ground-plane depth of a pixel (CHARM3R Lemmas 1 and 2, pitch extension) and height-change shift.

All functions accept numpy arrays or torch tensors and keep gradients: the detector's ground branch
calls them on predicted bottom-centre pixels. Depth is the camera-frame z in metres.
"""

from __future__ import annotations

import math

from . import _backend as B


def ground_depth_lemma1(u, v, K, R, T, plane_y_m):
    """Lemma 1: depth of the ray through pixel (u, v) where it meets the plane ``Y_world = plane_y_m``.

    With ``A = R^-1 K^-1`` and ``B = -R^-1 T`` (so ``X_world = z A [u v 1]^T + B``):
    ``z = (plane_y_m - b2) / (a21 u + a22 v + a23)``.

    Args:
        u, v: ``(*)`` pixels. K: ``(3, 3)``. R: ``(3, 3)`` world-to-camera rotation.
        T: ``(3,)`` world-to-camera translation, metres. plane_y_m: ground plane's world Y (the
        camera height when the world frame is the level frame at the camera centre).

    Returns:
        ``(*)`` depth; non-positive or infinite where the ray does not meet the ground ahead.
    """
    K = B.asarray(K, like=u)
    R = B.asarray(R, like=u)
    T = B.asarray(T, like=u).reshape(3)
    Rinv = R.T
    A = Rinv @ B.inv(K)
    b2 = -(Rinv @ T)[1]
    denom = A[1, 0] * u + A[1, 1] * v + A[1, 2]
    return (plane_y_m - b2) / denom


def ground_depth_lemma2(v, fy, cy, cam_height_m, b2=0.0):
    """Lemma 2 (R = I): ``z = (H - b2) / ((v - cy) / fy)``.

    >>> round(float(ground_depth_lemma2(180.0, 100.0, 80.0, 1.5)), 6)
    1.5
    """
    return (cam_height_m - b2) / ((v - cy) / fy)


def ground_depth_pitch(v, fy, cy, cam_height_m, pitch_rad, b2=0.0, b3=0.0):
    """Ground depth for a camera pitched down by ``pitch_rad`` (CHARM3R appendix, after GEDepth):

    ``z = (H - b2 cos d - b3 sin d) / (((v - cy) / fy) cos d + sin d)``. At ``d = 0`` it is Lemma 2.
    ``(b2, b3)`` is the camera-frame offset of the world origin (zero for the level frame).

    >>> round(float(ground_depth_pitch(180.0, 100.0, 80.0, 1.5, 0.0)), 6) == round(float(ground_depth_lemma2(180.0, 100.0, 80.0, 1.5)), 6)
    True
    """
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return (cam_height_m - b2 * c - b3 * s) / (((v - cy) / fy) * c + s)


def ground_disparity_pitch(v, fy, cy, cam_height_m, pitch_rad):
    """Inverse ground depth of the pitch form, ``1 / z = (((v - cy) / fy) cos d + sin d) / H`` (world
    origin at the camera centre, ``d`` positive looking down); ``pitch_rad`` may be an array or tensor
    broadcasting with ``v``. Zero at the horizon row ``cy - fy tan d``.

    >>> round(float(ground_disparity_pitch(80.0, 100.0, 80.0, 1.5, 0.1)), 6) == round(math.sin(0.1) / 1.5, 6)
    True
    """
    pitch = B.asarray(pitch_rad, like=v)
    return (((v - cy) / fy) * B.cos(pitch) + B.sin(pitch)) / cam_height_m


def pixel_shift_for_height_change(v, depth_m, fy, dh_m):
    """Image row of a fixed point after the camera rises by ``dh_m`` (R = I): ``v + fy dH / z``.

    u and z do not change; a positive ``dh_m`` (camera higher) moves points down the image.

    >>> round(float(pixel_shift_for_height_change(180.0, 10.0, 100.0, 0.5)), 6)
    185.0
    """
    return v + fy * dh_m / depth_m


def ground_disparity_lemma2(v, fy, cy, cam_height_m, b2=0.0):
    """Inverse ground depth ``1 / z = (v - cy) / (fy (H - b2))`` of Lemma 2.

    Finite (zero) at the horizon row, where the depth itself is infinite, so gradients stay finite.

    >>> round(float(ground_disparity_lemma2(180.0, 100.0, 80.0, 1.5)), 6)
    0.666667
    """
    return (v - cy) / (fy * (cam_height_m - b2))


def unidrive_source_row(v, fy, cy, src_height_m, tgt_height_m, distance_m):
    """Row of the target image that UniDrive's warp samples for row ``v`` of the virtual source image.

    UniDrive (Li et al.) maps an image taken at ``tgt_height_m`` to the source height assuming every
    pixel lies at a fixed distance ``D``: the row moves by ``fy dH / D`` (``dH = tgt - src``). Rows
    whose ground point is nearer than ``D`` (``v - cy > fy H_src / D``) are taken as ground, whose
    row scales about the horizon by ``H_tgt / H_src`` (Lemma 2). The two agree at that boundary, so
    the map is continuous and increasing in ``v``.
    """
    v = B.asarray(v)
    rel = v - cy
    far = v + fy * (tgt_height_m - src_height_m) / distance_m
    ground = cy + rel * (tgt_height_m / src_height_m)
    return B.where(rel > fy * src_height_m / distance_m, ground, far)
