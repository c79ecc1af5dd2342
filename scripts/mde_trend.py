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

Several run folders, each with its ``--data``, pool their scenes (different scenes, perhaps at only
some heights, e.g. more low-height scenes where a model keeps few cars): a draw takes each set's
scenes from that set. ``--median ground=ground-s0,ground-s1,ground-s2`` adds the per-height median
of several models tested on the same scenes (seeds of one method, as the study reports them), with
its interval from the same draws for every model:

    .venv/bin/python scripts/mde_trend.py runs/why/val600 runs/why/val400low --data data/val600 data/val400low \
        --methods ground-s0,ground-s1,ground-s2 --median ground=ground-s0,ground-s1,ground-s2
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


def scene_errors(sets: list[tuple[Path, Path]], method: str):
    """The heights, and per scene (a frame name of one set) and height the errors' sum and count:
    each ``(runs, data)`` set holds its own scenes, at the heights it tested; a scene has no errors
    at a height its set did not test. Also each scene's set, for a bootstrap within each set."""
    per_set = []
    for runs, data in sets:
        hs = tested_heights(runs, method)
        errs = {h: frame_errors(data / f"height{h}" / "validation" / "label",
                                runs / "tests" / method / f"height{h}" / "data") for h in hs}
        names = sorted(errs[hs[0]])
        if any(sorted(errs[h]) != names for h in hs):
            raise ConfigError(f"{runs / 'tests' / method}: the heights hold different frames")
        per_set.append((errs, names))
    hs = sorted({h for errs, _ in per_set for h in errs})
    total = np.array([[errs[h][n].sum() if h in errs else 0.0 for h in hs] for errs, names in per_set for n in names])
    count = np.array([[len(errs[h][n]) if h in errs else 0 for h in hs] for errs, names in per_set for n in names], float)
    return hs, total, count, [len(names) for _, names in per_set]


def draw_weights(sizes: list[int], *, boot: int, seed: int) -> np.ndarray:
    """``(boot, scenes)``: how often each draw takes each scene; each set's scenes are drawn from
    that set, as many as it has (a stratified bootstrap)."""
    rng = np.random.default_rng(seed)
    weights = np.zeros((boot, sum(sizes)))
    offset = 0
    for size in sizes:
        picks = offset + rng.integers(0, size, size=(boot, size))
        np.add.at(weights, (np.arange(boot)[:, None], picks), 1)
        offset += size
    return weights


def _slope(x: np.ndarray, m: np.ndarray) -> float:  # over the heights with matches
    ok = ~np.isnan(m)
    return float(np.polyfit(x[ok], m[ok], 1)[0])


def _summarise(hs, n, full, means):
    """Rows ``(dh, n, mde, lo, hi)`` and ``(slope, lo, hi)`` in m per inch, from the full-data MDEs
    and the draws' ``(boot, heights)``."""
    x = np.asarray(hs, float)
    lo, hi = np.nanpercentile(means, [2.5, 97.5], axis=0)
    rows = [(h, int(n[k]), full[k], lo[k], hi[k]) for k, h in enumerate(hs)]
    return rows, (_slope(x, full), *np.percentile([_slope(x, m) for m in means], [2.5, 97.5]))


def _means(sets, method, *, boot: int, seed: int):
    hs, total, count, sizes = scene_errors(sets, method)
    weights = draw_weights(sizes, boot=boot, seed=seed)
    with np.errstate(invalid="ignore", divide="ignore"):
        return hs, count.sum(0), total.sum(0) / count.sum(0), (weights @ total) / (weights @ count), sizes


def trend(runs, data, method: str, *, boot: int, seed: int):
    """Rows ``(dh, n, mde, lo, hi)``, and ``(slope, lo, hi)`` in m per inch. ``runs`` and ``data``
    are one folder each, or equal-length lists of folders whose scenes are pooled."""
    sets = list(zip(*(([runs], [data]) if isinstance(runs, (str, Path)) else (runs, data))))
    hs, n, full, means, _ = _means(sets, method, boot=boot, seed=seed)
    return _summarise(hs, n, full, means)


