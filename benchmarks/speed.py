"""Training and inference speed of a training config's detector, and the cost of CHARM3R.

    .venv/bin/python benchmarks/speed.py [--config configs/cpu.yaml] [--data data/demo] [--device cpu|cuda]
                                         [--steps 20] [--workers N] [--no-amp] [--no-ses] [--no-onnx]

Prints, for the config (the cpu preset by default; ``--config configs/cpu-gup.yaml`` for the recipe):
- the data loader alone (augmentation + targets, ``train.workers`` processes, no model), images/s;
- one training step by stage (``charm3r.train.loop.run_step``, the loop's own step, profiled with
  torch.profiler: forward with the ROIs and the loss, backward, optimiser), ms and images/s each;
- the training loop as it runs: the loader's worker processes beside the step on the same cores,
  with the share of the loop's time spent waiting for a batch (target: under 10%) and what the
  loader's processes cost the step (the loop's images/s against the step's alone);
- inference images/s (batch 8) for Source (``regress``) and CHARM3R, and their latency at batch 1
  and batch 8, the two models alternating in time so that machine noise hits both alike, with the
  latency CHARM3R adds (target: within 5%);
- the same training and inference figures with the backbone's SES version (DEVIANT), with its cost;
- CHARM3R's latency at batch 1 and 8 in PyTorch and in onnxruntime (``charm3r export``'s graph).
Renders 16 frames to a temporary folder when --data does not exist.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("KINETO_LOG_LEVEL", "5")  # torch.profiler's own start/stop chatter off
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
STAGES = ("step.forward", "step.backward", "step.optimizer")


def sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize()


class Bench:
    """The config, its data and device, and the training step of one model variant."""

    def __init__(self, args):
        from charm3r.train import load_config, resolve_device
        from charm3r.train.data import TrainSet, training_frames
        from charm3r.train.loop import autocast_dtype

        self.dev = resolve_device(args.device)
        data = Path(args.data)
        self.tmp = None
        if not (data / "dataset.json").is_file():
            from charm3r.synth import GenerateConfig, generate

            self.tmp = tempfile.TemporaryDirectory()
            data = Path(self.tmp.name)
            print(f"rendering 16 frames into {data} (no dataset at {args.data})", file=sys.stderr)
            generate(data, GenerateConfig(train_scenes=16, val_scenes=1, val_heights=(0,)), progress=False)
        overrides = [f"data.root={data}"] + ([f"train.workers={args.workers}"] if args.workers is not None else [])
        self.cfg = cfg = load_config(args.config, overrides)
        self.bs, self.steps = cfg.optim.batch_size, args.steps
        self.ds = TrainSet(training_frames(cfg.data.root, cfg.data.train_heights), input_wh=cfg.data.input_wh,
                           augment=cfg.augment, targets=cfg.targets, seed=0)
        self.amp_dtype = autocast_dtype(self.dev) if cfg.train.amp and not args.no_amp else None
        self.batches = [b for _, b in zip(range(4), self.loader(0, 0))]

    def loader(self, epoch: int, workers: int):
        from charm3r.train.data import EpochSampler

        return torch.utils.data.DataLoader(self.ds, batch_size=self.bs, num_workers=workers,
                                           pin_memory=self.dev.type == "cuda",
                                           sampler=EpochSampler(len(self.ds), batch_size=self.bs, seed=0, epoch=epoch))

    def model(self, mode: str, backbone: str):
        """A fresh training model of ``mode`` on ``backbone`` and a function running one step of it."""
        from charm3r.model import Detector
        from charm3r.train.loop import build_optimizer, run_step
        from charm3r.train.objective import ConstantWeights

        torch.manual_seed(0)
        cfg = dataclasses.replace(self.cfg, model=dataclasses.replace(self.cfg.model, depth_mode=mode, backbone=backbone))
        model = Detector(config=cfg.model).to(self.dev).train()
        opt = build_optimizer(model, cfg)
        scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)

        def step(b):  # the training loop's own step; every task weighted 1, as once HTL's window has passed
            run_step(model, model, {k: v.to(self.dev) for k, v in b.items()}, opt, scaler, ConstantWeights(), cfg,
                     lr=cfg.optim.lr, amp_dtype=self.amp_dtype)

        for b in self.batches[:2]:
            step(b)  # warm-up
        sync(self.dev)
        return model, step

    def step_rate(self, step) -> float:
        t = time.perf_counter()
        for i in range(self.steps):
            step(self.batches[i % len(self.batches)])
        sync(self.dev)
        return self.steps * self.bs / (time.perf_counter() - t)


def loader_rate(bench: Bench) -> float:
    n, need, t = 0, bench.steps * bench.bs, time.perf_counter()
    for epoch in range(100):
        for b in bench.loader(epoch, bench.cfg.train.workers):
            n += b["image"].shape[0]
            if n >= need:
                return n / (time.perf_counter() - t)
    return n / (time.perf_counter() - t)


def stage_times(bench: Bench, step) -> dict:
    """Wall time per step of each stage of ``run_step`` (ms), from torch.profiler's named ranges."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(bench.steps):
            step(bench.batches[i % len(bench.batches)])
        sync(bench.dev)
    totals = {e.key: e.cpu_time_total for e in prof.key_averages() if e.key in STAGES}
    return {k: totals.get(k, 0.0) / 1e3 / bench.steps for k in STAGES}


