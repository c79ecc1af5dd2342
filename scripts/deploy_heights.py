"""The camera height estimated from the detections, on every validation height (issue 16).

    .venv/bin/python scripts/deploy_heights.py --charm3r RUN/model.pt [--source RUN/model.pt]
        [--data data/recipe] [--out docs/results/deploy] [--heights -27,0,30] [--frames N]

For each height change of the dataset's validation split: the detections of the CHARM3R model give
the camera height per folder (horizon fitted too) and per image (level horizon), with the class
mean heights and with the model's predicted heights (``charm3r.engine.height``); their errors
against the calib's true height; then CHARM3R's Car AP3D@0.5 (AP40 Moderate) with the true height
and with the folder's estimate, beside Source's (which reads no height). Writes ``heights.csv``
and ``heights.md`` under ``--out``. Resumable: each height's row is kept in ``--out/rows/``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

import numpy as np

from charm3r._io import atomic_write_json, atomic_write_text
from charm3r.data import MultiHeightDataset
from charm3r.engine import run_test
from charm3r.engine.height import fit_heights, ground_objects, with_heights
from charm3r.geometry import BASE_HEIGHT_M, PAPER_DH_INCHES
from charm3r.train import model_from_checkpoint

COLUMNS = ("dh_inches", "height_m", "frames", "folder_class_err_cm", "folder_predicted_err_cm",
           "image_class_median_abs_err_cm", "image_predicted_median_abs_err_cm", "image_fallbacks",
           "folder_pitch_deg", "source_ap3d_50", "charm3r_ap3d_50_known", "charm3r_ap3d_50_estimated")


def ap50(doc: dict) -> float:
    return float(doc["results"]["Car"]["3d"]["moderate"]) if "results" in doc else float("nan")


def one_height(dh: int, model, cfg, source, data: Path, best_prior: str, frames: int | None) -> dict:
    samples = list(MultiHeightDataset(data, split="val", dh_inches=dh))[:frames]
    H = samples[0].cam_height_m
    kw = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=0.05)
    objs = ground_objects(model, samples, **kw)
    row = {"dh_inches": dh, "height_m": round(H, 4), "frames": len(samples)}
    est = {}
    for prior in ("class", "predicted"):
        folder = fit_heights(objs, samples, pooled=True, prior=prior, fallback_m=BASE_HEIGHT_M)
        image = fit_heights(objs, samples, pooled=False, prior=prior, fallback_m=BASE_HEIGHT_M)
        est[prior] = folder
        row[f"folder_{prior}_err_cm"] = round(100 * (folder[0].height_m - H), 2)
        row[f"image_{prior}_median_abs_err_cm"] = round(100 * float(np.median(
            [abs(e.height_m - s.cam_height_m) for e, s in zip(image, samples)])), 2)
        if prior == "class":
            row["image_fallbacks"] = sum(e.fallback for e in image)
    row["folder_pitch_deg"] = round(float(np.degrees(est[best_prior][0].pitch_rad(samples[0].camera.K[1, 1],
                                                                                  samples[0].camera.K[1, 2]))), 3)
    test = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=cfg.test.score_threshold,
                progress=False)
    row["charm3r_ap3d_50_known"] = round(ap50(run_test(model, samples, **test)), 2)
    moved = with_heights(samples, [e.height_m for e in est[best_prior]])
    row["charm3r_ap3d_50_estimated"] = round(ap50(run_test(model, moved, **test)), 2)
    row["source_ap3d_50"] = round(ap50(run_test(source[0], samples, **{**test, "input_wh": source[1].data.input_wh})),
                                  2) if source else ""
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--charm3r", required=True)
    p.add_argument("--source", default=None)
    p.add_argument("--data", default="data/recipe")
    p.add_argument("--out", default="docs/results/deploy")
    p.add_argument("--heights", default=",".join(str(h) for h in PAPER_DH_INCHES))
    p.add_argument("--prior", default="class", choices=("class", "predicted"),
                   help="the estimate CHARM3R's AP is measured with (default class)")
    p.add_argument("--frames", type=int, default=None, help="only the first N validation frames (a quick look)")
    args = p.parse_args()
    out = Path(args.out)
    model, cfg = model_from_checkpoint(args.charm3r)
    source = model_from_checkpoint(args.source) if args.source else None
    rows = []
    for dh in (int(h) for h in args.heights.split(",")):
        cache = out / "rows" / f"dh{dh:+d}.json"
        if cache.is_file():
            row = json.loads(cache.read_text())
        else:
            row = one_height(dh, model, cfg, source, Path(args.data), args.prior, args.frames)
            atomic_write_json(cache, row)
        rows.append(row)
        print(" | ".join(str(row[c]) for c in COLUMNS), flush=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "heights.csv", buf.getvalue())
    md = ["| " + " | ".join(COLUMNS) + " |", "|" + " --- |" * len(COLUMNS)]
    md += ["| " + " | ".join(str(r[c]) for c in COLUMNS) + " |" for r in rows]
    atomic_write_text(out / "heights.md", f"CHARM3R {args.charm3r}, Source {args.source}, data {args.data} val; "
                      f"AP with the folder estimate of the {args.prior} prior\n\n" + "\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
