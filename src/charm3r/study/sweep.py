"""``charm3r sweep STUDY.yaml``: train every method of a study, test each at every height, report.

A study file::

    data: data/demo              # multi-height dataset root (charm3r generate, or the authors' CARLA)
    config: configs/cpu.yaml     # the training recipe every method starts from
    set: [optim.epochs=20]       # overrides for every method (optional)
    methods: [source, charm3r]   # names from METHODS
    seeds: [0]
    test_heights: all            # or a list of inches; "all" = every validation height of the data

The run folder holds ``models/<method>-s<seed>[-h<dh>]/`` (training runs, resumable),
``tests/<model>/height<dh>/metrics.json`` and the report. Work already done is skipped, so a killed
sweep started again resumes; the report is rebuilt from the metrics files alone, in a fixed order,
so it does not depend on how many times the sweep was interrupted.
"""

from __future__ import annotations

import csv
import io
import json
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .._io import atomic_write_text
from ..data import available_heights
from ..errors import ConfigError

# name -> (config overrides, training heights or None for the study's [0], per-height oracle)
METHODS = {
    "source": (["model.depth_mode=regress"], None, False),
    "charm3r": (["model.depth_mode=charm3r"], None, False),
    "charm3r_official": (["model.depth_mode=charm3r_official"], None, False),
    "charm3r_aux": (["model.depth_mode=charm3r", "loss.branch_weight=1.0"], None, False),
    "plucker": (["model.depth_mode=regress", "model.plucker=true"], None, False),
    "oracle": (["model.depth_mode=regress"], None, True),
    "augment": (["model.depth_mode=regress"], (-27, 0), False),
    "ground": (["model.depth_mode=ground"], None, False),
    "learned": (["model.depth_mode=learned"], None, False),
    "no_relu": (["model.depth_mode=charm3r", "model.ground_relu=false"], None, False),
    "sum": (["model.depth_mode=charm3r", "model.alpha_mode=sum"], None, False),
}
FUSED = {"charm3r", "charm3r_official", "charm3r_aux", "learned", "no_relu", "sum"}
ORACLE_HEIGHTS = (-27, 30)
RESULT_COLUMNS = ("method", "seed", "dh_inches", "ap3d_70", "ap3d_50", "apbev_70", "ap2d_70", "mde_mean",
                  "mde_median", "mde_reg", "mde_ground")


@dataclass(frozen=True)
class Study:
    data: str
    config: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    test_heights: tuple[int, ...] | str = "all"
    overrides: tuple[str, ...] = ()
    source: str = "study"

    @classmethod
    def load(cls, path) -> "Study":
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"study file not found: {path}")
        doc = yaml.safe_load(path.read_text()) or {}
        known = {"data", "config", "set", "methods", "seeds", "test_heights"}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise ConfigError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
        for key in ("data", "config", "methods"):
            if key not in doc:
                raise ConfigError(f"{path}: missing key {key!r}")
        methods = tuple(doc["methods"])
        bad = [m for m in methods if m not in METHODS]
        if bad:
            raise ConfigError(f"{path}: unknown method {bad[0]!r} (known: {', '.join(METHODS)})")
        heights = doc.get("test_heights", "all")
        if heights != "all" and not (isinstance(heights, list) and all(isinstance(h, int) for h in heights)):
            raise ConfigError(f"{path}: test_heights must be 'all' or a list of inches, got {heights!r}")
        config = Path(doc["config"])
        if not config.is_absolute() and not config.is_file():
            config = path.parent / config
        return cls(data=str(doc["data"]), config=str(config), methods=methods,
                   seeds=tuple(int(s) for s in doc.get("seeds", [0])),
                   test_heights=tuple(heights) if heights != "all" else "all",
                   overrides=tuple(doc.get("set", []) or []), source=str(path))

    def heights(self) -> list[int]:
        have = available_heights(self.data)
        if not have:
            raise ConfigError(f"{self.source}: no heights under {self.data} (render it with charm3r generate)")
        if self.test_heights == "all":
            return have
        missing = [h for h in self.test_heights if h not in have]
        if missing:
            raise ConfigError(f"{self.source}: test heights {missing} are not in {self.data} (has {have})")
        return list(self.test_heights)


@dataclass(frozen=True)
class Model:
    method: str
    seed: int
    train_heights: tuple[int, ...]
    name: str
    test_heights: tuple[int, ...]
    overrides: tuple[str, ...] = field(default=())


def plan(study: Study) -> list[Model]:
    """Every model the study trains, with the heights it is tested at."""
    heights = study.heights()
    out = []
    for method in study.methods:
        sets, train_h, oracle = METHODS[method]
        for seed in study.seeds:
            common = (*study.overrides, *sets, f"train.seed={seed}", f"data.root={study.data}")
            if oracle:
                for h in ORACLE_HEIGHTS:
                    if h in heights:
                        out.append(Model(method, seed, (h,), f"{method}-s{seed}-h{h}", (h,),
                                         (*common, f"data.train_heights=[{h}]")))
                continue
            th = train_h or (0,)
            out.append(Model(method, seed, th, f"{method}-s{seed}", tuple(heights),
                             (*common, f"data.train_heights=[{', '.join(map(str, th))}]")))
    return out


