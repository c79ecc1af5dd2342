"""Tensors for the network: image normalisation, resizing with the intrinsics, training samples.

Augmentation is drawn from a generator seeded by ``(seed, epoch, index)``, so a sample's augmentation
does not depend on the number of loader workers or processes, and a resumed run sees the same images.
"""

from __future__ import annotations

import numpy as np
import torch

from ..data import MultiHeightDataset, Sample
from ..geometry import BASE_HEIGHT_M
from ..data.kitti import shift_objects
from ..errors import DataFormatError
from ..data.augment import AugmentConfig, random_augment, scale_shift_affine, warp_sample
from ..data.targets import TargetConfig, build_targets, keep_for_training

from ..model.pretrained import IMAGENET_MEAN as _MEAN, IMAGENET_STD as _STD

# the backbones' input statistics (those the packaged ImageNet weights expect)
IMAGENET_MEAN = np.array(_MEAN, np.float32)
IMAGENET_STD = np.array(_STD, np.float32)


def to_input_tensor(image: np.ndarray) -> torch.Tensor:
    """``(H, W, 3) uint8`` -> ``(3, H, W)`` float, ImageNet-normalised."""
    x = (image.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


def resize_to_input(image: np.ndarray, K: np.ndarray, objects, input_wh):
    """Resize a whole image to ``input_wh``; returns image, ``K' = A K``, objects and the 2x3 ``A``."""
    h, w = image.shape[:2]
    A = scale_shift_affine((w, h), input_wh)
    if (w, h) == tuple(input_wh):
        return image, K, objects, A
    image, K, objects = warp_sample(image, K, objects, A, input_wh)
    return image, K, objects, A


def training_objects(datasets, targets: TargetConfig) -> list:
    """``(sample, object)`` for every labelled object of the frames that the training targets keep,
    in the camera frame: the labels read once for :func:`alpha_prior_from_labels` and
    :func:`label_sizes_from_labels`."""
    out = []
    for ds in datasets:
        for i in range(len(ds)):
            s = ds[i]
            out += [(s, o) for o in shift_objects(s.objects, s.calib.offset_m) if keep_for_training(o, targets)]
    return out


def alpha_prior_from_labels(objects, *, mode: str, min_lever_px: float = 0.5):
    """Per class (``TARGET_CLASSES`` order), the median over the training labels of the alpha that
    puts CHARM3R's bottom centre ``v_b`` (eq. 4, GT boxes and projected GT 3D centres) on the
    projected GT bottom centre; and the number of objects behind each. ``objects``: the
    :func:`training_objects` pairs; with ``mode="product"`` those whose lever ``|v_c - v_c2d|`` is under
    ``min_lever_px`` are left out (their alpha is ill-defined). A class without objects gets 0."""
    from ..data.targets import TARGET_CLASSES
    from ..geometry import box3d_center, project_points
    from ..model.ground import fit_alpha

    cls, v_c, v_b, v_c2d, h2d = [], [], [], [], []
    for s, o in objects:
        cls.append(TARGET_CLASSES.index(o.cls))
        v_c.append(project_points(box3d_center(o.location, o.dims_hwl), s.calib.K)[1])
        v_b.append(project_points(o.location, s.calib.K)[1])
        v_c2d.append((o.box2d[1] + o.box2d[3]) / 2)
        h2d.append(o.box2d[3] - o.box2d[1])
    cls, v_c, v_b, v_c2d, h2d = (np.asarray(x, np.float64) for x in (cls, v_c, v_b, v_c2d, h2d))
    ok = np.abs(v_c - v_c2d) >= min_lever_px if mode == "product" else np.ones(len(cls), bool)
    alpha = fit_alpha(v_b[ok], v_c[ok], v_c2d[ok], h2d[ok], mode=mode)
    per_class = [alpha[cls[ok] == k] for k in range(len(TARGET_CLASSES))]
    return [float(np.median(a)) if len(a) else 0.0 for a in per_class], [len(a) for a in per_class]


def label_sizes_from_labels(objects) -> dict[str, list[float]]:
    """Per class, the mean 3D size ``[h, w, l]`` (metres) of the :func:`training_objects` pairs'
    labels (classes without any are left out): the size priors of the camera-height estimator
    (:mod:`charm3r.engine.height`), saved with each checkpoint."""
    sums: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    for _, o in objects:
        sums[o.cls] = sums.get(o.cls, np.zeros(3)) + np.asarray(o.dims_hwl, np.float64)
        counts[o.cls] = counts.get(o.cls, 0) + 1
    return {c: [round(float(x), 4) for x in sums[c] / counts[c]] for c in sorted(sums)}


def input_focal_px(sample: Sample, input_wh) -> float:
    """The focal length (px, rows) of ``sample`` as the network sees it, after the resize to
    ``input_wh`` (the image header is read, not the pixels)."""
    from PIL import Image

    with Image.open(sample.image_path) as im:
        wh = im.size
    return float(scale_shift_affine(wh, input_wh)[1, 1] * sample.calib.K[1, 1])


def training_frames(root, heights, *, split: str = "train", base_height_m: float = BASE_HEIGHT_M,
                    max_frames: int | None = None, image_set=None) -> list:
    """The frames of ``split`` at each height (inches), as lazily-loading datasets: those listed in
    ``image_set`` when given, the first ``max_frames`` only when given."""
    from ..data import read_image_set

    ids = read_image_set(image_set) if image_set else None
    out = []
    for h in heights:
        ds = MultiHeightDataset(root, split=split, dh_inches=h, base_height_m=base_height_m)
        if ids is not None:
            missing = sorted(set(ids) - set(ds.frame_ids))
            if missing:
                raise DataFormatError(f"frames {missing[:5]} are not in the {split} split of {root}",
                                      path=image_set)
            ds.frame_ids = list(ids)
        out.append(ds.restricted(max_frames=max_frames).require_labels("training needs labels"))
    return out


def run_frames(cfg) -> list:
    """The training frames a run config's ``data`` section names (:func:`training_frames`)."""
    d = cfg.data
    return training_frames(d.root, d.train_heights, split=d.split, base_height_m=d.base_height_m,
                           max_frames=d.max_frames, image_set=d.image_set)


class TrainSet(torch.utils.data.Dataset):
    """Training samples over several frame datasets. Indexed by ``(epoch, index)`` pairs.

    Each item: ``image (3, H, W)``, ``K (3, 3)``, ``cam_height`` and ``cam_pitch`` (radians,
    positive looking down) of the augmented image, and the
    targets of :func:`~charm3r.data.targets.build_targets` as tensors.
    """

    def __init__(self, datasets, *, input_wh, augment: AugmentConfig | None, targets: TargetConfig, seed: int):
        self.datasets = list(datasets)
        self.offsets = np.cumsum([0] + [len(d) for d in self.datasets])
        self.input_wh = tuple(input_wh)
        self.augment, self.targets, self.seed = augment, targets, seed

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def sample(self, index: int) -> Sample:
        d = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return self.datasets[d][index - int(self.offsets[d])]

    def __getitem__(self, key):
        epoch, index = key
        s = self.sample(index)
        image, K, objects = s.image, s.calib.K, shift_objects(s.objects, s.calib.offset_m)
        prefilter = self.targets.filter_on == "original"
        if prefilter:  # GUP: the label rules act on the original labels
            objects = [o for o in objects if keep_for_training(o, self.targets)]
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, epoch, index])
            image, K, objects = random_augment(rng, image, K, objects, self.augment, self.input_wh)
        else:
            image, K, objects, _ = resize_to_input(image, K, objects, self.input_wh)
        t = build_targets(objects, K, image.shape[:2], self.targets, filtered=prefilter)
        item = {k: torch.from_numpy(v) for k, v in t.items()}
        item["image"] = to_input_tensor(image)
        item["K"] = torch.from_numpy(np.asarray(K, np.float32))
        item["cam_height"] = torch.tensor(s.cam_height_m, dtype=torch.float32)
        item["cam_pitch"] = torch.tensor(s.camera.pitch_rad, dtype=torch.float32)  # flips and crops keep it
        return item


