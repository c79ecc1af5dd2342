"""Testing a checkpoint on one split at one height: KITTI-format predictions, then the evaluation."""

from __future__ import annotations

from pathlib import Path

import torch

from .._io import atomic_write_json, atomic_write_text
from ..data import MultiHeightDataset
from ..data.kitti import shift_objects
from ..errors import DataFormatError
from ..eval import KittiEvaluator, evaluate
from ..model.ground import FUSED_DEPTH_MODES
from ..train import model_from_checkpoint, predict_samples, resolve_device


def write_predictions(pred_dir, frames) -> None:
    """Write ``[(frame_id, objects)]`` as 16-field KITTI label files (each atomically)."""
    pred_dir = Path(pred_dir)
    pred_dir.mkdir(parents=True, exist_ok=True)
    for fid, objects in frames:
        atomic_write_text(pred_dir / f"{fid}.txt", "".join(o.to_line() + "\n" for o in objects))


def evaluate_checkpoint(checkpoint, data_root, dh_inches: int, out_dir=None, *, split: str = "val", device: str = "auto",
                    progress: bool = True, metric: str = "ap40", iou: str = "strict", batch_size: int | None = None,
                    max_frames: int | None = None, frame_ids=None, model=None, cfg=None, warp=None,
                        merge_with=None, analysis: bool = False) -> dict:
    """Predict ``split`` at height ``dh_inches`` and evaluate it.

    Writes ``OUT/data/NNNNNN.txt`` and ``OUT/metrics.json`` when ``out_dir`` is given. Returns the
    :func:`charm3r.eval.evaluate` document plus ``frames``, ``dh_inches``, ``cam_height_m`` and, for
    fused models, ``mde_reg``/``mde_ground`` (the MDE of each branch's depth alone). ``frame_ids``
    restricts the split to those frames, ``max_frames`` to its first frames. ``warp`` (e.g. a
    :class:`~charm3r.study.unidrive.UniDriveWarp`) turns each frame into the view the model expects
    before prediction and maps the detections back. ``merge_with``: a second checkpoint whose depth
    (or its loaded model) is averaged with this one's on the same detections (the offline merge). ``analysis`` adds Car
    AP3D against distance and IoU threshold (``ap_by_distance``, ``ap_by_iou``) and the error analysis
    of the paper's Table 2 (``error_analysis``).
    """
    from tqdm import tqdm

    from ..eval import mean_depth_error

    dev = resolve_device(device)
    if model is None:
        model, cfg = model_from_checkpoint(checkpoint, device=dev)
    other = merge_with
    if merge_with is not None and not isinstance(merge_with, torch.nn.Module):
        other = model_from_checkpoint(merge_with, device=dev)[0]
    ds = MultiHeightDataset(data_root, split=split, dh_inches=dh_inches, base_height_m=cfg.data.base_height_m)
    if frame_ids is not None:
        ds.frame_ids = list(frame_ids)
    if max_frames is not None:
        ds.frame_ids = ds.frame_ids[:max_frames]
    if ds.label_dir is None:
        raise DataFormatError(f"the {split} split at height {dh_inches:+d} has no label folder to test against",
                              path=ds.image_dir.parent / "label")
    if len(ds) == 0:
        raise DataFormatError(f"the {split} split at height {dh_inches:+d} has no frames", path=ds.image_dir)
    gt, pred, pred_reg, pred_ground, ids, heights = [], [], [], [], [], []
    originals = {}

    def frames():
        for s in tqdm(ds, desc=f"test dh={dh_inches:+d}", disable=not progress, leave=False):
            originals[s.frame_id] = s
            yield warp.warp(s) if warp is not None else s

    it = predict_samples(model, frames(),
                         input_wh=cfg.data.input_wh, device=dev, batch_size=batch_size or cfg.test.batch_size,
                         topk=cfg.test.topk, score_threshold=cfg.test.score_threshold, extras=True,
                         merge_with=other)
    fused = cfg.model.depth_mode in FUSED_DEPTH_MODES or other is not None
    for sample, objects, det in it:
        sample = originals.pop(sample.frame_id)
        if warp is not None:
            objects = warp.unwarp(sample, objects)
        ids.append(sample.frame_id)
        gt.append(sample.objects)
        pred.append(objects)
        heights.append(sample.cam_height_m)
        if fused:  # each branch's depth alone (for the offline merge: each model's), along the camera's rays
            t = sample.calib.offset_m
            cam = shift_objects(objects, t)
            pred_reg.append(shift_objects(_with_depth(cam, det["z_reg"]), -t))
            pred_ground.append(shift_objects(_with_depth(cam, det["z_other" if other is not None else "z_ground"]), -t))
    if out_dir is not None:
        write_predictions(Path(out_dir) / "data", zip(ids, pred))
    ev = KittiEvaluator(gt, pred)  # the IoUs, computed once for every number below
    doc = evaluate(gt, pred, metric=metric, iou=iou, evaluator=ev)
    doc["car_moderate"] = headline_metrics(ev, metric=metric)
    doc.update(frames=len(ids), dh_inches=dh_inches, split=split,
               cam_height_m=float(sum(heights) / max(len(heights), 1)))
    if analysis:
        from ..eval import ap_by_distance, ap_by_iou, error_analysis

        doc["ap_by_distance"] = ap_by_distance(ev, ap=metric)
        doc["ap_by_iou"] = {f"{k:.1f}": v for k, v in ap_by_iou(ev, ap=metric).items()}
        doc["error_analysis"] = error_analysis(gt, pred, ap=metric)
    if fused:
        doc["mde_reg"] = mean_depth_error(gt, pred_reg)
        doc["mde_ground"] = mean_depth_error(gt, pred_ground)
    if out_dir is not None:
        atomic_write_json(Path(out_dir) / "metrics.json", doc)
    return doc


def headline_metrics(ev: KittiEvaluator, *, metric: str = "ap40") -> dict:
    """The study's Car Moderate numbers (percent): AP3D at IoU 0.7 and 0.5, AP BEV and AP 2D at 0.7."""
    return {"ap3d_70": ev.ap("Car", "3d", 1, 0.7, ap=metric), "ap3d_50": ev.ap("Car", "3d", 1, 0.5, ap=metric),
            "apbev_70": ev.ap("Car", "bev", 1, 0.7, ap=metric), "ap2d_70": ev.ap("Car", "2d", 1, 0.7, ap=metric)}


def _with_depth(objects, z):
    """Copies of ``objects`` moved along their viewing ray to depth ``z`` (same 2D box)."""
    import copy

    out = []
    for o, zi in zip(objects, z.tolist()):
        o2 = copy.deepcopy(o)
        scale = zi / o.location[2] if o.location[2] != 0 else 1.0
        centre_y = o.location[1] - o.dims_hwl[0] / 2
        o2.location = o.location.copy()
        o2.location[0] *= scale
        o2.location[1] = centre_y * scale + o.dims_hwl[0] / 2
        o2.location[2] = zi
        out.append(o2)
    return out
