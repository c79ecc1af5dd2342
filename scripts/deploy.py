"""The deployment measurements of issue 16, into docs/results/deploy/.

    .venv/bin/python scripts/deploy.py heights --charm3r RUN/model.pt [--source RUN/model.pt]
        [--data data/recipe] [--out docs/results/deploy] [--heights -27,0,30] [--frames N]
        [--calibration NAME=CAL.json ...]
    .venv/bin/python scripts/deploy.py pitch --charm3r RUN/model.pt [--data data/pitch3]
        [--out docs/results/deploy] [--heights -27,0,30]
    .venv/bin/python scripts/deploy.py gt-heights [--data data/recipe] [--heights -27,0,30]
    .venv/bin/python scripts/deploy.py matched --charm3r RUN/model.pt [--data data/recipe] [--heights -27,0,30]

``heights``: for each height change of the dataset's validation split, the detections of the
CHARM3R model give the camera height per folder and per image (level horizon), in each reading
of ``charm3r.engine.height`` (the class reading with the checkpoint's training-label sizes), and
per folder with the horizon fitted too; their errors against the calib's true height; then CHARM3R's Car
AP3D@0.5 (AP40 Moderate) with the true height and with the folder's estimate, beside Source's
(which reads no height). With ``--calibration NAME=JSON`` (a file of ``charm3r calibrate-height``, made on
other frames than these; repeatable), the estimates mapped back through it too, and CHARM3R's AP with the
calibrated folder estimate. Writes ``heights.csv`` and ``heights.md``.

``pitch``: on a validation set rendered with ``generate --pitch-jitter 3``, CHARM3R with its
ground branch taking each camera's pitch (``--ground-pitch on``) against the level camera of
Lemma 2 (``off``): Car AP3D@0.5 and the MDE of the fused depth and of each branch. Writes
``pitch.csv`` and ``pitch.md``.

``gt-heights``: the estimator on the validation frames' ground truth, no model (what each
reading gives with perfect detections). Writes ``gt_heights.csv`` and ``gt_heights.md``.

``matched``: what limits the box reading, on the detections matched to GT: the predicted boxes
and sizes swapped for the GT ones one at a time. Writes ``matched.csv`` and ``matched.md``.

``heights`` and ``pitch`` are resumable: each row is kept under ``--out/rows/KEY/`` (KEY: a hash of the checkpoints and
settings) and reused.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import sys
from pathlib import Path

import numpy as np

from charm3r._io import atomic_write_json, atomic_write_text
from charm3r.data import MultiHeightDataset
from charm3r.engine import run_test, training_label_sizes
from charm3r.engine.height import PRIORS, HeightCalibration, fit_heights, ground_objects, with_heights
from charm3r.geometry import BASE_HEIGHT_M, PAPER_DH_INCHES
from charm3r.train import load_checkpoint, model_from_checkpoint

READINGS = PRIORS  # charm3r.engine.height's ways to read an object
COLUMNS = ("dh_inches", "height_m", "frames", *(f"folder_{r}_err_cm" for r in READINGS),
           *(f"image_{r}_median_abs_err_cm" for r in READINGS), "image_fallbacks",
           "folder_fit_horizon_err_cm", "folder_pitch_deg", "source_ap3d_50", "charm3r_ap3d_50_known",
           "charm3r_ap3d_50_estimated")
# 2: AP3D@0.5 (version 1 read the strict preset's 0.7 column), the box reading, score2d; 3: the class
# reading with the training labels' sizes, the segment reading, a level horizon unless fitted; 4: the
# --prior reading's estimates kept in the row
CACHE_VERSION = b"4"


def ap50(doc: dict) -> float:
    """Car AP3D@0.5, AP40 Moderate (``run_test``'s ``car_moderate``), percent."""
    return float(doc["car_moderate"]["ap3d_50"])


def one_height(dh: int, model, cfg, sizes, source, data: Path, best_prior: str, frames: int | None) -> dict:
    samples = list(MultiHeightDataset(data, split="val", dh_inches=dh))[:frames]
    H = samples[0].cam_height_m
    kw = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=0.05)
    objs = ground_objects(model, samples, sizes_hwl=sizes, **kw)
    row = {"dh_inches": dh, "height_m": round(H, 4), "frames": len(samples)}
    est = {}
    for prior in READINGS:
        folder = fit_heights(objs, samples, pooled=True, prior=prior, fallback_m=BASE_HEIGHT_M)
        image = fit_heights(objs, samples, pooled=False, prior=prior, fallback_m=BASE_HEIGHT_M)
        est[prior] = folder
        row[f"folder_{prior}_err_cm"] = round(100 * (folder[0].height_m - H), 2)
        row[f"image_{prior}_median_abs_err_cm"] = round(100 * float(np.median(
            [abs(e.height_m - s.cam_height_m) for e, s in zip(image, samples)])), 2)
        if prior == best_prior:
            row["image_fallbacks"] = sum(e.fallback for e in image)
            # the estimates themselves, for a calibration to map back without another pass of the model
            row["folder_estimate_m"] = folder[0].height_m
            row["image_estimates_m"] = [e.height_m for e in image]
            row["image_fallback"] = [e.fallback for e in image]
    fitted = fit_heights(objs, samples, pooled=True, prior=best_prior, fallback_m=BASE_HEIGHT_M, fit_horizon=True)
    row["folder_fit_horizon_err_cm"] = round(100 * (fitted[0].height_m - H), 2)
    row["folder_pitch_deg"] = round(float(np.degrees(fitted[0].pitch_rad(samples[0].camera.K[1, 1],
                                                                         samples[0].camera.K[1, 2]))), 3)
    test = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=cfg.test.score_threshold,
                progress=False)
    row["charm3r_ap3d_50_known"] = round(ap50(run_test(model, samples, **test)), 2)
    moved = with_heights(samples, [e.height_m for e in est[best_prior]])
    row["charm3r_ap3d_50_estimated"] = round(ap50(run_test(model, moved, **test)), 2)
    row["source_ap3d_50"] = round(ap50(run_test(source[0], samples, **{**test, "input_wh": source[1].data.input_wh})),
                                  2) if source else ""
    return row


