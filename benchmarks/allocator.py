"""Training-step speed under glibc malloc settings, and whether the trained weights stay the same.

    .venv/bin/python benchmarks/allocator.py [--config configs/cpu-gup.yaml] [--data data/demo]
                                             [--set NAME=TUNABLES ...] [--steps 12] [--rounds 2]

On CPU, PyTorch takes every tensor's memory from malloc. glibc serves a large block (above its mmap
threshold, at most 32 MiB) with a fresh mmap and gives it back with munmap when the tensor dies, so a
training step that makes and drops many large activations faults every page of them in again, step
after step: page faults and kernel time, not arithmetic. glibc's tunables (``GLIBC_TUNABLES``, read
at a process's start) can keep freed memory in the heap instead.

Each setting runs in its own process (tunables apply only at start), the settings alternating for
``--rounds`` rounds so that machine drift hits them alike. Every process builds the same model from
seed 0 and trains it ``--steps`` steps on the same 4 batches (``charm3r.train.loop.run_step``, as
``benchmarks/speed.py``; no loader), after 2 warm-up steps, and prints:
- images/s of the timed steps;
- minor page faults a step and the share of the process's CPU time spent in the kernel;
- peak resident memory;
- a SHA-256 of the trained weights: an allocator setting must leave it unchanged.

The settings timed by default: ``default`` (glibc as it starts), ``heap`` (``glibc.malloc.mmap_max=0``:
no block of its own mapping, so freed memory goes back to the heap, and
``glibc.malloc.trim_threshold`` at 64 GiB: the heap is not handed back to the kernel either) and
``charm3r`` (what the ``charm3r`` command sets at its start: the same two through ``mallopt``, the
trim threshold at 2 GiB; ``charm3r._memory``). ``--set NAME=TUNABLES`` times others beside ``default``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from charm3r._memory import ENV  # noqa: E402

HEAP = "glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=68719476736"
MALLOPT = "mallopt"  # the setting made in the process by charm3r._memory.keep_freed_memory
DEFAULT_SETTINGS = {"default": "", "heap": HEAP, "charm3r": MALLOPT}


def setting_text(tunables: str) -> str:
    return {"": "(glibc defaults)", MALLOPT: "(mallopt in the process: charm3r._memory)"}.get(tunables, tunables)


def child(args) -> int:
    if args.mallopt:
        from charm3r._memory import keep_freed_memory

        if not keep_freed_memory():
            raise SystemExit("charm3r._memory.keep_freed_memory did not set glibc's malloc here")
    import torch

    from speed import Bench, sync

    bench = Bench(argparse.Namespace(data=args.data, config=args.config, device="cpu", steps=args.steps,
                                     workers=0, no_amp=False))
    model, step = bench.model(bench.cfg.model.depth_mode, bench.cfg.model.backbone)
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for i in range(args.steps):
        step(bench.batches[i % len(bench.batches)])
    sync(bench.dev)
    wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF)
    digest = hashlib.sha256()
    for name, p in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(p.detach().cpu().reshape(-1).view(torch.uint8).numpy().tobytes())
    user, kernel = r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime
    print(json.dumps({"ips": args.steps * bench.bs / wall, "faults": (r1.ru_minflt - r0.ru_minflt) / args.steps,
                      "kernel": kernel / max(user + kernel, 1e-9), "rss_gb": r1.ru_maxrss / 2**20,
                      "sha": digest.hexdigest()}))
    if bench.tmp is not None:
        bench.tmp.cleanup()
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/demo")
    p.add_argument("--config", default=str(REPO / "configs" / "cpu-gup.yaml"))
    p.add_argument("--steps", type=int, default=12)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="NAME=TUNABLES",
                   help="a setting to time beside default: a name and its GLIBC_TUNABLES value (default: heap and charm3r)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--mallopt", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return child(args)
    settings = dict(DEFAULT_SETTINGS)
    if args.set:
        settings = {"default": ""}
        for s in args.set:
            name, sep, value = s.partition("=")
            if not sep or not name:
                p.error(f"--set {s!r}: expected NAME=TUNABLES, e.g. heap={HEAP}")
            settings[name] = value
    base = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", ENV) and not k.startswith("MALLOC_")}
    cmd = [sys.executable, __file__, "--child", "--data", args.data, "--config", args.config, "--steps", str(args.steps)]
    runs: dict[str, list[dict]] = {name: [] for name in settings}
    for r in range(args.rounds):
        for name, tunables in settings.items():
            env = dict(base, **({"GLIBC_TUNABLES": tunables} if tunables and tunables != MALLOPT else {}))
            out = subprocess.run(cmd + (["--mallopt"] if tunables == MALLOPT else []), env=env, capture_output=True,
                                 text=True)
            if out.returncode:
                sys.stderr.write(out.stderr)
                raise SystemExit(f"setting {name!r} ({setting_text(tunables)}) failed: exit {out.returncode}")
            res = json.loads(out.stdout.strip().splitlines()[-1])
            runs[name].append(res)
            print(f"round {r + 1} {name:10s} {res['ips']:6.2f} images/s  {res['faults']:9.0f} page faults a step  "
                  f"kernel {100 * res['kernel']:4.1f}% of CPU  peak RSS {res['rss_gb']:.2f} GB", flush=True)
    print(f"\nconfig {Path(args.config).name}, {args.steps} timed steps a process, {args.rounds} rounds; medians:")
    ref = statistics.median(x["ips"] for x in runs["default"])
    shas = {x["sha"] for v in runs.values() for x in v}
    for name, v in runs.items():
        ips = statistics.median(x["ips"] for x in v)
        print(f"  {name:10s} {ips:6.2f} images/s ({100 * (ips / ref - 1):+5.1f}%)  "
              f"{statistics.median(x['faults'] for x in v):9.0f} faults a step  "
              f"kernel {100 * statistics.median(x['kernel'] for x in v):4.1f}%  "
              f"peak RSS {max(x['rss_gb'] for x in v):.2f} GB  {setting_text(settings[name])}")
    print(f"trained weights: {'identical in every process' if len(shas) == 1 else f'{len(shas)} different results'}"
          f" (sha256 {sorted(shas)[0][:16]}{'' if len(shas) == 1 else ', ...'})")
    return 0 if len(shas) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
