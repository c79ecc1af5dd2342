"""Running a trained detector on frames: batches of samples in, KITTI-format objects out (the
engine's first half; :mod:`.evaluation` is the second).

The image is resized to the model's input size with its intrinsics (``K' = A K``); the detections'
2D boxes are mapped back to the original pixels, and the 3D boxes are in the camera frame, which the
resize does not change.
"""

from __future__ import annotations

import math

from collections.abc import Iterable, Iterator

import numpy as np
import torch

from ..data import Object3D, Sample
from ..data.kitti import shift_objects
from ..geometry import backproject, rotation_y_from_alpha
from ..model import CLASS_NAMES, Detector
from ..train.data import input_focal_px, resize_to_input, to_input_tensor


def detections_to_objects(det: dict, K_input: np.ndarray, A: np.ndarray, image_wh) -> list[Object3D]:
    """One image's :meth:`Detector.detect` output -> objects with 16-field KITTI lines.

    ``K_input`` is the intrinsics of the network input and ``A`` the 2x3 map from the original image
    to it; 2D boxes are returned in original pixels.
    """
    d = {k: v.detach().cpu().double().numpy() for k, v in det.items()}
    n = len(d["score"])
    if n == 0:
        return []
    centre = backproject(d["uv_c"], d["z"], K_input)
    dims = d["dims_hwl"]
    loc = centre + np.stack([np.zeros(n), dims[:, 0] / 2, np.zeros(n)], 1)
    ry = rotation_y_from_alpha(d["alpha"], loc[:, 0], loc[:, 2])
    sx, sy, tx, ty = A[0, 0], A[1, 1], A[0, 2], A[1, 2]
    W, H = image_wh
    box = d["box2d"]
    box = np.stack([(box[:, 0] - tx) / sx, (box[:, 1] - ty) / sy, (box[:, 2] - tx) / sx, (box[:, 3] - ty) / sy], 1)
    box = np.clip(box, 0, [W - 1, H - 1, W - 1, H - 1])
    out = []
    for i in range(n):
        out.append(Object3D(cls=CLASS_NAMES[int(d["cls"][i])], truncated=-1.0, occluded=-1, alpha=float(d["alpha"][i]),
                            box2d=box[i], dims_hwl=dims[i], location=loc[i], rotation_y=float(ry[i]),
                            score=float(d["score"][i])))
    return out


def predict_samples(model: Detector, samples: Iterable[Sample], *, input_wh, device="cpu", batch_size: int = 8,
                    topk: int = 50, score_threshold: float = 0.05, extras: bool = False,
                    ground_pitch: bool | None = None) -> Iterator[tuple[Sample, list[Object3D]] | tuple[Sample, list, dict]]:
    """Yield ``(sample, objects)`` per sample, in order; with ``extras`` also the raw detections
    (with the regressed and ground depths of fused models). ``model`` is a :class:`Detector` or
    anything with its ``eval()`` and ``detect()`` (e.g. the study's offline merge of two models).
    Objects are in the calib's label frame (:attr:`Calibration.offset_m`). ``ground_pitch``: give
    the model each camera's pitch (the pitch-aware ground depth); default the model's
    ``config.ground_pitch``."""
    model.eval()
    if ground_pitch is None:
        ground_pitch = bool(getattr(getattr(model, "config", None), "ground_pitch", False))
    batch: list[Sample] = []

    def run(batch):
        imgs, Ks, As, hs = [], [], [], []
        for s in batch:
            image, K, _, A = resize_to_input(s.image, s.camera.K, [], input_wh)
            imgs.append(to_input_tensor(image))
            Ks.append(torch.from_numpy(np.asarray(K, np.float32)))
            As.append(A)
            hs.append(s.cam_height_m)
        x = torch.stack(imgs).to(device)
        K = torch.stack(Ks).to(device)
        H = torch.tensor(hs, dtype=torch.float32, device=device)
        pitch = {"cam_pitch_rad": torch.tensor([s.camera.pitch_rad for s in batch], dtype=torch.float32,
                                               device=device)} if ground_pitch else {}
        dets = model.detect(x, K, H, topk=topk, score_threshold=score_threshold, **pitch)
        for s, det, Kb, A in zip(batch, dets, Ks, As):
            h, w = s.image.shape[:2]
            # out of the camera's frame into the calib's label frame (KITTI: rectified camera 0)
            objs = shift_objects(detections_to_objects(det, Kb.double().numpy(), A, (w, h)), -s.calib.offset_m)
            yield (s, objs, {k: v.cpu() for k, v in det.items()}) if extras else (s, objs)

    for s in samples:
        batch.append(s)
        if len(batch) == batch_size:
            yield from run(batch)
            batch = []
    if batch:
        yield from run(batch)


FOCAL_TOLERANCE = 0.2


def training_focal_px(ckpt: dict, cfg) -> float | None:
    """The focal length (px) a checkpoint's network trained at: saved with it since the field
    existed; for older checkpoints read from the first training frame of its config's data folder
    when that is here; else None."""
    if "input_focal_px" in ckpt:
        return float(ckpt["input_focal_px"])
    from ..errors import Charm3rError
    from ..train.data import training_frames

    try:
        ds = training_frames(cfg.data.root, cfg.data.train_heights[:1], split=cfg.data.split,
                             base_height_m=cfg.data.base_height_m, max_frames=1)[0]
        return input_focal_px(ds[0], cfg.data.input_wh)
    except (Charm3rError, OSError):
        return None


def training_label_sizes(ckpt: dict, cfg) -> dict[str, list[float]] | None:
    """Per class, the mean ``[h, w, l]`` of a checkpoint's training labels (the camera-height
    estimator's size priors): saved with it since the field existed; for older checkpoints computed
    from its config's training data when that is here; else None."""
    if "label_sizes_hwl" in ckpt:
        return {c: list(map(float, v)) for c, v in ckpt["label_sizes_hwl"].items()}
    from ..errors import Charm3rError
    from ..train.data import label_sizes_from_labels, run_frames, training_objects

    try:
        return label_sizes_from_labels(training_objects(run_frames(cfg), cfg.targets)) or None
    except (Charm3rError, OSError):
        return None


def focal_warnings(samples, input_wh, train_focal_px: float | None, *, tolerance: float = FOCAL_TOLERANCE) -> list[str]:
    """One line per focal length (after the resize to ``input_wh``) that differs from the training
    one by more than ``tolerance``: the network reads depth from apparent size, so its depths are
    off by about the same factor there."""
    if not train_focal_px:
        return []
    seen: dict[float, list[str]] = {}
    for s in samples:
        f = round(input_focal_px(s, input_wh), 1)
        if abs(f / train_focal_px - 1) > tolerance:
            seen.setdefault(f, []).append(s.frame_id)
    return [f"warning: {len(ids)} image(s) ({', '.join(ids[:3])}{', ...' if len(ids) > 3 else ''}) reach the "
            f"network at a focal length of {f:g} px after the resize to {input_wh[0]}x{input_wh[1]}; it trained "
            f"at {train_focal_px:.1f} px ({(f / train_focal_px - 1) * 100:+.0f}%), so expect its depths to be off "
            "by about that factor. Resize or crop the images (and their calib) towards the training focal length."
            for f, ids in seen.items()]
