"""Running a trained detector on frames: batches of samples in, KITTI-format objects out.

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
from .data import resize_to_input, to_input_tensor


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
                    topk: int = 50, score_threshold: float = 0.05,
                    extras: bool = False, merge_with: Detector | None = None) -> Iterator[tuple[Sample, list[Object3D]] | tuple[Sample, list, dict]]:
    """Yield ``(sample, objects)`` per sample, in order; with ``extras`` also the raw detections
    (with the regressed and ground depths of fused models). ``merge_with``: the offline merge of the
    paper's Table 6: a second model's depth on the same detections, averaged with this one's."""
    model.eval()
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
        dets = model.detect(x, K, H, topk=topk, score_threshold=score_threshold)
        if merge_with is not None:
            rois = torch.cat([torch.cat([torch.full((len(d["score"]), 1), float(b), device=x.device), d["box2d"]], 1)
                              for b, d in enumerate(dets)])
            cls = torch.cat([d["cls"] for d in dets])
            z2 = merge_with.heads_on(x, K, H, rois, cls)["z"] if len(cls) else torch.zeros(0, device=x.device)
            start = 0
            for d in dets:
                n = len(d["score"])
                d["z_other"] = z2[start:start + n]
                d["z"] = (d["z"] + d["z_other"]) / 2
                start += n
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


def collect_inputs(images, calib, camera_height_m: float | None = None) -> list[Sample]:
    """Samples for ``charm3r predict``: every image of a folder (or one image file), each with its calib.

    ``calib`` is one KITTI calib file for all images or a folder of ``<image stem>.txt`` files. The
    camera height is ``camera_height_m`` when given, else the calib's ``gd_to_cam`` height. Every
    input is checked before anything runs; all problems are reported together in one error.
    """
    from pathlib import Path

    from ..data import read_calib, read_image
    from ..data.datasets import IMAGE_SUFFIXES
    from ..errors import Charm3rError, DataFormatError, GeometryError

    images, calib = Path(images), Path(calib)
    if camera_height_m is not None and not (math.isfinite(camera_height_m) and camera_height_m > 0):
        raise Charm3rError(f"--camera-height must be > 0 m and finite, got {camera_height_m}")
    if images.is_dir():
        paths = sorted(p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            raise Charm3rError(f"{images}: no images ({'/'.join(IMAGE_SUFFIXES)})")
    elif images.is_file():
        paths = [images]
    else:
        raise Charm3rError(f"{images}: no such image or folder")
    if not calib.exists():
        raise Charm3rError(f"{calib}: no such calib file or folder")
    problems, samples, cache = [], [], {}
    for p in paths:
        cpath = calib / f"{p.stem}.txt" if calib.is_dir() else calib
        try:
            if cpath not in cache:
                if not cpath.is_file():
                    raise DataFormatError(f"no calib for image {p.name}", path=cpath)
                cache[cpath] = read_calib(cpath)
            c = cache[cpath]
            if camera_height_m is None and c.gd_to_cam is None:
                raise DataFormatError("calib has no gd_to_cam line to give the camera height; pass "
                                      "--camera-height", path=cpath)
            try:
                camera = c.camera(height_override_m=camera_height_m)
            except GeometryError as exc:
                raise DataFormatError(f"bad camera: {exc}", path=cpath) from None
            if not camera.cam_height_m > 0:
                raise DataFormatError(f"camera height must be > 0 m, got {camera.cam_height_m:.4f}", path=cpath)
            read_image(p)  # every image decoded before anything is predicted or written
        except DataFormatError as exc:
            problems.append(str(exc))
            continue
        samples.append(Sample(frame_id=p.stem, image_path=p, calib=c, camera=camera, objects=[]))
    if problems:
        raise Charm3rError(f"{len(problems)} of {len(paths)} inputs are bad, nothing was predicted:\n  "
                           + "\n  ".join(problems))
    return samples


FOCAL_TOLERANCE = 0.2


def training_focal_px(ckpt: dict, cfg) -> float | None:
    """The focal length (px) a checkpoint's network trained at: saved with it since the field
    existed; for older checkpoints read from the first training frame of its config's data folder
    when that is here; else None."""
    if "input_focal_px" in ckpt:
        return float(ckpt["input_focal_px"])
    from ..errors import Charm3rError
    from .data import input_focal_px, training_frames

    try:
        ds = training_frames(cfg.data.root, cfg.data.train_heights[:1], split=cfg.data.split,
                             base_height_m=cfg.data.base_height_m, max_frames=1)[0]
        return input_focal_px(ds[0], cfg.data.input_wh)
    except (Charm3rError, OSError):
        return None


def focal_warnings(samples, input_wh, train_focal_px: float | None, *, tolerance: float = FOCAL_TOLERANCE) -> list[str]:
    """One line per focal length (after the resize to ``input_wh``) that differs from the training
    one by more than ``tolerance``: the network reads depth from apparent size, so its depths are
    off by about the same factor there."""
    from .data import input_focal_px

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
