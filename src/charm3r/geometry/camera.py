"""Pinhole camera: intrinsics, extrinsics, camera height; projection and back-projection.

Convention (docs/conventions.md): KITTI camera frame, x right, y down, z forward, metres. Pixel
coordinates (u, v) have their origin at the centre of the top-left pixel, u to the right, v down.
``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` acts on column vectors: ``z [u, v, 1]^T = K X_cam``.
The "world" frame of a :class:`Camera` is the level frame at the camera centre (same axes as a
camera with zero pitch); the ground is the plane ``Y_world = cam_height_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import GeometryError
from . import _backend as B


def check_intrinsics(K) -> None:
    """Raise :class:`GeometryError` unless ``K`` is a finite 3x3 (or 3x4) matrix with f > 0."""
    shape = tuple(K.shape)
    if shape[-2:] not in ((3, 3), (3, 4)):
        raise GeometryError(f"intrinsics must be (3, 3) or (3, 4), got {shape}")
    if not B.all_finite(K):
        raise GeometryError("intrinsics contain NaN or inf")
    fx, fy = float(K[..., 0, 0].min()), float(K[..., 1, 1].min())
    if fx <= 0 or fy <= 0:
        raise GeometryError(f"focal lengths must be > 0, got fx={fx}, fy={fy}")


def project_points(points_cam, P, *, min_depth_m: float | None = None):
    """Project camera-frame points to pixels.

    Args:
        points_cam: ``(*, 3)`` metres, camera frame.
        P: ``(3, 3)`` intrinsics K or ``(3, 4)`` projection matrix (KITTI ``P2``).
        min_depth_m: when given, raise if any point has ``z <= min_depth_m``.

    Returns:
        ``(*, 2)`` pixel coordinates ``(u, v)``.

    >>> K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    >>> project_points(np.array([1.0, 2.0, 10.0]), K)
    array([60., 60.])
    """
    P = B.asarray(P, like=points_cam)
    if min_depth_m is not None and bool((points_cam[..., 2] <= min_depth_m).any()):
        raise GeometryError(f"points must have z > {min_depth_m} m to be projected")
    if P.shape[-1] == 4:
        hom = points_cam @ P[..., :3].T + P[..., 3]
    else:
        hom = points_cam @ P.T
    return hom[..., :2] / hom[..., 2:3]


def backproject(uv, depth_m, K):
    """Inverse of :func:`project_points` for a 3x3 ``K``.

    Args:
        uv: ``(*, 2)`` pixels. depth_m: ``(*)`` camera-frame z in metres. K: ``(3, 3)``.

    Returns:
        ``(*, 3)`` camera-frame points.

    >>> import numpy as np
    >>> K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    >>> backproject(np.array([60.0, 60.0]), 10.0, K).tolist()
    [1.0, 2.0, 10.0]
    """
    K = B.asarray(K, like=uv)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x = (uv[..., 0] - cx) / fx * depth_m
    y = (uv[..., 1] - cy) / fy * depth_m
    return B.stack([x, y, depth_m * B.ones_like(x)], axis=-1)


def pitch_rotation(pitch_rad: float) -> np.ndarray:
    """World-to-camera rotation of a camera pitched down by ``pitch_rad`` (positive = looks down).

    Its inverse maps a camera-frame point to the level frame with ``Y = cos(d) y + sin(d) z``.

    >>> R = pitch_rotation(0.0)
    >>> bool((R == np.eye(3)).all())
    True
    """
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def affine_intrinsics(K, A):
    """Intrinsics after the image is warped by the pixel affine map ``A`` (2x3): ``K' = [A; 0 0 1] K``.

    Flip, scale, crop, resize and feature-map downsampling are all such maps, so the ground depth of
    an augmented pixel stays exact when computed with ``K'`` (SPEC section 3).

    >>> import numpy as np
    >>> K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    >>> affine_intrinsics(K, np.array([[0.5, 0, 0], [0, 0.5, 0]])).tolist()
    [[50.0, 0.0, 25.0], [0.0, 50.0, 20.0], [0.0, 0.0, 1.0]]
    """
    A = B.asarray(A, like=K)
    A3 = B.concat([A, B.asarray(np.array([[0.0, 0.0, 1.0]]), like=A)], axis=0)
    return A3 @ K


def plucker_rays(K, cam_height_m, image_hw):
    """Per-pixel Plucker embedding of the viewing rays: ``(..., 6, H, W)`` = (d, o x d).

    ``d`` is the unit ray direction ``K^-1 [u, v, 1]`` and ``o`` the camera centre in a ground-anchored
    frame with the camera's axes: ``o = (0, -H, 0)`` (y points down, the ground is ``y = 0``), so the
    camera height enters through the moment ``o x d = (-H d_z, 0, H d_x)``. ``K (..., 3, 3)``,
    ``cam_height_m (...)``; pixels are those of an ``image_hw`` image with integer pixel centres.
    """
    h, w = image_hw
    like = K
    u = B.asarray(np.arange(w, dtype=np.float64), like=like)
    v = B.asarray(np.arange(h, dtype=np.float64), like=like)
    fx, fy = K[..., 0, 0, None, None], K[..., 1, 1, None, None]
    cx, cy = K[..., 0, 2, None, None], K[..., 1, 2, None, None]
    H = B.asarray(cam_height_m, like=like)[..., None, None]
    dx = (u[None, :] - cx) / fx + 0 * v[:, None]
    dy = (v[:, None] - cy) / fy + 0 * u[None, :]
    norm = (dx * dx + dy * dy + 1.0) ** 0.5
    dx, dy, dz = dx / norm, dy / norm, 1.0 / norm
    zero = B.zeros_like(dx)
    return B.stack([dx, dy, dz, -H * dz, zero, H * dx], axis=-3)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera above a flat ground.

    Attributes:
        K: ``(3, 3)`` intrinsics, pixels.
        cam_height_m: camera height above the ground, metres (> 0).
        R: ``(3, 3)`` world-to-camera rotation (world = level frame at the camera centre).
        T: ``(3,)`` world-to-camera translation, metres (zero unless the world origin is elsewhere).
    """

    K: np.ndarray
    cam_height_m: float
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    T: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64))
        object.__setattr__(self, "T", np.asarray(self.T, dtype=np.float64).reshape(3))
        check_intrinsics(self.K)
        if self.K.shape != (3, 3):
            raise GeometryError(f"Camera.K must be (3, 3), got {self.K.shape}")
        if not (math.isfinite(self.cam_height_m) and self.cam_height_m > 0):
            raise GeometryError(f"cam_height_m must be > 0, got {self.cam_height_m}")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6):
            raise GeometryError("Camera.R must be a rotation matrix")

    @classmethod
    def level(cls, K, cam_height_m: float, pitch_rad: float = 0.0) -> "Camera":
        """A camera at ``cam_height_m`` pitched down by ``pitch_rad``."""
        return cls(K=K, cam_height_m=cam_height_m, R=pitch_rotation(pitch_rad))

    @property
    def pitch_rad(self) -> float:
        return math.atan2(-self.R[1, 2], self.R[1, 1])

    @property
    def P(self) -> np.ndarray:
        """``(3, 4)`` projection matrix ``K [R | T]`` mapping world points to pixels."""
        return self.K @ np.concatenate([self.R, self.T[:, None]], axis=1)

    def world_to_cam(self, points_world):
        R, T = B.asarray(self.R, like=points_world), B.asarray(self.T, like=points_world)
        return points_world @ R.T + T

    def cam_to_world(self, points_cam):
        R, T = B.asarray(self.R, like=points_cam), B.asarray(self.T, like=points_cam)
        return (points_cam - T) @ R

    def project_world(self, points_world):
        return project_points(self.world_to_cam(points_world), self.K)

    def with_height(self, cam_height_m: float) -> "Camera":
        return Camera(K=self.K, cam_height_m=cam_height_m, R=self.R, T=self.T)

    def gd_to_cam(self) -> np.ndarray:
        """``(3, 4)`` ground-to-camera transform (the authors' calib line).

        The ground frame has the level frame's axes and its origin on the ground under the camera,
        so a ground point ``X_g`` is the world point ``X_g + (0, H, 0)``. With zero pitch the camera
        height is entry ``[1, 3]``; :func:`height_from_gd_to_cam` also undoes a pitch.
        """
        t = self.R @ np.array([0.0, self.cam_height_m, 0.0]) + self.T
        return np.concatenate([self.R, t[:, None]], axis=1)


