"""Does today's code train the cpu-era study files' models as commit c84507b did? (issue 15)

docs/results/{cpu,ablation-cpu,seeds-cpu} were made at c84507b; their study files now set issue
12's six changes back. For every model those files train, this script trains a short run twice,
with the checkout OLD (e.g. a worktree at c84507b, its own study files) and with this one (the
committed study files). It compares the weights the two runs end with, tensor by tensor
(``torch.equal``; the new checkpoint's extra ``alpha_prior`` buffer must be zero, as
``alpha_init: zero`` leaves it), and their log.csv files, every loss column to 1e-4 (the full
Source training of both, with identical weights, logs 4 of 280 rows apart in the fifth decimal).
The short run is each model's own config with ``data.max_frames=80`` (10 steps an epoch),
``--max-epochs 3`` and ``loss.htl=false``, so that every loss term trains from the first step
(with HTL the 3D terms wait for the 2D ones, and 30 steps would not reach them):

    git worktree add /tmp/c84507b c84507b
    .venv/bin/python scripts/cpu_era_identity.py /tmp/c84507b            # every model
    .venv/bin/python scripts/cpu_era_identity.py /tmp/c84507b --only charm3r-s0,ground-s0

Both runs read ``data/cpu`` of this checkout (the cpu study's data, with its -27 and +30 training
frames: a sweep of cpu.yaml renders it). Exits 1 if any model differs.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("configs/studies/cpu.yaml", "configs/studies/ablation-cpu.yaml")
SHORT = ["data.max_frames=80"]
RUN = ["--max-epochs", "3", "--set", "loss.htl=false", "--quiet"]

# prints {model name: its training config} for the study files given, with the checkout on sys.path
DUMP = """
import json, sys
from charm3r import train
from charm3r.study.sweep import Study, plan
out = {}
for path in sys.argv[1:]:
    study = Study.load(path)
    for m in plan(study):
        if m.base is None:
            out[m.name] = train.load_config(study.config, list(m.overrides) + %r).to_dict()
print(json.dumps(out))
""" % SHORT


def _env(checkout: Path) -> dict:
    """The environment in which ``checkout``'s code is the one imported."""
    return {**os.environ, "PYTHONPATH": str(checkout / "src")}


def configs(checkout: Path) -> dict:
    """Each trained model's config, as ``checkout``'s code builds it from its own study files."""
    done = subprocess.run([sys.executable, "-c", DUMP, *(str(checkout / s) for s in STUDIES)], cwd=ROOT,
                          env=_env(checkout), capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"{checkout}: could not read its study files:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def start(checkout: Path, cfg: dict, out: Path) -> subprocess.Popen:
    """A short training of ``cfg`` by ``checkout``'s code, started in ``out`` (the two checkouts'
    trainings run side by side)."""
    import yaml

    out.mkdir(parents=True)
    (out / "config.yaml").write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-c", "import sys; from charm3r.cli import main; sys.argv[0] = 'charm3r'; main()",
           "train", str(out / "config.yaml"), "--out", str(out / "run"), *RUN]
    with open(out / "stderr.txt", "w") as err:  # the child keeps its own handle
        return subprocess.Popen(cmd, cwd=ROOT, env=_env(checkout), stdout=subprocess.DEVNULL, stderr=err)


def finish(proc: subprocess.Popen, out: Path) -> tuple[list[dict], dict]:
    """The log rows (all columns but throughput) and final weights of the training in ``out``."""
    import torch

    if proc.wait():
        sys.exit(f"training in {out} failed:\n{(out / 'stderr.txt').read_text()[-2000:]}")
    with open(out / "run" / "log.csv", newline="") as f:
        rows = [{k: float(v) for k, v in row.items() if k != "images_per_s"} for row in csv.DictReader(f)]
    return rows, torch.load(out / "run" / "last.pt", map_location="cpu", weights_only=True)["model"]


def same_weights(old: dict, new: dict) -> bool:
    import torch

    extra = set(new) - set(old)
    return (set(old) <= set(new) and extra <= {"alpha_prior"} and all(not new[k].any() for k in extra)
            and all(torch.equal(old[k], new[k]) for k in old))


def same_log(old: list[dict], new: list[dict]) -> bool:
    return len(old) == len(new) and all(
        a.keys() == b.keys() and all(abs(a[k] - b[k]) <= 1e-4 * max(1.0, abs(a[k])) for k in a)
        for a, b in zip(old, new))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path, help="the other checkout (e.g. a git worktree at c84507b)")
    ap.add_argument("--only", help="model names, comma-separated (default: every trained model)")
    args = ap.parse_args()
    old, new = configs(args.old.resolve()), configs(ROOT)
    names = args.only.split(",") if args.only else sorted(new)
    missing = [n for n in names if n not in old or n not in new]
    if missing:
        sys.exit(f"not a model of both checkouts' study files: {', '.join(missing)}")
    failed = 0
    with tempfile.TemporaryDirectory(prefix="cpu-era-") as tmp:
        for name in names:
            dirs = Path(tmp) / "old" / name, Path(tmp) / "new" / name
            procs = start(args.old.resolve(), old[name], dirs[0]), start(ROOT, new[name], dirs[1])
            (log_a, w_a), (log_b, w_b) = finish(procs[0], dirs[0]), finish(procs[1], dirs[1])
            weights, logs = same_weights(w_a, w_b), same_log(log_a, log_b)
            failed += not (weights and logs)
            print(f"{name:22s} {len(log_a)} log rows to step {int(log_a[-1]['step']) if log_a else 0}: weights "
                  f"{'identical' if weights else 'DIFFERENT'}, log {'the same' if logs else 'DIFFERENT'}",
                  flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
