"""The inference-and-evaluation engine: a model and a dataset in, KITTI predictions and the numbers
out. Below :mod:`charm3r.study` (which adds checkpoints, the offline merge and UniDrive's warps);
``charm3r test`` and ``charm3r predict`` run on it alone."""

from .evaluation import Predictions, evaluate_predictions, headline_metrics, predict_dataset, run_test, with_depth
from .inference import detections_to_objects, focal_warnings, predict_samples, training_focal_px, training_label_sizes

__all__ = ["Predictions", "evaluate_predictions", "headline_metrics", "predict_dataset", "run_test", "with_depth",
           "detections_to_objects", "focal_warnings", "predict_samples", "training_focal_px",
           "training_label_sizes"]
