"""KITTI-format files: object labels, calibrations and images.

Label line (15 fields for ground truth, 16 with a score for predictions)::

    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

Calibration file: the seven KITTI lines ``P0 P1 P2 P3 R0_rect Tr_velo_to_cam Tr_imu_to_velo``, plus
the optional lines of the authors' multi-height data, ``gd_to_cam:`` (3x4 ground-to-camera) and
``intrinsics:`` (3x3).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import atomic_write_text
from ..errors import DataFormatError
from ..geometry import Camera, alpha_from_rotation_y, camera_offset_m, height_from_gd_to_cam

KITTI_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc",
                 "DontCare")
DETECTION_CLASSES = ("Car", "Pedestrian", "Cyclist")


@dataclass
class Object3D:
    """One labelled (or predicted) object. Units: metres, radians, pixels; KITTI camera frame."""

    cls: str
    truncated: float = 0.0
    occluded: int = 0
    alpha: float = -10.0
    box2d: np.ndarray = field(default_factory=lambda: np.zeros(4))  # x1, y1, x2, y2 (px)
    dims_hwl: np.ndarray = field(default_factory=lambda: np.zeros(3))
    location: np.ndarray = field(default_factory=lambda: np.zeros(3))  # bottom centre
    rotation_y: float = 0.0
    score: float | None = None

    def __post_init__(self):
        self.box2d = np.asarray(self.box2d, dtype=np.float64).reshape(4)
        self.dims_hwl = np.asarray(self.dims_hwl, dtype=np.float64).reshape(3)
        self.location = np.asarray(self.location, dtype=np.float64).reshape(3)

    def to_line(self) -> str:
        # 2 decimals for pixels (as KITTI), 4 for metres and radians: a camera height change of
        # N inches (N * 0.0254 m) must survive the round trip exactly
        fields = [self.cls, f"{self.truncated:.2f}", str(int(self.occluded)), f"{self.alpha:.4f}"]
        fields += [f"{v:.2f}" for v in self.box2d]
        fields += [f"{v:.4f}" for v in (*self.dims_hwl, *self.location, self.rotation_y)]
        if self.score is not None:
            fields.append(f"{self.score:.4f}")
        return " ".join(fields)


def parse_label_line(line: str, *, path=None, lineno: int | None = None,
                     with_score: bool | None = None, known_classes=KITTI_CLASSES) -> Object3D:
    """Parse one label line.

    Args:
        with_score: True requires 16 fields, False requires 15, None accepts either.
        known_classes: class names accepted; None accepts any name (the devkit's behaviour, which
            simply never matches an unknown name to a class).
    """
    parts = line.split()
    allowed = {True: (16,), False: (15,), None: (15, 16)}[with_score]
    if len(parts) not in allowed:
        want = " or ".join(str(a) for a in allowed)
        raise DataFormatError(f"expected {want} fields, got {len(parts)}", path=path, line=lineno)
    cls = parts[0]
    if known_classes is not None and cls not in known_classes:
        raise DataFormatError(f"unknown class {cls!r}; expected one of {', '.join(known_classes)}",
                              path=path, line=lineno)
    try:
        nums = [float(p) for p in parts[1:]]
    except ValueError as exc:
        raise DataFormatError(f"non-numeric field: {exc}", path=path, line=lineno) from None
    if not all(math.isfinite(n) for n in nums):
        raise DataFormatError("NaN or inf field", path=path, line=lineno)
    return Object3D(cls=cls, truncated=nums[0], occluded=int(round(nums[1])), alpha=nums[2],
                    box2d=nums[3:7], dims_hwl=nums[7:10], location=nums[10:13], rotation_y=nums[13],
                    score=nums[14] if len(nums) == 15 else None)


def read_label(path: str | os.PathLike, *, with_score: bool | None = None,
               known_classes=KITTI_CLASSES) -> list[Object3D]:
    """Read a KITTI label or prediction file; blank lines are skipped."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataFormatError("label file not found", path=path) from None
    return [parse_label_line(line, path=path, lineno=i, with_score=with_score,
                             known_classes=known_classes)
            for i, line in enumerate(text.splitlines(), start=1) if line.strip()]


