"""``charm3r train``: one process on a CPU or GPU, or many under ``torchrun`` (DDP), resumable.

A run folder holds ``config.yaml`` (the validated config), ``log.csv`` (losses, task weights,
learning rate and speed every ``log_every_steps``), ``last.pt`` (the latest checkpoint, written
atomically at each epoch end and every ``checkpoint_every_steps``) and, when done, ``model.pt`` (the
final epoch, as the paper's recipe). ``resume=True`` continues from ``last.pt`` exactly: the data
order and augmentation are functions of (seed, epoch, index) and the learning rate of the step.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import signal
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.profiler import record_function

from .._io import atomic_write_bytes, atomic_write_text
from ..data.targets import TARGET_CLASSES
from ..errors import ConfigError, NonFiniteError
from ..model import Detector
from .config import Config, config_from_dict
from .data import (EpochSampler, RunSampler, TrainSet, alpha_prior_from_labels, input_focal_px,
                   label_sizes_from_labels, run_frames, training_objects)
from .objective import TERMS, ConstantWeights, HierarchicalTaskWeights, gather_rois, loss_options, loss_terms

CHECKPOINT_VERSION = 1
log = logging.getLogger(__name__)


def _leave_quietly_on_sigterm(worker_id: int) -> None:
    """A data-loader worker that gets SIGTERM exits with status 0. PyTorch's own worker handler does
    that only when the sender is its parent; from anyone else (``kill -TERM -PGID``, ``pkill``) the
    worker dies of the signal and the main process, stopping for the same signal, would end with
    "DataLoader worker ... killed by signal" in place of the resume hint. The main process is what
    reports the stop; a worker has nothing to keep. The data order does not depend on this."""
    signal.signal(signal.SIGTERM, lambda signum, frame: os._exit(0))


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def resolve_device(name: str = "auto", dist: Dist | None = None) -> torch.device:
    """``auto``: CUDA when present (one GPU per process under torchrun), else the CPU."""
    dist = dist or Dist()
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda: no CUDA device is available")
        return torch.device("cuda", dist.local_rank % torch.cuda.device_count())
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"--device {name!r}: not a device (auto, cpu, cuda, cuda:N)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: no CUDA device is available")
    return dev


def init_distributed(device_name: str = "auto") -> tuple[Dist, torch.device]:
    """Join the process group that ``torchrun`` describes in the environment (NCCL on GPUs, gloo on CPUs)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    dist = Dist(rank=int(os.environ.get("RANK", "0")), world=world, local_rank=int(os.environ.get("LOCAL_RANK", "0")))
    device = resolve_device(device_name, dist)
    if world > 1 and not torch.distributed.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        torch.distributed.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return dist, device


def autocast_dtype(dev: torch.device) -> torch.dtype | None:
    """The mixed-precision type of ``train.amp`` on ``dev``: float16 on CUDA (with a gradient
    scaler), bfloat16 on a CPU whose oneDNN has bfloat16 kernels (AVX512-BF16 or AMX; about 1.1x
    faster training steps here, benchmarks/speed.py), else None (float32). Only the backbone and neck run in it; the heads stay float32."""
    if dev.type == "cuda":
        return torch.float16
    if dev.type == "cpu" and torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return torch.bfloat16
    return None


PRECISION_ENV = "CHARM3R_PRECISION"
_DTYPES = {"float32": None, "bfloat16": torch.bfloat16, "float16": torch.float16}


def precision_name(dtype: torch.dtype | None) -> str:
    """The name a checkpoint records for an autocast type (``None``: no autocast, ``float32``)."""
    return str(dtype or torch.float32).removeprefix("torch.")