def camera_offset_m(P) -> np.ndarray:
    """``t`` of a projection ``P = K [I | t]`` (metres, ``(3,)``): a point ``X`` of the frame ``P``
    projects from is at ``X + t`` in the camera's own frame. KITTI's ``P2`` projects from rectified
    camera 0, the frame of its labels: ``t`` is about (0.06, 0, 0.003) m there, zero in rendered data.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 42.0], [0, 700, 180, 0], [0, 0, 1, 0]])
    >>> camera_offset_m(P2).round(4).tolist()
    [0.06, 0.0, 0.0]
    """
    P = np.asarray(P, dtype=np.float64)
    check_intrinsics(P)
    return np.linalg.solve(P[:, :3], P[:, 3])


def height_from_gd_to_cam(gd_to_cam) -> float:
    """Camera height (metres) encoded by a ground-to-camera ``(3, 4)`` matrix: ``(R^T t)[1]``.

    >>> cam = Camera.level(np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]]), 1.65, pitch_rad=0.05)
    >>> round(height_from_gd_to_cam(cam.gd_to_cam()), 6)
    1.65
    """
    gd_to_cam = np.asarray(gd_to_cam, dtype=np.float64)
    return float((gd_to_cam[:, :3].T @ gd_to_cam[:, 3])[1])
