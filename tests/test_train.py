"""Configs, the sampler, the schedule, HTL, exact resume and the 2-process DDP run."""

import csv
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from charm3r.errors import ConfigError
from charm3r.train import apply_overrides, config_from_dict, load_config, train
from charm3r.train.data import EpochSampler
from charm3r.train.loop import learning_rate
from charm3r.train.objective import HierarchicalTaskWeights

REPO = Path(__file__).resolve().parents[1]


def tiny_overrides(root, **kw):
    base = {"data.root": str(root), "data.max_frames": 3, "model.neck_channels": 16, "optim.batch_size": 2,
            "optim.epochs": 2, "optim.warmup_epochs": 1, "optim.lr_steps": "[1]", "loss.htl_window": 3,
            "train.workers": 0, "train.log_every_steps": 1, "train.checkpoint_every_steps": 1}
    base.update(kw)
    return [f"{k}={v}" for k, v in base.items()]


@pytest.mark.parametrize("path", sorted((REPO / "configs").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = load_config(path)
    assert cfg.model.depth_mode == "charm3r"  # the CHARM3R configs default to the paper's fusion


def test_unknown_or_mistyped_keys_are_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  dept_mode: regress\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: model: unknown key 'dept_mode' \(did you mean 'depth_mode'\?\)"):
        load_config(bad)
    bad.write_text("optim:\n  lr: fast\n")
    with pytest.raises(ConfigError, match=r"optim\.lr: expected a number, got 'fast'"):
        load_config(bad)
    bad.write_text("modle:\n  depth_mode: regress\n")
    with pytest.raises(ConfigError, match="unknown key 'modle'"):
        load_config(bad)
    bad.write_text("model:\n  depth_mode: average\n")
    with pytest.raises(ConfigError, match="depth_mode must be one of"):
        load_config(bad)
    with pytest.raises(ConfigError, match="expected section.key=value"):
        apply_overrides({}, ["model.depth_mode"])


def test_overrides_and_round_trip():
    cfg = config_from_dict(apply_overrides({"optim": {"lr": 0.1}}, ["optim.lr_steps=[3, 4]", "model.plucker=true",
                                                                   "data.input_wh=[512, 512]"]))
    assert cfg.optim.lr == 0.1 and cfg.optim.lr_steps == (3, 4) and cfg.model.plucker
    assert cfg.data.input_wh == (512, 512)
    assert config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="multiples of 32"):
        config_from_dict({"data": {"input_wh": [500, 192]}})


def test_sampler_shards_and_skips():
    full = list(EpochSampler(10, batch_size=4, seed=3, epoch=2))
    assert len(full) == 12 and sorted(set(i for _, i in full)) == list(range(10))  # padded to whole batches
    ranks = [list(EpochSampler(10, batch_size=4, seed=3, epoch=2, rank=r, world=2)) for r in range(2)]
    for step in range(3):  # each global batch is split between the two processes
        assert ranks[0][2 * step:2 * step + 2] + ranks[1][2 * step:2 * step + 2] == full[4 * step:4 * step + 4]
    assert list(EpochSampler(10, batch_size=4, seed=3, epoch=2, start_step=1)) == full[4:]
    assert full != list(EpochSampler(10, batch_size=4, seed=3, epoch=3))
    from charm3r.train.data import RunSampler

    run = list(RunSampler(10, batch_size=4, seed=3, first_epoch=2, end_epoch=4, start_step=1))
    assert run == full[4:] + list(EpochSampler(10, batch_size=4, seed=3, epoch=3))


def test_learning_rate_schedule():
    cfg = config_from_dict({"optim": {"lr": 1e-3, "warmup_epochs": 2, "warmup_start_lr": 1e-5, "lr_steps": [4, 6],
                                      "lr_gamma": 0.1}})
    assert learning_rate(cfg, 0, 10) == pytest.approx(1e-5)
    assert learning_rate(cfg, 10, 10) == pytest.approx((1e-5 + 1e-3) / 2)  # cosine midpoint
    assert learning_rate(cfg, 20, 10) == pytest.approx(1e-3)
    assert learning_rate(cfg, 45, 10) == pytest.approx(1e-4)
    assert learning_rate(cfg, 60, 10) == pytest.approx(1e-5)


def test_hierarchical_task_weights_follow_gups_rule():
    parents = {"a": (), "b": ("a",)}
    w = HierarchicalTaskWeights(total_epochs=11, window=3, parents=parents)
    assert w.end_epoch(0, {"a": 10.0, "b": 5.0}) == {"a": 1.0, "b": 0.0}
    assert w.end_epoch(1, {"a": 8.0, "b": 5.0})["b"] == 0.0  # window not full yet
    # first full window [10, 8, 6]: lag-2 decrease 4 = init_diff, c = 0; t = (3 - 3) / 8 = 0 -> 0 ** 1
    assert w.end_epoch(2, {"a": 6.0, "b": 5.0})["b"] == 0.0
    # window [8, 6, 5.5]: decrease 2.5, c = 1 - 2.5 / 4 = 0.375; t = (4 - 3) / 8 = 0.125
    assert w.end_epoch(3, {"a": 5.5, "b": 4.0})["b"] == pytest.approx(0.125 ** (1 - 0.375))
    # window [6, 5.5, 5.5]: decrease 0.5, c = 0.875; t = 2 / 8. GUP's weight is at least t ...
    assert w.end_epoch(4, {"a": 5.5, "b": 4.0})["b"] == pytest.approx(0.25 ** 0.125)
    # ... and 1 as soon as the parent is flat (c = 1), long before the end
    assert w.end_epoch(5, {"a": 5.5, "b": 4.0})["b"] == 1.0
    state = w.state_dict()
    w2 = HierarchicalTaskWeights(total_epochs=11, window=3, parents=parents)
    w2.load_state_dict(state)
    assert w2.end_epoch(6, {"a": 5.4, "b": 4.0}) == w.end_epoch(6, {"a": 5.4, "b": 4.0})


def test_hierarchical_task_weights_mean_of_lag2_decreases_over_five_epochs():
    parents = {"p": (), "q": (), "child": ("p", "q")}
    w = HierarchicalTaskWeights(total_epochs=25, window=5, parents=parents)
    # p: 10 9 7 6 5 -> lag-2 decreases 3, 3, 2 -> mean 8/3 (init); q flat -> init 0 -> c = 0 by rule
    for e, (p, q) in enumerate([(10, 1), (9, 1), (7, 1), (6, 1), (5, 1)]):
        out = w.end_epoch(e, {"p": p, "q": q, "child": 0.0})
    assert w.init_diff["p"] == pytest.approx(8 / 3) and w.init_diff["q"] == 0.0
    assert out["child"] == 0.0  # t = 0
    # p: 9 7 6 5 4.5 -> decreases 3, 2, 1.5 -> mean 6.5/3; c_p = 1 - 6.5/8; t = (6 - 5) / 20
    out = w.end_epoch(5, {"p": 4.5, "q": 1, "child": 0.0})
    c = (1 - 6.5 / 8) * 0.0
    assert out["child"] == pytest.approx(0.05 ** (1 - c)) == pytest.approx(0.05)


def test_a_parent_whose_first_rate_is_noise():
    """size3d's first window is noise (a child at weight 0 barely moves); once it is flat again
    GUP's rule gives depth weight 1, and while it falls a weight near 0 (c far below 0), as the
    authors' code does. The inverted rule also zeroes a child whose parent merely keeps its first rate."""
    parents = {"s": (), "depth": ("s",)}
    w = HierarchicalTaskWeights(total_epochs=20, window=3, parents=parents)
    for e, s in enumerate([2.0, 2.0, 1.9995]):  # first lag-2 decrease +0.0005: noise
        w.end_epoch(e, {"s": s, "depth": 0.0})
    out = w.end_epoch(3, {"s": 1.5, "depth": 0.0})  # decrease 0.5 = 1000x the first: c = -999
    assert out["depth"] == pytest.approx((1 / 17) ** 1000) and out["depth"] < 1e-100
    w.end_epoch(4, {"s": 1.5, "depth": 0.0})
    out = w.end_epoch(5, {"s": 1.5, "depth": 0.0})  # window [1.5, 1.5, 1.5]: c = 1
    assert out["depth"] == 1.0
    # a parent that falls exactly at its first rate: GUP gives t, the inverted rule 0
    for rule, expect in (("gup", 1 / 8), ("inverted", 0.0)):
        v = HierarchicalTaskWeights(total_epochs=11, window=3, parents=parents, rule=rule)
        for e, s in enumerate([10.0, 9.0, 8.0, 7.0]):
            out = v.end_epoch(e, {"s": s, "depth": 0.0})
        assert out["depth"] == pytest.approx(expect)


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "images_per_s"} for r in csv.DictReader(f)]


