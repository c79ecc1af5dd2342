"""The height sweep: planning, resuming a killed sweep, the report files."""

import csv

import pytest

import charm3r.study.testing as testing
import charm3r.train as train_pkg
from charm3r.errors import ConfigError
from charm3r.study.sweep import Study, plan, run_sweep, table_md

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
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"data: {root}\nconfig: configs/cpu.yaml\nmethods: [sauce]\n")
    with pytest.raises(ConfigError, match="unknown method 'sauce'"):
        Study.load(bad)
    bad.write_text(f"data: {root}\nconfig: configs/cpu.yaml\nmethods: [source]\ntest_heights: [99]\n")
    with pytest.raises(ConfigError, match=r"test heights \[99\] are not in"):
        plan(Study.load(bad))


def test_killed_sweep_resumes_to_the_same_results(small_dataset, tmp_path, monkeypatch):
    root, _ = small_dataset
    study = write_study(tmp_path / "tiny.yaml", root)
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
    assert [(r["method"], r["dh_inches"]) for r in rows] == [(m, h) for m in ("source", "charm3r")
                                                             for h in ("-27", "0", "30")]
    assert all(r["mde_reg"] == "" for r in rows if r["method"] == "source")
    assert all(r["mde_reg"] != "" for r in rows if r["method"] == "charm3r")
    for f in ("table.md", "mde.png", "ap3d_70.png", "ap3d_50.png"):
        assert (a / f).is_file()


def test_table_takes_the_median_over_seeds():
    rows = [{"method": "source", "seed": s, "dh_inches": h, "ap3d_70": str(v), "ap3d_50": str(v + 10),
             "mde_mean": str(v / 100)} for s, v in ((0, 10.0), (1, 30.0), (2, 20.0)) for h in (-27, 0, 30)]
    md = table_md(rows)
    assert "| source | 20.00 (10.00..30.00) / 20.00 (10.00..30.00) / 20.00 (10.00..30.00) |" in md
    assert "+0.20 (+0.10..+0.30)" in md
