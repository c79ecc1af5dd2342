"""Renderer-independent scene description: coloured primitive parts and the objects made of them.

World frame of a scene (pybullet's): X right, Y forward, Z up, metres; the ground is Z = 0 and the
base camera sits at (0, 0, H) looking along +Y. A camera-frame point is (X, H - Z, Y) at zero pitch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Part:
    """A primitive in its body's frame.

    kind: ``box`` (size = half extents xyz), ``cylinder`` (size = radius, length; axis z),
    ``sphere`` (size = radius,), ``prism`` (``profile``: convex polygon in the x-z plane extruded
    along y by ``size[0]``) or ``mesh`` (``profile``: vertices and triangles, counter-clockwise seen
    from the side they face; a surface such as rolling ground).
    """

    kind: str
    size: tuple
    pos: tuple = (0.0, 0.0, 0.0)
    euler: tuple = (0.0, 0.0, 0.0)
    rgba: tuple = (0.5, 0.5, 0.5, 1.0)
    profile: tuple | None = None


@dataclass
class SceneObject:
    """A labelled object: parts in its own frame (length along +x, width along y, up +z)."""

    cls: str
    parts: list[Part]
    dims_hwl: tuple  # box enclosing every part, metres
    xy: tuple = (0.0, 0.0)  # world position of the bottom centre
    yaw: float = 0.0  # heading about +Z (0 = facing +X)

    def footprint(self, margin: float = 0.0) -> np.ndarray:
        """``(4, 2)`` BEV corners in the world frame."""
        h, w, l = self.dims_hwl
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[l, w], [l, -w], [-l, -w], [-l, w]]) * 0.5 + np.sign(
            [[1, 1], [1, -1], [-1, -1], [-1, 1]]) * margin
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.xy)


@dataclass
class Scene:
    """A whole scene: labelled objects, unlabelled scenery bodies, light and sky."""

    objects: list[SceneObject]
    scenery: list[list[Part]] = field(default_factory=list)  # each inner list: one body, world frame
    light_dir: tuple = (1.0, 1.0, 3.0)
    light_color: tuple = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.4
    sky_top: tuple = (120, 160, 215)
    sky_bottom: tuple = (200, 215, 230)
    pitch_rad: float = 0.0
    # camera poses along the ego lane, one per frame: world (X, Y) and yaw (rad, counter-clockwise
    # from +Y about the up axis); the first is the origin
    ego_poses: tuple = ((0.0, 0.0, 0.0),)
    # rolling ground (a ``charm3r.synth.terrain.Terrain``); None: the flat ground Z = 0
    terrain: object = None


def footprints_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex BEV polygons ``(4, 2)``."""
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def euler_matrix(euler) -> np.ndarray:
    """Rotation of pybullet's ``getQuaternionFromEuler`` (roll x, pitch y, yaw z; R = Rz Ry Rx)."""
    rx, ry, rz = euler
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def euler_from_matrix(R) -> tuple:
    """The ``(roll, pitch, yaw)`` of :func:`euler_matrix` that gives rotation ``R`` (pitch in
    [-pi/2, pi/2]).

    >>> e = euler_from_matrix(euler_matrix((0.1, -0.2, 2.5)))
    >>> [round(float(v), 12) for v in e]
    [0.1, -0.2, 2.5]
    """
    R = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def part_points(part: Part) -> np.ndarray:
    """Points whose convex hull contains the part (exact for boxes and prisms), body frame."""
    if part.kind == "box":
        hx, hy, hz = part.size
        local = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    elif part.kind == "cylinder":
        r, length = part.size
        ang = np.linspace(0, 2 * math.pi, 33)[:-1]
        ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        local = np.concatenate([np.c_[ring, np.full(len(ring), z)] for z in (-length / 2, length / 2)])
    elif part.kind == "sphere":
        r = part.size[0]
        local = np.array([[sx * r, sy * r, sz * r] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    elif part.kind == "mesh":
        local = np.asarray(part.profile[0], dtype=np.float64)
    elif part.kind == "prism":
        prof = np.asarray(part.profile)
        w = part.size[0] / 2
        local = np.concatenate([np.c_[prof[:, 0], np.full(len(prof), y), prof[:, 1]] for y in (-w, w)])
    else:
        raise ValueError(f"unknown part kind {part.kind!r}")
    return local @ euler_matrix(part.euler).T + np.asarray(part.pos)


def centred(obj: SceneObject) -> SceneObject:
    """Shift parts so the box around them has its bottom centre at the origin; set ``dims_hwl``."""
    pts = np.concatenate([part_points(p) for p in obj.parts])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    parts = [Part(p.kind, p.size, tuple(np.asarray(p.pos) + shift), p.euler, p.rgba, p.profile)
             for p in obj.parts]
    ext = hi - lo
    return SceneObject(cls=obj.cls, parts=parts, dims_hwl=(float(ext[2]), float(ext[1]), float(ext[0])),
                       xy=obj.xy, yaw=obj.yaw)