class EpochSampler(torch.utils.data.Sampler):
    """The ``(epoch, index)`` keys one process reads in one epoch, from batch ``start_step`` on.

    The epoch's order is a permutation seeded by ``(seed, epoch)``, padded by wrapping to whole global
    batches; process ``rank`` of ``world`` takes its slice of each global batch.
    """

    def __init__(self, n: int, *, batch_size: int, seed: int, epoch: int, rank: int = 0, world: int = 1,
                 start_step: int = 0):
        if batch_size % world:
            raise ValueError(f"batch size {batch_size} is not divisible by the {world} processes")
        self.n, self.batch, self.seed, self.epoch = n, batch_size, seed, epoch
        self.rank, self.world, self.start = rank, world, start_step

    @staticmethod
    def steps_per_epoch(n: int, batch_size: int) -> int:
        return max(1, -(-n // batch_size))

    def _order(self) -> list[int]:
        g = torch.Generator().manual_seed(int(self.seed) * 100_003 + int(self.epoch))
        perm = torch.randperm(self.n, generator=g).tolist()
        total = self.steps_per_epoch(self.n, self.batch) * self.batch
        return (perm * (total // self.n + 1))[:total]

    def __iter__(self):
        order = self._order()
        local = self.batch // self.world
        for step in range(self.start, len(order) // self.batch):
            base = step * self.batch + self.rank * local
            for i in order[base:base + local]:
                yield (self.epoch, i)

    def __len__(self) -> int:
        return (self.steps_per_epoch(self.n, self.batch) - self.start) * (self.batch // self.world)


class RunSampler(torch.utils.data.Sampler):
    """The keys of epochs ``first_epoch .. end_epoch - 1`` in a row (the first from ``start_step``):
    the concatenation of their :class:`EpochSampler` orders, for one loader over a whole run."""

    def __init__(self, n: int, *, batch_size: int, seed: int, first_epoch: int, end_epoch: int, rank: int = 0,
                 world: int = 1, start_step: int = 0):
        self.epochs = [EpochSampler(n, batch_size=batch_size, seed=seed, epoch=e, rank=rank, world=world,
                                    start_step=start_step if e == first_epoch else 0)
                       for e in range(first_epoch, end_epoch)]

    def __iter__(self):
        for e in self.epochs:
            yield from e

    def __len__(self) -> int:
        return sum(len(e) for e in self.epochs)
