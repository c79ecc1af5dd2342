"""Training, checkpoints and inference of the detector (``charm3r train``, ``test``, ``predict``)."""

from .config import Config, apply_overrides, config_from_dict, load_config
from .infer import detections_to_objects, predict_samples
from .loop import load_checkpoint, model_from_checkpoint, resolve_device, train

__all__ = ["Config", "apply_overrides", "config_from_dict", "load_config", "detections_to_objects",
           "predict_samples", "load_checkpoint", "model_from_checkpoint", "resolve_device", "train"]