def write_label(path: str | os.PathLike, objects: list[Object3D]) -> None:
    """Write objects as a KITTI label file, atomically."""
    atomic_write_text(path, "".join(o.to_line() + "\n" for o in objects))


def write_label_folder(folder: str | os.PathLike, frames) -> None:
    """Write ``[(frame_id, objects)]`` as ``FOLDER/<frame_id>.txt`` label files (each atomically;
    16 fields where the objects have scores, as predictions do)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for fid, objects in frames:
        write_label(folder / f"{fid}.txt", objects)


_CALIB_SHAPES = {"P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4), "R0_rect": (3, 3),
                 "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4), "gd_to_cam": (3, 4),
                 "intrinsics": (3, 3)}
_CALIB_ORDER = tuple(_CALIB_SHAPES)
# a calib's focal lengths outside this range are typos or unit slips, not a camera (pixels)
MIN_FOCAL_PX, MAX_FOCAL_PX = 10.0, 1e5


@dataclass
class Calibration:
    """A KITTI calibration. Matrices are numpy float64; ``gd_to_cam``/``intrinsics`` may be None."""

    P2: np.ndarray
    P0: np.ndarray | None = None
    P1: np.ndarray | None = None
    P3: np.ndarray | None = None
    R0_rect: np.ndarray = field(default_factory=lambda: np.eye(3))
    Tr_velo_to_cam: np.ndarray | None = None
    Tr_imu_to_velo: np.ndarray | None = None
    gd_to_cam: np.ndarray | None = None
    intrinsics: np.ndarray | None = None

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics of the left colour camera (``P2[:, :3]``)."""
        return self.P2[:, :3].copy()

    @property
    def offset_m(self) -> np.ndarray:
        """Where the label frame's origin is in the camera's frame, ``P2 = K [I | offset]`` (metres):
        KITTI labels are in rectified camera 0, about 6 cm beside camera 2; zero in rendered data."""
        return camera_offset_m(self.P2)

    def cam_height_m(self, default_m: float | None = None) -> float:
        """Camera height from ``gd_to_cam``; else ``default_m``; else an error."""
        if self.gd_to_cam is not None:
            return height_from_gd_to_cam(self.gd_to_cam)
        if default_m is None:
            raise DataFormatError("calib has no gd_to_cam line and no default camera height was given")
        return float(default_m)

    def camera(self, *, default_height_m: float | None = None,
               height_override_m: float | None = None) -> Camera:
        """The :class:`Camera` of ``P2``; the height comes from the override, gd_to_cam or default."""
        h = height_override_m if height_override_m is not None else self.cam_height_m(default_height_m)
        R = self.gd_to_cam[:, :3] if self.gd_to_cam is not None else np.eye(3)
        return Camera(K=self.K, cam_height_m=h, R=R)

    def to_text(self) -> str:
        lines = []
        for key in _CALIB_ORDER:
            m = getattr(self, key)
            if m is None:
                if key in ("gd_to_cam", "intrinsics"):
                    continue
                m = self.P2 if key.startswith("P") else np.zeros(_CALIB_SHAPES[key])
            lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).ravel()))
        return "\n".join(lines) + "\n"


