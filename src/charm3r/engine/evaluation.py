"""Testing a model on a dataset: predictions, KITTI files, the evaluation (the engine's second half,
as detectron2's ``inference_on_dataset``). A model in, the numbers out; loading checkpoints, the
offline merge and UniDrive's warps belong to the callers (:mod:`charm3r.study`)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

from .._io import atomic_write_json
from ..data.kitti import shift_objects, write_label_folder
from ..eval import KittiEvaluator, evaluate
from .inference import predict_samples


@dataclass
class Predictions:
    """One dataset's GT and predictions, frame by frame; ``pred_reg`` / ``pred_ground``: the same
    boxes at each branch's depth alone (fused models and merges), else empty."""

    ids: list = field(default_factory=list)
    gt: list = field(default_factory=list)
    pred: list = field(default_factory=list)
    pred_reg: list = field(default_factory=list)
    pred_ground: list = field(default_factory=list)
    cam_heights: list = field(default_factory=list)


def predict_dataset(model, dataset, *, input_wh, device="cpu", batch_size: int = 8, topk: int = 50,
                    score_threshold: float = 0.05, branches: bool = False, warp=None,
                    progress: bool = True, desc: str = "test", ground_pitch: bool | None = None) -> Predictions:
    """Predict every frame of a labelled ``dataset``. ``branches``: also keep each branch's depth
    (the detections' ``z_reg`` and ``z_ground``). ``warp``: an object whose ``warp(sample)`` gives the
    view the model expects and ``unwarp(sample, objects)`` maps its detections back. ``ground_pitch``:
    as :func:`predict_samples`."""
    from tqdm import tqdm

    if hasattr(dataset, "require_labels"):
        dataset.require_labels("nothing to test against")
    originals, out = {}, Predictions()

    def frames():
        for s in tqdm(dataset, desc=desc, disable=not progress, leave=False):
            originals[s.frame_id] = s
            yield warp.warp(s) if warp is not None else s

    for sample, objects, det in predict_samples(model, frames(), input_wh=input_wh, device=device,
                                                batch_size=batch_size, topk=topk, score_threshold=score_threshold,
                                                extras=True, ground_pitch=ground_pitch):
        sample = originals.pop(sample.frame_id)
        if warp is not None:
            objects = warp.unwarp(sample, objects)
        out.ids.append(sample.frame_id)
        out.gt.append(sample.objects)
        out.pred.append(objects)
        out.cam_heights.append(sample.cam_height_m)
        if branches:  # along the camera's rays, so in its frame
            t = sample.calib.offset_m
            cam = shift_objects(objects, t)
            out.pred_reg.append(shift_objects(with_depth(cam, det["z_reg"]), -t))
            out.pred_ground.append(shift_objects(with_depth(cam, det["z_ground"]), -t))
    return out


def evaluate_predictions(p: Predictions, *, metric: str = "ap40", iou: str = "strict", analysis: bool = False) -> dict:
    """:func:`charm3r.eval.evaluate`'s document plus ``car_moderate`` (:func:`headline_metrics`),
    ``frames``, ``cam_height_m`` (the mean) and, with branches, ``mde_reg`` / ``mde_ground``;
    ``analysis`` adds AP against distance and IoU threshold and the error analysis (paper Table 2)."""
    from ..eval import mean_depth_error

    ev = KittiEvaluator(p.gt, p.pred)  # the IoUs, computed once for every number below
    doc = evaluate(p.gt, p.pred, metric=metric, iou=iou, evaluator=ev)
    doc["car_moderate"] = headline_metrics(ev, metric=metric)
    doc.update(frames=len(p.ids), cam_height_m=float(sum(p.cam_heights) / max(len(p.cam_heights), 1)))
    if analysis:
        from ..eval import ap_by_distance, ap_by_iou, error_analysis

        doc["ap_by_distance"] = ap_by_distance(ev, ap=metric)
        doc["ap_by_iou"] = {f"{k:.1f}": v for k, v in ap_by_iou(ev, ap=metric).items()}
        doc["error_analysis"] = error_analysis(p.gt, p.pred, ap=metric)
    if p.pred_reg:
        doc["mde_reg"] = mean_depth_error(p.gt, p.pred_reg)
        doc["mde_ground"] = mean_depth_error(p.gt, p.pred_ground)
    return doc


def run_test(model, dataset, out_dir=None, *, input_wh, device="cpu", batch_size: int = 8, topk: int = 50,
               score_threshold: float = 0.05, branches: bool = False, warp=None, metric: str = "ap40",
               iou: str = "strict", analysis: bool = False, progress: bool = True, extra: dict | None = None,
             ground_pitch: bool | None = None) -> dict:
    """:func:`predict_dataset` then :func:`evaluate_predictions`; with ``out_dir`` the predictions go
    to ``OUT/data/NNNNNN.txt`` (16-field KITTI lines) and the document to ``OUT/metrics.json``.
    ``extra`` (e.g. the split and height) joins the document before it is written."""
    p = predict_dataset(model, dataset, input_wh=input_wh, device=device, batch_size=batch_size, topk=topk,
                        score_threshold=score_threshold, branches=branches, warp=warp, progress=progress,
                        ground_pitch=ground_pitch,
                        desc=f"test dh={dataset.dh_inches:+d}" if getattr(dataset, "dh_inches", None) is not None else "test")
    if out_dir is not None:
        write_label_folder(Path(out_dir) / "data", zip(p.ids, p.pred))
    doc = evaluate_predictions(p, metric=metric, iou=iou, analysis=analysis)
    doc.update(extra or {})
    if out_dir is not None:
        atomic_write_json(Path(out_dir) / "metrics.json", doc)
    return doc


def headline_metrics(ev: KittiEvaluator, *, metric: str = "ap40") -> dict:
    """The study's Car Moderate numbers (percent): AP3D at IoU 0.7 and 0.5, AP BEV and AP 2D at 0.7."""
    return {"ap3d_70": ev.ap("Car", "3d", 1, 0.7, ap=metric), "ap3d_50": ev.ap("Car", "3d", 1, 0.5, ap=metric),
            "apbev_70": ev.ap("Car", "bev", 1, 0.7, ap=metric), "ap2d_70": ev.ap("Car", "2d", 1, 0.7, ap=metric)}


def with_depth(objects, z):
    """Copies of ``objects`` (camera frame) moved along their viewing ray to depth ``z`` (same 2D box)."""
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
