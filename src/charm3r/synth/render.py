"""Rendering scenes with pybullet's CPU TinyRenderer, and labels from the scene truth.

Two pybullet clients per :class:`Renderer`: ``main`` holds the whole scene; ``solo`` holds only the
labelled objects and renders each one alone in a crop of its 2D box, which gives the unoccluded
pixel count for the occlusion level. :meth:`Renderer.load` resets both clients first, so nothing of
an earlier scene survives into the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from ..data.kitti import Object3D
from ..geometry import Camera, alpha_from_rotation_y, box2d_of_corners, box3d_corners, wrap_angle
from .parts import Part, Scene, euler_from_matrix, euler_matrix

NEAR_M, FAR_M = 0.1, 300.0
MIN_DEPTH_M = 2.0
PARKED_Z = -1000.0  # where the solo client keeps the objects it is not rendering


def occlusion_level(visible_fraction: float) -> int | None:
    """KITTI occlusion level from the visible fraction; None means too hidden to label."""
    if visible_fraction >= 0.8:
        return 0
    if visible_fraction >= 0.5:
        return 1
    if visible_fraction >= 0.1:
        return 2
    return None


ORIGIN_POSE = (0.0, 0.0, 0.0)


def _world_to_level_matrix(cam_height_m: float, pose=ORIGIN_POSE, terrain=None) -> np.ndarray:
    """4x4 map from the scene world (X right, Y forward, Z up) to the level camera frame (x right,
    y down, z forward) of a camera at world ``(X, Y, cam_height_m)`` with yaw ``pose[2]`` (rad,
    counter-clockwise from +Y). On rolling ground (``terrain``) the frame is the ground's tangent
    plane at ``(X, Y)``: the camera is ``cam_height_m`` above it along its normal."""
    x0, y0, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.eye(4)  # world -> ego (x right, y forward, z up)
    if terrain is None:
        local[:2, :2] = [[c, s], [-s, c]]
        local[:2, 3] = -(local[:2, :2] @ [x0, y0])
    else:
        g = float(terrain.slope(y0))
        up = np.array([0.0, -g, 1.0]) / math.hypot(1.0, g)
        ahead = np.array([-s, c, 0.0])
        ahead = ahead - (ahead @ up) * up
        ahead /= np.linalg.norm(ahead)
        local[:3, :3] = np.stack([np.cross(ahead, up), ahead, up])
        local[:3, 3] = -(local[:3, :3] @ [x0, y0, float(terrain.z(y0))])
    M = np.zeros((4, 4))
    M[:3, :3] = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # ego -> level frame
    M[:3, 3] = [0.0, cam_height_m, 0.0]
    M[3, 3] = 1.0
    return M @ local


def world_to_level(points_world, cam_height_m: float, pose=ORIGIN_POSE):
    """Scene world points ``(..., 3)`` in the level camera frame of a camera at ``pose``."""
    p = np.asarray(points_world, dtype=np.float64)
    M = _world_to_level_matrix(cam_height_m, pose)
    return p @ M[:3, :3].T + M[:3, 3]


def view_matrix(camera: Camera, pose=ORIGIN_POSE, terrain=None) -> list[float]:
    """OpenGL view matrix (column-major, 16 floats) of a camera at ``pose`` (world X, Y, yaw) and
    height H in the scene world (above ``terrain`` where given)."""
    M = _world_to_level_matrix(camera.cam_height_m, pose, terrain)
    C = np.eye(4)
    C[:3, :3] = camera.R
    gl = np.diag([1.0, -1.0, -1.0, 1.0])  # camera frame (y down, z forward) -> OpenGL eye frame
    return (gl @ C @ M).T.ravel().tolist()


def projection_matrix(K: np.ndarray, width: int, height: int, x0: int = 0, y0: int = 0) -> list[float]:
    """OpenGL projection (column-major) for a pinhole K, rendering the window starting at pixel (x0, y0).

    Pixel coordinates put pixel centres on integers, hence the half-pixel terms; the image's v axis
    points down while OpenGL's y points up.
    """
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2] - x0, K[1, 2] - y0
    P = np.zeros((4, 4))
    P[0, 0] = 2 * fx / width
    P[0, 2] = 1 - 2 * (cx + 0.5) / width
    P[1, 1] = 2 * fy / height
    P[1, 2] = 2 * (cy + 0.5) / height - 1
    P[2, 2] = -(FAR_M + NEAR_M) / (FAR_M - NEAR_M)
    P[2, 3] = -2 * FAR_M * NEAR_M / (FAR_M - NEAR_M)
    P[3, 2] = -1.0
    return P.T.ravel().tolist()


def _prism_mesh(profile, width):
    prof = np.asarray(profile, dtype=np.float64)
    verts, normals, idx = [], [], []

    def tri(a, b, c, n):
        k = len(verts)
        verts.extend([a, b, c])
        normals.extend([n, n, n])
        idx.extend([k, k + 1, k + 2])

    w = width / 2
    # profile is counter-clockwise in the (x, z) plane
    for i in range(1, len(prof) - 1):
        a, b, c = prof[0], prof[i], prof[i + 1]
        tri([a[0], -w, a[1]], [c[0], -w, c[1]], [b[0], -w, b[1]], [0, -1, 0])
        tri([a[0], w, a[1]], [b[0], w, b[1]], [c[0], w, c[1]], [0, 1, 0])
    for i in range(len(prof)):
        a, b = prof[i], prof[(i + 1) % len(prof)]
        e = b - a
        n = [e[1], 0.0, -e[0]]
        nn = math.hypot(n[0], n[2]) or 1.0
        n = [n[0] / nn, 0.0, n[2] / nn]
        p0, p1, p2, p3 = [a[0], -w, a[1]], [b[0], -w, b[1]], [b[0], w, b[1]], [a[0], w, a[1]]
        tri(p0, p1, p2, n)
        tri(p0, p2, p3, n)
    return verts, idx, normals


def _surface_mesh(vertices, triangles):
    """Vertices, indices and per-vertex normals (area-weighted face normals) of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    normals = np.zeros_like(v)
    for i in range(3):
        np.add.at(normals, t[:, i], face)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return v.tolist(), t.ravel().tolist(), normals.tolist()


