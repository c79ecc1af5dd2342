"""The height sweep: planning, resuming a killed sweep, the report files."""

import csv
from pathlib import Path

import pytest

import charm3r.study.testing as testing
import charm3r.train as train_pkg
from charm3r.errors import ConfigError
from charm3r.study.report import by_height_md, method_styles, table_md
from charm3r.study.sweep import (MERGED, METHODS, WARPED, Study, _trained, part_generate_config, plan, run_sweep,
                                 select)

from test_train import REPO, tiny_overrides


def write_study(path, root, methods=("source", "charm3r")):
    sets = "".join(f"\n  - {o}" for o in tiny_overrides(root, **{"optim.epochs": 1}) if not o.startswith("data.root"))
    path.write_text(f"data: {root}\nconfig: {REPO / 'configs' / 'cpu.yaml'}\nmethods: [{', '.join(methods)}]\n"
                    f"seeds: [0]\ntest_heights: [-27, 0, 30]\nset:{sets}\n")
    return path


def test_plan_and_bad_studies(small_dataset, tmp_path):
    root, _ = small_dataset
    study = Study.load(write_study(tmp_path / "s.yaml", root, ("source", "oracle", "augment")))
    names = [(m.name, m.train_heights, m.test_heights) for m in plan(study)]
    assert names == [("source-s0", (0,), (-27, 0, 30)), ("oracle-s0-h-27", (-27,), (-27,)),
                     ("oracle-s0-h30", (30,), (30,)), ("augment-s0", (-27, 0), (-27, 0, 30))]
    merged = plan(Study.load(write_study(tmp_path / "m.yaml", root, ("charm3r", "offline_merge"))))
    assert [(m.name, m.test_heights, m.base, m.merge) for m in merged] == [
        ("source-s0", (), None, None), ("ground-s0", (), None, None), ("charm3r-s0", (-27, 0, 30), None, None),
        ("offline_merge-s0", (-27, 0, 30), "source-s0", "ground-s0")]
    # DEVIANT: the study config's backbone (cpu.yaml: regnetx_002) with SES convolutions
    dev = plan(Study.load(write_study(tmp_path / "d.yaml", root, ("deviant", "deviant_charm3r"))))
    assert [m.name for m in dev] == ["deviant-s0", "deviant_charm3r-s0"]
    for m, mode in zip(dev, ("regress", "charm3r")):
        cfg = train_pkg.load_config(REPO / "configs" / "cpu.yaml", list(m.overrides))
        assert (cfg.model.backbone, cfg.model.depth_mode) == ("regnetx_002_ses", mode)
    # several seeds for the main methods, one for the cheap rows; a part of it (select)
    multi = tmp_path / "multi.yaml"
    multi.write_text(write_study(multi, root, ("source", "oracle", "augment", "unidrive")).read_text()
                     .replace("seeds: [0]", "seeds: [0, 1]\nfirst_seed_only: [augment, unidrive]"))
    models = plan(Study.load(multi))
    assert [(m.name, m.base) for m in models] == [
        ("source-s0", None), ("source-s1", None), ("oracle-s0-h-27", None), ("oracle-s0-h30", None),
        ("oracle-s1-h-27", None), ("oracle-s1-h30", None), ("augment-s0", None), ("unidrive-s0", "source-s0")]
    assert [m.name for m in select(models, ["unidrive"])] == ["source-s0", "unidrive-s0"]
    assert [m.name for m in select(models, ["oracle", "source"], [1])] == ["source-s1", "oracle-s1-h-27",
                                                                          "oracle-s1-h30"]
    with pytest.raises(ConfigError, match="--only: 'charm3r' is not a method of"):
        select(models, ["charm3r"])
    with pytest.raises(ConfigError, match="--seeds: 2 is not a seed"):
        select(models, None, [2])
    multi.write_text(multi.read_text().replace("first_seed_only: [augment, unidrive]", "first_seed_only: [plucker]"))
    with pytest.raises(ConfigError, match="first_seed_only names 'plucker', which is not in methods"):
        Study.load(multi)
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"data: {root}\nconfig: {REPO / 'configs' / 'cpu.yaml'}\nmethods: [sauce]\n")
    with pytest.raises(ConfigError, match="unknown method 'sauce'"):
        Study.load(bad)
    bad.write_text(f"data: {root}\nconfig: {REPO / 'configs' / 'cpu.yaml'}\nmethods: [source]\ntest_heights: [99]\n")
    with pytest.raises(ConfigError, match=r"test heights \[99\] are not in"):
        plan(Study.load(bad))


