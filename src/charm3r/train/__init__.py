"""Training and checkpoints of the detector (``charm3r train``); inference is :mod:`charm3r.engine`."""

from .config import Config, apply_overrides, config_from_dict, load_config
from .loop import load_checkpoint, model_from_checkpoint, resolve_device, train

__all__ = ["Config", "apply_overrides", "config_from_dict", "load_config", "load_checkpoint",
           "model_from_checkpoint", "resolve_device", "train"]
