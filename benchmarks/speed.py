"""Training and inference speed of the cpu-preset detector (configs/cpu.yaml), and the cost of CHARM3R.

    .venv/bin/python benchmarks/speed.py [--data data/demo] [--device cpu|cuda] [--steps 20] [--no-amp] [--no-ses]

Prints: the data loader's images/s (augmentation + targets, ``train.workers`` processes, no model),
the training step's images/s (``charm3r.train.loop.run_step``, the loop's own step: forward, loss,
non-finite checks, backward, Adam, on pre-loaded batches), both together, and
inference images/s (batch 8) and latency (batch 1) for Source (``regress``) and CHARM3R, with the
latency CHARM3R adds, and the same training and inference figures with the backbone's SES version
(DEVIANT), with its cost relative to the plain backbone. Renders 16 frames to a temporary folder when --data does not exist.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def timed(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize()


def main() -> int:
    from charm3r.model import Detector
    from charm3r.model.backbone import SES_SUFFIX
    from charm3r.train import load_config, resolve_device
    from charm3r.train.data import EpochSampler, TrainSet, training_frames
    from charm3r.train.loop import autocast_dtype, build_optimizer, run_step
    from charm3r.train.objective import ConstantWeights

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/demo")
    p.add_argument("--config", default=str(REPO / "configs" / "cpu.yaml"))
    p.add_argument("--device", default="auto")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--no-ses", action="store_true", help="skip the SES (DEVIANT) backbone")
    p.add_argument("--no-amp", action="store_true", help="train steps in float32 (train.amp off)")
    p.add_argument("--repeat", type=int, default=60, help="latency samples per model")
    args = p.parse_args()

    dev = resolve_device(args.device)
    data = Path(args.data)
    tmp = None
    if not (data / "dataset.json").is_file():
        from charm3r.synth import GenerateConfig, generate

        tmp = tempfile.TemporaryDirectory()
        data = Path(tmp.name)
        print(f"rendering 16 frames into {data} (no dataset at {args.data})", file=sys.stderr)
        generate(data, GenerateConfig(train_scenes=16, val_scenes=1, val_heights=(0,)), progress=False)
    cfg = load_config(args.config, [f"data.root={data}"])
    bs, wh = cfg.optim.batch_size, cfg.data.input_wh
    print(f"device {dev} ({torch.cuda.get_device_name(dev) if dev.type == 'cuda' else f'{torch.get_num_threads()} threads'}), "
          f"input {wh[0]}x{wh[1]}, backbone {cfg.model.backbone}, batch {bs}, loader workers {cfg.train.workers}")

    ds = TrainSet(training_frames(cfg.data.root, cfg.data.train_heights), input_wh=wh, augment=cfg.augment,
                  targets=cfg.targets, seed=0)

    def loader(epoch, workers):
        return torch.utils.data.DataLoader(ds, batch_size=bs, num_workers=workers,
                                           sampler=EpochSampler(len(ds), batch_size=bs, seed=0, epoch=epoch))

    # data loader alone
    n, t = 0, time.perf_counter()
    for epoch in range(3):
        for b in loader(epoch, cfg.train.workers):
            n += b["image"].shape[0]
            if n >= args.steps * bs:
                break
        if n >= args.steps * bs:
            break
    load_ips = n / (time.perf_counter() - t)
    print(f"data loader ({cfg.train.workers} workers):        {load_ips:7.1f} images/s")

    batches = [b for _, b in zip(range(4), loader(0, 0))]
    amp_dtype = autocast_dtype(dev) if cfg.train.amp and not args.no_amp else None
    print(f"training steps in {'float32' if amp_dtype is None else str(amp_dtype).split('.')[-1] + ' (backbone, neck)'}")

    def train_step(model, opt, scaler, run_cfg, b):
        # the training loop's own step; every task weighted 1, as once HTL's window has passed
        run_step(model, model, {k: v.to(dev) for k, v in b.items()}, opt, scaler, ConstantWeights(), run_cfg,
                 lr=cfg.optim.lr, amp_dtype=amp_dtype)

    results = {}
    ses = cfg.model.backbone if cfg.model.backbone.endswith(SES_SUFFIX) else cfg.model.backbone + SES_SUFFIX
    variants = {"regress": ("regress", cfg.model.backbone), "charm3r": ("charm3r", cfg.model.backbone),
                "DEVIANT": ("regress", ses), "DEVIANT+CHARM3R": ("charm3r", ses)}
    for name, (mode, backbone) in variants.items():
        if name.startswith("DEVIANT") and args.no_ses:
            continue
        torch.manual_seed(0)
        run_cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, depth_mode=mode, backbone=backbone))
        model = Detector(config=run_cfg.model).to(dev).train()
        opt = build_optimizer(model, cfg)
        scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype == torch.float16)
        for b in batches[:2]:
            train_step(model, opt, scaler, run_cfg, b)  # warm-up
        sync(dev)
        t = time.perf_counter()
        for i in range(args.steps):
            train_step(model, opt, scaler, run_cfg, batches[i % len(batches)])
        sync(dev)
        step_ips = args.steps * bs / (time.perf_counter() - t)
        model.eval()
        x8 = torch.stack([batches[0]["image"][i % bs] for i in range(8)]).to(dev)
        K8 = torch.stack([batches[0]["K"][i % bs] for i in range(8)]).to(dev)
        H8 = torch.stack([batches[0]["cam_height"][i % bs] for i in range(8)]).to(dev)

        def infer():
            model.detect(x8, K8, H8)
            sync(dev)

        with torch.inference_mode():
            for _ in range(3):
                infer()
            t8 = statistics.median(timed(infer, max(5, args.repeat // 6)))
        results[name] = {"step_ips": step_ips, "infer_ips": 8 / t8}
    # batch-1 latency of the two, alternating in time so that machine noise hits both alike
    reg = Detector(config=dataclasses.replace(cfg.model, depth_mode="regress")).to(dev).eval()
    ch = Detector(config=dataclasses.replace(cfg.model, depth_mode="charm3r")).to(dev).eval()
    ch.load_state_dict(reg.state_dict())
    x1, K1, H1 = (v[:1].to(dev) for v in (batches[0]["image"], batches[0]["K"], batches[0]["cam_height"]))
    lr, lc = [], []
    with torch.inference_mode():
        for m in (reg, ch):
            for _ in range(5):
                m.detect(x1, K1, H1)
        for _ in range(args.repeat):
            for m, acc in ((reg, lr), (ch, lc)):
                sync(dev)
                t = time.perf_counter()
                m.detect(x1, K1, H1)
                sync(dev)
                acc.append(time.perf_counter() - t)
    for mode, r in results.items():
        print(f"train step [{mode:15s}]:         {r['step_ips']:7.1f} images/s")
    for mode, r in results.items():
        print(f"inference [{mode:15s}] batch 8:  {r['infer_ips']:7.1f} images/s")
    if "DEVIANT" in results:
        for key, what in (("step_ips", "training"), ("infer_ips", "inference")):
            print(f"SES backbone ({ses}) {what} cost: "
                  f"{results['regress'][key] / results['DEVIANT'][key]:.2f}x the plain {cfg.model.backbone}")
    mr, mc = statistics.median(lr), statistics.median(lc)
    print(f"latency batch 1, median of {args.repeat}: Source {mr * 1e3:.2f} ms, CHARM3R {mc * 1e3:.2f} ms, "
          f"overhead {100 * (mc - mr) / mr:+.1f}% (target < 5%)")
    step = results["charm3r"]["step_ips"]
    print(f"training is bound by the {'data loader' if load_ips < step else 'training step'} "
          f"(loader {load_ips:.1f} vs step {step:.1f} images/s)")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