def run_sweep(study_path, out_dir=None, *, device: str = "auto", progress: bool = True) -> Path:
    """Train what is missing, test what is missing, write the report; returns the run folder."""
    from .. import train as train_pkg
    from . import testing

    study = Study.load(study_path)
    out = Path(out_dir) if out_dir else Path("runs") / Path(study_path).stem
    models = plan(study)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "study.yaml", Path(study_path).read_text())
    for i, m in enumerate(models, 1):
        run = out / "models" / m.name
        ckpt = run / "model.pt"
        if not ckpt.is_file():
            if progress:
                print(f"[{i}/{len(models)}] training {m.name} on heights {list(m.train_heights)}", flush=True)
            cfg = train_pkg.load_config(study.config, list(m.overrides))
            train_pkg.train(cfg, run, resume=(run / "last.pt").exists(), device=device, progress=progress)
        for h in m.test_heights:
            res = out / "tests" / m.name / f"height{h}"
            if (res / "metrics.json").is_file():
                continue
            testing.evaluate_checkpoint(ckpt, study.data, h, res, device=device, progress=progress)
    write_report(out, study, models)
    return out


def _mde(doc: dict | None) -> str:
    return "" if doc is None else f"{doc['all']['mean']:.4f}"


def collect_results(out: Path, models: list[Model]) -> list[dict]:
    rows = []
    for m in models:
        for h in m.test_heights:
            doc = json.loads((out / "tests" / m.name / f"height{h}" / "metrics.json").read_text())
            car = doc["car_moderate"]
            rows.append({"method": m.method, "seed": m.seed, "dh_inches": h,
                         **{k: f"{car[k]:.2f}" for k in ("ap3d_70", "ap3d_50", "apbev_70", "ap2d_70")},
                         "mde_mean": f"{doc['mde']['all']['mean']:.4f}",
                         "mde_median": f"{doc['mde']['all']['median']:.4f}",
                         "mde_reg": _mde(doc.get("mde_reg")) if m.method in FUSED else "",
                         "mde_ground": _mde(doc.get("mde_ground")) if m.method in FUSED else ""})
    rows.sort(key=lambda r: (list(METHODS).index(r["method"]), r["seed"], r["dh_inches"]))
    return rows


def _cell(values: list[float], digits: int, signed: bool = False) -> str:
    vals = [v for v in values if v == v]  # drop NaN
    if not vals:
        return "-"
    fmt = f"{{:{'+' if signed else ''}.{digits}f}}"
    med = fmt.format(statistics.median(vals))
    if len(vals) == 1:
        return med
    return f"{med} ({fmt.format(min(vals))}..{fmt.format(max(vals))})"


def table_md(rows: list[dict], heights=(-27, 0, 30)) -> str:
    """The paper's Table 3 layout: Car AP3D40 Moderate at 0.7 and 0.5, MDE, at three heights; the
    median over seeds, with the range in brackets when there are several."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    hs = " / ".join(f"{h:+d}" if h else "0" for h in heights)
    lines = [f"| method | AP3D@0.7 at {hs} in | AP3D@0.5 at {hs} in | MDE (m) at {hs} in |",
             "| --- | --- | --- | --- |"]
    for m in methods:
        cells = []
        for key, digits, signed in (("ap3d_70", 2, False), ("ap3d_50", 2, False), ("mde_mean", 2, True)):
            per_h = []
            for h in heights:
                vals = [float(r[key]) for r in rows if r["method"] == m and r["dh_inches"] == h]
                per_h.append(_cell(vals, digits, signed))
            cells.append(" / ".join(per_h))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_against_height(rows: list[dict], path: Path, key: str, ylabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._io import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(6, 4))
    for m in dict.fromkeys(r["method"] for r in rows):
        hs = sorted({r["dh_inches"] for r in rows if r["method"] == m})
        ys = [statistics.median(float(r[key]) for r in rows if r["method"] == m and r["dh_inches"] == h) for h in hs]
        ax.plot(hs, ys, marker="o", label=m)
    ax.set_xlabel("height change dH (inches)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_report(out: Path, study: Study, models: list[Model]) -> None:
    rows = collect_results(out, models)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(RESULT_COLUMNS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "results.csv", buf.getvalue())
    heights = [h for h in (-27, 0, 30) if any(r["dh_inches"] == h for r in rows)]
    atomic_write_text(out / "table.md", table_md(rows, heights))
    plot_against_height(rows, out / "mde.png", "mde_mean", "MDE (m)")
    plot_against_height(rows, out / "ap3d_70.png", "ap3d_70", "Car AP3D@0.7 Moderate (%)")
    plot_against_height(rows, out / "ap3d_50.png", "ap3d_50", "Car AP3D@0.5 Moderate (%)")