def run_precision(dev: torch.device, recorded: str | None = None) -> torch.dtype | None:
    """The autocast type a run with ``train.amp`` trains in on ``dev``. A resumed run goes on in the
    precision its checkpoint records (``recorded``) wherever this machine has it, so that a run moved
    between machines stays one precision's result; float32 is always there. Otherwise the
    environment variable CHARM3R_PRECISION (``auto``, ``float32``, ``bfloat16``, ``float16``) pins it,
    which keeps a study begun on one kind of machine in one precision on another; unset or ``auto``,
    it is ``autocast_dtype(dev)``.

    >>> run_precision(torch.device("cpu"), "float32") is None
    True
    """
    machine = autocast_dtype(dev)
    has = {"float32", precision_name(machine)}
    if recorded in has:
        return _DTYPES[recorded]
    wanted = os.environ.get(PRECISION_ENV, "auto")
    if wanted == "auto" or recorded is not None:
        return machine
    if wanted not in _DTYPES:
        raise ConfigError(f"{PRECISION_ENV}={wanted!r}: not one of auto, {', '.join(_DTYPES)}")
    if wanted not in has:
        raise ConfigError(f"{PRECISION_ENV}={wanted!r}: this machine's {dev.type} trains in "
                          f"{' or '.join(sorted(has))} only")
    return _DTYPES[wanted]


def learning_rate(cfg, step: int, steps_per_epoch: int) -> float:
    """Cosine warm-up from ``warmup_start_lr`` to ``lr`` over ``warmup_epochs``, then step decay."""
    o = cfg.optim
    epoch_f = step / steps_per_epoch
    if epoch_f < o.warmup_epochs:
        return o.warmup_start_lr + (o.lr - o.warmup_start_lr) * (1 - math.cos(math.pi * epoch_f / o.warmup_epochs)) / 2
    epoch = step // steps_per_epoch
    return o.lr * o.lr_gamma ** sum(epoch >= s for s in o.lr_steps)