def calibrated_columns(name: str) -> tuple[str, ...]:
    """The columns of one ``--calibration NAME=JSON``."""
    return f"folder_{name}_err_cm", f"image_{name}_median_abs_err_cm", f"charm3r_ap3d_50_{name}"


def one_calibrated(dh: int, row: dict, model, cfg, data: Path, frames: int | None, cal) -> dict:
    """The folder and per-image estimates of ``row`` (:func:`one_height`'s) mapped back through the
    HeightCalibration ``cal`` (a fallback keeps its default), and CHARM3R's AP3D@0.5 with the
    calibrated folder estimate."""
    samples = list(MultiHeightDataset(data, split="val", dh_inches=dh))[:frames]
    H = samples[0].cam_height_m
    folder = cal(row["folder_estimate_m"])
    image = [h if fell else cal(h) for h, fell in zip(row["image_estimates_m"], row["image_fallback"])]
    test = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=cfg.test.score_threshold,
                progress=False)
    return {"folder_err_cm": round(100 * (folder - H), 2),
            "image_median_abs_err_cm": round(100 * float(np.median(
                [abs(h - s.cam_height_m) for h, s in zip(image, samples)])), 2),
            "ap3d_50": round(ap50(run_test(model, with_heights(samples, [folder] * len(samples)), **test)), 2)}


PITCH_COLUMNS = ("dh_inches", "ground", "frames", "ap3d_50", "mde_mean", "mde_n", "mde_reg", "mde_ground")


def one_pitch_row(dh: int, model, cfg, data: Path, on: bool) -> dict:
    samples = list(MultiHeightDataset(data, split="val", dh_inches=dh))
    doc = run_test(model, samples, input_wh=cfg.data.input_wh, topk=cfg.test.topk,
                   score_threshold=cfg.test.score_threshold, branches=True, progress=False, ground_pitch=on)
    mde = {k: doc[k]["all"] for k in ("mde", "mde_reg", "mde_ground")}
    return {"dh_inches": dh, "ground": "pitch form" if on else "Lemma 2 (level)", "frames": len(samples),
            "ap3d_50": round(ap50(doc), 2), "mde_mean": round(mde["mde"]["mean"], 3), "mde_n": mde["mde"]["count"],
            "mde_reg": round(mde["mde_reg"]["mean"], 3), "mde_ground": round(mde["mde_ground"]["mean"], 3)}