def test_a_part_renders_only_the_training_heights_it_trains_at(tmp_path):
    # a first part (Source) need not wait for the Oracle's frames; a later part grows the folder
    data = tmp_path / "d"
    study_file = tmp_path / "s.yaml"
    study_file.write_text(f"data: {data}\nconfig: {REPO / 'configs' / 'cpu.yaml'}\n"
                          "methods: [source, oracle, augment, unidrive_pp]\ntest_heights: all\n"
                          "generate:\n  train_heights: [-27, 0, 30]\n  seed: 1\n")
    study = Study.load(study_file)
    every = plan(study, heights=[-27, 0, 30])

    def heights(only):
        return part_generate_config(study, select(every, only)).train_heights

    assert heights(["source"]) == (0,) and heights(["oracle"]) == (-27, 30) and heights(None) == (-27, 0, 30)
    assert heights(["augment"]) == (-27, 0)  # trained at the heights of the study's data it is given
    assert heights(["source", "unidrive_pp"]) == (-27, 0, 30)  # UniDrive++ tunes its distance at -27 and +30
    data.mkdir()
    (data / "generate.json").write_text('{"train_heights": [0, 30]}')  # a folder is grown, never shrunk
    assert heights(["source"]) == (0, 30)
    assert part_generate_config(study, select(every, ["source"])).seed == 1  # the rest as the study says