def build_optimizer(model: torch.nn.Module, cfg) -> torch.optim.Optimizer:
    """Adam; weight decay on weights, none on biases and norm parameters."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (no_decay if p.ndim <= 1 else decay).append(p)
    return torch.optim.Adam([{"params": decay, "weight_decay": cfg.optim.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=cfg.optim.lr)


def _save(path: Path, obj) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"checkpoint not found: {path}")
    try:
        # tensors and plain containers only: a crafted pickle cannot run code here
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file, or one holding other objects
        raise ConfigError(f"{path}: not a charm3r checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise ConfigError(f"{path}: not a charm3r checkpoint")
    return ckpt


def config_differences(saved: dict, cfg: Config, *, source: str) -> list[str]:
    """The ``section.key`` names where a checkpoint's saved config and ``cfg`` differ (the saved one
    validated first, so that keys added since it was written take their defaults), but for those that
    cannot reach what ``cfg`` trains or predicts (:meth:`Config.inert_settings`)."""
    old, new = config_from_dict(saved, source=source).to_dict(), cfg.to_dict()
    inert = cfg.inert_settings()
    return [f"{s}.{k}" for s in new for k in new[s]
            if old.get(s, {}).get(k) != new[s][k] and f"{s}.{k}" not in inert]


def model_from_checkpoint(path, device="cpu", *, loaded: dict | None = None) -> tuple[Detector, Config]:
    """The detector and config saved in ``path``; ``loaded`` is that file's ``load_checkpoint`` if the
    caller has already read it."""
    ckpt = load_checkpoint(path) if loaded is None else loaded
    cfg = config_from_dict(ckpt["config"], source=str(path))
    bad = [k for k, v in ckpt["model"].items()
           if isinstance(v, torch.Tensor) and v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise NonFiniteError(f"{path}: {len(bad)} of {len(ckpt['model'])} tensors hold NaN or inf "
                             f"(first: {bad[0]}); the training that wrote it diverged")
    model = Detector(config=cfg.model, load_backbone_weights=False)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        raise ConfigError(f"{path}: its weights do not fit the model its config describes ({exc})") from None
    return model.to(device).eval(), cfg


def _log_rows(path: Path, keep_until_step: int) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) <= keep_until_step]


def run_step(net, model: Detector, batch: dict, optimizer, scaler, weights, cfg: Config, *, lr: float,
             amp_dtype=None, check_loss: bool = True) -> tuple[torch.Tensor, dict]:
    """One optimiser step on a batch already on the device, as detectron2's ``SimpleTrainer.run_step``:
    the ROIs, the forward pass (``net``: ``model`` or its DDP wrapper), the weighted loss, backward,
    the optional gradient clipping and the step. Returns the loss and the per-task terms.

    Nothing non-finite reaches the weights: NaN or inf ROI boxes, loss (checked before ``backward``
    when ``check_loss``; under DDP every rank stops at the gradients instead) or gradients (unless
    float16's ``GradScaler``, which skips such steps by design, is on) raise :class:`NonFiniteError`
    with ``what`` and ``terms`` attributes, before the optimiser step."""
    for g in optimizer.param_groups:
        g["lr"] = lr
    with record_function("step.forward"):  # the stages, by name, for torch.profiler (benchmarks/speed.py)
        boxes, cls, mask, cells = gather_rois(batch, cfg.train.rois)
        try:
            with torch.autocast(device_type=batch["image"].device.type, dtype=amp_dtype,
                                enabled=amp_dtype is not None):
                out = net(batch["image"], boxes, cls, batch["K"], batch["cam_height"], roi_cells=cells,
                          cam_pitch_rad=batch.get("cam_pitch") if cfg.model.ground_pitch else None)
        except NonFiniteError as exc:
            raise _non_finite(f"forward pass ({exc})", None) from None
        terms = loss_terms(out, batch, stride=model.roi.stride, **loss_options(cfg.loss, cfg.model.depth_mode))
        loss = sum(weights.weights[k] * terms[k] for k in TERMS)
    if check_loss and not torch.isfinite(loss):
        raise _non_finite("loss", terms)
    with record_function("step.backward"):
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
    with record_function("step.optimizer"):
        if cfg.optim.grad_clip_norm:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip_norm)
        if not scaler.is_enabled() and not _gradients_finite(model):
            raise _non_finite("gradient", terms)
        scaler.step(optimizer)
        scaler.update()
    return loss, terms


def _non_finite(what: str, terms) -> NonFiniteError:
    exc = NonFiniteError(f"non-finite {what}")
    exc.what, exc.terms = what, terms
    return exc


class _Run:
    """The state of one training run in one process: model, optimiser, data, progress counters,
    and the files of its run folder (checkpoints, log, snapshots)."""

    def __init__(self, cfg: Config, out: Path, dist: Dist, dev, *, resume: bool):
        self.cfg, self.out, self.dist, self.dev = cfg, out, dist, dev
        self.last, self.final, self.log_path = out / "last.pt", out / "model.pt", out / "log.csv"
        ckpt = self._resumable(resume)
        frames = run_frames(cfg)  # bad data stops the run before anything is written
        if dist.main:
            out.mkdir(parents=True, exist_ok=True)
            atomic_write_text(out / "config.yaml", cfg.to_yaml())
        torch.manual_seed(cfg.train.seed)
        self.model = Detector(config=cfg.model).to(dev)
        if dist.world > 1 and dev.type == "cuda":  # batch statistics over all GPUs (no CPU kernel for this)
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.optimizer = build_optimizer(self.model, cfg)
        self.amp_dtype = run_precision(dev, ckpt and ckpt.get("precision")) if cfg.train.amp else None
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.weights = (HierarchicalTaskWeights(total_epochs=cfg.optim.epochs, window=cfg.loss.htl_window,
                                                rule=cfg.loss.htl_rule) if cfg.loss.htl else ConstantWeights())
        self.dataset = TrainSet(frames, input_wh=cfg.data.input_wh, augment=cfg.augment, targets=cfg.targets,
                                seed=cfg.train.seed)
        self.steps_per_epoch = EpochSampler.steps_per_epoch(len(self.dataset), cfg.optim.batch_size)
        objects = training_objects(frames, cfg.targets)  # the labels, read once
        # the focal length the network learns at (predict warns on images far from it)
        self.meta = {"version": CHECKPOINT_VERSION, "config": cfg.to_dict(),
                     "input_focal_px": statistics.median(input_focal_px(f[0], cfg.data.input_wh) for f in frames),
                     # the size priors of the camera-height estimator (charm3r.engine.height)
                     "label_sizes_hwl": label_sizes_from_labels(objects),
                     # the backbone's and neck's arithmetic, a property of the machine (run_precision):
                     # the same config trains to other weights in another precision
                     "precision": precision_name(self.amp_dtype)}
        if ckpt is None and cfg.model.alpha_init == "labels" and cfg.model.depth_mode != "regress":
            self._alpha_from_labels(objects)
        self.epoch, self.step_in_epoch, self.sums, self.counts = 0, 0, {k: 0.0 for k in TERMS}, 0
        if ckpt is not None:
            self._load(ckpt)
        self.step = self.epoch * self.steps_per_epoch + self.step_in_epoch
        self.log_rows = _log_rows(self.log_path, self.step) if dist.main else []
        self.net = self.model
        if dist.world > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[dev.index] if dev.type == "cuda" else None)

    def _resumable(self, resume: bool):
        if not self.last.exists():
            return None
        if not resume:
            raise ConfigError(f"{self.out} already holds a run; pass --resume to continue it or choose another --out")
        ckpt = load_checkpoint(self.last)
        diff = config_differences(ckpt["config"], self.cfg, source=str(self.last))
        if diff:
            raise ConfigError(f"{self.last}: the run was started with another config (differs in {', '.join(diff)})")
        return ckpt

    def _alpha_from_labels(self, objects) -> None:
        prior, counts = alpha_prior_from_labels(objects, mode=self.cfg.model.alpha_mode)
        with torch.no_grad():
            self.model.alpha_prior.copy_(torch.tensor(prior))
        if self.dist.main:
            log.info("alpha starts at the training labels' medians: %s",
                     ", ".join(f"{c} {a:.3f} (n = {n})" for c, a, n in zip(TARGET_CLASSES, prior, counts)))

    def _load(self, ckpt: dict) -> None:
        was = ckpt.get("precision")  # absent in checkpoints written before it was recorded
        if was is not None and was != self.meta["precision"]:
            log.warning("%s was trained in %s, which this machine lacks; it goes on in %s, so the run is "
                        "no longer one precision's result", self.last, was, self.meta["precision"])
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scaler.load_state_dict(ckpt["scaler"])
        self.weights.load_state_dict(ckpt["task_weights"])
        self.epoch, self.step_in_epoch = ckpt["epoch"], ckpt["step_in_epoch"]
        self.sums, self.counts = dict(ckpt["loss_sums"]), ckpt["loss_count"]

    def loader(self, end_epoch: int):
        """One loader over every remaining epoch, so its worker processes start once."""
        cfg, dist = self.cfg, self.dist
        sampler = RunSampler(len(self.dataset), batch_size=cfg.optim.batch_size, seed=cfg.train.seed,
                             first_epoch=self.epoch, end_epoch=end_epoch, rank=dist.rank, world=dist.world,
                             start_step=self.step_in_epoch)
        loader = torch.utils.data.DataLoader(self.dataset, batch_size=cfg.optim.batch_size // dist.world,
                                             sampler=sampler, num_workers=cfg.train.workers,
                                             pin_memory=self.dev.type == "cuda", drop_last=False,
                                             worker_init_fn=_leave_quietly_on_sigterm)
        return loader if self.epoch < end_epoch else []

    def checkpoint(self) -> None:
        if not self.dist.main:
            return
        _save(self.last, {**self.meta, "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                          "scaler": self.scaler.state_dict(), "task_weights": self.weights.state_dict(),
                          "epoch": self.epoch, "step_in_epoch": self.step_in_epoch,
                          "loss_sums": self.sums, "loss_count": self.counts})
        _write_log(self.log_path, self.log_rows)

    def diverged(self, exc: NonFiniteError) -> NonFiniteError:
        kept = f"{self.last} keeps the last checkpoint" if self.last.is_file() else "no checkpoint was written yet"
        terms = exc.terms
        shown = f" (loss terms: {', '.join(f'{k} {float(v):.4g}' for k, v in terms.items())})" if terms else ""
        return NonFiniteError(
            f"training stopped at step {self.step} (epoch {self.epoch}): a non-finite {exc.what}, before the "
            f"optimiser step, so no weight changed{shown}; {kept}. Lower optim.lr or set optim.grad_clip_norm.")

    def after_step(self, loss, terms: dict, lr: float, rate: float) -> bool:
        """Counters, log row, snapshot and checkpoints of a finished step; True at an epoch's end."""
        cfg = self.cfg
        for k in TERMS:
            self.sums[k] += float(terms[k].detach())
        self.counts += 1
        self.step += 1
        self.step_in_epoch += 1
        epoch_done = self.step_in_epoch == self.steps_per_epoch
        if self.dist.main and (self.step % cfg.train.log_every_steps == 0 or epoch_done):
            self.log_rows.append({"epoch": self.epoch, "step": self.step, "lr": f"{lr:.6g}",
                                  "loss": f"{float(loss.detach()):.5f}",
                                  **{k: f"{float(terms[k].detach()):.5f}" for k in TERMS},
                                  **{f"w_{k}": f"{self.weights.weights[k]:.4f}" for k in TERMS},
                                  "images_per_s": f"{rate:.2f}"})
        if self.dist.main and cfg.train.snapshot_every_steps and self.step % cfg.train.snapshot_every_steps == 0:
            _save(self.out / "snapshots" / f"step{self.step:07d}.pt",
                  {**self.meta, "model": self.model.state_dict(), "epoch": self.epoch, "step": self.step})
        if cfg.train.checkpoint_every_steps and self.step % cfg.train.checkpoint_every_steps == 0 and not epoch_done:
            self.checkpoint()
        if epoch_done:
            self.weights.end_epoch(self.epoch, _epoch_means(self.sums, self.counts, self.dist, self.dev))
            self.epoch, self.step_in_epoch, self.sums, self.counts = self.epoch + 1, 0, {k: 0.0 for k in TERMS}, 0
            self.checkpoint()
        return epoch_done

    def finish(self) -> None:
        if self.dist.world > 1:
            # DDP keeps parameters equal; BatchNorm running statistics are rank 0's from the next forward
            # on, so hand them over now and every process ends with the weights that are saved
            for buf in self.model.buffers():
                torch.distributed.broadcast(buf, 0)
        if self.epoch >= self.cfg.optim.epochs and self.dist.main:
            _save(self.final, {**self.meta, "model": self.model.state_dict(), "epoch": self.epoch})


def train(cfg: Config, out_dir, *, resume: bool = False, device: str = "auto", progress: bool = True,
          on_step=None, on_end=None, max_epochs: int | None = None) -> Path:
    """Train ``cfg`` into ``out_dir``; returns the path of ``model.pt``.

    ``on_step(step)`` is called after each optimiser step (tests use it to interrupt a run),
    ``on_end(model)`` in every process at the end;
    ``max_epochs`` stops early after that many epochs (the checkpoint stays resumable).
    """
    from tqdm import tqdm

    dist, dev = init_distributed(device)
    run = _Run(cfg, Path(out_dir), dist, dev, resume=resume)
    end_epoch = cfg.optim.epochs if max_epochs is None else min(cfg.optim.epochs, max_epochs)
    bar = tqdm(total=cfg.optim.epochs * run.steps_per_epoch, initial=run.step, desc="train", unit="step",
               disable=not (progress and dist.main), dynamic_ncols=True)
    run.net.train()
    t0, seen = time.perf_counter(), 0
    for batch in run.loader(end_epoch):
        batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
        lr = learning_rate(cfg, run.step, run.steps_per_epoch)
        try:
            loss, terms = run_step(run.net, run.model, batch, run.optimizer, run.scaler, run.weights, cfg, lr=lr,
                                   amp_dtype=run.amp_dtype, check_loss=dist.world == 1)
        except NonFiniteError as exc:
            raise run.diverged(exc) from None
        seen += batch["image"].shape[0] * dist.world
        epoch = run.epoch
        if run.after_step(loss, terms, lr, seen / max(time.perf_counter() - t0, 1e-9)):
            t0, seen = time.perf_counter(), 0
        bar.update(1)
        if dist.main and run.log_rows and run.log_rows[-1]["step"] == run.step:
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}", depth=f"{float(terms['depth'].detach()):.3f}",
                            epoch=epoch)
        if on_step is not None:
            on_step(run.step)
    bar.close()
    run.finish()
    if on_end is not None:
        on_end(run.model)
    if dist.world > 1:
        torch.distributed.barrier()
    return run.final


def _gradients_finite(model: torch.nn.Module) -> bool:
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    return not grads or bool(torch.isfinite(torch.stack([torch.linalg.vector_norm(g.float()) for g in grads])).all())


def _epoch_means(sums: dict, count: int, dist: Dist, dev) -> dict:
    vals = torch.tensor([sums[k] for k in TERMS] + [float(count)], dtype=torch.float64)
    if dist.world > 1:
        if dev.type == "cuda":
            vals = vals.to(dev)
        torch.distributed.all_reduce(vals)
        vals = vals.cpu()
    n = max(float(vals[-1]), 1.0)
    return {k: float(v) / n for k, v in zip(TERMS, vals[:-1])}


def _write_log(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())
