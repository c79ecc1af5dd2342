"""Trained models that ship with the toolkit (``models/``): a half-precision copy of a study's
checkpoint with its model card, and the table of named models at every height of a dataset (what
``make demo`` prints for the shipped Source and CHARM3R on freshly rendered scenes).

``ship_model`` writes ``NAME.pt`` (every floating tensor in float16; ``model_from_checkpoint``
loads it into the float32 model) and ``NAME.md``, whose numbers are measured on the written file,
next to the float32 original's, so that the card states what half precision cost.
``height_table`` tests named checkpoints at every height and writes ``results.csv``,
``by_height.md`` and ``mde.png``; each test is cached as in :mod:`charm3r.study.recipe`.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

from .._io import atomic_write_bytes, atomic_write_text
from ..errors import ConfigError
from ..synth.terrain import DEFAULT_WAVELENGTH_M
from .recipe import _tested, _write_csv, row_of

CARD_HEIGHTS = (-27, 0, 30)
TABLE_COLUMNS = ("method", "seed", "dh_inches", "ap3d_70", "ap3d_50", "ap2d_70", "mde_mean", "mde_n")


def half_checkpoint(checkpoint, out) -> Path:
    """Write ``checkpoint`` with its floating-point weights in float16 (the config, the input focal
    length and the integer buffers unchanged) to ``out``; returns ``out``."""
    import torch

    from ..train.loop import load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    doc = dict(ckpt)
    doc["model"] = {k: v.half() if v.is_floating_point() else v for k, v in ckpt["model"].items()}
    doc["shipped"] = {"dtype": "float16", "from": str(checkpoint)}
    buf = io.BytesIO()
    torch.save(doc, buf)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out


def generate_command(data_root) -> str | None:
    """The ``charm3r generate`` command that renders ``data_root`` (from its ``generate.json``)."""
    path = Path(data_root) / "generate.json"
    if not path.is_file():
        return None
    g = json.loads(path.read_text())
    heights = {k: ",".join(str(h) for h in g[k]) for k in ("train_heights", "val_heights")}
    return (f"charm3r generate --out {data_root} --preset {g['preset']} --train-scenes {g['train_scenes']} "
            f"--val-scenes {g['val_scenes']} --frames-per-scene {g['train_frames_per_scene']} "
            f"--val-frames-per-scene {g['val_frames_per_scene']} --train-heights={heights['train_heights']} "
            f"--val-heights={heights['val_heights']} --seed {g['seed']}"
            + (f" --pitch-jitter {g['pitch_jitter_deg']}" if g.get("pitch_jitter_deg") else "")
            + (f" --terrain {g['terrain_m']}" if g.get("terrain_m") else "")
            + (f" --terrain-wavelength {','.join(str(v) for v in g['terrain_wavelength_m'])}"
               if g.get("terrain_m") and tuple(g.get("terrain_wavelength_m", DEFAULT_WAVELENGTH_M)) != DEFAULT_WAVELENGTH_M
               else ""))


def ship_model(checkpoint, out, *, data_root, command: str, title: str, heights=CARD_HEIGHTS,
               work=None, device: str = "auto", progress: bool = True) -> tuple[Path, Path]:
    """``out`` (``models/NAME.pt``, float16) and its card ``out.md``: the training command and config,
    the data, Car AP and MDE at ``heights`` of ``data_root``'s validation split (float16 file and
    float32 original), what the model is for and how to run it. ``work``: the tests' cache
    (default ``runs/ship/NAME``). Returns the two paths."""
    import yaml

    from ..train.config import config_from_dict
    from ..train.loop import load_checkpoint

    checkpoint, out = Path(checkpoint), Path(out)
    if out.suffix != ".pt":
        raise ConfigError(f"{out}: a shipped model is a .pt file")
    work = Path(work) if work else Path("runs") / "ship" / out.stem
    half_checkpoint(checkpoint, out)
    rows = {}
    for which, path in (("float16 (this file)", out), ("float32 (as trained)", checkpoint)):
        rows[which] = {h: row_of(_tested(path, data_root, h, work / which.split()[0] / f"height{h}",
                                         device=device, progress=progress)) for h in heights}
    saved = load_checkpoint(out)
    cfg = config_from_dict(saved["config"], source=str(out))
    card = model_card(title=title, name=out.name, command=command, cfg=cfg, config_yaml=yaml.safe_dump(
        saved["config"], sort_keys=False), train_data=cfg.data.root, eval_data=str(data_root), rows=rows,
        heights=heights, size_mb=out.stat().st_size / 1e6, focal_px=saved.get("input_focal_px"))
    card_path = out.with_suffix(".md")
    atomic_write_text(card_path, card)
    return out, card_path


def model_card(*, title, name, command, cfg, config_yaml, train_data, eval_data, rows, heights, size_mb,
               focal_px) -> str:
    """The card's markdown (see :func:`ship_model`)."""
    mode = cfg.model.depth_mode
    trained_at = ", ".join(f"dH = {h:+d} in" if h else "dH = 0" for h in cfg.data.train_heights)
    focal = f"{focal_px:.1f} px" if focal_px else "an unrecorded focal length"
    what = {"regress": "the regressed depth alone (Source)",
            "charm3r": "CHARM3R: the regressed depth averaged with the ground-plane depth at the bottom centre"}.get(
        mode, f"depth mode {mode}")
    hs = " / ".join(f"{h:+d}" if h else "0" for h in heights)
    lines = [f"# {title}", "",
             f"`{name}`: {cfg.model.backbone} at {cfg.data.input_wh[0]}x{cfg.data.input_wh[1]} input, "
             f"{what}. Float16 weights, {size_mb:.1f} MB; `charm3r` loads them into the float32 model.", "",
             "## What it is for", "",
             "Rendered street scenes of `charm3r generate --preset cpu` (448x192 images, the preset's "
             f"intrinsics; it was trained at a focal length of {focal} at its input size), with "
             "the camera height of the platform given in metres. It was trained on rendered images only, "
             f"at camera height {trained_at}. **It is not a model for real KITTI images** or for "
             "other cameras: it has never seen a real photograph, and its depth is tied to the "
             "focal length it was trained at (`charm3r predict` warns when an image's focal "
             "length differs).", "",
             "Run it:", "", "```bash",
             f"charm3r predict models/{name} --images DIR --calib CALIB.txt --camera-height 1.51 --out OUT",
             "```", "",
             "(`--camera-height` in metres; `auto` estimates it from the detections, README \"Deploying on a "
             "new platform\".)", "",
             f"## Car, AP40 Moderate, on `{eval_data}` (validation split) at dH = {hs} inches", "",
             "| weights | dH | AP2D@0.7 | AP3D@0.5 | AP3D@0.7 | MDE, m (n) |", "| --- | --- | --- | --- | --- | --- |"]
    for which, by_h in rows.items():
        for h in heights:
            r = by_h[h]
            lines.append(f"| {which} | {h:+d} | {r['ap2d_70']} | {r['ap3d_50']} | {r['ap3d_70']} | "
                         f"{r['mde_mean']} ({r['mde_n']}) |")
    lines += ["", "## How it was trained", "", "```bash", command, "```", "",
              f"Training data: `{train_data}`, rendered by", "", "```bash",
              generate_command(train_data) or f"(no generate.json under {train_data})", "```", "",
              "The training config, as saved in the checkpoint:", "", "```yaml", config_yaml.rstrip(), "```", ""]
    return "\n".join(lines)


