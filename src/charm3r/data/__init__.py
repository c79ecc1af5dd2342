"""KITTI-format IO and datasets (plain KITTI layout and the multi-height layout)."""

from .datasets import (
    KITTI_DEFAULT_HEIGHT_M,
    FrameDataset,
    ImageFolder,
    KittiDataset,
    MultiHeightDataset,
    Sample,
    available_heights,
    multi_height_dir,
    read_image_set,
)
from .kitti import (
    DETECTION_CLASSES,
    KITTI_CLASSES,
    Calibration,
    Object3D,
    calib_from_camera,
    parse_label_line,
    read_calib,
    read_image,
    read_label,
    write_calib,
    write_label,
    write_label_folder,
)

__all__ = [name for name in dir() if not name.startswith("_")]
