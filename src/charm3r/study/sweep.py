"""``charm3r sweep STUDY.yaml``: train every method of a study, test each at every height, report.

A study file::

    data: data/demo              # multi-height dataset root (charm3r generate, or the authors' CARLA)
    config: configs/cpu.yaml     # the training recipe every method starts from
    set: [optim.epochs=20]       # overrides for every method (optional)
    methods: [source, charm3r]   # names from METHODS
    seeds: [0]
    first_seed_only: []          # methods trained and tested with the first seed alone (optional)
    test_heights: all            # or a list of inches; "all" = every validation height of the data
    generate:                    # optional: render the dataset first (charm3r generate's settings)
      train_scenes: 200
      train_heights: [-27, 0, 30]

The run folder holds ``models/<method>-s<seed>[-h<dh>]/`` (training runs, resumable; ``--models DIR``
puts them elsewhere, so that a second study reuses a first one's models),
``tests/<model>/height<dh>/metrics.json`` and the report. Work already done is skipped, so a killed
sweep started again resumes (a test counts as done while it covers the whole validation split: one
made before more scenes were rendered into the folder is made again); the report is rebuilt from
the metrics files alone, in a fixed order, so it does not depend on how many times the sweep was
interrupted.

A long study runs in parts: ``--only source,charm3r --seeds 0`` trains and tests those models
alone, and the report covers every model of the study whose tests are all there; a study's
``generate:`` section then renders only the training heights that the part's models train at
(:func:`part_generate_config`). ``timings.json`` adds up the seconds each model spent training and
testing, over every part and resume.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .._io import atomic_write_text
from ..data import available_heights
from ..errors import ConfigError

log = logging.getLogger(__name__)

# name -> (config overrides, training heights or None for the study's [0], per-height oracle)
SES_BACKBONE = "model.backbone={ses}"  # filled in with the study config's backbone + "_ses"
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
    # DEVIANT (the paper's second base detector): the study's backbone with SES convolutions
    "deviant": (["model.depth_mode=regress", SES_BACKBONE], None, False),
    "deviant_charm3r": (["model.depth_mode=charm3r", SES_BACKBONE], None, False),
}
# test-time methods on the Source model's weights
WARPED = {"unidrive": "fixed", "unidrive_pp": "tuned"}
# the offline merge (Table 6): the Source and ground-only models' depths averaged on Source's detections
MERGED = {"offline_merge": ("source", "ground")}

ALL_METHODS = (*METHODS, *WARPED, *MERGED)
ORACLE_HEIGHTS = (-27, 30)
RESULT_COLUMNS = ("method", "seed", "dh_inches", "ap3d_70", "ap3d_50", "apbev_70", "ap2d_70", "mde_mean",
                  "mde_median", "mde_reg", "mde_ground")


@dataclass(frozen=True)
class StudyFile:
    """The keys of a study file (``set``: ``section.key=value`` overrides of the config for every
    method; ``generate``: ``charm3r generate`` settings, validated as :class:`GenerateConfig`)."""

    data: str
    config: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    first_seed_only: tuple[str, ...] = ()
    test_heights: str | tuple[int, ...] = "all"
    set: tuple[str, ...] = ()


@dataclass(frozen=True)
class Study:
    data: str
    config: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    test_heights: tuple[int, ...] | str = "all"
    overrides: tuple[str, ...] = ()
    generate: dict | None = None
    source: str = "study"
    first_seed_only: tuple[str, ...] = ()

    def seeds_of(self, method: str) -> tuple[int, ...]:
        return self.seeds[:1] if method in self.first_seed_only else self.seeds

    @classmethod
    def load(cls, path) -> "Study":
        """Read and validate a study file (the same validator as training configs: unknown keys,
        types and ranges are errors naming the key); ``config`` is relative to the study file."""
        from .._config import build_dataclass
        from ..synth import GenerateConfig

        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"study file not found: {path}")
        doc = yaml.safe_load(path.read_text()) or {}
        if not isinstance(doc, dict):
            raise ConfigError(f"{path}: expected a mapping of study settings")
        doc = dict(doc)
        gen = doc.pop("generate", None)
        for key in ("data", "config", "methods"):
            if key not in doc:
                raise ConfigError(f"{path}: missing key {key!r}")
        try:
            f = build_dataclass(StudyFile, doc)
            if gen is not None:
                build_dataclass(GenerateConfig, gen, "generate")
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        bad = [m for m in f.methods if m not in ALL_METHODS]
        if bad:
            raise ConfigError(f"{path}: unknown method {bad[0]!r} (known: {', '.join(ALL_METHODS)})")
        if not f.seeds:
            raise ConfigError(f"{path}: seeds is empty")
        stray = [m for m in f.first_seed_only if m not in f.methods]
        if stray:
            raise ConfigError(f"{path}: first_seed_only names {stray[0]!r}, which is not in methods")
        if f.test_heights != "all" and not isinstance(f.test_heights, tuple):
            raise ConfigError(f"{path}: test_heights must be 'all' or a list of inches, got {f.test_heights!r}")
        config = Path(f.config)
        if not config.is_absolute():  # relative to the study file, wherever the command runs
            config = path.parent / config
        if not config.is_file():
            raise ConfigError(f"{path}: config {f.config} not found (read as {config}, relative to the study file)")
        return cls(data=f.data, config=str(config), methods=f.methods, seeds=f.seeds, test_heights=f.test_heights,
                   overrides=f.set, generate=gen, source=str(path), first_seed_only=f.first_seed_only)

    def generate_config(self):
        from .._config import build_dataclass
        from ..synth import GenerateConfig

        return build_dataclass(GenerateConfig, self.generate or {}, "generate")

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
    base: str | None = None  # a test-time method: the trained model whose weights it uses
    merge: str | None = None  # the offline merge: the second trained model

    @property
    def trained(self) -> str:
        return self.base or self.name


def part_generate_config(study: Study, models: list[Model]):
    """The ``generate`` settings a part of the study renders: its training heights only those that
    ``models`` train at, with the heights already in the folder (``generate`` grows a folder by
    heights, never shrinks it), so that a first part need not wait for the Oracle's frames. A part
    with UniDrive++ renders every training height of the study: it tunes its distance on them."""
    import dataclasses

    cfg = study.generate_config()
    recipe = Path(study.data) / "generate.json"
    have = set(json.loads(recipe.read_text()).get("train_heights", ())) if recipe.is_file() else set()
    need = {h for m in models for h in m.train_heights} & set(cfg.train_heights)
    if any(WARPED.get(m.method) == "tuned" for m in models):
        need |= set(cfg.train_heights)
    return dataclasses.replace(cfg, train_heights=tuple(sorted(need | have)))


def plan(study: Study, heights: list[int] | None = None) -> list[Model]:
    """Every model the study trains or tests, with the heights it is tested at (trained ones first);
    ``heights``: the test heights (default the study's, checked against its data folder)."""
    heights = study.heights() if heights is None else heights
    out = []
    for method in study.methods:
        if method in WARPED or method in MERGED:
            continue
        _, train_h, oracle = METHODS[method]
        for seed in study.seeds_of(method):
            if oracle:
                out += [_trained(study, method, seed, (h,), (h,), f"-h{h}") for h in ORACLE_HEIGHTS if h in heights]
            else:
                out.append(_trained(study, method, seed, train_h or (0,), tuple(heights)))
    # models that test-time methods need but the study does not list: trained, not reported
    needed: dict[str, set] = {}
    for m in study.methods:
        for helper in {"source"} if m in WARPED else set(MERGED.get(m, ())):
            needed.setdefault(helper, set()).update(study.seeds_of(m))
    have = {(m.method, m.seed) for m in out}
    helpers = [_trained(study, method, seed, (0,), ()) for method in METHODS if method in needed
               for seed in sorted(needed[method]) if (method, seed) not in have]
    out = helpers + out
    for method in study.methods:
        for seed in study.seeds_of(method):
            if method in WARPED:
                out.append(Model(method, seed, (0,), f"{method}-s{seed}", tuple(heights), base=f"source-s{seed}"))
            elif method in MERGED:
                a, b = MERGED[method]
                out.append(Model(method, seed, (0,), f"{method}-s{seed}", tuple(heights), base=f"{a}-s{seed}",
                                 merge=f"{b}-s{seed}"))
    return out


def _trained(study: Study, method: str, seed: int, train_heights, test_heights, suffix: str = "") -> Model:
    """A model to train: the study's overrides, then the method's, then seed, data and heights."""
    own = [f"model.backbone={ses_backbone(study)}" if s == SES_BACKBONE else s for s in METHODS[method][0]]
    sets = (*study.overrides, *own, f"train.seed={seed}", f"data.root={study.data}",
            f"data.train_heights=[{', '.join(map(str, train_heights))}]")
    return Model(method, seed, tuple(train_heights), f"{method}-s{seed}{suffix}", tuple(test_heights), sets)


def ses_backbone(study: Study) -> str:
    """The scale-equivariant version of the study config's backbone (``dla34`` -> ``dla34_ses``)."""
    from ..model.backbone import SES_SUFFIX
    from ..train import load_config

    name = load_config(study.config, list(study.overrides)).model.backbone
    return name if name.endswith(SES_SUFFIX) else name + SES_SUFFIX


def source_height_m(data_root) -> float:
    """Camera height of the Source model's training frames (dH = 0)."""
    from ..data import MultiHeightDataset

    ds = MultiHeightDataset(data_root, split="train", dh_inches=0)
    return ds[0].cam_height_m


def tune_unidrive_distance(ckpt, study: Study, out: Path, *, device: str,
                           calib_frames: int = 40) -> float:
    """UniDrive++'s D: the grid value with the best mean Car AP3D@0.5 (then @0.7) on the calibration
    split: the first ``calib_frames`` training frames at each training-split height other than 0,
    none of which is a test (validation) frame. Cached in ``out/distance.json``."""
    from . import testing
    from .unidrive import DISTANCE_GRID_M, UniDriveWarp

    cache = out / "distance.json"
    if cache.is_file():
        return float(json.loads(cache.read_text())["distance_m"])
    heights = [h for h in available_heights(study.data)
               if h != 0 and (Path(study.data) / f"height{h}" / "training").is_dir()]
    if not heights:
        raise ConfigError(f"{study.source}: UniDrive++ tunes D on training-split frames at other heights; "
                          f"{study.data} has its training split at dH = 0 only (render more --train-heights)")
    h_src = source_height_m(study.data)
    scores = {}
    for d in DISTANCE_GRID_M:
        ap = [testing.evaluate_checkpoint(ckpt, study.data, h, None, split="train", device=device, progress=False,
                                          max_frames=calib_frames, warp=UniDriveWarp(h_src, d))["car_moderate"]
              for h in heights]
        scores[d] = (statistics.mean(a["ap3d_50"] for a in ap), statistics.mean(a["ap3d_70"] for a in ap))
        log.info("UniDrive++ D = %g m: AP3D@0.5 %.2f, @0.7 %.2f", d, scores[d][0], scores[d][1])
    best = max(DISTANCE_GRID_M, key=lambda d: (scores[d], -d))
    out.mkdir(parents=True, exist_ok=True)
    from .._io import atomic_write_json

    atomic_write_json(cache, {"distance_m": best, "calibration_heights": heights, "calib_frames": calib_frames,
                              "scores": {str(d): list(v) for d, v in scores.items()}})
    return best


def select(models: list[Model], only=None, seeds=None, *, source: str = "study") -> list[Model]:
    """The models of a part of the study: those of the methods ``only`` and seeds ``seeds`` (None:
    all), with the trained models their test-time methods read."""
    if only is not None:
        bad = [m for m in only if m not in {x.method for x in models}]
        if bad:
            raise ConfigError(f"--only: {bad[0]!r} is not a method of {source} "
                              f"(it has {', '.join(dict.fromkeys(x.method for x in models))})")
    if seeds is not None:
        bad = [s for s in seeds if s not in {x.seed for x in models}]
        if bad:
            raise ConfigError(f"--seeds: {bad[0]} is not a seed of {source}")
    chosen = [m for m in models if (only is None or m.method in only) and (seeds is None or m.seed in seeds)]
    needed = {n for m in chosen for n in (m.base, m.merge) if n}
    return [m for m in models if m in chosen or m.name in needed]


def split_sizes(data_root) -> dict[int, int]:
    """The validation split's frame count at each height of ``data_root`` (none where the data is not
    here): what a complete test counts, so that a test made before the split grew is made again."""
    from ..data import MultiHeightDataset
    from ..errors import DataFormatError

    sizes = {}
    for h in available_heights(data_root):
        try:
            sizes[h] = len(MultiHeightDataset(data_root, split="val", dh_inches=h))
        except DataFormatError:  # a height rendered for training only
            continue
    return sizes


def _metrics(out: Path, m: Model, h: int) -> Path:
    return out / "tests" / m.name / f"height{h}" / "metrics.json"


def _tested_at(out: Path, m: Model, h: int, sizes: dict[int, int] | None) -> bool:
    path = _metrics(out, m, h)
    if not path.is_file():
        return False
    if not sizes or h not in sizes:
        return True
    frames = json.loads(path.read_text()).get("frames")
    return frames is None or frames == sizes[h]


def tested(out: Path, m: Model, sizes: dict[int, int] | None = None) -> bool:
    """Whether ``m`` has its metrics at all its heights; with ``sizes`` (:func:`split_sizes`), each
    on the whole validation split as it is now."""
    return all(_tested_at(out, m, h, sizes) for h in m.test_heights)


def _add_time(out: Path, name: str, key: str, seconds: float) -> None:
    """Add ``seconds`` to ``timings.json``'s ``name.key`` (a resumed stage adds to its earlier parts)."""
    from .._io import atomic_write_json

    path = out / "timings.json"
    doc = json.loads(path.read_text()) if path.is_file() else {}
    entry = doc.setdefault(name, {})
    entry[key] = round(entry.get(key, 0.0) + seconds, 1)
    atomic_write_json(path, dict(sorted(doc.items())))


def _render_part(study: Study, only, seeds, progress: bool) -> None:
    """Render (or finish rendering) the study's data folder for the part that ``only`` and ``seeds`` pick."""
    from ..synth import generate

    log.info("dataset %s (rendered if missing; resumable)", study.data)
    # the part's models as they will be once the folder holds every validation height
    gen = study.generate_config()
    part = select(plan(study, heights=sorted(gen.val_heights) if study.test_heights == "all"
                       else list(study.test_heights)), only, seeds, source=study.source)
    generate(study.data, part_generate_config(study, part), workers=max(1, min(2, os.cpu_count() or 1)),
             progress=progress)


def _ready_model(m: Model, study: Study, out: Path, trained: Path, h_src, *, step: str, device: str,
                 progress: bool):
    """Train ``m`` if its checkpoint is missing (or check that a finished one still matches the study),
    or build its warp or merge partner; returns ``(warp, merge, loaded)`` for its tests."""
    import time

    from .. import train as train_pkg

    run = trained / m.trained
    ckpt = run / "model.pt"
    if m.merge is not None:
        return None, trained / m.merge / "model.pt", None
    if m.base is not None:
        from .unidrive import UNIDRIVE_DISTANCE_M, UniDriveWarp

        d = UNIDRIVE_DISTANCE_M if WARPED[m.method] == "fixed" else tune_unidrive_distance(
            ckpt, study, trained / m.name, device=device)
        return UniDriveWarp(h_src, d), None, None
    cfg = train_pkg.load_config(study.config, list(m.overrides))
    if not ckpt.is_file():
        log.info("[%s] training %s on heights %s", step, m.name, list(m.train_heights))
        t0 = time.perf_counter()
        try:
            train_pkg.train(cfg, run, resume=(run / "last.pt").exists(), device=device, progress=progress)
        finally:  # a killed training's time counts too: its resume goes on from there
            _add_time(out, m.name, "train_s", time.perf_counter() - t0)
        return None, None, None
    # a finished model is reused only if the study still asks for the same training
    from ..train.loop import config_differences, load_checkpoint

    loaded = load_checkpoint(ckpt)
    diff = config_differences(loaded["config"], cfg, source=str(ckpt))
    if diff:
        raise ConfigError(f"{ckpt} was trained with other settings than {study.source} now gives "
                          f"({', '.join(diff)}); delete that model folder or choose another --out")
    return None, None, loaded


def _test_model(m: Model, study: Study, out: Path, trained: Path, prepared, *, device: str,
                progress: bool, sizes: dict[int, int]) -> None:
    """Test ``m`` at each of its heights that has no metrics yet (its checkpoints read once)."""
    import time

    from .. import train as train_pkg
    from . import testing

    warp, merge, loaded = prepared
    ckpt = trained / m.trained / "model.pt"
    todo = [h for h in m.test_heights if not _tested_at(out, m, h, sizes)]
    if not todo:
        return
    for h in todo:
        old = _metrics(out, m, h)
        if old.is_file():
            log.warning("%s at %+d in was tested on %d frames; the split has %d now: testing it again",
                        m.name, h, json.loads(old.read_text())["frames"], sizes[h])
    model, cfg = train_pkg.model_from_checkpoint(ckpt, device=train_pkg.resolve_device(device), loaded=loaded)
    other = train_pkg.model_from_checkpoint(merge, device=model.mean_sizes.device)[0] if merge else None
    for h in todo:
        t0 = time.perf_counter()
        testing.evaluate_checkpoint(ckpt, study.data, h, out / "tests" / m.name / f"height{h}", device=device,
                                    progress=progress, warp=warp, merge_with=other, analysis=True,
                                    model=model, cfg=cfg)
        _add_time(out, m.name, "test_s", time.perf_counter() - t0)


def run_sweep(study_path, out_dir=None, *, models_dir=None, device: str = "auto", progress: bool = True,
              only=None, seeds=None) -> Path:
    """Train what is missing, test what is missing, write the report; returns the run folder.

    ``models_dir`` (default ``<out>/models``) is where the trained models live: a second study (the
    ablations) can reuse the first one's models while its tests and report go to its own folder.
    ``only`` (method names) and ``seeds`` run a part of the study (:func:`select`); the report then
    covers the models whose tests are all done, of this part or earlier ones.
    """
    study = Study.load(study_path)
    out = Path(out_dir) if out_dir else Path("runs") / Path(study_path).stem
    if study.generate is not None:
        _render_part(study, only, seeds, progress)
    every = plan(study)
    models = select(every, only, seeds, source=study.source)
    out.mkdir(parents=True, exist_ok=True)
    trained = Path(models_dir) if models_dir else out / "models"
    h_src = source_height_m(study.data) if any(m.method in WARPED for m in models) else None
    atomic_write_text(out / "study.yaml", Path(study_path).read_text())
    # a model tested at all its heights is not trained again (its checkpoint may be gone with the
    # machine while its metrics came back from git) unless a model still to test reads its weights
    sizes = split_sizes(study.data)
    wanted = {n for m in models if not tested(out, m, sizes) for n in (m.trained, m.merge) if n}
    for i, m in enumerate(models, 1):
        if not (trained / m.trained / "model.pt").is_file() and m.name not in wanted and tested(out, m, sizes):
            continue
        prepared = _ready_model(m, study, out, trained, h_src, step=f"{i}/{len(models)}", device=device,
                                progress=progress)
        _test_model(m, study, out, trained, prepared, device=device, progress=progress, sizes=sizes)
    done = [m for m in every if tested(out, m, sizes)]
    if len(done) < len(every):
        log.info("report on %d of the study's %d models (%s not yet tested)", len(done), len(every),
                 ", ".join(m.name for m in every if m not in done))
    if any(m.test_heights for m in done):
        write_report(out, study, done)
    return out


def _mde(doc: dict | None) -> str:
    return "" if doc is None else f"{doc['all']['mean']:.4f}"


def collect_results(out: Path, models: list[Model]) -> list[dict]:
    rows = []
    for m in models:
        for h in m.test_heights:
            doc = json.loads(_metrics(out, m, h).read_text())
            car = doc["car_moderate"]
            rows.append({"method": m.method, "seed": m.seed, "dh_inches": h,
                         **{k: f"{car[k]:.2f}" for k in ("ap3d_70", "ap3d_50", "apbev_70", "ap2d_70")},
                         "mde_mean": f"{doc['mde']['all']['mean']:.4f}",
                         "mde_median": f"{doc['mde']['all']['median']:.4f}",
                         # present only for fused depths and merges (testing.evaluate_checkpoint decides)
                         "mde_reg": _mde(doc.get("mde_reg")), "mde_ground": _mde(doc.get("mde_ground"))})
    rows.sort(key=lambda r: (ALL_METHODS.index(r["method"]), r["seed"], r["dh_inches"]))
    return rows


def write_report(out: Path, study: Study, models: list[Model]) -> None:
    """results.csv, table.md, ablation.md, error_analysis.md and the figures, from the metrics files."""
    from . import report

    rows = collect_results(out, models)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(RESULT_COLUMNS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "results.csv", buf.getvalue())
    heights = [h for h in (-27, 0, 30) if any(r["dh_inches"] == h for r in rows)]
    main = [r for r in rows if r["method"] not in report.ABLATION_ONLY]
    atomic_write_text(out / "table.md", report.table_md(main, heights))
    abl = [r for r in rows if r["method"] in report.ABLATION_NAMES]
    if any(r["method"] != "source" and r["method"] != "charm3r" for r in abl):
        atomic_write_text(out / "ablation.md", report.ablation_md(abl, heights))
    docs = {(m.method, m.seed, h): _metrics(out, m, h)
            for m in models for h in m.test_heights}
    counts: dict = {}
    for (method, _, h), path in docs.items():
        counts[method, h] = counts.get((method, h), 0) + json.loads(path.read_text())["mde"]["all"]["count"]
    atomic_write_text(out / "by_height.md", report.by_height_md(rows, counts))
    if any(k[0] == "source" for k in docs):
        atomic_write_text(out / "error_analysis.md", report.error_analysis_md(docs, heights))
    report.plot_against_height(rows, out / "mde.png", "mde_mean", "MDE (m)")
    report.plot_against_height(rows, out / "ap3d_70.png", "ap3d_70", "Car AP3D@0.7 Moderate (%)")
    report.plot_against_height(rows, out / "ap3d_50.png", "ap3d_50", "Car AP3D@0.5 Moderate (%)")
    report.plot_analysis(docs, out / "ap_by_distance.png", "ap_by_distance", "GT distance (m)", heights)
    report.plot_analysis(docs, out / "ap_by_iou.png", "ap_by_iou", "IoU3D threshold", heights)
    pairs = sorted({m.seed for m in models if m.method == "charm3r"} & {m.seed for m in models if m.method == "source"})
    if 30 in heights and pairs:
        seed = pairs[0]
        report.qualitative_figure(study.data, 30, {"Source": out / "tests" / f"source-s{seed}" / "height30" / "data",
                                                   "CHARM3R": out / "tests" / f"charm3r-s{seed}" / "height30" / "data"},
                                  out / "qualitative_h30.png")
