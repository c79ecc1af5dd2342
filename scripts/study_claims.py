"""The paper's claims decided on the height study (issue 13): its Table 3 beside ours, and the
issue's targets, each met or not, with n.

    .venv/bin/python scripts/study_claims.py [--study configs/studies/recipe.yaml] [--runs runs/study]
        [--out docs/results/study/claims.md]

Reads the metrics of every tested model of the study (``RUNS/tests/MODEL/heightH/metrics.json``):
Car AP40 Moderate and the MDE of the detections with score >= 0.2 matched at 2D IoU >= 0.7. Each
figure is the median over the seeds done so far; ``n`` is the smallest number of matches behind an
MDE over those seeds. A method not yet trained shows ``-`` and its targets read "not measured yet".
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from charm3r._io import atomic_write_text
from charm3r.study.sweep import Study, plan, tested

PAPER_HEIGHTS = (-27, 0, 30)
# the paper's Table 3 (CARLA val, Car AP3D40 Moderate): row -> (our method, AP@0.7, AP@0.5, MDE) at -27/0/+30
PAPER_TABLE3 = (
    ("GUP Net: Source", "source", (9.46, 53.82, 7.23), (41.66, 76.47, 40.97), (0.53, 0.03, -0.63)),
    ("GUP Net: Plucker", "plucker", (8.43, 55.56, 10.13), (37.10, 76.57, 43.22), (0.55, 0.03, -0.63)),
    ("GUP Net: UniDrive", "unidrive", (10.73, 53.82, 5.54), (42.30, 76.46, 39.33), (0.51, 0.03, -0.67)),
    ("GUP Net: UniDrive++", "unidrive_pp", (10.83, 53.82, 12.27), (47.81, 76.46, 53.08), (0.39, 0.03, -0.48)),
    ("GUP Net: CHARM3R", "charm3r", (19.45, 55.68, 27.33), (53.40, 74.47, 61.98), (0.07, 0.05, -0.02)),
    ("GUP Net: Oracle", "oracle", (70.96, 53.82, 62.25), (83.88, 76.47, 83.96), (0.03, 0.03, 0.03)),
    ("DEVIANT: Source", "deviant", (8.63, 50.18, 6.25), (40.24, 73.78, 41.74), (0.46, 0.01, -0.65)),
    ("DEVIANT: Plucker", None, (8.43, 51.32, 9.52), (38.24, 73.91, 44.22), (0.46, 0.01, -0.64)),
    ("DEVIANT: UniDrive", None, (8.33, 50.18, 6.56), (41.40, 73.78, 41.27), (0.46, 0.01, -0.64)),
    ("DEVIANT: UniDrive++", None, (6.73, 50.18, 12.03), (42.91, 73.78, 52.36), (0.37, 0.01, -0.47)),
    ("DEVIANT: CHARM3R", "deviant_charm3r", (17.11, 48.74, 26.24), (49.28, 70.21, 63.60), (0.01, 0.03, -0.02)),
    ("DEVIANT: Oracle", None, (71.97, 50.18, 62.56), (84.56, 73.78, 83.94), (0.03, 0.01, -0.02)),
)
KEYS = ("ap3d_70", "ap3d_50", "mde")
LABELS = {"ap3d_70": "AP3D@0.7", "ap3d_50": "AP3D@0.5"}


class Results:
    """Per (method, height): the list over seeds of {ap3d_70, ap3d_50, mde, n}. The Oracle at dH = 0
    is Source (the paper's Table 3 gives it Source's figures)."""

    def __init__(self, study: Study, runs: Path):
        self.by: dict[tuple[str, int], list[dict]] = {}
        for m in plan(study):
            if not m.test_heights or not tested(runs, m):
                continue
            for h in m.test_heights:
                doc = json.loads((runs / "tests" / m.name / f"height{h}" / "metrics.json").read_text())
                car, mde = doc["car_moderate"], doc["mde"]["all"]
                self.by.setdefault((m.method, h), []).append(
                    {"ap3d_70": car["ap3d_70"], "ap3d_50": car["ap3d_50"], "mde": mde["mean"], "n": mde["count"]})
        if ("source", 0) in self.by:
            self.by.setdefault(("oracle", 0), self.by["source", 0])
        self.heights = sorted({h for _, h in self.by})

    def get(self, method: str, h: int, key: str) -> float | None:
        vals = [r[key] for r in self.by.get((method, h), [])]
        if key == "n":
            return min(vals) if vals else None
        return float(np.median(vals)) if vals else None

    def seeds(self, method: str) -> int:
        own = [v for (m, h), v in self.by.items() if m == method and not (m == "oracle" and h == 0)]
        return max(map(len, own), default=0)


def _f(v, signed=False) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:+.2f}" if signed else f"{v:.2f}"


def table3(res: Results) -> list[str]:
    lines = ["| paper row (our method, seeds) | AP3D@0.7 at -27 / 0 / +30, paper / ours | "
             "AP3D@0.5, paper / ours | MDE (m), paper / ours |", "| --- | --- | --- | --- |"]
    for label, method, *paper in PAPER_TABLE3:
        cells = []
        for k, key in enumerate(KEYS):
            pairs = []
            for j, h in enumerate(PAPER_HEIGHTS):
                ours = res.get(method, h, key) if method else None
                pairs.append(f"{_f(paper[k][j], key == 'mde')} / {_f(ours, key == 'mde')}")
            cells.append("; ".join(pairs))
        name = f"{label} (`{method}`, {res.seeds(method)})" if method else f"{label} (not in the study)"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _row(target: str, measured: str, met: bool | None) -> str:
    verdict = "not measured yet" if met is None else ("**met**" if met else "not met")
    return f"| {target} | {measured} | {verdict} |"


def _all(res, method, key, heights):
    vals = [res.get(method, h, key) for h in heights]
    return None if any(v is None for v in vals) else vals


def _no_match(res: Results, method: str, hs) -> str:
    """The heights where ``method``'s median MDE is NaN: ``; no match at ...`` where no seed matched a
    car, and, where only some seeds did (a seed without a match leaves the median over seeds
    undefined), how many of them and their MDEs; ``""`` when every height has a median."""
    none, some = [], []
    for h in hs:
        if np.isfinite(res.get(method, h, "mde")):
            continue
        seeds = [r["mde"] for r in res.by[method, h]]
        found = [m for m in seeds if np.isfinite(m)]
        if found:
            some.append(f"{h:+d} ({len(found)} of {len(seeds)} seeds: {', '.join(f'{m:+.2f}' for m in found)})")
        else:
            none.append(f"{h:+d}")
    text = f"; no match at {', '.join(none)}" if none else ""
    return text + (f"; no median, a seed without a match, at {'; '.join(some)}" if some else "")


def _ground_row(res, hs, g) -> str:
    """The ground-only trend target: the MDE's least-squares slope over the heights with a match,
    its ends, the fewest matches; met only with a match (n >= 50) at every height."""
    found = np.isfinite(g)
    nmin = min(res.get("ground", h, "n") for h in hs)
    slope = float(np.polyfit(np.array(hs)[found], g[found], 1)[0]) if found.sum() >= 2 else float("nan")
    measured = (f"{_f(g[0], True)} at {hs[0]:+d} to {_f(g[-1], True)} at {hs[-1]:+d}, slope {slope * 10:+.3f} m "
                f"per 10 in over the {int(found.sum())} heights with a match, min n {nmin}" + _no_match(res, "ground", hs))
    return _row("Ground-only MDE rising, n >= 50 at every height", measured,
                bool(found.all()) and slope > 0 and g[-1] > g[0] and nmin >= 50)


def targets(res: Results) -> list[str]:
    hs = res.heights
    out = ["| target | measured (median over seeds; n = matches behind an MDE) | verdict |", "| --- | --- | --- |"]
    s = _all(res, "source", "mde", hs)
    if s is None:
        out.append(_row("Source MDE at -27 >= +0.25, at +30 <= -0.25", "-", None))
    else:
        lo, hi = res.get("source", -27, "mde"), res.get("source", 30, "mde")
        n = (res.get("source", -27, "n"), res.get("source", 30, "n"))
        out.append(_row("Source MDE at -27 >= +0.25, at +30 <= -0.25", f"{lo:+.2f} (n={n[0]}) / {hi:+.2f} (n={n[1]})",
                        lo >= 0.25 and hi <= -0.25))
        out.append(_row("Source MDE within 2x of the paper's +0.53 / -0.63", f"{lo / 0.53:.1f}x / {hi / -0.63:.1f}x",
                        0.5 <= lo / 0.53 <= 2 and 0.5 <= hi / -0.63 <= 2))
        mono = all(a > b for a, b in zip(s, s[1:]))
        out.append(_row(f"Source MDE monotone across the {len(hs)} heights", " > ".join(f"{v:+.2f}" for v in s),
                        mono and len(hs) == 11))
    g = _all(res, "ground", "mde", hs)
    if g is None:
        out.append(_row("Ground-only MDE rising, n >= 50 at every height", "-", None))
    else:
        out.append(_ground_row(res, hs, np.array(g)))
    c = _all(res, "charm3r", "mde", hs)
    if c is None:
        out.append(_row("CHARM3R \\|MDE\\| <= 0.15 m at all heights", "-", None))
    else:
        c = np.array(c)
        found = np.isfinite(c)
        worst = int(np.nanargmax(np.abs(c))) if found.any() else 0
        out.append(_row(f"CHARM3R \\|MDE\\| <= 0.15 m at all {len(hs)} heights",
                        f"largest {_f(c[worst], True)} at {hs[worst]:+d}; -27 / 0 / +30: "
                        + " / ".join(_f(res.get("charm3r", h, "mde"), True) for h in PAPER_HEIGHTS) + _no_match(res, "charm3r", hs),
                        bool(found.all() and np.all(np.abs(c) <= 0.15)) and len(hs) == 11))

    def ap(method, h, key):
        return res.get(method, h, key)

    if ap("source", 30, "ap3d_70") is None or ap("charm3r", 30, "ap3d_70") is None:
        out.append(_row("CHARM3R AP3D@0.7 at +30 >= 2x Source's (Source >= 2)", "-", None))
    else:
        s7, c7 = ap("source", 30, "ap3d_70"), ap("charm3r", 30, "ap3d_70")
        out.append(_row("CHARM3R AP3D@0.7 at +30 >= 2x Source's, Source >= 2 AP", f"{c7:.2f} against {s7:.2f}",
                        s7 >= 2 and c7 >= 2 * s7))
        for h in (-27, 30):
            s5, c5 = ap("source", h, "ap3d_50"), ap("charm3r", h, "ap3d_50")
            out.append(_row(f"CHARM3R AP3D@0.5 at {h:+d} >= 1.3x Source's", f"{c5:.2f} against {s5:.2f}",
                            c5 >= 1.3 * s5 and c5 > 0))
        for key in ("ap3d_70", "ap3d_50"):
            s0, c0 = ap("source", 0, key), ap("charm3r", 0, key)
            # the target guards the in-domain AP ("keeping the in-domain AP"): a gain is no failure
            out.append(_row(f"CHARM3R {LABELS[key]} within 3 AP of Source at 0 (at most 3 below)",
                            f"{c0:.2f} against {s0:.2f} ({c0 - s0:+.2f})", c0 >= s0 - 3))
    for h, paper in ((-27, 28), (30, 49)):
        s5, c5, o5 = ap("source", h, "ap3d_50"), ap("charm3r", h, "ap3d_50"), ap("oracle", h, "ap3d_50")
        target = f"CHARM3R closes >= 60% of the Source-to-Oracle AP3D@0.5 gap at {h:+d} (paper {paper}%)"
        if None in (s5, c5, o5):
            out.append(_row(target, "-", None))
        else:
            share = (c5 - s5) / (o5 - s5) if o5 != s5 else float("nan")
            out.append(_row(target, f"{share:.0%} (Source {s5:.2f}, CHARM3R {c5:.2f}, Oracle {o5:.2f})", share >= 0.6))
    for h in (-27, 30):
        target = f"The Oracle is the upper bound at {h:+d} (AP3D@0.7 and @0.5)"
        if ap("oracle", h, "ap3d_50") is None:
            out.append(_row(target, "-", None))
            continue
        others = {m for (m, hh) in res.by if hh == h and m != "oracle"}
        beaten = [m for m in sorted(others) for key in ("ap3d_70", "ap3d_50") if ap(m, h, key) > ap("oracle", h, key)]
        oracle = f"Oracle {ap('oracle', h, 'ap3d_70'):.2f} / {ap('oracle', h, 'ap3d_50'):.2f}"
        above = ", ".join(f"{m} {ap(m, h, 'ap3d_70'):.2f} / {ap(m, h, 'ap3d_50'):.2f}"
                          for m in sorted(set(beaten))) or f"none of {len(others)}"
        out.append(_row(target, f"{oracle}; above it: {above}", not beaten))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", type=Path, default=Path("configs/studies/recipe.yaml"))
    ap.add_argument("--runs", type=Path, default=Path("runs/study"))
    ap.add_argument("--out", type=Path, default=Path("docs/results/study/claims.md"))
    args = ap.parse_args(argv)
    res = Results(Study.load(args.study), args.runs)
    lines = [f"# The paper's claims on the study `{args.study}`", "",
             f"`scripts/study_claims.py` on `{args.runs}` (written by `scripts/study.sh` after each part). Car AP40 Moderate (%) and MDE (m); ours is the median over "
             "the seeds done (their number after the method). The Oracle at 0 is Source, as in the paper.", "",
             "## Table 3, the paper's figure / ours", "", *table3(res), "", "## The issue's targets", "",
             *targets(res), ""]
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
