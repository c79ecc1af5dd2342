"""Random town-like street scenes: roads (straight or curved, with intersections), lanes and markings,
sidewalks, kerbs, buildings, trees, poles, parked rows and moving traffic.

Two styles, like the authors' two CARLA towns: ``train`` and ``val`` differ in palettes, building
shapes, tree types, road widths and layout statistics. A scene is a pure function of its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .objects import make_car, make_cyclist, make_pedestrian
from .parts import Part, Scene, SceneObject, footprints_overlap
from .terrain import DEFAULT_WAVELENGTH_M, drape, draw_terrain


@dataclass(frozen=True)
class Style:
    name: str
    lane_width: tuple
    lanes_per_side: tuple  # choices
    sidewalk: tuple
    asphalt: tuple
    sidewalk_rgb: tuple
    ground_rgb: tuple
    building_palette: tuple
    building_height: tuple
    car_palette: tuple
    clothes_palette: tuple
    tree_kind: str  # "round" or "cone"
    curve_prob: float
    intersection_prob: float


_CAR_COLOURS = ((0.85, 0.85, 0.85), (0.1, 0.1, 0.1), (0.55, 0.55, 0.58), (0.7, 0.1, 0.1), (0.1, 0.2, 0.55),
                (0.9, 0.9, 0.92), (0.2, 0.4, 0.25), (0.85, 0.6, 0.1), (0.35, 0.2, 0.1), (0.4, 0.6, 0.8))

STYLES = {
    "train": Style("train", lane_width=(3.2, 3.8), lanes_per_side=(1, 1, 2), sidewalk=(2.5, 4.0),
                   asphalt=(0.28, 0.28, 0.3), sidewalk_rgb=(0.62, 0.6, 0.57), ground_rgb=(0.35, 0.45, 0.25),
                   building_palette=((0.7, 0.55, 0.45), (0.75, 0.72, 0.65), (0.55, 0.35, 0.3), (0.8, 0.78, 0.7)),
                   building_height=(6.0, 18.0), car_palette=_CAR_COLOURS,
                   clothes_palette=((0.2, 0.3, 0.6), (0.6, 0.1, 0.1), (0.9, 0.9, 0.9), (0.2, 0.5, 0.3), (0.1, 0.1, 0.1)),
                   tree_kind="round", curve_prob=0.4, intersection_prob=0.5),
    "val": Style("val", lane_width=(3.0, 3.6), lanes_per_side=(1, 2), sidewalk=(2.0, 3.5),
                 asphalt=(0.22, 0.23, 0.25), sidewalk_rgb=(0.55, 0.55, 0.6), ground_rgb=(0.42, 0.4, 0.3),
                 building_palette=((0.6, 0.65, 0.7), (0.5, 0.5, 0.55), (0.85, 0.82, 0.75), (0.45, 0.5, 0.45)),
                 building_height=(8.0, 30.0), car_palette=_CAR_COLOURS[::-1],
                 clothes_palette=((0.7, 0.6, 0.2), (0.3, 0.2, 0.5), (0.1, 0.1, 0.1), (0.8, 0.4, 0.5), (0.4, 0.4, 0.4)),
                 tree_kind="cone", curve_prob=0.5, intersection_prob=0.4),
}

EGO_CLEARANCE = np.array([[2.0, 2.5], [2.0, -5.0], [-2.0, -5.0], [-2.0, 2.5]])  # BEV box around the camera


class _Road:
    """A centreline of constant curvature through (x0, 0) heading +Y."""

    def __init__(self, x0: float, curvature: float):
        self.x0, self.k = x0, curvature

    def point(self, s: float, offset: float = 0.0):
        """World (X, Y) at arc length ``s``, ``offset`` metres to the right, and the heading angle."""
        heading = math.pi / 2 - self.k * s  # positive curvature bends right
        if abs(self.k) < 1e-9:
            x, y = self.x0, s
        else:
            x = self.x0 + (1 - math.cos(self.k * s)) / self.k
            y = math.sin(self.k * s) / self.k
        # right-hand normal of a heading (cos h, sin h) is (sin h, -cos h)
        return x + offset * math.sin(heading), y - offset * math.cos(heading), heading


def _slab(cx, cy, heading, length, width, top, rgba, thickness=0.02):
    return Part("box", (length / 2, width / 2, thickness / 2), pos=(cx, cy, top - thickness / 2),
                euler=(0.0, 0.0, heading), rgba=rgba + (1.0,))


def _vary(rng, rgb, a=0.06):
    return tuple(float(np.clip(c + rng.uniform(-a, a), 0, 1)) for c in rgb)


class SceneBuilder:
    """Draws one scene from a style and a random generator."""

    def __init__(self, style: Style, rng: np.random.Generator, *, max_range_m: float = 75.0,
                 frames: int = 1, frame_step_m: float = 3.0):
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        self.style, self.rng = style, rng
        self.frames, self.step = frames, frame_step_m
        self.travel = (frames - 1) * frame_step_m
        # the last frame sees as far ahead as the first
        self.range = max_range_m + self.travel
        self.objects: list[SceneObject] = []
        self.occupied: list[np.ndarray] = [EGO_CLEARANCE]
        self.scenery: list[list[Part]] = []

    # -- placement -------------------------------------------------------------------------------
    def _place(self, obj: SceneObject, x: float, y: float, yaw: float, margin: float = 0.15,
               labelled: bool = True) -> bool:
        obj.xy, obj.yaw = (x, y), yaw
        fp = obj.footprint(margin)
        if any(footprints_overlap(fp, o) for o in self.occupied):
            return False
        self.occupied.append(fp)
        if labelled:
            self.objects.append(obj)
        return True

    def build(self) -> Scene:
        st, rng = self.style, self.rng
        lane_w = rng.uniform(*st.lane_width)
        n_lanes = int(rng.choice(st.lanes_per_side))
        sidewalk = rng.uniform(*st.sidewalk)
        parking = rng.random() < 0.7
        park_w = 2.4 if parking else 0.0
        half_road = n_lanes * lane_w + park_w
        ego_lane = int(rng.integers(n_lanes))
        x0 = -(ego_lane + 0.5) * lane_w  # centreline is left of the camera (right-hand traffic)
        k = rng.uniform(-1 / 70, 1 / 70) if rng.random() < st.curve_prob else 0.0
        road = _Road(x0, k)
        ego_poses = self._ego_path(road, -x0)
        s_max = self.range + 15
        self._ground()
        self._road_surface(road, half_road, sidewalk, n_lanes, lane_w, s_max)
        crossing = None
        if rng.random() < st.intersection_prob:
            crossing = rng.uniform(20, 55)
            self._crossing(road, crossing, half_road, sidewalk)
        self._roadside(road, half_road, sidewalk, s_max, crossing)
        self._traffic(road, n_lanes, lane_w, half_road, park_w, sidewalk, crossing)
        sun_az, sun_el = rng.uniform(0, 2 * math.pi), rng.uniform(0.35, 1.25)
        light = (math.cos(sun_az) * math.cos(sun_el), math.sin(sun_az) * math.cos(sun_el), math.sin(sun_el))
        warm = rng.uniform(0.85, 1.0)
        return Scene(objects=self.objects, scenery=self.scenery, light_dir=light, ego_poses=ego_poses,
                     light_color=(1.0, warm, warm * rng.uniform(0.85, 1.0)),
                     ambient=float(rng.uniform(0.45, 0.7)), diffuse=float(rng.uniform(0.3, 0.55)),
                     sky_top=tuple(int(c) for c in rng.integers([90, 130, 190], [140, 175, 235])),
                     sky_bottom=tuple(int(c) for c in rng.integers([185, 200, 215], [225, 230, 245])))

    def _ego_path(self, road, offset: float) -> tuple:
        """Camera poses every ``frame_step_m`` along the ego lane (``offset`` right of the centreline),
        each with the clearance box that keeps road users off the camera."""
        poses = []
        for f in range(self.frames):
            x, y, heading = road.point(f * self.step, offset)
            yaw = heading - math.pi / 2
            poses.append((0.0, 0.0, 0.0) if f == 0 else (float(x), float(y), float(yaw)))
            if f:
                c, s = math.cos(yaw), math.sin(yaw)
                rot = np.array([[c, -s], [s, c]])  # local (x right, y forward) -> world
                self.occupied.append(EGO_CLEARANCE @ rot.T + [x, y])
        return tuple(poses)

    # -- static world -----------------------------------------------------------------------------
    def _ground(self):
        g = _vary(self.rng, self.style.ground_rgb)
        self.scenery.append([_slab(0.0, 60.0, 0.0, 400.0, 400.0, 0.0, g, thickness=0.2)])

    def _road_surface(self, road, half_road, sidewalk, n_lanes, lane_w, s_max):
        st, rng = self.style, self.rng
        asphalt, walk = _vary(rng, st.asphalt, 0.03), _vary(rng, st.sidewalk_rgb, 0.04)
        # straight roads need one slab; curved ones are built of short chords
        seg = (s_max + 10.0) if road.k == 0 else 6.0
        surface, marks = [], []
        for s in np.arange(-10.0, s_max, seg):
            x, y, h = road.point(s + seg / 2)
            surface.append(_slab(x, y, h, seg + 0.3, 2 * half_road, 0.004, asphalt))
            for side in (-1, 1):
                xs, ys, _ = road.point(s + seg / 2, side * (half_road + sidewalk / 2))
                surface.append(_slab(xs, ys, h, seg + 0.3, sidewalk, 0.006, walk))
        for s in np.arange(-10.0, s_max, 6.0):  # dashed centre line and lane dividers
            for j in range(-n_lanes + 1, n_lanes):
                xm, ym, h = road.point(s + 1.5, j * lane_w)
                colour = (0.85, 0.75, 0.2) if j == 0 else (0.9, 0.9, 0.9)
                marks.append(_slab(xm, ym, h, 3.0, 0.15, 0.008, colour))
        self.scenery.extend([surface[i:i + 60] for i in range(0, len(surface), 60)])
        if marks:
            self.scenery.extend([marks[i:i + 60] for i in range(0, len(marks), 60)])
        # kerbs: low clutter along the road edge (not walked on)
        kerb = []
        for s in np.arange(-10.0, s_max, seg):
            x, y, h = road.point(s + seg / 2)
            for side in (-1, 1):
                xk, yk, _ = road.point(s + seg / 2, side * (half_road + 0.08))
                kerb.append(_slab(xk, yk, h, seg, 0.16, 0.12, (0.7, 0.7, 0.68), thickness=0.12))
        self.scenery.extend([kerb[i:i + 60] for i in range(0, len(kerb), 60)])

    def _crossing(self, road, s_c, half_road, sidewalk):
        x, y, h = road.point(s_c)
        hc = h - math.pi / 2
        asphalt = _vary(self.rng, self.style.asphalt, 0.03)
        width = 2 * half_road
        parts = [_slab(x, y, hc, 200.0, width, 0.005, asphalt)]
        for j in range(8):  # zebra crossing before the junction
            xz, yz, _ = road.point(s_c - half_road - 2.5, -half_road + 0.6 + j * width / 8)
            parts.append(_slab(xz, yz, h, 3.0, 0.5, 0.009, (0.92, 0.92, 0.92)))
        self.scenery.append(parts)
        self.crossing_frame = (x, y, hc, width)

    def _near_crossing(self, s, crossing, half_road, pad=4.0):
        return crossing is not None and abs(s - crossing) < half_road + pad

    def _roadside(self, road, half_road, sidewalk, s_max, crossing):
        st, rng = self.style, self.rng
        for side in (-1, 1):
            s = -10.0 + rng.uniform(0, 5)
            while s < s_max:
                length = rng.uniform(8, 22)
                if not self._near_crossing(s + length / 2, crossing, half_road, pad=length / 2 + 3):
                    depth, height = rng.uniform(8, 16), rng.uniform(*st.building_height)
                    setback = half_road + sidewalk + rng.uniform(0.5, 4.0)
                    x, y, h = road.point(s + length / 2, side * (setback + depth / 2))
                    colour = _vary(rng, st.building_palette[rng.integers(len(st.building_palette))])
                    parts = [Part("box", (length / 2, depth / 2, height / 2), pos=(x, y, height / 2),
                                  euler=(0, 0, h), rgba=colour + (1.0,))]
                    # rows of windows on the street face
                    win = _vary(rng, (0.2, 0.25, 0.32), 0.05) + (1.0,)
                    floors = int(height // 3.2)
                    for f in range(1, floors):
                        xw, yw, _ = road.point(s + length / 2, side * (setback - 0.03))
                        parts.append(Part("box", (length / 2 - 0.8, 0.05, 0.6), pos=(xw, yw, f * 3.2 + 0.2),
                                          euler=(0, 0, h), rgba=win))
                    self.scenery.append(parts)
                s += length + rng.uniform(0.0, 6.0)
            # trees and poles on the sidewalk's outer half
            s = rng.uniform(0, 8)
            while s < s_max:
                if not self._near_crossing(s, crossing, half_road):
                    off = side * (half_road + sidewalk * rng.uniform(0.55, 0.85))
                    x, y, _ = road.point(s, off)
                    parts = self._tree(x, y) if rng.random() < 0.6 else self._pole(x, y)
                    fp = np.array([[x + 0.4, y + 0.4], [x + 0.4, y - 0.4], [x - 0.4, y - 0.4], [x - 0.4, y + 0.4]])
                    self.occupied.append(fp)
                    self.scenery.append(parts)
                s += rng.uniform(7, 18)

    def _tree(self, x, y):
        rng = self.rng
        h = rng.uniform(3.0, 7.0)
        trunk = Part("cylinder", (rng.uniform(0.1, 0.2), h * 0.5), pos=(x, y, h * 0.25), rgba=(0.35, 0.25, 0.15, 1))
        green = _vary(rng, (0.2, 0.45, 0.2), 0.08) + (1.0,)
        if self.style.tree_kind == "round":
            r = rng.uniform(1.0, 2.2)
            crown = Part("sphere", (r,), pos=(x, y, h * 0.5 + r * 0.8), rgba=green)
        else:
            r = rng.uniform(0.8, 1.6)
            crown = Part("cylinder", (r, h * 0.6), pos=(x, y, h * 0.5 + h * 0.3), rgba=green)
        return [trunk, crown]

    def _pole(self, x, y):
        h = self.rng.uniform(4.0, 8.0)
        grey = (0.45, 0.45, 0.48, 1.0)
        return [Part("cylinder", (0.08, h), pos=(x, y, h / 2), rgba=grey),
                Part("box", (0.6, 0.1, 0.06), pos=(x, y, h), rgba=grey)]

    # -- road users -------------------------------------------------------------------------------
    def _traffic(self, road, n_lanes, lane_w, half_road, park_w, sidewalk, crossing):
        st, rng = self.style, self.rng
        rmax = self.range
        # moving cars in every lane, both directions
        for _ in range(int(rng.integers(3, 10))):
            lane = int(rng.integers(-n_lanes, n_lanes))  # negative: oncoming side (left)
            s = rng.uniform(3, rmax)
            if self._near_crossing(s, crossing, half_road, pad=1):
                continue
            off = (lane + 0.5) * lane_w + rng.uniform(-0.3, 0.3)
            x, y, h = road.point(s, off)
            yaw = h if lane >= 0 else h + math.pi
            self._place(make_car(rng, st.car_palette), x, y, yaw + rng.uniform(-0.06, 0.06))
        # parked rows along both kerbs: tight gaps so the cars occlude each other
        if park_w > 0:
            for side in (-1, 1):
                s = rng.uniform(2, 12)
                while s < rmax:
                    if rng.random() < 0.75 and not self._near_crossing(s, crossing, half_road):
                        car = make_car(rng, st.car_palette)
                        off = side * (half_road - park_w / 2) + rng.uniform(-0.15, 0.15)
                        x, y, h = road.point(s + car.dims_hwl[2] / 2, off)
                        yaw = h + (math.pi if rng.random() < 0.3 else 0.0) + rng.uniform(-0.08, 0.08)
                        self._place(car, x, y, yaw, margin=0.05)
                        s += car.dims_hwl[2] + rng.uniform(0.4, 1.6)
                    else:
                        s += rng.uniform(4, 10)
        # traffic on the crossing road
        if crossing is not None:
            xc, yc, hc, width = self.crossing_frame
            for _ in range(int(rng.integers(0, 4))):
                t = rng.uniform(-30, 30)
                lat = rng.choice([-1, 1]) * width / 4
                x = xc + t * math.cos(hc) + lat * math.sin(hc)
                y = yc + t * math.sin(hc) - lat * math.cos(hc)
                yaw = hc if lat > 0 else hc + math.pi
                self._place(make_car(rng, st.car_palette), x, y, yaw + rng.uniform(-0.05, 0.05))
        # pedestrians: on the sidewalks, a few crossing
        for _ in range(int(rng.integers(2, 10))):
            s = rng.uniform(3, rmax * 0.8)
            side = rng.choice([-1, 1])
            if rng.random() < 0.15:
                off = rng.uniform(-half_road, half_road)
                yaw_rel = math.pi / 2 * rng.choice([-1, 1])
            else:
                off = side * (half_road + sidewalk * rng.uniform(0.15, 0.5))
                yaw_rel = rng.choice([0.0, math.pi]) + rng.uniform(-0.4, 0.4)
            x, y, h = road.point(s, off)
            self._place(make_pedestrian(rng, st.clothes_palette), x, y, h + yaw_rel, margin=0.1)
        # cyclists near the lane edges
        for _ in range(int(rng.integers(0, 4))):
            s = rng.uniform(4, rmax * 0.8)
            side = rng.choice([-1, 1])
            off = side * (n_lanes * lane_w - 0.8)
            x, y, h = road.point(s, off)
            yaw = h if side > 0 else h + math.pi
            self._place(make_cyclist(rng, st.clothes_palette), x, y, yaw + rng.uniform(-0.1, 0.1), margin=0.2)


def build_scene(style: str, seed_seq: np.random.SeedSequence, *, pitch_jitter_deg: float = 0.0,
                frames: int = 1, frame_step_m: float = 3.0, terrain_m: float = 0.0,
                terrain_wavelength_m=DEFAULT_WAVELENGTH_M) -> Scene:
    """The scene of one seed. ``pitch_jitter_deg`` draws a camera pitch in +-that many degrees;
    ``frames`` camera poses ``frame_step_m`` apart along the ego lane (one: the origin only, the
    scene then identical to what earlier versions built from the seed); ``terrain_m`` > 0 lays it
    on rolling ground of amplitude up to that and a wavelength in ``terrain_wavelength_m``
    (:mod:`charm3r.synth.terrain`). Both are drawn after
    the scene, so its layout is that of the same seed without them."""
    rng = np.random.default_rng(seed_seq)
    scene = SceneBuilder(STYLES[style], rng, frames=frames, frame_step_m=frame_step_m).build()
    if pitch_jitter_deg > 0:
        scene.pitch_rad = math.radians(float(rng.uniform(-pitch_jitter_deg, pitch_jitter_deg)))
    if terrain_m > 0:
        scene.terrain = draw_terrain(rng, terrain_m, terrain_wavelength_m)
        scene.scenery = drape(scene.scenery, scene.terrain)
    return scene
