"""A tiny sweep (source, charm3r, offline_merge, unidrive, learned; untrained-enough models, every detection
written) into OUT, for comparing two versions of the code byte for byte (issue 15):

    PYTHONPATH=OLD_CHECKOUT/src .venv/bin/python scripts/identity_sweep.py /tmp/cmp/pre
    PYTHONPATH=src .venv/bin/python scripts/identity_sweep.py /tmp/cmp/post
    diff -r /tmp/cmp/pre/tests /tmp/cmp/post/tests && cmp /tmp/cmp/pre/results.csv /tmp/cmp/post/results.csv
"""
import sys, os
from pathlib import Path
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "cpu.yaml"
out = Path(sys.argv[1])
from charm3r.synth import GenerateConfig, generate
root = Path("/tmp/cmpds")
if not (root / "dataset.json").exists():
    generate(root, GenerateConfig(train_scenes=3, val_scenes=2, train_heights=(0, 30), seed=7), workers=1, progress=False)
from charm3r.study.sweep import run_sweep
sets = {"data.max_frames": 3, "model.neck_channels": 16, "optim.batch_size": 2, "optim.epochs": 1,
        "optim.warmup_epochs": 1, "optim.lr_steps": "[1]", "loss.htl_window": 3, "train.workers": 0,
        "train.log_every_steps": 1, "train.checkpoint_every_steps": 1, "test.score_threshold": 0.0}
study = out.parent / (out.name + ".yaml")
out.parent.mkdir(parents=True, exist_ok=True)
study.write_text(f"data: {root}\nconfig: {CONFIG}\nmethods: [source, charm3r, offline_merge, unidrive, learned]\n"
                 "seeds: [0]\ntest_heights: [-27, 0, 30]\nset:" + "".join(f"\n  - {k}={v}" for k, v in sets.items()) + "\n")
run_sweep(study, out, device="cpu", progress=False)
print(open(out / "results.csv").read())