@pytest.mark.parametrize("path", sorted((REPO / "configs" / "studies").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_study_gives_valid_training_configs(path):
    # a typo in a study file or in a method's overrides fails here, not an hour into a sweep
    study = Study.load(path)
    assert study.methods and Path(study.config).is_file()
    if study.generate is not None:
        study.generate_config()
    for method in study.methods:
        if method in METHODS:
            m = _trained(study, method, study.seeds[0], (0,), ())
            cfg = train_pkg.load_config(study.config, list(m.overrides))
            assert cfg.train.seed == study.seeds[0] and str(cfg.data.root) == study.data


def test_every_method_of_the_full_study_gets_its_own_line_style():
    # the main study has 11 methods and matplotlib's default cycle only 10 colours
    names = [*METHODS, *WARPED, *MERGED]
    styles = method_styles(names)
    assert len(names) > 10 and list(styles) == names
    assert len({v["color"] for v in styles.values()}) == len(names)  # 16 distinct colours
    assert {v["linestyle"] for v in styles.values()} == {"-", "--"}


def test_killed_sweep_resumes_to_the_same_results(small_dataset, tmp_path, monkeypatch):
    root, _ = small_dataset
    study = write_study(tmp_path / "tiny.yaml", root, ("source", "charm3r", "unidrive", "unidrive_pp"))
    a = run_sweep(study, tmp_path / "a", device="cpu", progress=False)

    real_train, real_eval = train_pkg.train, testing.evaluate_checkpoint
    calls = {"eval": 0}

    def train_killed_in_second_model(cfg, out, **kw):
        if "charm3r" in str(out):
            def stop(step):
                if step == 1:
                    raise KeyboardInterrupt
            kw["on_step"] = stop
        return real_train(cfg, out, **kw)

    def eval_killed_once(*args, **kw):
        calls["eval"] += 1
        if calls["eval"] == 2:
            raise KeyboardInterrupt
        return real_eval(*args, **kw)

    monkeypatch.setattr(testing, "evaluate_checkpoint", eval_killed_once)
    with pytest.raises(KeyboardInterrupt):  # killed while testing the first model
        run_sweep(study, tmp_path / "b", device="cpu", progress=False)
    monkeypatch.setattr(train_pkg, "train", train_killed_in_second_model)
    with pytest.raises(KeyboardInterrupt):  # killed while training the second
        run_sweep(study, tmp_path / "b", device="cpu", progress=False)
    monkeypatch.setattr(train_pkg, "train", real_train)
    b = run_sweep(study, tmp_path / "b", device="cpu", progress=False)
    assert (a / "results.csv").read_text() == (b / "results.csv").read_text()
    rows = list(csv.DictReader(open(a / "results.csv")))
    assert [(r["method"], r["dh_inches"]) for r in rows] == [(m, h) for m in ("source", "charm3r", "unidrive",
                                                                              "unidrive_pp")
                                                             for h in ("-27", "0", "30")]
    # UniDrive leaves the image alone at the source height: the same numbers as Source there
    by = {(r["method"], r["dh_inches"]): r for r in rows}
    assert {k: v for k, v in by["unidrive", "0"].items() if k != "method"} == \
        {k: v for k, v in by["source", "0"].items() if k != "method"}
    import json

    tuned = json.loads((a / "models" / "unidrive_pp-s0" / "distance.json").read_text())
    assert tuned["calibration_heights"] == [30]  # training-split frames only: no test frame is used
    assert all(r["mde_reg"] == "" for r in rows if r["method"] in ("source", "unidrive", "unidrive_pp"))
    assert all(r["mde_reg"] != "" for r in rows if r["method"] == "charm3r")
    for f in ("table.md", "by_height.md", "error_analysis.md", "mde.png", "ap3d_70.png", "ap3d_50.png", "ap_by_distance.png",
              "ap_by_iou.png", "qualitative_h30.png"):
        assert (a / f).is_file(), f
    assert not (a / "ablation.md").exists()  # no ablation variant in this study
    ea = (a / "error_analysis.md").read_text()
    assert "| none |" in ea and "| x+y+z+l+w+h+ry |" in ea
    rows_ea = [line.split("|")[1].strip() for line in ea.splitlines()[2:]]
    assert rows_ea[0] == "none" and rows_ea[-1] == "x+y+z+l+w+h+ry"  # the paper's order, not alphabetical
    assert rows_ea.index("z") < rows_ea.index("ry") < rows_ea.index("x+y+z") < rows_ea.index("l+w+h")
    # a second study on a's models (--models): nothing is trained, its own folder gets its own report
    def no_training(*args, **kw):
        raise AssertionError("a shared model was trained again")

    monkeypatch.setattr(train_pkg, "train", no_training)
    # a fresh machine with the metrics back from git but the checkpoints gone: nothing is trained again
    import shutil

    e = tmp_path / "e"
    shutil.copytree(a, e)
    shutil.rmtree(e / "models")
    assert run_sweep(study, e, device="cpu", progress=False) == e
    assert (e / "results.csv").read_text() == (a / "results.csv").read_text() and not (e / "models").exists()
    # ...but a model that an untested one reads is: UniDrive's tests gone, Source trains again
    shutil.rmtree(e / "tests" / "unidrive-s0")
    with pytest.raises(AssertionError, match="trained again"):
        run_sweep(study, e, device="cpu", progress=False)
    second = write_study(tmp_path / "second.yaml", root, ("charm3r", "source"))
    c = run_sweep(second, tmp_path / "c", models_dir=a / "models", device="cpu", progress=False)
    monkeypatch.setattr(train_pkg, "train", real_train)
    assert not (c / "models").exists() and (a / "table.md").read_text() != (c / "table.md").read_text()
    assert list(csv.DictReader(open(c / "results.csv"))) == [r for r in rows if r["method"] in ("source", "charm3r")]
    # a part of a study (--only): its models tested, the report on what is done so far
    d = run_sweep(study, tmp_path / "d", models_dir=a / "models", device="cpu", progress=False, only=["source"])
    assert list(csv.DictReader(open(d / "results.csv"))) == [r for r in rows if r["method"] == "source"]
    assert sorted(json.loads((d / "timings.json").read_text())) == ["source-s0"]  # tested, not trained here
    assert set(json.loads((a / "timings.json").read_text())["charm3r-s0"]) == {"train_s", "test_s"}
    # a study edited after its models were trained: the old models are not silently reused
    changed = tmp_path / "changed.yaml"
    changed.write_text(study.read_text().replace("optim.epochs=1", "optim.epochs=2"))
    with pytest.raises(ConfigError, match=r"source-s0/model.pt was trained with other settings.*optim.epochs"):
        run_sweep(changed, tmp_path / "a", device="cpu", progress=False)
    # ...while a setting that cannot reach a model leaves it reusable: the ground branch's
    # log-variance, for Source (its depth and loss never read it), but not for CHARM3R
    row = tmp_path / "row.yaml"
    row.write_text(study.read_text() + "  - model.ground_logvar=row\n")
    monkeypatch.setattr(train_pkg, "train", no_training)
    r = run_sweep(row, tmp_path / "r", models_dir=a / "models", device="cpu", progress=False, only=["source"])
    assert list(csv.DictReader(open(r / "results.csv"))) == [x for x in rows if x["method"] == "source"]
    with pytest.raises(ConfigError, match=r"charm3r-s0/model.pt was trained with other settings.*ground_logvar"):
        run_sweep(row, tmp_path / "r", models_dir=a / "models", device="cpu", progress=False, only=["charm3r"])


def test_table_takes_the_median_over_seeds():
    rows = [{"method": "source", "seed": s, "dh_inches": h, "ap3d_70": str(v), "ap3d_50": str(v + 10),
             "mde_mean": str(v / 100)} for s, v in ((0, 10.0), (1, 30.0), (2, 20.0)) for h in (-27, 0, 30)]
    md = table_md(rows)
    assert "| source | 20.00 (10.00..30.00) / 20.00 (10.00..30.00) / 20.00 (10.00..30.00) |" in md
    assert "+0.20 (+0.10..+0.30)" in md
    rows += [{"method": "charm3r", "seed": 0, "dh_inches": 6, "ap3d_70": "1.5", "ap3d_50": "2", "mde_mean": "-0.05"}]
    by = by_height_md(rows, counts={("charm3r", 6): 7})
    assert "| method | -27 | 0 | +6 | +30 |" in by
    assert "| source | 20.00 (10.00..30.00) | 20.00 (10.00..30.00) |  | 20.00 (10.00..30.00) |" in by
    assert "| charm3r |  |  | -0.05 (n=7) |  |" in by


def test_ablation_table_uses_the_papers_rows_and_order():
    from charm3r.study.report import ablation_md

    rows = [{"method": m, "seed": 0, "dh_inches": h, "ap3d_70": "1", "ap3d_50": "2", "mde_mean": "0.1"}
            for m in ("charm3r", "sum", "charm3r_official", "source", "ground") for h in (-27, 0, 30)]
    md = ablation_md(rows).splitlines()
    assert [line.split("|")[1].strip() for line in md[2:]] == [
        "regress only (Source)", "ground only", "sum instead of product", "the authors' code's sum",
        "CHARM3R (simple average)"]


def test_cpu_era_studies_share_one_frozen_training():
    """The three cpu-era study files train as commit c84507b did (configs/cpu-era.yaml: issue 12's six
    changes set back, 35 epochs), and a model that two of them name has one config in both, which
    ``--models runs/cpu-era/models`` relies on (the sweep refuses a reused model whose config differs)."""
    seen: dict[str, dict] = {}
    for name in ("cpu", "ablation-cpu", "seeds-cpu"):
        study = Study.load(REPO / "configs" / "studies" / f"{name}.yaml")
        for m in plan(study, heights=[-27, 0, 30]):
            if m.base is not None:  # a test-time method: no training of its own
                continue
            cfg = train_pkg.load_config(study.config, list(m.overrides))
            assert (cfg.loss.htl_rule, cfg.train.rois, cfg.targets.filter_on, cfg.targets.heatmap_centre,
                    cfg.targets.off_map, cfg.model.alpha_init) == ("inverted", "gt", "augmented", "2d", "clip",
                                                                   "zero"), (name, m.name)
            assert (cfg.optim.epochs, tuple(cfg.optim.lr_steps), cfg.data.root) == (35, (28, 32), "data/cpu")
            assert seen.setdefault(m.name, cfg.to_dict()) == cfg.to_dict(), (name, m.name)
    assert {"source-s0", "charm3r-s0", "ground-s0", "learned-s0", "source-s1", "deviant-s0"} <= set(seen)


def test_a_test_made_before_the_split_grew_is_made_again(small_dataset, tmp_path, monkeypatch):
    """Rendering more validation scenes into the study's folder makes the cached tests stale: the
    sweep tests the model again on the whole split (without training it again) and reports that."""
    import json
    import shutil
    from dataclasses import replace

    from charm3r.study.sweep import split_sizes
    from charm3r.synth import generate

    root, gen = small_dataset
    data = tmp_path / "data"
    shutil.copytree(root, data)
    study = write_study(tmp_path / "s.yaml", data, ("source",))
    out = run_sweep(study, tmp_path / "run", device="cpu", progress=False)
    metrics = out / "tests" / "source-s0" / "height0" / "metrics.json"
    assert json.loads(metrics.read_text())["frames"] == gen.val_scenes
    before = (out / "results.csv").read_text()

    def no_training(*args, **kw):
        raise AssertionError("the model was trained again")

    calls = []
    real_eval = testing.evaluate_checkpoint
    monkeypatch.setattr(train_pkg, "train", no_training)
    monkeypatch.setattr(testing, "evaluate_checkpoint", lambda *a, **kw: calls.append(a[2]) or real_eval(*a, **kw))
    run_sweep(study, out, device="cpu", progress=False)
    assert calls == [] and (out / "results.csv").read_text() == before  # the same split: nothing to do
    generate(data, replace(gen, val_scenes=gen.val_scenes + 2), workers=1, progress=False)
    assert split_sizes(data) == {h: gen.val_scenes + 2 for h in gen.val_heights}
    run_sweep(study, out, device="cpu", progress=False)
    assert calls == [-27, 0, 30]
    for h in (-27, 0, 30):
        doc = json.loads((out / "tests" / "source-s0" / f"height{h}" / "metrics.json").read_text())
        assert doc["frames"] == gen.val_scenes + 2