def read_calib(path: str | os.PathLike) -> Calibration:
    """Read a KITTI object calibration file (7 lines, plus optional gd_to_cam/intrinsics)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataFormatError("calib file not found", path=path) from None
    mats: dict[str, np.ndarray] = {}
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep:
            raise DataFormatError(f"expected 'KEY: values', got {line[:40]!r}", path=path, line=i)
        if key == "R_rect":  # some converters write R_rect for R0_rect
            key = "R0_rect"
        if key not in _CALIB_SHAPES:
            continue  # unknown extra lines are tolerated, as the devkit does
        shape = _CALIB_SHAPES[key]
        try:
            vals = np.array([float(x) for x in rest.split()], dtype=np.float64)
        except ValueError as exc:
            raise DataFormatError(f"non-numeric value in {key}: {exc}", path=path, line=i) from None
        if vals.size != shape[0] * shape[1]:
            raise DataFormatError(f"{key} needs {shape[0] * shape[1]} values, got {vals.size}",
                                  path=path, line=i)
        if not np.isfinite(vals).all():
            raise DataFormatError(f"NaN or inf in {key}", path=path, line=i)
        mats[key] = vals.reshape(shape)
    if "P2" not in mats:
        raise DataFormatError("calib has no P2 line", path=path)
    fx, fy = mats["P2"][0, 0], mats["P2"][1, 1]
    if fx <= 0 or fy <= 0:
        raise DataFormatError("P2 has a non-positive focal length", path=path)
    if not (MIN_FOCAL_PX <= min(fx, fy) and max(fx, fy) <= MAX_FOCAL_PX and max(fx, fy) / min(fx, fy) <= 2):
        raise DataFormatError(f"P2's focal lengths fx={fx:g}, fy={fy:g} px are not a camera's (expected "
                              f"{MIN_FOCAL_PX:g} to {MAX_FOCAL_PX:g} px, nearly square pixels)", path=path)
    return Calibration(**mats)


def shift_objects(objects: list[Object3D], delta_m) -> list[Object3D]:
    """Copies of ``objects`` moved by ``delta_m`` (e.g. :attr:`Calibration.offset_m`, label frame ->
    camera frame; its negative back): same ``rotation_y``, ``alpha`` seen from the new origin. A zero
    ``delta_m`` returns the objects themselves."""
    delta = np.asarray(delta_m, dtype=np.float64)
    if not delta.any():
        return list(objects)
    out = []
    for o in objects:
        loc = np.asarray(o.location, dtype=np.float64) + delta
        out.append(dataclasses.replace(o, location=loc, box2d=np.array(o.box2d, dtype=np.float64),
                                       dims_hwl=np.array(o.dims_hwl, dtype=np.float64),
                                       alpha=float(alpha_from_rotation_y(o.rotation_y, loc[0], loc[2]))))
    return out


def write_calib(path: str | os.PathLike, calib: Calibration) -> None:
    atomic_write_text(path, calib.to_text())


def calib_from_camera(camera: Camera) -> Calibration:
    """A calibration whose P2 is ``K [I | 0]``, carrying ``gd_to_cam`` and ``intrinsics``."""
    P2 = np.concatenate([camera.K, np.zeros((3, 1))], axis=1)
    return Calibration(P2=P2, P0=P2, P1=P2, P3=P2, R0_rect=np.eye(3),
                       Tr_velo_to_cam=np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1),
                       Tr_imu_to_velo=np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1),
                       gd_to_cam=camera.gd_to_cam(), intrinsics=camera.K.copy())


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as ``(H, W, 3)`` uint8 RGB: greyscale, palette and RGBA images converted,
    16-bit greyscale scaled to 8 bits; a floating-point image or a broken file is an error."""
    from PIL import Image

    path = Path(path)
    if not path.is_file():
        raise DataFormatError("image file not found", path=path)
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("I;16", "I;16L", "I;16B", "I;16N", "I"):  # 16-bit greyscale PNGs open as these
                grey = np.asarray(im).astype(np.int64)
                if grey.min() < 0 or grey.max() > 65535:
                    raise DataFormatError(f"{im.mode} image with values outside 0..65535; expected 8- or 16-bit",
                                          path=path)
                grey = ((grey * 255 + 32767) // 65535).astype(np.uint8)  # 16 bits scaled, not clipped
                return np.repeat(grey[..., None], 3, axis=2)
            if im.mode == "F":
                raise DataFormatError("floating-point image; expected an 8- or 16-bit image", path=path)
            return np.asarray(im.convert("RGB"))
    except DataFormatError:
        raise
    except Exception as exc:  # PIL raises many kinds for a broken file
        raise DataFormatError(f"cannot read image: {type(exc).__name__}: {exc}", path=path) from None
