"""Rolling ground: a scene's ground elevation as a smooth function of world Y, and the scenery
draped on it.

On a flat street with a level camera at one height, an object's image row is an exact depth cue
(``(v_b - c_y) / f_y = H / z``), and a detector trained there learns to read it (README, "What the
misses come from"). A camera pitch does not hide that cue: the network reads the row against the
horizon it sees. A ground that rises and falls ahead of the camera spoils it: an object on a crest
sits higher in the image than one at the same depth on the flat. It spoils it by ``e'' d^2 / 2``,
so mostly far away; a Source trained on it still reads the near cars' rows (README).

The elevation is ``e(Y) = A (sin(2 pi Y / L + phi) - sin(phi))`` (so ``e(0) = 0``). The camera rides
the ground: at each ego pose it sits ``H`` above the ground along the ground's normal and looks along
the road's tangent plane there, so the calib (height and pitch to the ground under the camera)
stays exact and only the ground farther away departs from that plane (by ``e'' d^2 / 2`` at a
distance ``d``). Road users stand on their ground point, tilted with the slope there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .parts import Part, euler_from_matrix, euler_matrix

# the wavelengths (low, high) drawn unless ``--terrain-wavelength`` says otherwise
DEFAULT_WAVELENGTH_M = (120.0, 240.0)
# draped slabs are cut so that each side of a piece spans at most this in world Y (the piece at
# most twice this), which keeps a flat piece within e'' STEP^2 / 2 of the ground: 11 mm at the
# largest amplitude over the default shortest wave (2 m over 120 m), 5.5 mm at 1 m
DRAPE_STEP_M = 2.0
# on shorter waves the step shrinks to keep that bound at FLAT_TOL_M
FLAT_TOL_M = 0.011
# the thin road layers (asphalt 4 mm above the ground, markings 8 mm, ...) are raised this many
# times their offset on rolling ground, so that the layers lie 5 to 25 mm apart, mostly above the
# pieces' flatness error (which peaks on the crests and troughs)
LAYER_LIFT = 5.0
# a building on a slope gets this much wall below its ground point, so that its downhill end does
# not float (at the steepest grade ``terrain_m`` allows, 10.5 %, half of a 22 m building drops 1.2 m)
FOOTING_M = 1.5
# pybullet drew nothing of a 178-part body here; the flat scenery comes in bodies of <= 60 parts
BODY_PARTS = 60
# and no piece is longer than this either way: TinyRenderer's shadow pass scans each triangle's
# bounding box, so 200 strips across the 400 m ground cost 20x the flat ground's render time
PIECE_MAX_M = 20.0
# a slab this wide both ways is the scene's ground: it becomes one mesh of cells GROUND_CELL_M wide
GROUND_MESH_M = 100.0
GROUND_CELL_M = 40.0


@dataclass(frozen=True)
class Terrain:
    """Ground elevation ``e(Y)`` (metres, world Z up) of one scene."""

    amplitude_m: float
    wavelength_m: float
    phase_rad: float

    def _arg(self, y):
        return 2 * math.pi * np.asarray(y, dtype=np.float64) / self.wavelength_m + self.phase_rad

    def z(self, y):
        """Ground elevation at world Y."""
        return self.amplitude_m * (np.sin(self._arg(y)) - math.sin(self.phase_rad))

    def slope(self, y):
        """``de/dY`` at world Y (the grade along +Y)."""
        return self.amplitude_m * 2 * math.pi / self.wavelength_m * np.cos(self._arg(y))

    def curvature(self) -> float:
        """The largest ``|e''|`` (1/m)."""
        return self.amplitude_m * (2 * math.pi / self.wavelength_m) ** 2

    def tilt(self, y) -> np.ndarray:
        """The rotation about world X that turns world up into the ground normal at Y."""
        t = math.atan(float(self.slope(y)))
        c, s = math.cos(t), math.sin(t)
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def draw_terrain(rng: np.random.Generator, amplitude_m: float, wavelength_m=DEFAULT_WAVELENGTH_M) -> Terrain:
    """A random rolling ground of amplitude up to ``amplitude_m`` and a wavelength drawn in
    ``wavelength_m`` (low, high)."""
    return Terrain(amplitude_m=float(rng.uniform(0.0, amplitude_m)), wavelength_m=float(rng.uniform(*wavelength_m)),
                   phase_rad=float(rng.uniform(0.0, 2 * math.pi)))


def _is_slab(p: Part) -> bool:
    """A thin box lying on the ground: the ground, road surfaces, markings, kerbs."""
    return p.kind == "box" and p.size[2] <= 0.1 and p.pos[2] <= 0.2


def _drape_slab(p: Part, terrain: Terrain, step: float) -> list[Part]:
    hx, hy, hz = p.size
    yaw = p.euler[2]
    c, s = math.cos(yaw), math.sin(yaw)
    na = max(1, math.ceil(2 * hx * abs(s) / step), math.ceil(2 * hx / PIECE_MAX_M))
    nb = max(1, math.ceil(2 * hy * abs(c) / step), math.ceil(2 * hy / PIECE_MAX_M))
    top = p.pos[2] + hz
    lift = top * LAYER_LIFT if 0 < top < 0.05 else top
    pieces = []
    for i in range(na):
        a = -hx + (i + 0.5) * 2 * hx / na
        for j in range(nb):
            b = -hy + (j + 0.5) * 2 * hy / nb
            x, y = p.pos[0] + a * c - b * s, p.pos[1] + a * s + b * c
            rot = terrain.tilt(y) @ euler_matrix(p.euler)
            # a small overlap hides the cracks between neighbouring pieces of one layer
            size = (hx / na + (0.05 if na > 1 else 0.0), hy / nb + (0.05 if nb > 1 else 0.0), hz)
            # the top face's centre on the ground at (x, y), raised by the layer's offset
            centre = np.array([x, y, float(terrain.z(y)) + lift]) - rot[:, 2] * hz
            pieces.append(Part("box", size, tuple(centre.tolist()), euler_from_matrix(rot), p.rgba))
    return pieces


def _ground_mesh(p: Part, terrain: Terrain, step: float) -> Part:
    """The top face of the scene's ground slab as one mesh on the rolling ground (one shape: a
    thousand box pieces would take pybullet seconds to load)."""
    hx, hy, hz = p.size
    yaw = p.euler[2]
    c, s = math.cos(yaw), math.sin(yaw)
    na = max(1, math.ceil(2 * hx * abs(s) / step), math.ceil(2 * hx / GROUND_CELL_M))
    nb = max(1, math.ceil(2 * hy * abs(c) / step), math.ceil(2 * hy / GROUND_CELL_M))
    a, b = np.meshgrid(np.linspace(-hx, hx, na + 1), np.linspace(-hy, hy, nb + 1), indexing="ij")
    x, y = p.pos[0] + a * c - b * s, p.pos[1] + a * s + b * c
    z = terrain.z(y) + p.pos[2] + hz
    verts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    k = np.arange((na + 1) * (nb + 1)).reshape(na + 1, nb + 1)
    q0, q1, q2, q3 = k[:-1, :-1], k[1:, :-1], k[1:, 1:], k[:-1, 1:]  # counter-clockwise seen from above
    tris = np.concatenate([np.stack([q0, q1, q2], -1).reshape(-1, 3), np.stack([q0, q2, q3], -1).reshape(-1, 3)])
    return Part("mesh", (), rgba=p.rgba,
                profile=(tuple(map(tuple, verts.tolist())), tuple(map(tuple, tris.tolist()))))


def _lifted(p: Part, dz: float) -> Part:
    size, z = p.size, p.pos[2]
    if p.kind == "box" and abs(z - p.size[2]) < 1e-6:  # a box standing on the ground: give it a footing
        size, z = (p.size[0], p.size[1], p.size[2] + FOOTING_M / 2), z - FOOTING_M / 2
    return Part(p.kind, size, (p.pos[0], p.pos[1], z + dz), p.euler, p.rgba, p.profile)


def drape_step(terrain: Terrain) -> float:
    """The piece size for ``terrain``: DRAPE_STEP_M, or less where its curvature would put a
    piece more than FLAT_TOL_M off the ground."""
    curv = terrain.curvature()
    return DRAPE_STEP_M if curv <= 0 else min(DRAPE_STEP_M, math.sqrt(2 * FLAT_TOL_M / curv))


def drape(scenery: list[list[Part]], terrain: Terrain, step: float | None = None) -> list[list[Part]]:
    """The scenery on rolling ground: slabs cut into pieces that follow it (``step``: their size,
    default :func:`drape_step`); every other part of a body (a building and its windows, a tree, a
    pole) raised by the elevation at the body's first such part, so that the body stays whole."""
    step = drape_step(terrain) if step is None else step
    out = []
    for body in scenery:
        anchor = next((p for p in body if not _is_slab(p)), None)
        dz = float(terrain.z(anchor.pos[1])) if anchor is not None else 0.0
        parts = []
        for p in body:
            if not _is_slab(p):
                parts.append(_lifted(p, dz))
            elif min(p.size[:2]) > GROUND_MESH_M / 2:
                parts.append(_ground_mesh(p, terrain, step))
            else:
                parts.extend(_drape_slab(p, terrain, step))
        out.extend(parts[i:i + BODY_PARTS] for i in range(0, len(parts), BODY_PARTS))
    return out
