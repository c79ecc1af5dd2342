"""Datasets over KITTI-format folders: the plain KITTI layout and the multi-height layout.

Plain KITTI::

    ROOT/training/{image_2,label_2,calib}/NNNNNN.{png,txt,txt}   (+ optional ROOT/ImageSets/*.txt)

Multi-height (the authors' CARLA layout and ``charm3r generate``)::

    ROOT/height{N}/{training,validation}/{image,label,calib}/NNNNNN.{png|jpg,txt,txt}
    ROOT/ImageSets/{train,val}.txt

N is the height change in inches. Both classes return :class:`Sample` objects and read the camera
height from each calib's ``gd_to_cam`` line, else from a per-dataset default, unless overridden.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import DataFormatError
from ..geometry import BASE_HEIGHT_M, Camera, dh_inches_to_m
from .kitti import KITTI_CLASSES, Calibration, Object3D, read_calib, read_image, read_label

KITTI_DEFAULT_HEIGHT_M = 1.65
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
# a frame id names files inside the dataset's and the output's folders: no separators, no ".."
FRAME_ID_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


def check_frame_id(fid: str, *, path=None, line: int | None = None) -> str:
    """``fid`` if it is a safe file stem (``[A-Za-z0-9_.-]+``, not ``.`` or ``..``), else a
    :class:`DataFormatError` naming ``path`` and ``line``."""
    if not FRAME_ID_RE.match(fid) or fid in (".", ".."):
        raise DataFormatError(f"bad frame id {fid!r}: a frame id is letters, digits, '_', '.' and '-' "
                              "only (no path separators, not '.' or '..')", path=path, line=line)
    return fid


@dataclass
class Sample:
    """One frame. ``image`` is loaded lazily on first access."""

    frame_id: str
    image_path: Path
    calib: Calibration
    camera: Camera
    objects: list[Object3D]
    dh_inches: int | None = None

    @cached_property
    def image(self) -> np.ndarray:
        return read_image(self.image_path)

    @property
    def cam_height_m(self) -> float:
        return self.camera.cam_height_m


def read_image_set(path: str | os.PathLike) -> list[str]:
    """Frame ids listed one per line in an ImageSets file."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError("image set file not found", path=path)
    ids = []
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            ids.append(check_frame_id(line.strip(), path=path, line=i))
    return ids


def find_image(image_dir: Path, frame_id: str) -> Path:
    for suffix in IMAGE_SUFFIXES:
        p = image_dir / f"{frame_id}{suffix}"
        if p.is_file():
            return p
    raise DataFormatError(f"no image for frame {frame_id} ({'/'.join(IMAGE_SUFFIXES)})",
                          path=image_dir)


