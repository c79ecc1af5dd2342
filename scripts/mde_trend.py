"""Is a model's MDE rising, falling or flat over the camera heights? (issue 13, the ground-only trend)

    .venv/bin/python scripts/mde_trend.py runs/why/val600 --data data/val600 --methods ground,source,charm3r \
        [--boot 2000] [--out docs/results/study/trend/trend.md]

For each named test folder under ``RUNS/tests`` (as ``charm3r heights`` writes them) and each height:
the MDE of the Car detections matched as the study matches them (``eval.metrics.depth_errors``:
score >= 0.2, 2D IoU >= 0.7), its n, and a 95 % interval from a bootstrap over the validation
scenes; then the least-squares slope of the 11 MDEs against the height change (m per 10 in), with
its interval from the same bootstrap. A validation split renders the same scenes at every height,
so the errors of one scene at two heights are not independent: each bootstrap draw takes one set of
scenes (frame names) and uses it at every height. ``rising`` where the slope's interval lies above
zero, ``falling`` below, ``flat`` where it holds zero.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from charm3r._io import atomic_write_text
from charm3r.data import available_heights
from charm3r.errors import ConfigError
from charm3r.eval.io import load_label_dirs
from charm3r.eval.metrics import depth_errors


def frame_errors(label_dir: Path, pred_dir: Path) -> dict[str, np.ndarray]:
    """The signed depth errors (m) of each frame's matched Car detections, by frame name: the
    frames and files as the evaluator reads them (``eval.io.load_label_dirs``)."""
    ids, gt, pred, missing = load_label_dirs(label_dir, pred_dir)
    if missing == len(ids):
        raise ConfigError(f"{pred_dir}: no predictions (*.txt)")
    extra = sorted({p.name for p in pred_dir.glob("*.txt")} - {fid + ".txt" for fid in ids})
    if extra:  # the evaluator would pass them over: the wrong --data, most likely
        raise ConfigError(f"{pred_dir / extra[0]}: no label {label_dir / extra[0]}")
    return {fid: depth_errors([g], [d])[0] for fid, g, d in zip(ids, gt, pred)}


def tested_heights(runs: Path, method: str) -> list[int]:
    root = runs / "tests" / method
    hs = [h for h in available_heights(root) if (root / f"height{h}" / "data").is_dir()]
    if not hs:
        raise ConfigError(f"{root}: no tested heights (height*/data)")
    return hs


def trend(runs: Path, data: Path, method: str, *, boot: int, seed: int):
    """Rows ``(dh, n, mde, lo, hi)``, and ``(slope, lo, hi)`` in m per inch."""
    hs = tested_heights(runs, method)
    errs = {h: frame_errors(data / f"height{h}" / "validation" / "label",
                            runs / "tests" / method / f"height{h}" / "data") for h in hs}
    names = sorted(errs[hs[0]])
    if any(sorted(errs[h]) != names for h in hs):
        raise ConfigError(f"{runs / 'tests' / method}: the heights hold different frames")
    # per scene and height: the errors' sum and count; a draw weighs each scene by how often it is drawn
    total = np.array([[errs[h][n].sum() for h in hs] for n in names])
    count = np.array([[len(errs[h][n]) for h in hs] for n in names], float)
    rng = np.random.default_rng(seed)
    weights = np.zeros((boot, len(names)))
    np.add.at(weights, (np.arange(boot)[:, None], rng.integers(0, len(names), size=(boot, len(names)))), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = (weights @ total) / (weights @ count)
        full = total.sum(0) / count.sum(0)
    x = np.asarray(hs, float)

    def fit(m):  # the slope over the heights with matches
        ok = ~np.isnan(m)
        return float(np.polyfit(x[ok], m[ok], 1)[0])

    lo, hi = np.nanpercentile(means, [2.5, 97.5], axis=0)
    rows = [(h, int(count[:, k].sum()), full[k], lo[k], hi[k]) for k, h in enumerate(hs)]
    return rows, (fit(full), *np.percentile([fit(m) for m in means], [2.5, 97.5]))


def report(runs: Path, data: Path, methods: list[str], *, boot: int, seed: int) -> str:
    head = [f"# MDE over the camera heights, with 95 % scene-bootstrap intervals ({boot} draws)", "",
            f"Tests: `{runs}/tests/NAME`; labels: `{data}`. `scripts/mde_trend.py`.", ""]
    summary = ["| model | slope, m per 10 in (95 %) | min n | trend |", "| --- | --- | --- | --- |"]
    lines = []
    for m in methods:
        rows, (slope, slo, shi) = trend(runs, data, m, boot=boot, seed=seed)
        verdict = "rising" if slo > 0 else "falling" if shi < 0 else "flat (holds 0)"
        summary.append(f"| {m} | {10 * slope:+.3f} ({10 * slo:+.3f} .. {10 * shi:+.3f}) | "
                       f"{min(r[1] for r in rows)} | {verdict} |")
        lines += [f"## {m}", "", "| dH (in) | n | MDE (m) | 95 % |", "| --- | --- | --- | --- |"]
        lines += [f"| {h:+d} | {n} | {v:+.3f} | {a:+.3f} .. {b:+.3f} |" for h, n, v, a, b in rows] + [""]
    return "\n".join(head + summary + [""] + lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, help="a folder with tests/NAME/heightH/data (charm3r heights --out)")
    ap.add_argument("--data", type=Path, required=True, help="the multi-height dataset they were tested on")
    ap.add_argument("--methods", required=True, help="comma-separated test folder names")
    ap.add_argument("--boot", type=int, default=2000, help="bootstrap draws (default 2000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="markdown file to write (default: print)")
    args = ap.parse_args()
    if args.boot < 100:
        raise ConfigError(f"--boot {args.boot}: at least 100 draws")
    text = report(args.runs, args.data, args.methods.split(","), boot=args.boot, seed=args.seed)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, text + "\n")
    print(text)


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
