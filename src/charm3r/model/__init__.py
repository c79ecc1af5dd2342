"""The detector: timm backbone, stride-4 neck, GUP heads, CHARM3R ground branch and fusions."""

from .detector import CLASS_NAMES, MEAN_SIZES_HWL, Detector, DetectorConfig
from .ground import DEPTH_MODES, bottom_centre_v, fit_alpha, fuse_depth, ground_depth

__all__ = ["CLASS_NAMES", "MEAN_SIZES_HWL", "Detector", "DetectorConfig", "DEPTH_MODES", "bottom_centre_v",
           "fit_alpha", "fuse_depth", "ground_depth"]