def height_table(models: dict, data_root, out_dir, *, heights="all", device: str = "auto",
                 progress: bool = True) -> list[dict]:
    """Test each named checkpoint (a ``{name: checkpoint}`` dict or ``(name, checkpoint)`` pairs, as
    :func:`~.recipe.parse_named` gives) at every height (``all``: every validation height of
    ``data_root``); write ``out_dir/results.csv``, ``by_height.md`` and ``mde.png``. Returns the rows."""
    from ..data import available_heights
    from . import report

    have = available_heights(data_root)
    hs = have if heights == "all" else list(heights)
    missing = [h for h in hs if h not in have]
    if not have or missing:
        raise ConfigError(f"{data_root}: no validation frames at heights {missing or hs} (has {have})")
    out = Path(out_dir)
    rows, counts = [], {}
    for name, ckpt in dict(models).items():
        if not Path(ckpt).is_file():
            raise ConfigError(f"{name}: checkpoint not found: {ckpt}")
        for h in hs:
            doc = _tested(ckpt, data_root, h, out / "tests" / name / f"height{h}", device=device, progress=progress)
            r = row_of(doc)
            rows.append({"method": name, "seed": 0, "dh_inches": h, **r})
            counts[name, h] = int(r["mde_n"])
    _write_csv(out / "results.csv", TABLE_COLUMNS, rows)
    numeric = [{k: (v if v != "" else "nan") for k, v in r.items()} for r in rows]  # no match: no MDE
    atomic_write_text(out / "by_height.md", report.by_height_md(numeric, counts))
    report.plot_against_height(numeric, out / "mde.png", "mde_mean", "MDE (m)")
    return rows