def _write_table(out: Path, name: str, columns, rows, title: str) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n", extrasaction="ignore")  # rows keep more
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / f"{name}.csv", buf.getvalue())
    md = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    md += ["| " + " | ".join(str(r[c]) for c in columns) + " |" for r in rows]
    atomic_write_text(out / f"{name}.md", title + "\n\n" + "\n".join(md) + "\n")


def _cached(path: Path, make) -> dict:
    if path.is_file():
        return json.loads(path.read_text())
    row = make()
    atomic_write_json(path, row)
    return row


def gt_heights(data: Path, heights) -> list[dict]:
    """The estimator on the GT of the validation frames (no model): box bottoms with GT and with
    class mean heights, and the GT bottom centres with their vertical axes (the model's-geometry
    reading had the model been perfect); the box reading with the GT sizes and with the training
    labels' class means (the class reading); Car, Pedestrian, Cyclist of Moderate's size rules."""
    from charm3r.data.kitti import shift_objects
    from charm3r.geometry import fit_box_camera_height, fit_camera_height, footprint_half_depth, project_points
    from charm3r.model.detector import MEAN_SIZES_HWL
    from charm3r.model import CLASS_NAMES
    from charm3r.data.targets import TargetConfig
    from charm3r.train.data import label_sizes_from_labels, training_frames, training_objects

    sizes = label_sizes_from_labels(training_objects(training_frames(data, [0]), TargetConfig()))  # the class reading's
    rows = []
    for dh in heights:
        ds = MultiHeightDataset(data, split="val", dh_inches=dh)
        reads = {"box_gt_height": ([], [], []), "box_class_height": ([], [], []), "bottom_centre_axis": ([], [], [])}
        boxes = ([], [], [], [], [], [])  # bottom, top; h3d, half depth of the GT size; the same of the class size
        for s in ds:
            K = s.camera.K
            for o in shift_objects(s.objects, s.calib.offset_m):
                if o.cls not in CLASS_NAMES or o.box2d[3] - o.box2d[1] < 25 or o.occluded > 1 or o.truncated > 0.3:
                    continue
                v_b = project_points(o.location, K)[1]
                v_t = project_points(o.location - np.array([0.0, o.dims_hwl[0], 0.0]), K)[1]
                for name, vals in (("box_gt_height", (o.box2d[3], o.box2d[3] - o.box2d[1], o.dims_hwl[0])),
                                   ("box_class_height", (o.box2d[3], o.box2d[3] - o.box2d[1],
                                                         MEAN_SIZES_HWL[CLASS_NAMES.index(o.cls)][0])),
                                   ("bottom_centre_axis", (v_b, v_b - v_t, o.dims_hwl[0]))):
                    for lst, v in zip(reads[name], vals):
                        lst.append(v)
                W, Hh = s.image.shape[1], s.image.shape[0]
                if o.box2d[0] > 2 and o.box2d[1] > 2 and o.box2d[2] < W - 3 and o.box2d[3] < Hh - 3:
                    half = float(footprint_half_depth(o.dims_hwl, o.rotation_y)[0])
                    cls_half = float(footprint_half_depth(sizes[o.cls], o.rotation_y)[0])
                    for lst, v in zip(boxes, (o.box2d[3], o.box2d[1], o.dims_hwl[0], half, sizes[o.cls][0], cls_half)):
                        lst.append(v)
        H, cy = ds[0].cam_height_m, ds[0].camera.K[1, 2]
        row = {"dh_inches": dh, "height_m": round(H, 4), "objects": len(reads["box_gt_height"][0])}
        for name, (v, h2d, h3d) in reads.items():
            row[f"{name}_err_cm"] = round(100 * (fit_camera_height(np.array(v) - cy, h2d, h3d).height_m - H), 2)
        v, top, h3d, half, cls_h3d, cls_half = (np.array(a) for a in boxes)
        fy = ds[0].camera.K[1, 1]
        row["box_3d_gt_size_err_cm"] = round(100 * (fit_box_camera_height(v - cy, top - cy, h3d, half, fy).height_m
                                                    - H), 2)
        # the class reading: the training labels' mean size per class, the GT heading
        for name, horizon in (("level", 0.0), ("fit", None)):
            est = fit_box_camera_height(v - cy, top - cy, cls_h3d, cls_half, fy, horizon=horizon)
            row[f"box_3d_class_size_{name}_err_cm"] = round(100 * (est.height_m - H), 2)
        rows.append(row)
    return rows


