"""Testing a checkpoint on one split at one height of a multi-height dataset, the study's way:
optionally through UniDrive's warp or as the offline merge of two models (on :mod:`charm3r.engine`)."""

from __future__ import annotations

from pathlib import Path

import torch

from ..data import MultiHeightDataset
from ..engine import run_test
from ..model.ground import FUSED_DEPTH_MODES
from ..train import model_from_checkpoint, resolve_device


class OfflineMerge(torch.nn.Module):
    """The paper's offline merge (Table 6): ``first``'s detections with their depth averaged with
    ``second``'s depth on the same boxes. Its detections' ``z_reg`` is ``first``'s regressed depth
    and ``z_ground`` is ``second``'s depth, the two branches the study reports for a merge."""

    def __init__(self, first, second):
        super().__init__()
        self.first, self.second = first, second

    @torch.no_grad()
    def detect(self, images, K, cam_height_m, *, topk: int = 50, score_threshold: float = 0.0) -> list[dict]:
        dets = self.first.detect(images, K, cam_height_m, topk=topk, score_threshold=score_threshold)
        rois = torch.cat([torch.cat([torch.full((len(d["score"]), 1), float(b), device=images.device), d["box2d"]], 1)
                          for b, d in enumerate(dets)])
        cls = torch.cat([d["cls"] for d in dets])
        z2 = self.second.heads_on(images, rois, cls, K, cam_height_m).z if len(cls) else torch.zeros(0, device=images.device)
        start = 0
        for d in dets:
            n = len(d["score"])
            d["z_ground"] = z2[start:start + n]
            d["z"] = (d["z"] + d["z_ground"]) / 2
            start += n
        return dets


def evaluate_checkpoint(checkpoint, data_root, dh_inches: int, out_dir=None, *, split: str = "val", device: str = "auto",
                        progress: bool = True, metric: str = "ap40", iou: str = "strict", batch_size: int | None = None,
                        max_frames: int | None = None, frame_ids=None, model=None, cfg=None, warp=None,
                        merge_with=None, analysis: bool = False) -> dict:
    """Predict ``split`` at height ``dh_inches`` of a multi-height dataset and evaluate it
    (:func:`charm3r.engine.run_test`).

    Writes ``OUT/data/NNNNNN.txt`` and ``OUT/metrics.json`` when ``out_dir`` is given. Returns the
    :func:`charm3r.eval.evaluate` document plus ``frames``, ``dh_inches``, ``split``, ``cam_height_m``
    and, for fused models and merges, ``mde_reg``/``mde_ground`` (the MDE of each branch's depth
    alone). ``model``/``cfg``: an already loaded checkpoint. ``frame_ids`` restricts the split to
    those frames, ``max_frames`` to its first frames. ``warp`` (e.g. a
    :class:`~charm3r.study.unidrive.UniDriveWarp`) turns each frame into the view the model expects
    and maps the detections back. ``merge_with``: a second checkpoint (or loaded model) whose depth
    is averaged with this one's on the same detections (:class:`OfflineMerge`). ``analysis`` adds
    AP against distance and IoU threshold and the error analysis of the paper's Table 2.
    """
    dev = resolve_device(device)
    if model is None:
        model, cfg = model_from_checkpoint(checkpoint, device=dev)
    detector = model
    if merge_with is not None:
        other = merge_with if isinstance(merge_with, torch.nn.Module) else model_from_checkpoint(merge_with, device=dev)[0]
        detector = OfflineMerge(model, other)
    ds = MultiHeightDataset(data_root, split=split, dh_inches=dh_inches, base_height_m=cfg.data.base_height_m)
    ds.restricted(frame_ids=frame_ids, max_frames=max_frames)  # run_test checks its labels
    return run_test(detector, ds, out_dir, input_wh=cfg.data.input_wh, device=dev,
                    batch_size=batch_size or cfg.test.batch_size, topk=cfg.test.topk,
                    score_threshold=cfg.test.score_threshold,
                    branches=cfg.model.depth_mode in FUSED_DEPTH_MODES or merge_with is not None, warp=warp,
                    metric=metric, iou=iou, analysis=analysis, progress=progress,
                    extra={"dh_inches": dh_inches, "split": split})
