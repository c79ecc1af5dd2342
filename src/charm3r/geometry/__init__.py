"""Camera geometry: projection, 3D boxes, ground depth. Knows nothing of torch modules.

Every function takes numpy arrays or torch tensors (see :mod:`._backend`).
"""

from .boxes import (
    BOX_EDGES,
    alpha_from_rotation_y,
    box2d_of_corners,
    box3d_center,
    box3d_corners,
    heading_bin,
    heading_from_bin,
    rotation_y_from_alpha,
)
from .camera import (
    Camera,
    affine_intrinsics,
    backproject,
    camera_offset_m,
    check_intrinsics,
    height_from_gd_to_cam,
    pitch_rotation,
    plucker_rays,
    project_points,
)
from .ground import (
    ground_depth_lemma1,
    ground_depth_lemma2,
    ground_disparity_lemma2,
    ground_disparity_pitch,
    ground_depth_pitch,
    pixel_shift_for_height_change,
    unidrive_source_row,
)
from .height import (HeightEstimate, box_camera_heights, fit_box_camera_height, fit_camera_height, footprint_half_depth,
                     implied_object_heights)
from ._backend import wrap_angle

INCH_M = 0.0254
# the camera height at dH = 0 of the authors' CARLA data and of the rendered data (metres)
BASE_HEIGHT_M = 1.511
PAPER_DH_INCHES = (-27, -24, -18, -12, -6, 0, 6, 12, 18, 24, 30)


def dh_inches_to_m(dh_inches: float) -> float:
    """Height change in metres of a change named in inches (``dH = N * 0.0254``).

    >>> from charm3r.geometry import dh_inches_to_m
    >>> round(dh_inches_to_m(30), 6)
    0.762
    """
    return dh_inches * INCH_M


__all__ = [name for name in dir() if not name.startswith("_")]
