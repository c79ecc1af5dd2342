"""Choosing a recipe by measurement: a training run's learning curve, and a table of trained models
at one height (``docs/results/recipe``).

``learning_curve`` tests every snapshot a run kept (``train.snapshot_every_steps``) and its final
model on the validation split, one row per snapshot; ``compare_models`` tests named checkpoints and
writes the recipe table (``dh0.csv``: what each fix bought). Both keep each test's ``metrics.json``
in a cache folder and reuse it, so a run interrupted half-way, or one more snapshot, costs only
the tests not yet done.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

from .._io import atomic_write_text
from ..errors import ConfigError
from ..viz import new_figure, save_figure
from .testing import evaluate_checkpoint

CURVE_COLUMNS = ("step", "images", "ap2d_70", "ap3d_50", "ap3d_70", "mde_mean", "mde_n")
TABLE_COLUMNS = ("model", "ap2d_70", "ap3d_50", "ap3d_70", "mde_mean", "mde_n", "mde_reg", "mde_ground")


def _tested(checkpoint: Path, data_root, dh_inches: int, cache: Path, *, device: str, progress: bool) -> dict:
    """The metrics of ``checkpoint`` at ``dh_inches``, reused from ``cache`` when that test was of the
    same checkpoint file on the same validation frames."""
    import hashlib

    listing = Path(data_root) / "ImageSets" / "val.txt"
    st = Path(checkpoint).stat()
    key = json.dumps({"checkpoint": str(Path(checkpoint).resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                      "data": str(Path(data_root).resolve()), "dh_inches": dh_inches,
                      "val": hashlib.sha256(listing.read_bytes()).hexdigest() if listing.is_file() else None})
    metrics, key_file = cache / "metrics.json", cache / "key.json"
    if metrics.is_file() and key_file.is_file() and key_file.read_text() == key:
        return json.loads(metrics.read_text())
    doc = evaluate_checkpoint(checkpoint, data_root, dh_inches, cache, device=device, progress=progress)
    atomic_write_text(key_file, key)
    return doc


def _fmt(v, digits=2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return f"{v:.{digits}f}"


def row_of(doc: dict) -> dict:
    """The headline numbers of one test: Car Moderate AP (percent) and MDE (m) with its count."""
    h = doc["car_moderate"]
    row = {"ap2d_70": _fmt(h["ap2d_70"]), "ap3d_50": _fmt(h["ap3d_50"]), "ap3d_70": _fmt(h["ap3d_70"]),
           "mde_mean": _fmt(doc["mde"]["all"]["mean"], 3), "mde_n": str(doc["mde"]["all"]["count"]),
           "mde_reg": "", "mde_ground": ""}
    if "mde_reg" in doc:
        row["mde_reg"] = _fmt(doc["mde_reg"]["all"]["mean"], 3)
        row["mde_ground"] = _fmt(doc["mde_ground"]["all"]["mean"], 3)
    return row


def _write_csv(path: Path, columns, rows) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def learning_curve(run_dir, data_root, out_csv, *, dh_inches: int = 0, device: str = "auto",
                   progress: bool = True, plot: str | Path | None = None) -> list[dict]:
    """Test each snapshot of ``run_dir`` (and ``model.pt``) at ``dh_inches``; write ``out_csv``
    (``CURVE_COLUMNS``) and, with ``plot``, a PNG of AP and MDE against training images."""
    from ..train import load_config
    from ..train.data import EpochSampler, run_frames

    run = Path(run_dir)
    snaps = sorted((run / "snapshots").glob("step*.pt"))
    final = run / "model.pt"
    if not snaps and not final.is_file():
        raise ConfigError(f"{run}: no snapshots/step*.pt and no model.pt (train with train.snapshot_every_steps)")
    cfg = load_config(run / "config.yaml")  # the run's own, which every snapshot carries too
    batch = cfg.optim.batch_size
    per_epoch = EpochSampler.steps_per_epoch(sum(len(f) for f in run_frames(cfg)), batch)
    drops = [e * per_epoch * batch for e in cfg.optim.lr_steps]  # where the learning rate steps down, in images
    rows = []
    for ckpt in snaps + ([final] if final.is_file() else []):
        m = re.fullmatch(r"step(\d+)\.pt", ckpt.name)
        step = int(m.group(1)) if m else cfg.optim.epochs * per_epoch  # the final model: every step of the run
        if rows and rows[-1]["step"] == str(step):
            continue  # the last snapshot is the final model
        doc = _tested(ckpt, data_root, dh_inches, run / "curve" / ckpt.stem, device=device, progress=progress)
        rows.append({"step": str(step), "images": str(step * batch), **row_of(doc)})
    out = Path(out_csv)
    _write_csv(out, CURVE_COLUMNS, rows)
    if plot is not None:
        plot_curve(rows, plot, title=f"{run.name} at dH = {dh_inches:+d} in ({Path(data_root).name} val)",
                   lr_drops=drops)
    return rows


MIN_MDE_N = 20  # an MDE over fewer matched predictions is not drawn


def plot_curve(rows: list[dict], path, *, title: str = "", lr_drops=()) -> None:
    """AP2D@0.7, AP3D@0.5, AP3D@0.7 (left axis) and MDE (right axis, where at least ``MIN_MDE_N``
    predictions are behind it) against training images; dotted lines where the learning rate drops."""
    x = [int(r["images"]) / 1000 for r in rows]
    fig, ax = new_figure((7, 4))
    for key, label, style in (("ap2d_70", "AP2D@0.7", "-o"), ("ap3d_50", "AP3D@0.5", "-s"), ("ap3d_70", "AP3D@0.7", "-^")):
        ax.plot(x, [float(r[key]) for r in rows], style, label=label)
    ax.set_xlabel("training images (thousands)")
    ax.set_ylabel("Car AP40 Moderate (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    for i, d in enumerate(lr_drops):
        ax.axvline(d / 1000, color="grey", ls=":", label="lr x0.1" if i == 0 else None)
    ax2.plot(x, [float(r["mde_mean"]) if r["mde_mean"] and int(r["mde_n"]) >= MIN_MDE_N else float("nan")
                 for r in rows], "k--o", ms=3, label=f"MDE (m, n >= {MIN_MDE_N})")
    ax2.axhline(0.0, color="k", lw=0.5)
    ax2.set_ylabel("mean depth error (m)")
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    labels = ax.get_legend_handles_labels()[1] + ax2.get_legend_handles_labels()[1]
    ax.legend(lines, labels, loc="center right", fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, Path(path), dpi=120)


def parse_named(items: list[str]) -> list[tuple[str, Path]]:
    """``NAME=CHECKPOINT`` pairs, names unique."""
    out, seen = [], set()
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ConfigError(f"expected NAME=CHECKPOINT, got {item!r}")
        if name in seen:
            raise ConfigError(f"model name {name!r} given twice")
        if not Path(path).is_file():
            raise ConfigError(f"{name}: checkpoint not found: {path}")
        seen.add(name)
        out.append((name, Path(path)))
    return out


def _read_table(path: Path) -> list[dict]:
    """The rows of an existing recipe table, refused unless its header is ``TABLE_COLUMNS``."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != TABLE_COLUMNS:
            raise ConfigError(f"{path}: header {reader.fieldnames} is not {list(TABLE_COLUMNS)}; "
                              "cannot keep its rows")
        return list(reader)


def compare_models(named: list[tuple[str, Path]], data_root, out_csv, work_dir, *, dh_inches: int = 0,
                   device: str = "auto", progress: bool = True, keep_rows: bool = False) -> list[dict]:
    """Test each named checkpoint at ``dh_inches``; write ``out_csv`` (``TABLE_COLUMNS``), rows in
    the given order; each test's predictions and metrics are kept under ``work_dir/NAME``.

    With ``keep_rows`` the rows already in ``out_csv`` of models not named here stay, in their
    place, and a named model's row replaces its old one (new names go last): a table whose
    trainings land over several sessions, each row measured when its model was here.
    """
    out = Path(out_csv)
    old = _read_table(out) if keep_rows and out.is_file() else []  # a bad table is refused before any test
    measured = {}
    for name, ckpt in named:
        doc = _tested(ckpt, data_root, dh_inches, Path(work_dir) / name, device=device, progress=progress)
        measured[name] = {"model": name, **row_of(doc)}
    rows = [measured.pop(r["model"], r) for r in old] + list(measured.values())
    _write_csv(out, TABLE_COLUMNS, rows)
    return rows