class FrameDataset:
    """Frames in one ``{image, label, calib}`` folder triple.

    Args:
        image_dir, calib_dir: folders of images and calibration files.
        label_dir: folder of label files, or None for unlabelled data.
        frame_ids: frames to load; default every image in ``image_dir``.
        default_height_m: camera height for calibs without ``gd_to_cam``.
        height_override_m: when given, every frame gets this camera height.
        known_classes: class names accepted in labels (None accepts any).
    """

    def __init__(self, *, image_dir, calib_dir, label_dir=None, frame_ids=None,
                 default_height_m: float | None = None, height_override_m: float | None = None,
                 known_classes=KITTI_CLASSES, dh_inches: int | None = None):
        self.image_dir, self.calib_dir = Path(image_dir), Path(calib_dir)
        self.label_dir = Path(label_dir) if label_dir is not None else None
        for name, d in (("image", self.image_dir), ("calib", self.calib_dir), ("label", self.label_dir)):
            if d is not None and not d.is_dir():
                raise DataFormatError(f"{name} folder not found", path=d)
        if height_override_m is not None and not height_override_m > 0:
            raise DataFormatError(f"camera height must be > 0, got {height_override_m}")
        if frame_ids is None:
            frame_ids = sorted(p.stem for p in self.image_dir.iterdir()
                               if p.suffix.lower() in IMAGE_SUFFIXES)
        self.frame_ids = list(frame_ids)
        self.default_height_m = default_height_m
        self.height_override_m = height_override_m
        self.known_classes = known_classes
        self.dh_inches = dh_inches
        self.name = None  # how errors name the dataset (the multi-height layout: split and height)

    def __len__(self) -> int:
        return len(self.frame_ids)

    def restricted(self, *, frame_ids=None, max_frames: int | None = None) -> "FrameDataset":
        """This dataset, keeping only ``frame_ids`` (when given) and then its first ``max_frames``."""
        if frame_ids is not None:
            self.frame_ids = list(frame_ids)
        if max_frames is not None:
            self.frame_ids = self.frame_ids[:max_frames]
        return self

    def require_labels(self, what: str) -> "FrameDataset":
        """This dataset, or a :class:`DataFormatError` naming it when it has no label folder or no
        frames; ``what`` says what needed them (e.g. "training needs labels")."""
        name = self.name or str(self.image_dir)
        if self.label_dir is None:
            raise DataFormatError(f"{name} has no label folder; {what}", path=self.image_dir.parent / "label")
        if len(self) == 0:
            raise DataFormatError(f"{name} has no frames", path=self.image_dir)
        return self

    def __getitem__(self, index: int) -> Sample:
        fid = self.frame_ids[index]
        calib = read_calib(self.calib_dir / f"{fid}.txt")
        camera = calib.camera(default_height_m=self.default_height_m,
                              height_override_m=self.height_override_m)
        objects = []
        if self.label_dir is not None:
            objects = read_label(self.label_dir / f"{fid}.txt", with_score=False,
                                 known_classes=self.known_classes)
        return Sample(frame_id=fid, image_path=find_image(self.image_dir, fid), calib=calib,
                      camera=camera, objects=objects, dh_inches=self.dh_inches)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


class KittiDataset(FrameDataset):
    """The plain KITTI layout ``ROOT/{training,testing}/{image_2,label_2,calib}``.

    ``image_set`` names a file under ``ROOT/ImageSets`` (e.g. ``"val"``) or gives a path.
    """

    def __init__(self, root, *, split: str = "training", image_set: str | None = None,
                 default_height_m: float = KITTI_DEFAULT_HEIGHT_M, **kwargs):
        root = Path(root)
        base = root / split
        ids = None
        if image_set is not None:
            p = Path(image_set)
            ids = read_image_set(p if p.suffix == ".txt" else root / "ImageSets" / f"{image_set}.txt")
        label_dir = base / "label_2"
        super().__init__(image_dir=base / "image_2", calib_dir=base / "calib",
                         label_dir=label_dir if label_dir.is_dir() else None, frame_ids=ids,
                         default_height_m=default_height_m, **kwargs)


MULTI_HEIGHT_SPLITS = {"train": "training", "val": "validation"}


def multi_height_dir(root, split: str, dh_inches: int) -> Path:
    if split not in MULTI_HEIGHT_SPLITS:
        raise DataFormatError(f"split must be one of {sorted(MULTI_HEIGHT_SPLITS)}, got {split!r}")
    return Path(root) / f"height{int(dh_inches)}" / MULTI_HEIGHT_SPLITS[split]


def available_heights(root) -> list[int]:
    """Height changes (inches) present under a multi-height ROOT, ascending."""
    out = []
    for p in Path(root).glob("height*"):
        try:
            out.append(int(p.name[len("height"):]))
        except ValueError:
            continue
    return sorted(out)