def loop_wait(bench: Bench, step) -> tuple[float, float]:
    """The training loop with the loader's workers: (share of its time waiting for a batch, images/s).

    The workers start before the clock (the training loop starts them once per run)."""
    it = iter(bench.loader(1, bench.cfg.train.workers))
    step(next(it))
    wait, n, t0 = 0.0, 0, time.perf_counter()
    for _ in range(bench.steps):
        t = time.perf_counter()
        try:
            b = next(it)
        except StopIteration:
            it = iter(bench.loader(2, bench.cfg.train.workers))
            b = next(it)
        wait += time.perf_counter() - t
        step(b)
        n += b["image"].shape[0]
    sync(bench.dev)
    total = time.perf_counter() - t0
    return wait / total, n / total


def latencies(bench: Bench, repeat: int) -> dict:
    """Median latency (s) of Source and CHARM3R (same weights) at batch 1 and 8, alternating."""
    from charm3r.model import Detector

    dev, cfg = bench.dev, bench.cfg
    reg = Detector(config=dataclasses.replace(cfg.model, depth_mode="regress")).to(dev).eval()
    ch = Detector(config=dataclasses.replace(cfg.model, depth_mode="charm3r")).to(dev).eval()
    ch.load_state_dict(reg.state_dict())
    b = bench.batches[0]
    out = {}
    for n in (1, 8):
        idx = [i % b["image"].shape[0] for i in range(n)]
        x, K, H = (b[k][idx].to(dev) for k in ("image", "K", "cam_height"))
        out[n] = interleaved({"regress": reg, "charm3r": ch}, (x, K, H), repeat if n == 1 else max(5, repeat // 4),
                             dev)
    return out


def interleaved(models: dict, inputs, repeat: int, dev, **detect_kw) -> dict:
    """Median ``detect`` latency (s) of each model on ``inputs``, the models alternating in time."""
    acc = {name: [] for name in models}
    with torch.inference_mode():
        for m in models.values():
            for _ in range(3):
                m.detect(*inputs, **detect_kw)
        for _ in range(repeat):
            for name, m in models.items():
                sync(dev)
                t = time.perf_counter()
                m.detect(*inputs, **detect_kw)
                sync(dev)
                acc[name].append(time.perf_counter() - t)
    return {name: statistics.median(v) for name, v in acc.items()}


def main() -> int:
    from charm3r.model.backbone import SES_SUFFIX

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/demo")
    p.add_argument("--config", default=str(REPO / "configs" / "cpu.yaml"))
    p.add_argument("--device", default="auto")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--workers", type=int, default=None, help="loader processes (default: the config's train.workers)")
    p.add_argument("--no-ses", action="store_true", help="skip the SES (DEVIANT) backbone")
    p.add_argument("--no-amp", action="store_true", help="train steps in float32 (train.amp off)")
    p.add_argument("--no-onnx", action="store_true", help="skip the onnxruntime latency (needs charm3r[onnx])")
    p.add_argument("--repeat", type=int, default=60, help="batch-1 latency samples per model")
    args = p.parse_args()

    bench = Bench(args)
    cfg, dev, bs = bench.cfg, bench.dev, bench.bs
    wh = cfg.data.input_wh
    print(f"device {dev} ({torch.cuda.get_device_name(dev) if dev.type == 'cuda' else f'{torch.get_num_threads()} threads'}), "
          f"config {Path(args.config).name}: input {wh[0]}x{wh[1]}, backbone {cfg.model.backbone}, batch {bs}, "
          f"loader workers {cfg.train.workers}, depth mode {cfg.model.depth_mode}")
    print(f"training steps in {'float32' if bench.amp_dtype is None else str(bench.amp_dtype).split('.')[-1] + ' (backbone, neck)'}")
    load_ips = loader_rate(bench)
    print(f"data loader alone ({cfg.train.workers} workers):   {load_ips:7.1f} images/s")

    _, step = bench.model(cfg.model.depth_mode, cfg.model.backbone)
    stages = stage_times(bench, step)
    step_ms = sum(stages.values())
    for k, ms in stages.items():
        print(f"  {k:16s} {ms:8.1f} ms a step  {1e3 * bs / ms if ms else float('inf'):7.1f} images/s")
    step_ips = bench.step_rate(step)
    share, loop_ips = loop_wait(bench, step)
    print(f"training step alone:              {step_ips:7.1f} images/s ({step_ms:.0f} ms a step profiled)")
    print(f"training loop with the loader:    {loop_ips:7.1f} images/s; waiting for data {100 * share:.1f}% "
          f"of its time (target < 10%); the loader's processes cost the step {100 * (1 - loop_ips / step_ips):+.1f}%")

    results = {}
    ses = cfg.model.backbone if cfg.model.backbone.endswith(SES_SUFFIX) else cfg.model.backbone + SES_SUFFIX
    variants = {"regress": ("regress", cfg.model.backbone), "charm3r": ("charm3r", cfg.model.backbone),
                "DEVIANT": ("regress", ses), "DEVIANT+CHARM3R": ("charm3r", ses)}
    for name, (mode, backbone) in variants.items():
        if name.startswith("DEVIANT") and args.no_ses:
            continue
        model, step = bench.model(mode, backbone)
        results[name] = {"step_ips": bench.step_rate(step)}
        model.eval()
        b = bench.batches[0]
        idx = [i % b["image"].shape[0] for i in range(8)]
        x8, K8, H8 = (b[k][idx].to(dev) for k in ("image", "K", "cam_height"))
        with torch.inference_mode():
            for _ in range(3):
                model.detect(x8, K8, H8)
            sync(dev)
            t = time.perf_counter()
            for _ in range(max(5, args.repeat // 6)):
                model.detect(x8, K8, H8)
            sync(dev)
        results[name]["infer_ips"] = 8 * max(5, args.repeat // 6) / (time.perf_counter() - t)
    for mode, r in results.items():
        print(f"train step [{mode:15s}]:         {r['step_ips']:7.1f} images/s")
    for mode, r in results.items():
        print(f"inference [{mode:15s}] batch 8:  {r['infer_ips']:7.1f} images/s")
    if "DEVIANT" in results:
        for key, what in (("step_ips", "training"), ("infer_ips", "inference")):
            print(f"SES backbone ({ses}) {what} cost: "
                  f"{results['regress'][key] / results['DEVIANT'][key]:.2f}x the plain {cfg.model.backbone}")
    for n, lat in latencies(bench, args.repeat).items():
        mr, mc = lat["regress"], lat["charm3r"]
        print(f"latency batch {n}: Source {mr * 1e3:.2f} ms, CHARM3R {mc * 1e3:.2f} ms, "
              f"overhead {100 * (mc - mr) / mr:+.1f}% (target within 5%)")
    if not args.no_onnx:
        onnx_latency(bench, args.repeat)
    if bench.tmp is not None:
        bench.tmp.cleanup()
    return 0


def onnx_latency(bench: Bench, repeat: int) -> None:
    """CHARM3R's latency in PyTorch and in onnxruntime (``charm3r export``'s graph), interleaved."""
    from charm3r.engine.onnx import OnnxDetector, write_onnx
    from charm3r.model import Detector

    cfg = bench.cfg
    model = Detector(config=dataclasses.replace(cfg.model, depth_mode="charm3r")).eval()
    with tempfile.TemporaryDirectory() as tmp:
        graph = OnnxDetector(write_onnx(model, Path(tmp) / "m.onnx", input_wh=cfg.data.input_wh, topk=cfg.test.topk),
                             threads=torch.get_num_threads())
        b = bench.batches[0]
        for n in (1, 8):
            idx = [i % b["image"].shape[0] for i in range(n)]
            x, K, H = (b[k][idx] for k in ("image", "K", "cam_height"))
            lat = interleaved({"pytorch": model, "onnxruntime": graph}, (x, K, H),
                              repeat if n == 1 else max(5, repeat // 4), torch.device("cpu"), topk=cfg.test.topk)
            pt, ort = lat["pytorch"], lat["onnxruntime"]
            print(f"CHARM3R latency batch {n}, CPU: PyTorch {pt * 1e3:.2f} ms, onnxruntime {ort * 1e3:.2f} ms "
                  f"({pt / ort:.2f}x)")


if __name__ == "__main__":
    sys.exit(main())
