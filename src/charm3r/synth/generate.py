"""``charm3r generate``: the rendered multi-height dataset.

Work is split into units, one per scene; a unit renders its scene from each of its split's
``frames_per_scene`` camera poses (``frame_step_m`` apart along the ego lane, as the paper's 10
frames a scene) at every height of its split with the identical object layout and writes, per
frame and height, ``image/NNNNNN.png``, ``calib/NNNNNN.txt``
and (last) ``label/NNNNNN.txt``, each atomically. A unit is done when all its label files exist,
so a killed run started again redoes only unfinished scenes. Every scene's randomness comes from
``SeedSequence(seed, spawn_key=(split, scene))``: the output is the same, byte for byte, whatever
the number of workers or shards.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import re
import signal
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from .._io import TMP_PREFIX, atomic_save_image, atomic_write_json, atomic_write_text
from ..data.datasets import multi_height_dir
from ..data.kitti import calib_from_camera, write_calib, write_label
from ..errors import ConfigError
from ..geometry import INCH_M, PAPER_DH_INCHES, Camera, dh_inches_to_m
from .presets import PRESETS, RenderPreset
from .terrain import DEFAULT_WAVELENGTH_M

SPLIT_CODES = {"train": 0, "val": 1}
SPLIT_STYLES = {"train": "train", "val": "val"}
GROWABLE = ("train_scenes", "val_scenes")  # settings a later run may raise
HEIGHT_KEYS = ("train_heights", "val_heights")  # settings a later run may extend with more heights


def parse_heights(text: str) -> list[int]:
    """``"all"`` (the paper's 11) or comma-separated inches such as ``"-27,0,30"``."""
    text = str(text).strip()
    if text == "all":
        return list(PAPER_DH_INCHES)
    try:
        heights = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ConfigError(f"heights must be 'all' or comma-separated integers (inches), got {text!r}") from None
    if not heights:
        raise ConfigError("no heights given")
    return sorted(set(heights))


def parse_range(text: str, name: str) -> tuple[float, float]:
    """``"low,high"`` in metres, for the argument ``name``."""
    try:
        lo, hi = (float(t) for t in str(text).split(","))
    except ValueError:
        raise ConfigError(f"{name} must look like low,high (metres), got {text!r}") from None
    return lo, hi


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` with 0 <= i < n."""
    try:
        i, n = (int(t) for t in str(text).split("/"))
    except ValueError:
        raise ConfigError(f"--shard must look like i/n, got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ConfigError(f"--shard i/n needs 0 <= i < n, got {text!r}")
    return i, n


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines the dataset's content (saved as ``generate.json``)."""

    preset: str = "cpu"
    train_scenes: int = 20
    val_scenes: int = 10
    train_heights: tuple[int, ...] = (0,)
    val_heights: tuple[int, ...] = tuple(PAPER_DH_INCHES)
    seed: int = 0
    pitch_jitter_deg: float = 0.0
    shadows: bool = True
    train_frames_per_scene: int = 1
    val_frames_per_scene: int = 1
    frame_step_m: float = 3.0
    terrain_m: float = 0.0
    terrain_wavelength_m: tuple[float, float] = DEFAULT_WAVELENGTH_M

    def __post_init__(self):
        for name in ("train_frames_per_scene", "val_frames_per_scene"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.frame_step_m <= 20:
            raise ConfigError(f"frame_step_m must be in (0, 20] m, got {self.frame_step_m}")
        if self.preset not in PRESETS:
            raise ConfigError(f"unknown preset {self.preset!r}; choose from {sorted(PRESETS)}")
        for name in ("train_scenes", "val_scenes"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0")
        if not 0 <= self.pitch_jitter_deg < 20:
            raise ConfigError(f"pitch_jitter_deg must be in [0, 20), got {self.pitch_jitter_deg}")
        if not 0 <= self.terrain_m <= 2:
            raise ConfigError(f"terrain_m must be in [0, 2] m, got {self.terrain_m}")
        lo, hi = self.terrain_wavelength_m
        if not 5 <= lo <= hi <= 1000:
            raise ConfigError(f"terrain_wavelength_m must be 5 <= low <= high <= 1000 m, got {self.terrain_wavelength_m}")
        base = PRESETS[self.preset].base_height_m
        for h in (*self.train_heights, *self.val_heights):
            if base + dh_inches_to_m(h) <= 0.1:
                raise ConfigError(f"height change {h} inches puts the camera below 10 cm")

    def heights(self, split: str) -> tuple:
        return self.train_heights if split == "train" else self.val_heights

    def scenes(self, split: str) -> int:
        return self.train_scenes if split == "train" else self.val_scenes

    def frames_per_scene(self, split: str) -> int:
        return self.train_frames_per_scene if split == "train" else self.val_frames_per_scene

    def frame_ids(self, split: str, scene_index: int) -> list[str]:
        """The frame ids of one scene: ``scene * frames_per_scene + f``."""
        n = self.frames_per_scene(split)
        return [frame_id(scene_index * n + f) for f in range(n)]

    def all_frame_ids(self, split: str) -> list[str]:
        return [frame_id(i) for i in range(self.scenes(split) * self.frames_per_scene(split))]

    def to_json(self) -> dict:
        d = asdict(self)
        d["train_heights"], d["val_heights"] = list(self.train_heights), list(self.val_heights)
        d["terrain_wavelength_m"] = list(self.terrain_wavelength_m)
        return d


def frame_id(scene_index: int) -> str:
    return f"{scene_index:06d}"


def scene_seed(cfg: GenerateConfig, split: str, scene_index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(cfg.seed, spawn_key=(SPLIT_CODES[split], scene_index))


def unit_done(root: Path, cfg: GenerateConfig, split: str, scene_index: int) -> bool:
    return all((multi_height_dir(root, split, h) / "label" / f"{fid}.txt").is_file()
               for fid in cfg.frame_ids(split, scene_index) for h in cfg.heights(split))


def remove_stray_temps(root: Path, cfg: GenerateConfig, units) -> int:
    """Delete the half-written files a killed run left for the frames of ``units`` (and nothing
    else: only this generator's own temporary names of those frames' files, so a shard running
    beside this one keeps its own). Returns how many were deleted."""
    mine = {}
    for split, idx in units:
        for h in cfg.heights(split):
            d = multi_height_dir(root, split, h)
            for fid in cfg.frame_ids(split, idx):
                for sub, suffix in (("image", ".png"), ("calib", ".txt"), ("label", ".txt")):
                    mine.setdefault(d / sub, set()).add(f"{fid}{suffix}")
    n = 0
    for folder, names in mine.items():
        if not folder.is_dir():
            continue
        for entry in os.scandir(folder):
            m = _TEMP_NAME.match(entry.name)
            if m and m.group(1) in names and entry.is_file(follow_symlinks=False):
                os.unlink(entry.path)
                n += 1
    return n


# the temporary name charm3r._io gives a file it is writing: .tmp-<name>-<mkstemp's 8 characters>
_TEMP_NAME = re.compile("^" + re.escape(TMP_PREFIX) + r"(.+)-[A-Za-z0-9_]{8}$")


def render_unit(root: Path, cfg: GenerateConfig, split: str, scene_index: int, renderer) -> int:
    """Render the frames of one scene at each of its split's heights that no earlier run wrote;
    returns the number of objects labelled."""
    from .scene import build_scene

    preset = PRESETS[cfg.preset]
    scene = build_scene(SPLIT_STYLES[split], scene_seed(cfg, split, scene_index),
                        pitch_jitter_deg=cfg.pitch_jitter_deg, frames=cfg.frames_per_scene(split),
                        frame_step_m=cfg.frame_step_m, terrain_m=cfg.terrain_m,
                        terrain_wavelength_m=cfg.terrain_wavelength_m)
    renderer.load(scene)
    n = 0
    for fid, pose in zip(cfg.frame_ids(split, scene_index), scene.ego_poses):
        for dh in cfg.heights(split):
            if (multi_height_dir(root, split, dh) / "label" / f"{fid}.txt").is_file():
                continue  # written by an earlier run (a killed one, or one with fewer heights)
            camera = Camera.level(preset.K, preset.base_height_m + dh_inches_to_m(dh), scene.pitch_rad)
            frame = renderer.render(camera, pose)
            d = multi_height_dir(root, split, dh)
            atomic_save_image(d / "image" / f"{fid}.png", frame.image)
            write_calib(d / "calib" / f"{fid}.txt", calib_from_camera(camera))
            write_label(d / "label" / f"{fid}.txt", frame.objects)  # last: marks the frame complete
            n += len(frame.objects)
    return n


_WORKER = {}


def _worker_init(width, height, shadows):
    from .render import Renderer

    # A forked worker inherits the CLI's SIGTERM-as-Ctrl-C handler; the pool ends its workers with
    # SIGTERM when it closes, which would then print a KeyboardInterrupt traceback per worker. A frame
    # is written to a temporary name and renamed, so a worker killed mid-frame loses nothing.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _WORKER["renderer"] = Renderer(width, height, shadows=shadows)


def _worker_run(args):
    root, cfg, split, idx = args
    return render_unit(root, cfg, split, idx, _WORKER["renderer"])


def _check_recipe(root: Path, cfg: GenerateConfig) -> None:
    recipe = root / "generate.json"
    if recipe.is_file():
        # keys added since the folder was written take their defaults
        old = GenerateConfig().to_json() | {k: v for k, v in json.loads(recipe.read_text()).items()
                                            if k in GenerateConfig.__dataclass_fields__}
        new = cfg.to_json()
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        # more scenes of the same settings extend the folder: each scene's content depends on its
        # seed and index only, so the result is what generating the larger count at once gives
        # more heights likewise: a frame's content depends on its scene and camera only
        diff = [k for k in diff if not (k in HEIGHT_KEYS and set(old[k]) == set(new[k]))]
        grown = [k for k in diff if (k in GROWABLE and new[k] > old[k])
                 or (k in HEIGHT_KEYS and set(old[k]) < set(new[k]))]
        if grown and len(grown) == len(diff):
            atomic_write_json(recipe, new)
            return
        if diff:
            raise ConfigError(
                f"{recipe}: the folder was generated with different settings ({', '.join(diff)}: "
                f"{', '.join(f'{old.get(k)} != {new.get(k)}' for k in diff)}); use another --out")
    else:
        atomic_write_json(recipe, cfg.to_json())


def write_image_sets(root: Path, cfg: GenerateConfig) -> None:
    for split in ("train", "val"):
        ids = "".join(f + "\n" for f in cfg.all_frame_ids(split))
        atomic_write_text(root / "ImageSets" / f"{split}.txt", ids)


def write_manifest(root: Path, cfg: GenerateConfig) -> dict:
    """``dataset.json``: preset, seed, heights, per-split counts, version. Written once all is done."""
    from ..data.kitti import read_label

    preset: RenderPreset = PRESETS[cfg.preset]
    counts = {}
    for split in ("train", "val"):
        per_class: dict[str, int] = {}
        for dh in cfg.heights(split) if cfg.scenes(split) else ():
            for fid in cfg.all_frame_ids(split):
                for o in read_label(multi_height_dir(root, split, dh) / "label" / f"{fid}.txt"):
                    key = f"{o.cls}@{dh}"
                    per_class[key] = per_class.get(key, 0) + 1
        counts[split] = {"scenes": cfg.scenes(split), "frames_per_scene": cfg.frames_per_scene(split),
                         "frames": len(cfg.all_frame_ids(split)) * len(cfg.heights(split)),
                         "objects": per_class}
    manifest = {"format": "charm3r-multi-height", "version": __version__, "preset": asdict(preset),
                "seed": cfg.seed, "train_heights": list(cfg.train_heights),
                "val_heights": list(cfg.val_heights), "pitch_jitter_deg": cfg.pitch_jitter_deg,
                "terrain_m": cfg.terrain_m, "terrain_wavelength_m": list(cfg.terrain_wavelength_m), "inch_m": INCH_M, "counts": counts}
    atomic_write_json(root / "dataset.json", manifest)
    return manifest


def generate(out, cfg: GenerateConfig, *, workers: int = 1, shard: tuple[int, int] = (0, 1),
             progress: bool = True) -> dict | None:
    """Render the dataset into ``out``; resumable. Returns the manifest once every shard is done."""
    from tqdm import tqdm

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    _check_recipe(root, cfg)
    write_image_sets(root, cfg)
    i_shard, n_shard = shard
    units = [(s, i) for s in ("train", "val") for i in range(cfg.scenes(s))]
    mine = [u for k, u in enumerate(units) if k % n_shard == i_shard]
    todo = [u for u in mine if not unit_done(root, cfg, *u)]
    remove_stray_temps(root, cfg, todo)
    preset = PRESETS[cfg.preset]
    bar = tqdm(total=len(mine), initial=len(mine) - len(todo), desc="render scenes", unit="scene",
               disable=not progress)
    try:
        if workers <= 1 or len(todo) <= 1:
            from .render import Renderer

            with Renderer(preset.width, preset.height, shadows=cfg.shadows) as r:
                for split, idx in todo:
                    render_unit(root, cfg, split, idx, r)
                    bar.update()
        else:
            ctx = mp.get_context("fork")
            with ctx.Pool(min(workers, len(todo)), initializer=_worker_init,
                          initargs=(preset.width, preset.height, cfg.shadows)) as pool:
                for _ in pool.imap_unordered(_worker_run, [(root, cfg, s, i) for s, i in todo]):
                    bar.update()
    finally:
        bar.close()
    if all(unit_done(root, cfg, *u) for u in units):
        return write_manifest(root, cfg)
    return None


def estimate_frames(cfg: GenerateConfig) -> int:
    return sum(len(cfg.all_frame_ids(s)) * len(cfg.heights(s)) for s in ("train", "val"))


__all__ = ["GenerateConfig", "generate", "parse_heights", "parse_shard", "estimate_frames"]
