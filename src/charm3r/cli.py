"""The ``charm3r`` command line. Each sub-command turns arguments into objects and calls the library."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from pathlib import Path

from .errors import Charm3rError


def _cmd_generate(args) -> int:
    from .synth import GenerateConfig, generate, parse_heights, parse_shard
    from .synth.generate import estimate_frames, parse_range

    cfg = GenerateConfig(preset=args.preset, train_scenes=args.train_scenes, val_scenes=args.val_scenes,
                         train_heights=tuple(parse_heights(args.train_heights)),
                         val_heights=tuple(parse_heights(args.val_heights)), seed=args.seed,
                         pitch_jitter_deg=args.pitch_jitter, shadows=not args.no_shadows,
                         train_frames_per_scene=args.frames_per_scene,
                         val_frames_per_scene=args.val_frames_per_scene or args.frames_per_scene,
                         frame_step_m=args.frame_step, terrain_m=args.terrain,
                         **({} if args.terrain_wavelength is None else
                            {"terrain_wavelength_m": parse_range(args.terrain_wavelength, "--terrain-wavelength")}))
    shard = parse_shard(args.shard)
    print(f"rendering {estimate_frames(cfg)} frames ({cfg.train_scenes} train scenes x "
          f"{cfg.train_frames_per_scene} frames + {cfg.val_scenes} val scenes x {cfg.val_frames_per_scene}, "
          f"preset {cfg.preset}) into {args.out}", file=sys.stderr)
    manifest = generate(args.out, cfg, workers=args.workers, shard=shard, progress=not args.quiet)
    if manifest is None:
        print(f"shard {args.shard} done; run the other shards to complete {args.out}", file=sys.stderr)
    else:
        print(f"done: {Path(args.out) / 'dataset.json'}", file=sys.stderr)
    return 0


def _cmd_show(args) -> int:
    from .data import MultiHeightDataset
    from .data.kitti import shift_objects
    from .viz import draw_scene

    ds = MultiHeightDataset(args.data, split=args.split, dh_inches=args.height)
    if not 0 <= args.index < len(ds):
        raise Charm3rError(f"--index {args.index} out of range: the split has {len(ds)} frames")
    s = ds[args.index]
    draw_scene(s.image, s.camera, {"GT": shift_objects(s.objects, s.calib.offset_m)}, args.out,
               title=f"{s.frame_id} {args.split} dh={args.height} in (H={s.cam_height_m:.3f} m)")
    print(args.out)
    return 0


def _cmd_evaluate(args) -> int:
    from ._io import atomic_write_json
    from .eval import evaluate, format_table
    from .eval.io import load_label_boxes

    ids, gt, pred, missing = load_label_boxes(args.gt, args.pred, split_file=args.split)
    doc = evaluate(gt, pred, metric=args.metric, iou=args.iou)
    doc["frames"] = len(ids)
    doc["frames_without_predictions"] = missing
    print(format_table(doc))
    print(f"{len(ids)} frames; {missing} without a prediction file (counted as no detections)")
    if args.json:
        atomic_write_json(args.json, doc)
    return 0


def _cmd_train(args) -> int:
    from .train import load_config, train

    cfg = load_config(args.config, args.set)
    out = Path(args.out) if args.out else Path("runs") / Path(args.config).stem
    final = train(cfg, out, resume=args.resume, device=args.device, progress=not args.quiet,
                  max_epochs=args.max_epochs)
    done = final.is_file()
    print(f"{'done' if done else 'stopped (resumable)'}: {final if done else out / 'last.pt'}", file=sys.stderr)
    return 0


def _cmd_test(args) -> int:
    from .data import MultiHeightDataset
    from .engine import run_test
    from .eval import format_table
    from .model.ground import FUSED_DEPTH_MODES
    from .train import model_from_checkpoint, resolve_device

    out = Path(args.out) if args.out else Path(args.checkpoint).parent / "test" / f"height{args.height}"
    dev = resolve_device(args.device)
    model, cfg = model_from_checkpoint(args.checkpoint, device=dev)
    ds = MultiHeightDataset(args.data, split=args.split, dh_inches=args.height, base_height_m=cfg.data.base_height_m)
    doc = run_test(model, ds, out, input_wh=cfg.data.input_wh, device=dev, batch_size=cfg.test.batch_size,
                   topk=cfg.test.topk, score_threshold=cfg.test.score_threshold,
                   branches=cfg.model.depth_mode in FUSED_DEPTH_MODES, metric=args.metric, iou=args.iou,
                   progress=not args.quiet, extra={"dh_inches": args.height, "split": args.split},
                   ground_pitch={"model": None, "on": True, "off": False}[args.ground_pitch])
    print(format_table(doc))
    print(f"{doc['frames']} frames of {args.split} at dh={args.height:+d} in (camera {doc['cam_height_m']:.3f} m); "
          f"predictions in {out / 'data'}, numbers in {out / 'metrics.json'}")
    return 0


def _cmd_predict(args) -> int:
    from tqdm import tqdm

    from .data import ImageFolder, write_label_folder
    from .engine import focal_warnings, predict_samples, training_focal_px, training_label_sizes
    from .engine.height import SIZED_PRIORS
    from .train import load_checkpoint, model_from_checkpoint, resolve_device

    auto = args.camera_height == "auto"
    given = None if auto or args.camera_height is None else _positive_float("--camera-height", args.camera_height)
    fallback = _positive_float("--fallback-height", args.fallback_height) if args.fallback_height else None
    if args.height_calibration and not auto:
        raise Charm3rError("--height-calibration maps an estimated height back: it needs --camera-height auto")
    calibration = None
    if args.height_calibration:  # read before any work: a bad file is said at once
        from .engine.height import HeightCalibration

        calibration = HeightCalibration.load(args.height_calibration, expect={
            "prior": args.height_prior, "min_score": args.height_min_score})
    samples = ImageFolder(args.images, args.calib, given if not auto else fallback, require_height=not auto)
    if args.onnx:
        from .engine.onnx import OnnxDetector

        dev = "cpu"
        model = OnnxDetector(args.checkpoint)
        input_wh, topk, focal = model.input_wh, model.topk, model.meta.get("input_focal_px")
        sizes = model.meta.get("label_sizes_hwl")
    else:
        dev = resolve_device(args.device)
        ckpt = load_checkpoint(args.checkpoint)
        model, cfg = model_from_checkpoint(args.checkpoint, device=dev, loaded=ckpt)
        input_wh, topk, focal = cfg.data.input_wh, cfg.test.topk, training_focal_px(ckpt, cfg)
        sizes = training_label_sizes(ckpt, cfg) if auto and args.height_prior in SIZED_PRIORS else None
    for line in focal_warnings(samples, input_wh, focal):
        print(line, file=sys.stderr)
    out = Path(args.out)
    if auto:
        samples = _estimated_heights(args, model, samples, input_wh, topk, dev, out, sizes, calibration)
    n_obj = 0
    it = predict_samples(model, tqdm(samples, desc="predict", disable=args.quiet), input_wh=input_wh,
                         device=dev, topk=topk, score_threshold=args.score_threshold)
    for s, objects in it:
        write_label_folder(out / "data", [(s.frame_id, objects)])
        n_obj += len(objects)
        if args.draw:
            from .viz import draw_scene

            shown = [o for o in objects if o.score >= args.draw_threshold]
            draw_scene(s.image, s.camera, {"prediction": shown}, out / "draw" / f"{s.frame_id}.png",
                       title=f"{s.frame_id}  camera {s.cam_height_m:.3f} m  ({len(shown)} with score >= "
                             f"{args.draw_threshold})")
    print(f"{len(samples)} images, {n_obj} detections: {out / 'data'}" + (f", pictures in {out / 'draw'}"
                                                                         if args.draw else ""))
    return 0


def _positive_float(flag: str, text) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise Charm3rError(f"{flag} must be a number of metres or 'auto', got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise Charm3rError(f"{flag} must be > 0 m and finite, got {text}")
    return value


def _int_list(text: str, flag: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise Charm3rError(f"{flag} must be comma-separated integers, got {text!r}") from None


def _estimated_heights(args, model, samples, input_wh, topk: int, dev, out: Path, sizes_hwl: dict | None,
                       calibration=None):
    """``predict --camera-height auto``: the heights from a first pass (mapped back through the
    ``HeightCalibration`` when given), reported and saved as ``OUT/camera_height.json``; the
    samples with them."""
    import dataclasses
    import math

    from ._io import atomic_write_json
    from .engine.height import SIZED_PRIORS, estimate_camera_heights, with_heights

    fallback = samples[0].cam_height_m if len(samples) else 0.0  # the given fallback, else the calib's
    if sizes_hwl is None and args.height_prior in SIZED_PRIORS:
        print(f"warning: {args.checkpoint} carries no mean sizes of its training labels and its training data is "
              "not here; the class sizes are the detector's anchor sizes, which may not be the data's",
              file=sys.stderr)
    ests = estimate_camera_heights(model, samples, pooled=args.height_from == "folder", prior=args.height_prior,
                                   min_score=args.height_min_score, fallback_m=fallback, fit_horizon=args.fit_horizon,
                                   sizes_hwl=sizes_hwl, input_wh=input_wh, device=dev, topk=topk)
    if calibration is not None:
        ests = calibration.apply(ests)
    rows = [{"frame": s.frame_id, **dataclasses.asdict(e),
             "pitch_deg": math.degrees(e.pitch_rad(s.camera.K[1, 1], s.camera.K[1, 2]))} for s, e in zip(samples, ests)]
    atomic_write_json(out / "camera_height.json", {"from": args.height_from, "prior": args.height_prior,
                                                     "fit_horizon": args.fit_horizon, "sizes_hwl": sizes_hwl,
                                                     "calibration": calibration and calibration.to_dict(),
                                                     "frames": rows})
    for row in rows[:1] if args.height_from == "folder" else rows:
        where = f"{len(rows)} images" if args.height_from == "folder" else row["frame"]
        if row["fallback"]:
            print(f"camera height of {where}: {row['reason']}; using {row['height_m']:.3f} m", file=sys.stderr)
        else:
            print(f"camera height of {where}: {row['height_m']:.3f} +- {row['height_se_m']:.3f} m from "
                  f"{row['n_used']} of {row['n_objects']} detections" + (
                      f" (horizon row {row['horizon_v']:.1f}, pitch {row['pitch_deg']:+.2f} deg)" if args.fit_horizon
                      else " (level camera)"), file=sys.stderr)
    return with_heights(samples, [e.height_m for e in ests])


def _print_rows(rows: list[dict]) -> None:
    """A list of same-keyed rows as ``a | b | c`` lines under a header line."""
    for line in ([list(rows[0])] if rows else []) + [list(r.values()) for r in rows]:
        print(" | ".join(line))


def _cmd_curve(args) -> int:
    from .study.recipe import learning_curve

    out = Path(args.out) if args.out else Path(args.run) / "curve.csv"
    plot = Path(args.plot) if args.plot else out.with_suffix(".png")
    rows = learning_curve(args.run, args.data, out, dh_inches=args.height, device=args.device,
                          progress=not args.quiet, plot=plot)
    _print_rows(rows)
    print(f"{len(rows)} points: {out}, {plot}", file=sys.stderr)
    return 0


def _cmd_compare(args) -> int:
    from .study.recipe import compare_models, parse_named

    rows = compare_models(parse_named(args.models), args.data, args.out, args.work, dh_inches=args.height,
                          device=args.device, progress=not args.quiet, keep_rows=args.keep_rows)
    _print_rows(rows)
    print(f"{args.out}", file=sys.stderr)
    return 0


def _cmd_ship(args) -> int:
    from .study.shipped import ship_model

    pt, card = ship_model(args.checkpoint, args.out, data_root=args.data, command=args.command,
                          title=args.title or Path(args.out).stem, work=args.work, device=args.device,
                          progress=not args.quiet)
    print(card.read_text())
    print(f"{pt} ({pt.stat().st_size / 1e6:.1f} MB), {card}", file=sys.stderr)
    return 0


def _cmd_heights(args) -> int:
    from .study.recipe import parse_named
    from .study.shipped import height_table

    heights = "all" if args.heights == "all" else _int_list(args.heights, "--heights")
    height_table(parse_named(args.models), args.data, args.out, heights=heights, device=args.device,
                 progress=not args.quiet)
    out = Path(args.out)
    print((out / "by_height.md").read_text())
    print(f"results: {out / 'results.csv'}; MDE plot: {out / 'mde.png'}")
    return 0


def _cmd_calibrate_height(args) -> int:
    from tqdm import tqdm

    from ._io import atomic_write_json
    from .data import MultiHeightDataset
    from .engine import training_label_sizes
    from .engine.height import SIZED_PRIORS, calibrate_height_estimator
    from .train import load_checkpoint, model_from_checkpoint, resolve_device

    heights = _int_list(args.heights, "--heights")
    if len(heights) < 2:
        raise Charm3rError(f"--heights needs at least two height changes to calibrate with, got {args.heights!r}")
    if args.every < 1 or args.frames < 1:
        raise Charm3rError(f"--every and --frames must be >= 1, got {args.every} and {args.frames}")
    dev = resolve_device(args.device)
    ckpt = load_checkpoint(args.checkpoint)
    model, cfg = model_from_checkpoint(args.checkpoint, device=dev, loaded=ckpt)
    sizes = training_label_sizes(ckpt, cfg) if args.height_prior in SIZED_PRIORS else None
    folders = []
    for dh in heights:
        ds = MultiHeightDataset(args.data, split=args.split, dh_inches=dh)
        folders.append([ds[i] for i in range(0, min(len(ds), args.every * args.frames), args.every)])
    cal = calibrate_height_estimator(model, tqdm(folders, desc="calibrate", disable=args.quiet),
                                     prior=args.height_prior, min_score=args.height_min_score, sizes_hwl=sizes,
                                     input_wh=cfg.data.input_wh, device=dev, topk=cfg.test.topk)
    atomic_write_json(Path(args.out), {**cal.to_dict(), "checkpoint": str(args.checkpoint), "data": str(args.data),
                                       "split": args.split, "dh_inches": heights, "frames": [len(f) for f in folders],
                                       "every": args.every, "prior": args.height_prior,
                                       "min_score": args.height_min_score})
    for e, t in zip(cal.estimated_m, cal.true_m):
        print(f"camera at {t:.4f} m: estimated {e:.4f} m ({100 * (e - t):+.2f} cm)")
    print(f"calibration: {args.out} (charm3r predict ... --camera-height auto --height-calibration {args.out})")
    return 0


def _cmd_export(args) -> int:
    from .engine.onnx import export_onnx

    out = export_onnx(args.checkpoint, args.out, topk=args.topk)
    print(f"{out} ({out.stat().st_size / 1e6:.1f} MB): inputs image (B, 3, H, W), K (B, 3, 3), cam_height (B,)",
          file=sys.stderr)
    return 0


def _cmd_sweep(args) -> int:
    from .study.sweep import run_sweep

    only = [m.strip() for m in args.only.split(",") if m.strip()] if args.only else None
    seeds = _int_list(args.seeds, "--seeds") if args.seeds else None
    out = run_sweep(args.study, args.out, models_dir=args.models, device=args.device, progress=not args.quiet,
                    only=only, seeds=seeds)
    print((out / "table.md").read_text())
    print(f"results: {out / 'results.csv'}; plots: {out / 'mde.png'}, {out / 'ap3d_70.png'}, {out / 'ap3d_50.png'}")
    return 0


def _add_generate(sub) -> None:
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
    g.add_argument("--terrain", type=float, default=0.0, metavar="M",
                   help="rolling ground: per-scene elevation amplitude drawn in [0, M] m, wavelength 120 to 240 m "
                        "(default 0: flat, the study's streets)")
    g.add_argument("--terrain-wavelength", default=None, metavar="LOW,HIGH",
                   help="with --terrain: the wavelength range in metres (default 120,240)")
    g.add_argument("--frames-per-scene", type=int, default=1, metavar="N",
                   help="camera poses per scene, --frame-step apart along the ego lane, each rendered at "
                        "every height (default 1; the paper's data has 10)")
    g.add_argument("--val-frames-per-scene", type=int, default=None, metavar="N",
                   help="the same for the val split (default: --frames-per-scene)")
    g.add_argument("--frame-step", type=float, default=3.0, metavar="M",
                   help="metres between a scene's frames (default 3)")
    g.add_argument("--no-shadows", action="store_true")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate)


def _add_show(sub) -> None:
    s = sub.add_parser("show", help="draw GT 3D boxes and a bird's-eye view of one frame")
    s.add_argument("data")
    s.add_argument("--height", type=int, default=0, help="height change in inches")
    s.add_argument("--index", type=int, default=0)
    s.add_argument("--split", default="val", choices=["train", "val"])
    s.add_argument("--out", required=True)
    s.set_defaults(func=_cmd_show)


def _add_evaluate(sub) -> None:
    e = sub.add_parser("evaluate", help="KITTI AP (devkit rules) and MDE of a prediction folder")
    e.add_argument("--gt", required=True, help="ground-truth label folder")
    e.add_argument("--pred", required=True, help="prediction folder (16-field KITTI lines)")
    e.add_argument("--split", default=None, help="file of frame ids (default: every GT file)")
    e.add_argument("--metric", default="ap40", choices=["ap40", "ap11"])
    e.add_argument("--iou", default="strict", choices=["strict", "loose"])
    e.add_argument("--json", default=None, help="also write the numbers here")
    e.set_defaults(func=_cmd_evaluate)


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train the detector from a YAML config (torchrun for several processes)")
    t.add_argument("config", help="YAML config, e.g. configs/cpu.yaml")
    t.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (YAML syntax), e.g. --set model.depth_mode=regress")
    t.add_argument("--out", default=None, help="run folder (default runs/<config name>)")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda or cuda:N")
    t.add_argument("--max-epochs", type=int, default=None, help="stop after this many epochs (resumable)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_train)


def _add_test(sub) -> None:
    te = sub.add_parser("test", help="predict and evaluate a split at one height with a checkpoint")
    te.add_argument("checkpoint")
    te.add_argument("--data", required=True, help="multi-height dataset root")
    te.add_argument("--height", type=int, required=True, help="height change in inches, e.g. --height=-27")
    te.add_argument("--split", default="val", choices=["train", "val"])
    te.add_argument("--out", default=None, help="default: <checkpoint folder>/test/height<N>")
    te.add_argument("--device", default="auto")
    te.add_argument("--metric", default="ap40", choices=["ap40", "ap11"])
    te.add_argument("--iou", default="strict", choices=["strict", "loose"])
    te.add_argument("--ground-pitch", default="model", choices=["model", "on", "off"],
                    help="the ground depth with each camera's pitch (calib gd_to_cam) or level (Lemma 2); "
                         "default: as the model trained (model.ground_pitch)")
    te.add_argument("--quiet", action="store_true")
    te.set_defaults(func=_cmd_test)


def _add_predict(sub) -> None:
    pr = sub.add_parser("predict", help="detect in a folder of images with their calib and camera height")
    pr.add_argument("checkpoint", help="a trained model.pt, or with --onnx a file of charm3r export")
    pr.add_argument("--onnx", action="store_true", help="the model is an ONNX file, run by onnxruntime")
    pr.add_argument("--images", required=True, help="folder of .png/.jpg images, or one image")
    pr.add_argument("--calib", required=True, help="one KITTI calib for all images, or a folder of <stem>.txt")
    pr.add_argument("--camera-height", default=None, metavar="H|auto",
                    help="camera height above the ground in metres (default: from the calib's gd_to_cam), or "
                         "'auto': estimated from the detections' 2D boxes (see --height-from)")
    pr.add_argument("--height-from", choices=("folder", "image"), default="folder",
                    help="with --camera-height auto: one height for the whole folder (one camera) or one per "
                         "image (default folder)")
    pr.add_argument("--fit-horizon", action="store_true",
                    help="with --camera-height auto: fit the horizon row (hence the pitch) too, rather than take "
                         "the level camera's; far less sure than the height with few objects")
    pr.add_argument("--height-prior", choices=("class", "segment", "predicted", "box"), default="class",
                    help="with --camera-height auto: how an object is read: its 2D box with the class's mean size "
                         "in the training labels and the predicted heading, corrected for the box's depth (class), "
                         "the box as a vertical segment of the class's mean height (segment), the model's bottom "
                         "centre and 3D height (predicted), or the box with the predicted size (box); default class")
    pr.add_argument("--height-min-score", type=float, default=0.3,
                    help="with --camera-height auto: the detections behind the estimate (default 0.3)")
    pr.add_argument("--fallback-height", default=None, metavar="H",
                    help="with --camera-height auto: the height where too few objects are found (default: the "
                         "calib's gd_to_cam height)")
    pr.add_argument("--height-calibration", default=None, metavar="JSON",
                    help="with --camera-height auto: map the estimate back through this calibration of the "
                         "model's estimates at known heights (charm3r calibrate-height)")
    pr.add_argument("--out", required=True)
    pr.add_argument("--draw", action="store_true", help="also save pictures with boxes and a bird's-eye view")
    pr.add_argument("--score-threshold", type=float, default=0.05, help="detections written (default 0.05)")
    pr.add_argument("--draw-threshold", type=float, default=0.3, help="detections drawn (default 0.3)")
    pr.add_argument("--device", default="auto")
    pr.add_argument("--quiet", action="store_true")
    pr.set_defaults(func=_cmd_predict)


def _add_calibrate_height(sub) -> None:
    ca = sub.add_parser("calibrate-height", help="the model's folder height estimates at known heights, for "
                                                   "predict --camera-height auto --height-calibration")
    ca.add_argument("checkpoint", help="a trained model.pt")
    ca.add_argument("--data", required=True, help="multi-height dataset root whose frames are at known heights")
    ca.add_argument("--heights", required=True, help="comma-separated height changes in inches, at least two (write --heights=-27,0,30: "
                                                "a leading minus would read as an option)")
    ca.add_argument("--split", default="train", help="the split to read (default train: not the one judged)")
    ca.add_argument("--every", type=int, default=10,
                    help="take every N-th frame (default 10: one per scene of the rendered data)")
    ca.add_argument("--frames", type=int, default=150, help="frames per height (default 150)")
    ca.add_argument("--height-prior", choices=("class", "segment", "predicted", "box"), default="class",
                    help="how an object is read (as predict's; default class)")
    ca.add_argument("--height-min-score", type=float, default=0.3, help="as predict's (default 0.3)")
    ca.add_argument("--out", required=True, help="the calibration's JSON file")
    ca.add_argument("--device", default="auto")
    ca.add_argument("--quiet", action="store_true")
    ca.set_defaults(func=_cmd_calibrate_height)


def _add_export(sub) -> None:
    ex = sub.add_parser("export", help="write a trained model as an ONNX graph (image, K, camera height in)")
    ex.add_argument("checkpoint", help="a trained model.pt")
    ex.add_argument("--out", required=True, help="the .onnx file to write")
    ex.add_argument("--topk", type=int, default=None, help="peaks per image (default: the checkpoint's test.topk)")
    ex.set_defaults(func=_cmd_export)


def _add_sweep(sub) -> None:
    sw = sub.add_parser("sweep", help="the height study: train each method, test it at every height, report")
    sw.add_argument("study", help="study file, e.g. configs/studies/demo.yaml")
    sw.add_argument("--out", default=None, help="run folder (default runs/<study name>); resumable")
    sw.add_argument("--models", default=None,
                    help="where the trained models live (default OUT/models): point a second study at the "
                         "first one's models to reuse them, e.g. --models runs/cpu/models")
    sw.add_argument("--only", default=None, metavar="METHODS",
                    help="run a part of the study: these methods (comma-separated) and the models they read")
    sw.add_argument("--seeds", default=None, help="run a part of the study: these seeds (comma-separated)")
    sw.add_argument("--device", default="auto")
    sw.add_argument("--quiet", action="store_true")
    sw.set_defaults(func=_cmd_sweep)


def _add_curve(sub) -> None:
    cu = sub.add_parser("curve", help="a run's learning curve: test each kept snapshot on the val split")
    cu.add_argument("run", help="run folder trained with train.snapshot_every_steps")
    cu.add_argument("--data", required=True, help="multi-height dataset root (its val split is tested)")
    cu.add_argument("--height", type=int, default=0, help="height change in inches (default 0)")
    cu.add_argument("--out", default=None, help="CSV to write (default RUN/curve.csv)")
    cu.add_argument("--plot", default=None, help="PNG to write (default: the CSV's name with .png)")
    cu.add_argument("--device", default="auto")
    cu.add_argument("--quiet", action="store_true")
    cu.set_defaults(func=_cmd_curve)


def _add_compare(sub) -> None:
    co = sub.add_parser("compare", help="named models side by side at one height (the recipe table)")
    co.add_argument("models", nargs="+", metavar="NAME=CHECKPOINT")
    co.add_argument("--data", required=True, help="multi-height dataset root (its val split is tested)")
    co.add_argument("--height", type=int, default=0, help="height change in inches (default 0)")
    co.add_argument("--out", required=True, help="CSV to write, e.g. docs/results/recipe/dh0.csv")
    co.add_argument("--work", default="runs/compare", help="where each test's predictions are kept (reused)")
    co.add_argument("--keep-rows", action="store_true",
                    help="keep the rows already in --out of models not given here (replace the given ones)")
    co.add_argument("--device", default="auto")
    co.add_argument("--quiet", action="store_true")
    co.set_defaults(func=_cmd_compare)


def _add_ship(sub) -> None:
    sh = sub.add_parser("ship", help="a trained model in half precision with its model card (models/)")
    sh.add_argument("checkpoint", help="a trained model.pt")
    sh.add_argument("--out", required=True, help="the .pt to write, e.g. models/charm3r-recipe-s0.pt (card: .md)")
    sh.add_argument("--data", required=True, help="multi-height dataset whose val split the card reports")
    sh.add_argument("--command", required=True, help="the command that trained it, for the card")
    sh.add_argument("--title", default=None, help="the card's title (default: the file's name)")
    sh.add_argument("--work", default=None, help="where the card's tests are kept (default runs/ship/NAME)")
    sh.add_argument("--device", default="auto")
    sh.add_argument("--quiet", action="store_true")
    sh.set_defaults(func=_cmd_ship)


def _add_heights(sub) -> None:
    he = sub.add_parser("heights", help="named models at every height of a dataset: table and MDE plot")
    he.add_argument("models", nargs="+", metavar="NAME=CHECKPOINT")
    he.add_argument("--data", required=True, help="multi-height dataset root (its val split is tested)")
    he.add_argument("--heights", default="all", help="'all' (default) or comma-separated inches")
    he.add_argument("--out", required=True, help="folder for results.csv, by_height.md, mde.png (tests reused)")
    he.add_argument("--device", default="auto")
    he.add_argument("--quiet", action="store_true")
    he.set_defaults(func=_cmd_heights)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="charm3r", description="charm3r: monocular 3D detection that stays accurate when the camera height changes (CHARM3R, ICCV 2025). Each command below has its own --help.")
    sub = p.add_subparsers(dest="command", required=True)
    _add_generate(sub)
    _add_show(sub)
    _add_evaluate(sub)
    _add_train(sub)
    _add_test(sub)
    _add_predict(sub)
    _add_export(sub)
    _add_calibrate_height(sub)
    _add_sweep(sub)
    _add_curve(sub)
    _add_compare(sub)
    _add_ship(sub)
    _add_heights(sub)
    return p


def _log_to_stderr(*, quiet: bool) -> None:
    """The library logs through ``logging.getLogger("charm3r...")``; the command line shows its
    messages on stderr (warnings only with ``--quiet``). A handler is added once, to charm3r's logger
    alone, so an embedding program's logging is left as it is."""
    import logging

    logger = logging.getLogger("charm3r")
    if not any(getattr(h, "_charm3r_cli", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler._charm3r_cli = True
        logger.addHandler(handler)
    logger.setLevel(logging.WARNING if quiet else logging.INFO)


# each command's output arguments: checked before any work starts
OUTPUTS = {"generate": {"out": "folder"}, "show": {"out": "file"}, "evaluate": {"json": "file"},
           "train": {"out": "folder"}, "test": {"out": "folder"}, "predict": {"out": "folder"},
           "sweep": {"out": "folder"}, "curve": {"out": "file", "plot": "file"},
           "compare": {"out": "file", "work": "folder"}, "export": {"out": "file"},
           "ship": {"out": "file", "work": "folder"}, "heights": {"out": "folder"},
           "calibrate-height": {"out": "file"}}


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_interrupts():
    """While a command runs, SIGTERM (``kill PID``, a scheduler's stop) ends it as Ctrl-C does: a
    KeyboardInterrupt, so that a long job keeps what it has (a sweep adds the stretch's training time
    to ``timings.json``) and says how to resume. SIGINT keeps its inherited disposition: a job started
    in the background (``nohup ... &``) has it ignored, as POSIX shells intend, so ``kill -TERM`` is the
    way to stop one. The old handler comes back afterwards, for a program that calls :func:`main`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def main(argv: list[str] | None = None) -> int:
    from ._io import check_output_path
    from ._memory import keep_freed_memory

    parser = build_parser()
    args = parser.parse_args(argv)
    _log_to_stderr(quiet=getattr(args, "quiet", False))
    if getattr(args, "heights", None):
        args.train_heights = args.val_heights = args.heights
    try:
        keep_freed_memory()  # faster CPU training, the same results (charm3r._memory)
        for name, kind in OUTPUTS.get(args.command, {}).items():
            if getattr(args, name, None) is not None:
                check_output_path(getattr(args, name), kind=kind, name="--" + name)
        with _sigterm_interrupts():
            return args.func(args)
    except Charm3rError as exc:
        print(f"charm3r {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
