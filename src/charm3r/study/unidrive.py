"""UniDrive and UniDrive++ (SPEC section 5): a test-time warp of the target-height image to the
source height before a detector trained at the source height, and the detections mapped back.

UniDrive fixes the assumed distance at D = 50 m; UniDrive++ picks D by a grid search on a
calibration split that shares no frame with the test set (:func:`tune_distance`).
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from ..data import Sample
from ..geometry import Camera, unidrive_source_row

UNIDRIVE_DISTANCE_M = 50.0
DISTANCE_GRID_M = (2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 35.0, 50.0)


class UniDriveWarp:
    """Warp samples taken at any height to ``src_height_m``, and map detections back."""

    def __init__(self, src_height_m: float, distance_m: float = UNIDRIVE_DISTANCE_M):
        if not distance_m > 0:
            raise ValueError(f"UniDrive distance must be > 0, got {distance_m}")
        self.src_height_m, self.distance_m = src_height_m, distance_m

    def _rows(self, sample: Sample, v):
        K = sample.camera.K
        return unidrive_source_row(v, K[1, 1], K[1, 2], self.src_height_m, sample.cam_height_m, self.distance_m)

    def warp(self, sample: Sample) -> Sample:
        """The virtual source-height image: nearest-pixel resampling, black where the target has no row."""
        image = sample.image
        h = image.shape[0]
        rows = np.rint(self._rows(sample, np.arange(h, dtype=np.float64))).astype(np.int64)
        valid = (rows >= 0) & (rows < h)
        out = np.zeros_like(image)
        out[valid] = image[rows[valid]]
        cam = sample.camera
        virtual = Camera(K=cam.K, cam_height_m=self.src_height_m, R=cam.R)
        warped = replace(sample, camera=virtual)
        warped.__dict__["image"] = out  # the cached image of the virtual view
        return warped

    def unwarp(self, sample: Sample, objects: list) -> list:
        """Detections of the virtual view back in the target camera: y grows by dH, rows mapped."""
        dh = sample.cam_height_m - self.src_height_m
        h = sample.image.shape[0]
        out = []
        for o in objects:
            o = copy.deepcopy(o)
            o.location = o.location + np.array([0.0, dh, 0.0])
            y1, y2 = self._rows(sample, np.array([o.box2d[1], o.box2d[3]]))
            o.box2d = np.array([o.box2d[0], np.clip(y1, 0, h - 1), o.box2d[2], np.clip(y2, 0, h - 1)])
            out.append(o)
        return out