def _visual_shape(client: int, part: Part) -> int:
    """A pybullet visual shape carrying the part's own pose in its body's frame."""
    kw = dict(rgbaColor=list(part.rgba), visualFramePosition=list(part.pos),
              visualFrameOrientation=pb.getQuaternionFromEuler(part.euler), physicsClientId=client)
    if part.kind == "box":
        return pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(part.size), **kw)
    if part.kind == "cylinder":
        return pb.createVisualShape(pb.GEOM_CYLINDER, radius=part.size[0], length=part.size[1], **kw)
    if part.kind == "sphere":
        return pb.createVisualShape(pb.GEOM_SPHERE, radius=part.size[0], **kw)
    if part.kind == "prism" or part.kind == "mesh":
        v, i, n = (_prism_mesh(part.profile, part.size[0]) if part.kind == "prism"
                   else _surface_mesh(*part.profile))
        return pb.createVisualShape(pb.GEOM_MESH, vertices=v, indices=i, normals=n, **kw)
    raise ValueError(f"unknown part kind {part.kind!r}")


def spawn(client: int, parts: list[Part], xy=(0.0, 0.0), yaw: float = 0.0, z: float = 0.0,
          tilt=None) -> int:
    """One multibody at ``(x, y, z)`` with heading ``yaw`` from parts given in its own frame;
    ``tilt``, a rotation matrix, then turns it (a road user on a slope).

    Each shape carries its part's pose, so the fixed links all sit at the body's origin.
    """
    shapes = [_visual_shape(client, p) for p in parts]
    n = len(parts) - 1
    euler = (0.0, 0.0, yaw) if tilt is None else euler_from_matrix(tilt @ euler_matrix((0.0, 0.0, yaw)))
    return pb.createMultiBody(
        baseMass=0, baseVisualShapeIndex=shapes[0], basePosition=[xy[0], xy[1], z],
        baseOrientation=pb.getQuaternionFromEuler(euler),
        linkMasses=[0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=shapes[1:],
        linkPositions=[[0, 0, 0]] * n, linkOrientations=[[0, 0, 0, 1]] * n,
        linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=[0] * n, linkJointTypes=[pb.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
        physicsClientId=client)


@dataclass
class Frame:
    image: np.ndarray  # (H, W, 3) uint8
    segmentation: np.ndarray  # (H, W) int: body id of each pixel, -1 for sky
    objects: list[Object3D]
    body_ids: list[int]  # main-client body id of each labelled object, same order


class Renderer:
    """Renders one scene at a time; reuse it across scenes (each :meth:`load` starts clean)."""

    def __init__(self, width: int, height: int, *, shadows: bool = True):
        self.width, self.height, self.shadows = width, height, shadows
        self.main = pb.connect(pb.DIRECT)
        self.solo = pb.connect(pb.DIRECT)
        self.scene: Scene | None = None
        self.pose = ORIGIN_POSE

    def close(self):
        for c in (self.main, self.solo):
            try:
                pb.disconnect(c)
            except pb.error:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def load(self, scene: Scene) -> None:
        for c in (self.main, self.solo):
            pb.resetSimulation(physicsClientId=c)
        for parts in scene.scenery:
            spawn(self.main, parts)
        self.ground = [self._ground_pose(scene, o) for o in scene.objects]  # each road user's (z, tilt)
        self.main_ids = [spawn(self.main, o.parts, o.xy, o.yaw, z, tilt)
                         for o, (z, tilt) in zip(scene.objects, self.ground)]
        self.solo_ids = [spawn(self.solo, o.parts, o.xy, o.yaw, PARKED_Z + z, tilt)
                         for o, (z, tilt) in zip(scene.objects, self.ground)]
        self.solo_parked = [pb.getBasePositionAndOrientation(b, physicsClientId=self.solo)
                            for b in self.solo_ids]
        self.scene = scene

    @staticmethod
    def _ground_pose(scene: Scene, obj):
        """Elevation and tilt (None on flat ground) of a road user's ground point."""
        if scene.terrain is None:
            return 0.0, None
        return float(scene.terrain.z(obj.xy[1])), scene.terrain.tilt(obj.xy[1])

    def _get(self, client, width, height, camera, x0=0, y0=0, shadow=False):
        scene = self.scene
        _, _, rgba, _, seg = pb.getCameraImage(
            width, height, viewMatrix=view_matrix(camera, self.pose, scene.terrain),
            projectionMatrix=projection_matrix(camera.K, width, height, x0, y0),
            renderer=pb.ER_TINY_RENDERER, shadow=int(shadow), lightDirection=list(scene.light_dir),
            lightColor=list(scene.light_color), lightAmbientCoeff=scene.ambient,
            lightDiffuseCoeff=scene.diffuse, lightSpecularCoeff=0.05, physicsClientId=client)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        seg = np.asarray(seg, dtype=np.int64).reshape(height, width)
        return rgba[..., :3].copy(), seg

    def _solo_count(self, i: int, camera: Camera, box) -> int:
        """Pixels object ``i`` covers with nothing in front of it, inside the integer crop ``box``."""
        x0, y0, x1, y1 = box
        body, (pos, quat) = self.solo_ids[i], self.solo_parked[i]
        shown = (pos[0], pos[1], pos[2] - PARKED_Z)
        pb.resetBasePositionAndOrientation(body, shown, quat, physicsClientId=self.solo)
        try:
            _, seg = self._get(self.solo, x1 - x0 + 1, y1 - y0 + 1, camera, x0, y0)
        finally:
            pb.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=self.solo)
        return int((seg == body).sum())

    def render(self, camera: Camera, pose=ORIGIN_POSE) -> Frame:
        """Image, segmentation and KITTI labels of the loaded scene seen by ``camera`` placed at
        ``pose`` (world X, Y and yaw; one of the scene's ``ego_poses``)."""
        scene = self.scene
        if scene is None:
            raise RuntimeError("Renderer.render called before load")
        self.pose = tuple(float(v) for v in pose)
        rgb, seg = self._get(self.main, self.width, self.height, camera, shadow=self.shadows)
        sky = seg < 0
        if sky.any():
            t = np.linspace(0.0, 1.0, self.height)[:, None, None]
            grad = (np.asarray(scene.sky_top) * (1 - t) + np.asarray(scene.sky_bottom) * t).astype(np.uint8)
            rgb = np.where(sky[..., None], np.broadcast_to(grad, rgb.shape), rgb)
        objects, ids = [], []
        counts = np.bincount(seg[seg >= 0].ravel(), minlength=max(self.main_ids, default=0) + 1)
        for i, obj in enumerate(scene.objects):
            lab = self._label(i, obj, camera, counts[self.main_ids[i]])
            if lab is not None:
                objects.append(lab)
                ids.append(self.main_ids[i])
        return Frame(image=np.ascontiguousarray(rgb), segmentation=seg, objects=objects, body_ids=ids)

    def _placed(self, i, obj, camera: Camera):
        """Road user ``i``'s bottom centre in the level frame, its heading ry and its box corners
        ``(1, 8, 3)`` in the camera frame."""
        h, w, l = obj.dims_hwl
        z, tilt = self.ground[i]
        if tilt is None:
            loc = world_to_level(np.array([obj.xy[0], obj.xy[1], z]), camera.cam_height_m, self.pose)
            ry = float(wrap_angle(-(obj.yaw - self.pose[2])))
            return loc, ry, box3d_corners(loc[None], np.array([[h, w, l]]), np.array([ry])) @ camera.R.T
        M = _world_to_level_matrix(camera.cam_height_m, self.pose, self.scene.terrain)
        axes = M[:3, :3] @ tilt @ euler_matrix((0.0, 0.0, obj.yaw))  # the body's axes in the level frame
        loc = M[:3, :3] @ [obj.xy[0], obj.xy[1], z] + M[:3, 3]
        # the heading alone is labelled (as in KITTI); the 2D box is that of the box as it stands, tilted
        ry = float(wrap_angle(math.atan2(-axes[2, 0], axes[0, 0])))
        local = np.array([[sx * l / 2, sy * w / 2, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0.0, h)])
        return loc, ry, (local @ axes.T + loc)[None] @ camera.R.T

    def _label(self, i, obj, camera: Camera, visible_px: int) -> Object3D | None:
        dims = np.array(obj.dims_hwl)
        loc_level, ry, corners_cam = self._placed(i, obj, camera)
        loc_cam = camera.R @ loc_level
        if loc_cam[2] < MIN_DEPTH_M:
            return None
        full, ok = box2d_of_corners(corners_cam, camera.K, near_m=NEAR_M)
        if not ok[0]:
            return None
        clipped, _ = box2d_of_corners(corners_cam, camera.K, image_size_wh=(self.width, self.height), near_m=NEAR_M)
        fx1, fy1, fx2, fy2 = full[0]
        cx1, cy1, cx2, cy2 = clipped[0]
        area_full = max(fx2 - fx1, 0) * max(fy2 - fy1, 0)
        area_in = max(cx2 - cx1, 0) * max(cy2 - cy1, 0)
        if area_full <= 0 or area_in <= 0:
            return None
        truncation = float(np.clip(1 - area_in / area_full, 0.0, 1.0))
        if visible_px == 0:
            return None
        crop = (int(math.floor(cx1)), int(math.floor(cy1)), int(math.ceil(cx2)), int(math.ceil(cy2)))
        alone = self._solo_count(i, camera, crop)
        if alone == 0:
            return None
        level = occlusion_level(min(1.0, visible_px / alone))
        if level is None:
            return None
        return Object3D(cls=obj.cls, truncated=truncation, occluded=level,
                        alpha=float(alpha_from_rotation_y(ry, loc_cam[0], loc_cam[2])),
                        box2d=clipped[0], dims_hwl=dims, location=loc_cam, rotation_y=ry)
