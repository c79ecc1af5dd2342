"""KITTI 3D evaluation (the devkit's numbers, on the CPU) and the height-study metrics."""

from .iou import bev_iou, box2d_overlap, iou_3d
from .kitti_ap import CLASSES, DIFFICULTIES, IOU_PRESETS, KittiEvaluator, average_precision, resolve_iou
from .metrics import ap_by_distance, ap_by_iou, depth_errors, error_analysis, mean_depth_error, replace_with_gt


def evaluate(gt_frames, pred_frames, *, metric: str = "ap40", iou="strict", classes=CLASSES,
             evaluator: KittiEvaluator | None = None) -> dict:
    """The ``charm3r evaluate --json`` document: ``{"metric", "iou", "results", "mde"}``.

    Frames: per frame a list of objects, or a :class:`~.kitti_ap.BoxSet` (``eval.io.load_label_boxes``).

    ``evaluator``: a :class:`KittiEvaluator` already built on these frames (its IoUs are reused)."""
    ev = evaluator if evaluator is not None else KittiEvaluator(gt_frames, pred_frames)
    return {"metric": metric, "iou": iou if isinstance(iou, str) else "custom",
            "results": ev.evaluate(classes=classes, metric=metric, iou=iou),
            "mde": mean_depth_error(gt_frames, pred_frames)}


def format_table(doc: dict) -> str:
    """KITTI-style text table: class x difficulty x 2D/BEV/3D/AOS, then the MDE."""
    lines = [f"{doc['metric'].upper()}  IoU preset: {doc['iou']}"]
    lines.append(f"{'class':12s} {'metric':6s} " + " ".join(f"{d:>9s}" for d in DIFFICULTIES))
    for cls, per in doc["results"].items():
        for m in ("2d", "bev", "3d", "aos"):
            lines.append(f"{cls:12s} {m:6s} " + " ".join(f"{per[m][d]:9.2f}" for d in DIFFICULTIES))
    mde = doc["mde"]
    lines.append("MDE Car (m, signed; score >= 0.2, 2D IoU >= 0.7):")
    for k, v in mde.items():
        lines.append(f"  {k:8s} mean {v['mean']:+.3f}  median {v['median']:+.3f}  n={v['count']}")
    return "\n".join(lines)


__all__ = ["evaluate", "format_table", "KittiEvaluator", "average_precision", "resolve_iou", "bev_iou", "iou_3d",
           "box2d_overlap", "ap_by_distance", "ap_by_iou", "depth_errors", "error_analysis", "mean_depth_error",
           "replace_with_gt", "CLASSES", "DIFFICULTIES", "IOU_PRESETS"]