MATCHED_COLUMNS = ("dh_inches", "height_m", "matched", "pred_box_pred_size_err_cm", "pred_box_gt_size_err_cm",
                   "gt_box_pred_size_err_cm", "gt_box_gt_size_err_cm", "h3d_bias_m", "bottom_bias_px", "top_bias_px")


def matched(model, cfg, data: Path, heights, min_score: float = 0.3) -> list[dict]:
    """What limits the box reading: on the confident detections matched to a GT object of their
    class (2D IoU >= 0.7, boxes clear of the border), the median of the per-object heights
    (level horizon) with the predicted or the GT box and the predicted or the GT size and
    heading; and the median biases of the predicted 3D height and box edges."""
    from charm3r.engine import predict_samples
    from charm3r.eval.iou import box2d_overlap
    from charm3r.geometry import box_camera_heights, footprint_half_depth

    rows = []
    for dh in heights:
        samples = list(MultiHeightDataset(data, split="val", dh_inches=dh))
        H = samples[0].cam_height_m
        reads = {k: [] for k in MATCHED_COLUMNS[3:7]}
        bias = {"h3d_bias_m": [], "bottom_bias_px": [], "top_bias_px": []}
        for s, objs, det in predict_samples(model, samples, input_wh=cfg.data.input_wh, topk=cfg.test.topk,
                                            score_threshold=0.0, extras=True):
            if not s.objects:
                continue
            W, Hh = s.image.shape[1], s.image.shape[0]
            cy, fy = s.camera.K[1, 2], s.camera.K[1, 1]
            gt = np.array([o.box2d for o in s.objects])
            for i in np.where(det["score2d"].numpy() >= min_score)[0]:
                o = objs[i]
                b = np.asarray(o.box2d)
                if not (b[0] > 2 and b[1] > 2 and b[2] < W - 3 and b[3] < Hh - 3):
                    continue
                ious = box2d_overlap(b[None], gt)[0]
                j = int(np.argmax(ious))
                g = s.objects[j]
                if ious[j] < 0.7 or g.cls != o.cls:
                    continue
                pd = det["dims_hwl"][i].double().numpy()
                for key, box, dims, ry in (("pred_box_pred_size_err_cm", b, pd, o.rotation_y),
                                           ("pred_box_gt_size_err_cm", b, g.dims_hwl, g.rotation_y),
                                           ("gt_box_pred_size_err_cm", g.box2d, pd, o.rotation_y),
                                           ("gt_box_gt_size_err_cm", g.box2d, g.dims_hwl, g.rotation_y)):
                    reads[key].append(float(box_camera_heights(box[3] - cy, box[1] - cy, dims[0], footprint_half_depth(dims, ry), fy)[0]))
                bias["h3d_bias_m"].append(pd[0] - g.dims_hwl[0])
                bias["bottom_bias_px"].append(b[3] - g.box2d[3])
                bias["top_bias_px"].append(b[1] - g.box2d[1])
        row = {"dh_inches": dh, "height_m": round(H, 4), "matched": len(reads["gt_box_gt_size_err_cm"])}
        row.update({k: round(100 * (float(np.median(v)) - H), 1) for k, v in reads.items()})
        row.update({k: round(float(np.median(v)), 2) for k, v in bias.items()})
        rows.append(row)
        print(row, flush=True)
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("heights", "pitch", "gt-heights", "matched"))
    p.add_argument("--charm3r", default=None, help="the CHARM3R checkpoint (heights, pitch)")
    p.add_argument("--source", default=None, help="heights: Source's checkpoint, for its AP beside CHARM3R's")
    p.add_argument("--data", default=None, help="default data/recipe (heights) or data/pitch3 (pitch)")
    p.add_argument("--out", default="docs/results/deploy")
    p.add_argument("--heights", default=None, help="default: every height of the paper (heights), -27,0,30 (pitch)")
    p.add_argument("--prior", default="class", choices=READINGS,
                   help="heights: the estimate CHARM3R's AP is measured with (default class)")
    p.add_argument("--frames", type=int, default=None, help="heights: only the first N validation frames (a quick look)")
    p.add_argument("--calibration", action="append", default=[], metavar="NAME=JSON",
                   help="heights: also the --prior estimates mapped back through this charm3r calibrate-height "
                        "file, in columns named NAME (repeatable)")
    args = p.parse_args()
    out = Path(args.out)
    if args.what == "gt-heights":
        rows = gt_heights(Path(args.data or "data/recipe"), [int(h) for h in (args.heights or "-27,0,30").split(",")])
        for r in rows:
            print(r, flush=True)
        _write_table(out, "gt_heights", list(rows[0]), rows, f"The height estimator on the GT of {args.data or 'data/recipe'} "
                     "val (folder fits, horizon fitted unless the column says level)")
        return 0
    if not args.charm3r:
        p.error("--charm3r is required for heights and pitch")
    ckpt = load_checkpoint(args.charm3r)
    model, cfg = model_from_checkpoint(args.charm3r, loaded=ckpt)
    # the rows kept for resuming belong to this checkpoint (and Source's) and these data
    key = hashlib.sha256(Path(args.charm3r).read_bytes() + (Path(args.source).read_bytes() if args.source else b"")
                         + str(args.data).encode() + str(args.frames).encode() + args.prior.encode()
                         + CACHE_VERSION).hexdigest()[:12]
    rows_dir = out / "rows" / key
    if args.what == "pitch":
        data = Path(args.data or "data/pitch3")
        rows = [_cached(rows_dir / f"pitch_dh{dh:+d}_{'on' if on else 'off'}.json",
                        lambda: one_pitch_row(dh, model, cfg, data, on))
                for dh in (int(h) for h in (args.heights or "-27,0,30").split(",")) for on in (False, True)]
        for r in rows:
            print(" | ".join(str(r[c]) for c in PITCH_COLUMNS), flush=True)
        _write_table(out, "pitch", PITCH_COLUMNS, rows, f"CHARM3R {args.charm3r} on {data} val (pitch jitter): "
                     "the ground branch with each camera's pitch against the level camera")
        return 0
    if args.what == "matched":
        data = Path(args.data or "data/recipe")
        rows = matched(model, cfg, data, [int(h) for h in (args.heights or "-27,0,30").split(",")])
        _write_table(out, "matched", MATCHED_COLUMNS, rows, f"CHARM3R {args.charm3r} on {data} val: the box "
                     "reading's per-object heights (median error, level horizon) on detections matched to GT, "
                     "with predicted or GT boxes and sizes; median biases of the predicted 3D height and box edges")
        return 0
    source = model_from_checkpoint(args.source) if args.source else None
    data = Path(args.data or "data/recipe")
    sizes = training_label_sizes(ckpt, cfg)  # the class reading's
    cals = {}
    for spec in args.calibration:
        name, sep, path = spec.partition("=")
        if not sep or not name.isidentifier():
            p.error(f"--calibration takes NAME=JSON with NAME a word, got {spec!r}")
        cal = HeightCalibration.load(path)
        cals[name] = (path, cal, hashlib.sha256(json.dumps(cal.to_dict()).encode()).hexdigest()[:8])
    columns = COLUMNS + tuple(c for name in cals for c in calibrated_columns(name))
    rows = []
    for dh in (int(h) for h in (args.heights or ",".join(str(h) for h in PAPER_DH_INCHES)).split(",")):
        row = _cached(rows_dir / f"dh{dh:+d}.json",
                      lambda: one_height(dh, model, cfg, sizes, source, data, args.prior, args.frames))
        for name, (_, cal, key) in cals.items():
            done = _cached(rows_dir / f"dh{dh:+d}_calibrated_{key}.json",
                           lambda: one_calibrated(dh, row, model, cfg, data, args.frames, cal))
            row = {**row, **dict(zip(calibrated_columns(name), (done["folder_err_cm"],
                                                                 done["image_median_abs_err_cm"], done["ap3d_50"])))}
        rows.append(row)
        print(" | ".join(str(row[c]) for c in columns), flush=True)
    _write_table(out, "heights", columns, rows, f"CHARM3R {args.charm3r}, Source {args.source}, data {data} val; "
                 f"AP with the folder estimate of the {args.prior} reading; heights with the level camera's horizon "
                 f"except folder_fit_horizon_err_cm and folder_pitch_deg (the {args.prior} reading, horizon fitted)"
                 + "".join(f"; {name}: the {args.prior} estimates mapped back through {path}"
                           for name, (path, _, _) in cals.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
