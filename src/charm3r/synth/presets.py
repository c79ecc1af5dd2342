"""Camera presets of the rendered dataset."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import BASE_HEIGHT_M


@dataclass(frozen=True)
class RenderPreset:
    """Image size and intrinsics of a rendered dataset; ``base_height_m`` is the dH = 0 camera height."""

    name: str
    width: int
    height: int
    focal_px: float
    cx: float
    cy: float
    base_height_m: float = BASE_HEIGHT_M

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.focal_px, 0.0, self.cx], [0.0, self.focal_px, self.cy], [0.0, 0.0, 1.0]])


PRESETS = {
    # the authors' CARLA geometry (nuScenes CAM_FRONT: 64.56 deg horizontal field of view)
    "carla": RenderPreset("carla", 512, 512, 405.24, 256.0, 256.0),
    # laptop-sized: same field of view, a wide short strip with the horizon in the upper part
    "cpu": RenderPreset("cpu", 448, 192, 353.9, 224.0, 80.0),
}
