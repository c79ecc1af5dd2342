"""The ``charm3r`` command line. Each sub-command turns arguments into objects and calls the library."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import Charm3rError


def _cmd_generate(args) -> int:
    from .synth import GenerateConfig, generate, parse_heights, parse_shard
    from .synth.generate import estimate_frames

    cfg = GenerateConfig(preset=args.preset, train_scenes=args.train_scenes, val_scenes=args.val_scenes,
                         train_heights=tuple(parse_heights(args.train_heights)),
                         val_heights=tuple(parse_heights(args.val_heights)), seed=args.seed,
                         pitch_jitter_deg=args.pitch_jitter, shadows=not args.no_shadows)
    shard = parse_shard(args.shard)
    print(f"rendering {estimate_frames(cfg)} frames ({cfg.train_scenes} train + {cfg.val_scenes} val "
          f"scenes, preset {cfg.preset}) into {args.out}", file=sys.stderr)
    manifest = generate(args.out, cfg, workers=args.workers, shard=shard, progress=not args.quiet)
    if manifest is None:
        print(f"shard {args.shard} done; run the other shards to complete {args.out}", file=sys.stderr)
    else:
        print(f"done: {Path(args.out) / 'dataset.json'}", file=sys.stderr)
    return 0


def _cmd_show(args) -> int:
    from .data import MultiHeightDataset
    from .viz import draw_scene

    ds = MultiHeightDataset(args.data, split=args.split, dh_inches=args.height)
    if not 0 <= args.index < len(ds):
        raise Charm3rError(f"--index {args.index} out of range: the split has {len(ds)} frames")
    s = ds[args.index]
    draw_scene(s.image, s.camera, {"GT": s.objects}, args.out,
               title=f"{s.frame_id} {args.split} dh={args.height} in (H={s.cam_height_m:.3f} m)")
    print(args.out)
    return 0


def _cmd_evaluate(args) -> int:
    from ._io import atomic_write_json
    from .eval import evaluate, format_table
    from .eval.io import load_label_dirs

    ids, gt, pred, missing = load_label_dirs(args.gt, args.pred, split_file=args.split)
    doc = evaluate(gt, pred, metric=args.metric, iou=args.iou)
    doc["frames"] = len(ids)
    doc["frames_without_predictions"] = missing
    print(format_table(doc))
    print(f"{len(ids)} frames; {missing} without a prediction file (counted as no detections)")
    if args.json:
        atomic_write_json(args.json, doc)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="charm3r", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="render the multi-height dataset")
    g.add_argument("--out", required=True, help="dataset root to write (resumable)")
    g.add_argument("--preset", default="cpu", help="cpu (448x192, default) or carla (512x512)")
    g.add_argument("--train-scenes", type=int, default=20)
    g.add_argument("--val-scenes", type=int, default=10)
    g.add_argument("--train-heights", default="0", help="'all' or inches, e.g. -27,0,30 (default 0)")
    g.add_argument("--val-heights", default="all", help="'all' (default: the paper's 11) or inches")
    g.add_argument("--heights", default=None, help="set both --train-heights and --val-heights")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=1, help="processes")
    g.add_argument("--shard", default="0/1", help="i/n: render only every n-th scene, from the i-th")
    g.add_argument("--pitch-jitter", type=float, default=0.0, metavar="DEG",
                   help="per-scene camera pitch drawn in +-DEG (default 0, the paper's setting)")
    g.add_argument("--no-shadows", action="store_true")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate)

    s = sub.add_parser("show", help="draw GT 3D boxes and a bird's-eye view of one frame")
    s.add_argument("data")
    s.add_argument("--height", type=int, default=0, help="height change in inches")
    s.add_argument("--index", type=int, default=0)
    s.add_argument("--split", default="val", choices=["train", "val"])
    s.add_argument("--out", required=True)
    s.set_defaults(func=_cmd_show)

    e = sub.add_parser("evaluate", help="KITTI AP (devkit rules) and MDE of a prediction folder")
    e.add_argument("--gt", required=True, help="ground-truth label folder")
    e.add_argument("--pred", required=True, help="prediction folder (16-field KITTI lines)")
    e.add_argument("--split", default=None, help="file of frame ids (default: every GT file)")
    e.add_argument("--metric", default="ap40", choices=["ap40", "ap11"])
    e.add_argument("--iou", default="strict", choices=["strict", "loose"])
    e.add_argument("--json", default=None, help="also write the numbers here")
    e.set_defaults(func=_cmd_evaluate)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "heights", None):
        args.train_heights = args.val_heights = args.heights
    try:
        return args.func(args)
    except Charm3rError as exc:
        print(f"charm3r {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