def median_trend(runs, data, methods: list[str], *, boot: int, seed: int):
    """The per-height median of several models' MDEs (seeds of one method, tested on the same
    scenes), its interval from the same scene draws for every model, and the median curve's
    slope; ``n`` is the smallest of the models' counts."""
    sets = list(zip(*(([runs], [data]) if isinstance(runs, (str, Path)) else (runs, data))))
    got = [_means(sets, m, boot=boot, seed=seed) for m in methods]
    hs, sizes = got[0][0], got[0][4]
    if any(g[0] != hs or g[4] != sizes for g in got):
        raise ConfigError(f"{', '.join(methods)}: not tested at the same heights on the same scenes")
    n = np.min([g[1] for g in got], axis=0)
    full = np.median([g[2] for g in got], axis=0)
    means = np.median(np.stack([g[3] for g in got]), axis=0)
    return _summarise(hs, n, full, means)


def _section(name, rows, slope):
    s, slo, shi = slope
    verdict = "rising" if slo > 0 else "falling" if shi < 0 else "flat (holds 0)"
    summary = (f"| {name} | {10 * s:+.3f} ({10 * slo:+.3f} .. {10 * shi:+.3f}) | "
               f"{min(r[1] for r in rows)} | {verdict} |")
    lines = [f"## {name}", "", "| dH (in) | n | MDE (m) | 95 % |", "| --- | --- | --- | --- |"]
    lines += [f"| {h:+d} | {n} | {v:+.3f} | {a:+.3f} .. {b:+.3f} |" for h, n, v, a, b in rows] + [""]
    return summary, lines


def report(runs, data, methods: list[str], *, boot: int, seed: int, medians: dict | None = None) -> str:
    """The markdown report: one section per method, then one per ``{name: [methods]}`` median."""
    many = not isinstance(runs, (str, Path))
    where = (", ".join(f"`{r}/tests/NAME` on `{d}`" for r, d in zip(runs, data)) + " (scenes pooled)" if many
             else f"`{runs}/tests/NAME`; labels: `{data}`")
    head = [f"# MDE over the camera heights, with 95 % scene-bootstrap intervals ({boot} draws)", "",
            f"Tests: {where}. `scripts/mde_trend.py`.", ""]
    summary = ["| model | slope, m per 10 in (95 %) | min n | trend |", "| --- | --- | --- | --- |"]
    lines = []
    for m in methods:
        row, body = _section(m, *trend(runs, data, m, boot=boot, seed=seed))
        summary.append(row)
        lines += body
    for name, members in (medians or {}).items():
        row, body = _section(f"{name}: median of {', '.join(members)}",
                             *median_trend(runs, data, members, boot=boot, seed=seed))
        summary.append(row)
        lines += body
    return "\n".join(head + summary + [""] + lines)


def _parse_medians(specs: list[str]) -> dict[str, list[str]]:
    out = {}
    for spec in specs:
        name, sep, members = spec.partition("=")
        if not sep or not name or len(members.split(",")) < 2:
            raise ConfigError(f"--median {spec!r}: write NAME=METHOD,METHOD[,...]")
        out[name] = members.split(",")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+",
                    help="folders with tests/NAME/heightH/data (charm3r heights --out); several: their scenes pooled")
    ap.add_argument("--data", type=Path, nargs="+", required=True,
                    help="the multi-height dataset each was tested on, in the same order")
    ap.add_argument("--methods", required=True, help="comma-separated test folder names")
    ap.add_argument("--median", action="append", default=[], metavar="NAME=M1,M2,...",
                    help="also the per-height median of these methods (seeds of one method); repeatable")
    ap.add_argument("--boot", type=int, default=2000, help="bootstrap draws (default 2000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="markdown file to write (default: print)")
    args = ap.parse_args()
    if args.boot < 100:
        raise ConfigError(f"--boot {args.boot}: at least 100 draws")
    if len(args.data) != len(args.runs):
        raise ConfigError(f"{len(args.runs)} run folders but {len(args.data)} --data folders: give one each")
    one = len(args.runs) == 1
    runs, data = (args.runs[0], args.data[0]) if one else (args.runs, args.data)
    text = report(runs, data, args.methods.split(","), boot=args.boot, seed=args.seed,
                  medians=_parse_medians(args.median))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, text + "\n")
    print(text)


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
