"""Configs, the sampler, the schedule, HTL, exact resume and the 2-process DDP run."""

import csv
import os
import shutil
import subprocess
import sys
import textwrap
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


def test_hierarchical_task_weights():
    parents = {"a": (), "b": ("a",)}
    w = HierarchicalTaskWeights(total_epochs=11, window=3, parents=parents)
    assert w.end_epoch(0, {"a": 10.0, "b": 5.0}) == {"a": 1.0, "b": 0.0}
    assert w.end_epoch(1, {"a": 8.0, "b": 5.0})["b"] == 0.0  # window not full yet
    # first full window [10, 8, 6]: a fell 2 per epoch; that is the reference rate, so a's progress is 0
    assert w.end_epoch(2, {"a": 6.0, "b": 5.0})["b"] == 0.0
    # window [8, 6, 5.5]: a falls 1.25 per epoch, progress 1 - 1.25 / 2 = 0.375; t = (4 - 3) / (11 - 3)
    out = w.end_epoch(3, {"a": 5.5, "b": 4.0})
    assert out["b"] == pytest.approx(0.375 ** (1 - 1 / 8))
    assert w.end_epoch(10, {"a": 5.5, "b": 4.0})["b"] == 1.0  # every weight is 1 at the end
    state = w.state_dict()
    w2 = HierarchicalTaskWeights(total_epochs=11, window=3, parents=parents)
    w2.load_state_dict(state)
    assert w2.end_epoch(4, {"a": 5.4, "b": 4.0}) == w.end_epoch(4, {"a": 5.4, "b": 4.0})


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "images_per_s"} for r in csv.DictReader(f)]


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


def test_train_command(small_dataset, tmp_path, capsys):
    from charm3r.cli import main

    root, _ = small_dataset
    cfg = str(REPO / "configs" / "cpu.yaml")
    sets = [a for o in tiny_overrides(root) for a in ("--set", o)]
    out = tmp_path / "run"
    assert main(["train", cfg, *sets, "--out", str(out), "--max-epochs", "1", "--quiet"]) == 0
    assert "stopped (resumable)" in capsys.readouterr().err and not (out / "model.pt").exists()
    assert main(["train", cfg, *sets, "--out", str(out), "--resume", "--quiet"]) == 0
    assert (out / "model.pt").is_file() and load_config(out / "config.yaml") == load_config(cfg, tiny_overrides(root))
    capsys.readouterr()
    assert main(["train", cfg, "--set", "model.depth_mod=regress", "--out", str(tmp_path / "x")]) == 2
    assert "did you mean 'depth_mode'" in capsys.readouterr().err
    assert main(["train", cfg, *sets, "--out", str(tmp_path / "y"), "--device", "tpu"]) == 2
    assert "--device 'tpu'" in capsys.readouterr().err