def _wait_for(cond, proc, what, timeout=180.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert proc.poll() is None, f"ended before {what}: {proc.communicate()[1]}"
        assert time.monotonic() < deadline, f"no {what} in {timeout:.0f} s"
        time.sleep(0.1)


@pytest.mark.parametrize("workers,group", [(0, False), (2, True)], ids=["kill-PID", "kill-group-with-workers"])
def test_kill_stops_a_background_training_as_ctrl_c_does(small_dataset, tmp_path, workers, group):
    """A job started as ``nohup charm3r train ... &`` inherits SIGINT ignored; ``kill PID`` (SIGTERM)
    still ends it as Ctrl-C would: exit 130, the resume hint, the last checkpoint loadable, no model.
    ``kill -TERM -PGID`` reaches the data-loader workers too; they leave quietly, so the main process
    still ends with the hint and not with PyTorch's "worker ... killed by signal" error."""
    from charm3r.train.loop import load_checkpoint

    run = tmp_path / "run"
    cmd = [Path(sys.executable).with_name("charm3r"), "train", REPO / "configs" / "cpu.yaml", "--out", run, "--quiet"]
    for item in tiny_overrides(small_dataset[0], **{"optim.epochs": 100000, "train.workers": workers}):
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, start_new_session=group,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        log = run / "log.csv"
        rows = lambda: len(log.read_text().splitlines()) if log.is_file() else 0  # noqa: E731
        _wait_for(lambda: rows() >= 2, proc, "first logged step")
        seen = rows()
        proc.send_signal(signal.SIGINT)  # ignored, as the shell meant: the run goes on
        _wait_for(lambda: rows() > seen, proc, "step after SIGINT")
        if group:
            os.killpg(proc.pid, signal.SIGTERM)
        else:
            proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted; run the same command again to resume" in err
    assert not (run / "model.pt").exists()
    last = load_checkpoint(run / "last.pt")
    assert last["epoch"] + last["step_in_epoch"] >= 1 and "optimizer" in last  # a resumable state


def test_interrupted_and_resumed_run_gives_the_same_weights(small_dataset, tmp_path):
    root, _ = small_dataset
    cfg = load_config(REPO / "configs" / "cpu.yaml", tiny_overrides(root))
    a = train(cfg, tmp_path / "a", progress=False)

    def interrupt(step):
        if step == 3:  # mid-way through the second epoch, just after a checkpoint
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "b", progress=False, on_step=interrupt)
    assert not (tmp_path / "b" / "model.pt").exists()
    with pytest.raises(ConfigError, match="pass --resume"):
        train(cfg, tmp_path / "b", progress=False)
    other = load_config(REPO / "configs" / "cpu.yaml", tiny_overrides(root, **{"optim.lr": 0.01}))
    with pytest.raises(ConfigError, match=r"differs in optim\.lr"):
        train(other, tmp_path / "b", resume=True, progress=False)
    b = train(cfg, tmp_path / "b", resume=True, progress=False)
    sa, sb = torch.load(a, weights_only=False)["model"], torch.load(b, weights_only=False)["model"]
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert _rows(tmp_path / "a" / "log.csv") == _rows(tmp_path / "b" / "log.csv")
    # and training changed the weights at all
    fresh = load_config(REPO / "configs" / "cpu.yaml", tiny_overrides(root, **{"optim.epochs": 1}))
    c = train(fresh, tmp_path / "c", progress=False)
    sc = torch.load(c, weights_only=False)["model"]
    assert any(not torch.equal(sa[k], sc[k]) for k in sa if sa[k].is_floating_point())


