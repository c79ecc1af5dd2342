"""Run configuration: YAML files validated into frozen dataclasses.

A config file has one section per dataclass below (``data``, ``model``, ``augment``, ``targets``,
``optim``, ``loss``, ``train``, ``test``); every key is optional and defaults to the field's value.
An unknown or mistyped key, or a value of the wrong type, is an error that names the file and key.
``--set section.key=value`` overrides (values parsed as YAML) go through the same validation.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .._config import build_dataclass
from ..data.augment import AugmentConfig
from ..data.targets import TargetConfig
from ..errors import ConfigError, check_choice, check_number
from ..geometry import BASE_HEIGHT_M
from ..model import DetectorConfig


@dataclass(frozen=True)
class DataConfig:
    """Training data: a multi-height root (``charm3r generate`` / the authors' CARLA layout) and the
    heights (inches) to train on; images are resized to ``input_wh`` (K follows). ``image_set``
    names a file of frame ids to use instead of ``ROOT/ImageSets/<split>.txt``; ``max_frames`` keeps
    only the first frames of each height (quick runs, overfitting checks)."""

    root: str = "data/demo"
    train_heights: tuple[int, ...] = (0,)
    split: str = "train"
    input_wh: tuple[int, int] = (448, 192)
    base_height_m: float = BASE_HEIGHT_M
    max_frames: int | None = None
    image_set: str | None = None

    def __post_init__(self):
        if not self.train_heights:
            raise ValueError("train_heights must name at least one height")
        if any(v <= 0 or v % 32 for v in self.input_wh):
            raise ValueError(f"input_wh must be positive multiples of 32, got {list(self.input_wh)}")
        check_number("base_height_m", self.base_height_m, gt=0)
        check_number("max_frames", self.max_frames, ge=1)


@dataclass(frozen=True)
class OptimConfig:
    """Adam with the paper's schedule: cosine warm-up from ``warmup_start_lr``, then x``lr_gamma``
    at each epoch of ``lr_steps``. ``batch_size`` is the global batch (split over processes)."""

    epochs: int = 140
    batch_size: int = 64
    lr: float = 1.25e-3
    weight_decay: float = 1e-5
    warmup_epochs: int = 5
    warmup_start_lr: float = 1e-5
    lr_steps: tuple[int, ...] = (90, 120)
    lr_gamma: float = 0.1
    grad_clip_norm: float | None = None

    def __post_init__(self):
        check_number("epochs", self.epochs, ge=1)
        check_number("batch_size", self.batch_size, ge=1)
        check_number("lr", self.lr, gt=0)
        check_number("weight_decay", self.weight_decay, ge=0)
        check_number("warmup_epochs", self.warmup_epochs, ge=0)
        check_number("warmup_start_lr", self.warmup_start_lr, gt=0)
        check_number("lr_gamma", self.lr_gamma, gt=0)
        check_number("grad_clip_norm", self.grad_clip_norm, gt=0)
        for step in self.lr_steps:
            check_number("lr_steps", step, ge=1)


@dataclass(frozen=True)
class LossConfig:
    """Loss weights. ``htl``: GUP's hierarchical task learning over a ``htl_window``-epoch window
    (``htl_rule``: ``gup``, its exact rule, or ``inverted``, the rule of this toolkit's earlier
    versions, for the ablation; ``charm3r.train.objective.HierarchicalTaskWeights``);
    ``branch_weight``: weight of the extra per-branch depth losses (``charm3r_aux``; 0 = off);
    ``bottom_weight``: weight of an L1 loss (in units of the 2D box height) on the ground branch's
    bottom-centre row ``v_b`` against the projected GT bottom centre (ours, not the paper's; 0 = off;
    ignored by ``regress`` models, which have no ground branch)."""

    htl: bool = True
    htl_window: int = 5
    htl_rule: str = "gup"
    branch_weight: float = 0.0
    bottom_weight: float = 0.0

    def __post_init__(self):
        check_number("htl_window", self.htl_window, ge=3)
        check_choice("htl_rule", self.htl_rule, ("gup", "inverted"))
        check_number("branch_weight", self.branch_weight, ge=0)
        check_number("bottom_weight", self.bottom_weight, ge=0)


@dataclass(frozen=True)
class RunConfig:
    """``seed``; ``rois``: the training ROIs, ``predicted`` (GUP: the 2D boxes the heads predict at the GT
    heatmap centres, so the depth loss reaches size2d and the 3D heads learn on the boxes they meet
    at test) or ``gt`` (the GT 2D boxes, this toolkit's earlier recipe); ``workers``: data-loader processes; ``amp``: mixed precision of the backbone and neck (float16
    on CUDA, bfloat16 on CPUs with bfloat16 kernels, else off; a resumed run keeps its checkpoint's
    precision, and the environment variable CHARM3R_PRECISION pins a new one: ``loop.run_precision``);
    ``checkpoint_every_steps``: also checkpoint inside an epoch (0 = at epoch ends only);
    ``snapshot_every_steps``: keep the model every that many steps as ``snapshots/stepNNNNNNN.pt``
    (a learning curve's points; 0 = none)."""

    seed: int = 0
    rois: str = "predicted"
    workers: int = 2
    amp: bool = True
    log_every_steps: int = 10
    checkpoint_every_steps: int = 0
    snapshot_every_steps: int = 0

    def __post_init__(self):
        check_choice("rois", self.rois, ("predicted", "gt"))
        check_number("workers", self.workers, ge=0)
        check_number("log_every_steps", self.log_every_steps, ge=1)
        check_number("checkpoint_every_steps", self.checkpoint_every_steps, ge=0)
        check_number("snapshot_every_steps", self.snapshot_every_steps, ge=0)


@dataclass(frozen=True)
class TestConfig:
    """Decoding: ``topk`` peaks per image, detections kept above ``score_threshold``."""

    topk: int = 50
    score_threshold: float = 0.05
    batch_size: int = 8

    def __post_init__(self):
        check_number("topk", self.topk, ge=1)
        check_number("score_threshold", self.score_threshold, ge=0)
        check_number("batch_size", self.batch_size, ge=1)


@dataclass(frozen=True)
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    model: DetectorConfig = field(default_factory=DetectorConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    targets: TargetConfig = field(default_factory=TargetConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: RunConfig = field(default_factory=RunConfig)
    test: TestConfig = field(default_factory=TestConfig)

    def __post_init__(self):
        from ..model.ground import FUSED_DEPTH_MODES

        if (self.model.alpha_grad == "bottom" and self.loss.bottom_weight == 0
                and self.model.depth_mode in FUSED_DEPTH_MODES + ("ground",)):
            raise ValueError("model.alpha_grad: bottom trains alpha from the bottom-centre term only; "
                             "set loss.bottom_weight > 0")

    def inert_settings(self) -> set[str]:
        """The ``section.key`` settings that change nothing this config trains or predicts, given the
        rest of it: ``model.ground_logvar`` where the depth and its log-variance ignore the ground
        branch (``regress``) and no branch loss reads it (``loss.branch_weight: 0``). A study that
        sets one for every method may reuse the models it cannot reach.

        >>> sorted(Config(model=DetectorConfig(depth_mode="regress")).inert_settings())
        ['model.ground_logvar']
        >>> Config().inert_settings()  # the default depth mode, charm3r, reads the ground branch
        set()
        """
        if self.model.depth_mode == "regress" and self.loss.branch_weight == 0:
            return {"model.ground_logvar"}
        return set()

    def to_dict(self) -> dict:
        def plain(v):
            if isinstance(v, tuple):
                return [plain(x) for x in v]
            return v
        return {f.name: {k: plain(v) for k, v in dataclasses.asdict(getattr(self, f.name)).items()}
                for f in dataclasses.fields(self)}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def config_from_dict(values: dict, *, source: str = "config") -> Config:
    try:
        return build_dataclass(Config, values or {}, "")
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def apply_overrides(values: dict, overrides: list[str]) -> dict:
    """Apply ``section.key=value`` strings (values parsed as YAML) to a nested dict (copied)."""
    import copy

    values = copy.deepcopy(values or {})
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if len(parts) != 2 or not all(parts):
            raise ConfigError(f"--set {item!r}: the key must be section.key, e.g. model.depth_mode")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: {exc}") from None
        section = values.setdefault(parts[0], {})
        if not isinstance(section, dict):
            raise ConfigError(f"--set {item!r}: {parts[0]} is not a section")
        section[parts[1]] = value
    return values


def load_config(path: str | os.PathLike, overrides: list[str] | None = None) -> Config:
    """Read a YAML config, apply ``--set`` overrides, validate."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    overrides = list(overrides or [])
    try:
        return config_from_dict(apply_overrides(values, overrides), source=str(path))
    except ConfigError:
        # blame the first --set that makes a valid file invalid, or the file itself
        config_from_dict(values, source=str(path))
        for k in range(1, len(overrides) + 1):
            try:
                config_from_dict(apply_overrides(values, overrides[:k]), source=str(path))
            except ConfigError as exc:
                message = str(exc).removeprefix(f"{path}: ")
                raise ConfigError(f"--set {overrides[k - 1]}: {message}") from None
        raise
