"""Image augmentation that keeps the camera exact: flip, random scale and shift, resize.

Every warp is an affine map of pixel coordinates; the sample's intrinsics are updated in the same
step (``K' = A K``), so the ground depth of any pixel of the warped image stays exact when computed
with the new K (SPEC section 3). A horizontal flip mirrors the 3D scene (x -> -x,
ry -> pi - ry) and the principal point (cx -> W - 1 - cx), so focal lengths stay positive.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from ..geometry import alpha_from_rotation_y, wrap_angle
from .kitti import Object3D


@dataclass(frozen=True)
class AugmentConfig:
    """Paper recipe: flip p = 0.5; crop/scale p = 0.5, scale 1 +- 0.4 in [0.6, 1.4], shift +- 0.1
    of the image size clipped at +- 0.2."""

    flip_prob: float = 0.5
    crop_prob: float = 0.5
    scale_range: float = 0.4
    shift_range: float = 0.1


def flip_sample(image: np.ndarray, K: np.ndarray, objects: list[Object3D]):
    """Mirror an image, its intrinsics and its 3D labels left-right."""
    W = image.shape[1]
    K2 = K.copy()
    K2[0, 2] = W - 1 - K[0, 2]
    out = []
    for o in objects:
        o = copy.deepcopy(o)
        x1, y1, x2, y2 = o.box2d
        o.box2d = np.array([W - 1 - x2, y1, W - 1 - x1, y2])
        o.location[0] = -o.location[0]
        o.rotation_y = float(wrap_angle(math.pi - o.rotation_y))
        o.alpha = float(alpha_from_rotation_y(o.rotation_y, o.location[0], o.location[2]))
        out.append(o)
    return np.ascontiguousarray(image[:, ::-1]), K2, out


def scale_shift_affine(in_wh, out_wh, scale: float = 1.0, shift_frac=(0.0, 0.0)) -> np.ndarray:
    """2x3 map taking input pixels to output pixels, with square pixels kept square: the image
    fitted inside ``out_wh`` (one scale for both axes, the rest padded), zoomed by ``scale`` about its
    centre shifted by ``shift_frac`` of the input size. An image of ``out_wh``'s aspect ratio fills
    the output at ``scale = 1``."""
    W, H = in_wh
    ow, oh = out_wh
    fit = min(ow / W, oh / H)
    crop_w, crop_h = ow / (fit * scale), oh / (fit * scale)
    cx = (W - 1) / 2 + shift_frac[0] * W
    cy = (H - 1) / 2 + shift_frac[1] * H
    sx, sy = ow / crop_w, oh / crop_h
    return np.array([[sx, 0.0, (ow - 1) / 2 - sx * cx], [0.0, sy, (oh - 1) / 2 - sy * cy]])


def warp_sample(image: np.ndarray, K: np.ndarray, objects: list[Object3D], A: np.ndarray, out_wh):
    """Warp an image by the affine ``A`` (bilinear), update K and the 2D boxes (clipped)."""
    from PIL import Image

    ow, oh = out_wh
    A3 = np.vstack([A, [0.0, 0.0, 1.0]])
    inv = np.linalg.inv(A3)
    # PIL maps output pixel centres to input ones with half-pixel offsets; our pixel centres are integers
    pil = Image.fromarray(image).transform(
        (ow, oh), Image.Transform.AFFINE,
        data=tuple((inv @ np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]]))[:2].ravel()
                   + np.array([0, 0, 0.5, 0, 0, 0.5])),
        resample=Image.Resampling.BILINEAR)
    K2 = A3 @ K
    out = []
    for o in objects:
        o = copy.deepcopy(o)
        x1, y1, x2, y2 = o.box2d
        pts = np.array([[x1, y1, 1.0], [x2, y2, 1.0]]) @ A.T
        o.box2d = np.array([np.clip(pts[:, 0].min(), 0, ow - 1), np.clip(pts[:, 1].min(), 0, oh - 1),
                            np.clip(pts[:, 0].max(), 0, ow - 1), np.clip(pts[:, 1].max(), 0, oh - 1)])
        out.append(o)
    return np.asarray(pil), K2, out


def random_augment(rng: np.random.Generator, image, K, objects, cfg: AugmentConfig, out_wh):
    """Flip and crop/scale as the paper's recipe, always resizing to ``out_wh``."""
    if rng.random() < cfg.flip_prob:
        image, K, objects = flip_sample(image, K, objects)
    scale, shift = 1.0, (0.0, 0.0)
    if rng.random() < cfg.crop_prob:
        scale = float(np.clip(1 + rng.normal() * cfg.scale_range, 0.6, 1.4))
        shift = tuple(float(np.clip(rng.normal() * cfg.shift_range, -0.2, 0.2)) for _ in range(2))
    A = scale_shift_affine((image.shape[1], image.shape[0]), out_wh, scale, shift)
    return warp_sample(image, K, objects, A, out_wh)