def test_two_process_gloo_torchrun_keeps_ranks_identical(small_dataset, tmp_path):
    root, _ = small_dataset
    script = tmp_path / "ddp.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys, torch
        from charm3r.train import load_config, train
        from charm3r.train.loop import model_from_checkpoint
        cfg = load_config({str(REPO / 'configs' / 'cpu.yaml')!r}, sys.argv[1:])
        out = {str(tmp_path / 'run')!r}
        # each rank saves the weights its own model holds at the end
        save = lambda model: torch.save(model.state_dict(), os.path.join(out, f"rank{{os.environ['RANK']}}.pt"))
        train(cfg, out, device="cpu", progress=False, on_end=save)
    """))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun), "--standalone", "--nproc_per_node=2", str(script),
           *tiny_overrides(root, **{"optim.batch_size": 4, "optim.epochs": 1, "data.max_frames": 6,
                                    "loss.htl": "false"})]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    r0 = torch.load(tmp_path / "run" / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp_path / "run" / "rank1.pt", weights_only=False)
    final = torch.load(tmp_path / "run" / "model.pt", weights_only=False)["model"]
    for k in r0:
        assert torch.equal(r0[k], r1[k]), k
        assert torch.equal(r0[k], final[k]), k
    assert final["roi.out.weight"].abs().sum() > 0  # the zero-initialised output layer moved


def test_train_command(small_dataset, tmp_path, capsys, caplog):
    from charm3r.cli import main
    from charm3r.train import load_checkpoint

    root, _ = small_dataset
    cfg = str(REPO / "configs" / "cpu.yaml")
    sets = [a for o in tiny_overrides(root) for a in ("--set", o)]
    out = tmp_path / "run"
    assert main(["train", cfg, *sets, "--out", str(out), "--max-epochs", "1", "--quiet"]) == 0
    assert "stopped (resumable)" in capsys.readouterr().err and not (out / "model.pt").exists()
    # the checkpoint records the machine's precision (train.amp: bfloat16 only where oneDNN has its
    # kernels). A run started in the other precision goes on in float32: on a bfloat16 machine
    # because a resumed run keeps its checkpoint's precision, elsewhere because the machine lacks
    # bfloat16, which the resume then says
    last = load_checkpoint(out / "last.pt")
    from charm3r.train.loop import autocast_dtype

    bf16 = autocast_dtype(torch.device("cpu")) == torch.bfloat16
    assert last["precision"] == ("bfloat16" if bf16 else "float32")
    torch.save({**last, "precision": "float32" if bf16 else "bfloat16"}, out / "last.pt")
    with caplog.at_level("WARNING", logger="charm3r.train.loop"):
        assert main(["train", cfg, *sets, "--out", str(out), "--resume", "--quiet"]) == 0
    assert ("no longer one precision's result" in caplog.text) == (not bf16)
    assert load_checkpoint(out / "model.pt")["precision"] == "float32"
    assert (out / "model.pt").is_file() and load_config(out / "config.yaml") == load_config(cfg, tiny_overrides(root))
    # the training labels' mean sizes travel with the model (the camera-height estimator's priors)
    from charm3r.train.data import label_sizes_from_labels, run_frames, training_objects

    run_cfg = load_config(out / "config.yaml")
    saved = load_checkpoint(out / "model.pt")["label_sizes_hwl"]
    assert saved == label_sizes_from_labels(training_objects(run_frames(run_cfg), run_cfg.targets)) and "Car" in saved
    capsys.readouterr()
    assert main(["train", cfg, "--set", "model.depth_mod=regress", "--out", str(tmp_path / "x")]) == 2
    assert "did you mean 'depth_mode'" in capsys.readouterr().err
    assert main(["train", cfg, *sets, "--out", str(tmp_path / "y"), "--device", "tpu"]) == 2
    assert "--device 'tpu'" in capsys.readouterr().err


def test_run_precision_keeps_the_checkpoints_and_reads_the_environment(monkeypatch):
    from charm3r.errors import ConfigError
    from charm3r.train.loop import PRECISION_ENV, autocast_dtype, run_precision

    cpu = torch.device("cpu")
    machine = autocast_dtype(cpu)
    monkeypatch.delenv(PRECISION_ENV, raising=False)
    assert run_precision(cpu) == machine
    monkeypatch.setenv(PRECISION_ENV, "float32")
    assert run_precision(cpu) is None
    # a resumed run's recorded precision wins over the variable where the machine has it
    monkeypatch.setenv(PRECISION_ENV, "bfloat16" if machine is not None else "float32")
    assert run_precision(cpu, "float32") is None
    # and falls back to the machine's where it does not (the resume warns)
    assert run_precision(cpu, "float16") == machine
    for bad, says in (("fp32", "not one of auto"), ("float16", "trains in")):
        monkeypatch.setenv(PRECISION_ENV, bad)
        with pytest.raises(ConfigError, match=f"{PRECISION_ENV}='{bad}': .*{says}"):
            run_precision(cpu)


def test_training_items_carry_the_camera_pitch(tmp_path):
    """Frames rendered with --pitch-jitter give their cameras' pitch to the training batch (the
    pitch-aware ground branch, model.ground_pitch), through flips and crops unchanged."""
    import math

    from charm3r.data.augment import AugmentConfig
    from charm3r.data.targets import TargetConfig
    from charm3r.synth import GenerateConfig, generate
    from charm3r.train.data import TrainSet, training_frames

    generate(tmp_path, GenerateConfig(train_scenes=2, val_scenes=0, train_heights=(0,), pitch_jitter_deg=3.0, seed=3),
             workers=1, progress=False)
    frames = training_frames(tmp_path, (0,))
    ds = TrainSet(frames, input_wh=(448, 192), augment=AugmentConfig(flip_prob=1.0, crop_prob=1.0),
                  targets=TargetConfig(), seed=0)
    pitches = [frames[0][i].camera.pitch_rad for i in range(len(frames[0]))]
    assert all(0 < abs(p) <= math.radians(3.0) + 1e-9 for p in pitches)
    for i, p in enumerate(pitches):
        assert float(ds[(0, i)]["cam_pitch"]) == pytest.approx(p, abs=1e-7)