class MultiHeightDataset(FrameDataset):
    """One split at one height change of the multi-height layout.

    The camera height of each frame comes from its calib's ``gd_to_cam``; calibs without it use
    ``base_height_m + dh_inches * 0.0254``.
    """

    def __init__(self, root, *, split: str = "train", dh_inches: int = 0,
                 base_height_m: float = BASE_HEIGHT_M, **kwargs):
        root = Path(root)
        base = multi_height_dir(root, split, dh_inches)
        if not base.is_dir():
            have = available_heights(root)
            raise DataFormatError(f"no height {dh_inches} in this dataset (has {have})", path=base)
        ids_file = root / "ImageSets" / f"{split}.txt"
        ids = read_image_set(ids_file) if ids_file.is_file() else None
        label_dir = base / "label"
        super().__init__(image_dir=base / "image", calib_dir=base / "calib",
                         label_dir=label_dir if label_dir.is_dir() else None, frame_ids=ids,
                         default_height_m=base_height_m + dh_inches_to_m(dh_inches), dh_inches=dh_inches,
                         **kwargs)
        self.name = f"the {split} split at height {dh_inches:+d}"


class ImageFolder:
    """Unlabelled frames for ``charm3r predict``: every image of a folder (or one image file), each
    with its calib, as :class:`Sample` objects (a sequence: ``len``, indexing, iteration).

    ``calib`` is one KITTI calib file for all images or a folder of ``<image stem>.txt`` files. The
    camera height is ``camera_height_m`` when given, else the calib's ``gd_to_cam`` height, else
    (with ``require_height=False``, for heights estimated later) the base height 1.511 m. Every
    input is checked (and every image decoded) here, before anything runs; all problems are reported
    together in one error.
    """

    def __init__(self, images, calib, camera_height_m: float | None = None, *, require_height: bool = True):
        import math

        from ..errors import Charm3rError

        images, calib = Path(images), Path(calib)
        if camera_height_m is not None and not (math.isfinite(camera_height_m) and camera_height_m > 0):
            raise Charm3rError(f"--camera-height must be > 0 m and finite, got {camera_height_m}")
        if images.is_dir():
            paths = sorted(p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not paths:
                raise Charm3rError(f"{images}: no images ({'/'.join(IMAGE_SUFFIXES)})")
        elif images.is_file():
            paths = [images]
        else:
            raise Charm3rError(f"{images}: no such image or folder")
        if not calib.exists():
            raise Charm3rError(f"{calib}: no such calib file or folder")
        problems, self.samples, cache = [], [], {}
        for p in paths:
            try:
                self.samples.append(self._sample(p, calib, camera_height_m, cache, require_height))
            except DataFormatError as exc:
                problems.append(str(exc))
        if problems:
            raise Charm3rError(f"{len(problems)} of {len(paths)} inputs are bad, nothing was predicted:\n  "
                               + "\n  ".join(problems))

    @staticmethod
    def _sample(p: Path, calib: Path, camera_height_m, cache: dict, require_height: bool) -> Sample:
        from ..errors import GeometryError

        cpath = calib / f"{p.stem}.txt" if calib.is_dir() else calib
        if cpath not in cache:
            if not cpath.is_file():
                raise DataFormatError(f"no calib for image {p.name}", path=cpath)
            cache[cpath] = read_calib(cpath)
        c = cache[cpath]
        if camera_height_m is None and c.gd_to_cam is None and not require_height:
            camera_height_m = BASE_HEIGHT_M
        if camera_height_m is None and c.gd_to_cam is None:
            raise DataFormatError("calib has no gd_to_cam line to give the camera height; pass --camera-height",
                                  path=cpath)
        try:
            camera = c.camera(height_override_m=camera_height_m)
        except GeometryError as exc:
            raise DataFormatError(f"bad camera: {exc}", path=cpath) from None
        if not camera.cam_height_m > 0:
            raise DataFormatError(f"camera height must be > 0 m, got {camera.cam_height_m:.4f}", path=cpath)
        read_image(p)  # every image decoded before anything is predicted or written
        return Sample(frame_id=p.stem, image_path=p, calib=c, camera=camera, objects=[])

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> Sample:
        return self.samples[index]

    def __iter__(self):
        return iter(self.samples)
