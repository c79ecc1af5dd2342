"""Per-branch MDE and detection scores of models tested at every height (README, "What the misses
come from").

For each named test folder under ``RUNS/tests`` (as ``charm3r heights`` and ``charm3r sweep`` write
them) and each height: the MDE of the output depth and, for fused models, of the regressed and the
ground branch (from the test's ``metrics.json``, with the matches behind them), and the Car
detections the test kept (score >= the config's threshold): how many, how many at score >= 0.2
(the MDE's matching floor), and their mean score.

    .venv/bin/python scripts/branch_mde.py runs/why/humps-heights --methods source_humps,charm3r_humps
"""

from __future__ import annotations

import argparse
import inspect
import json
import re
from pathlib import Path

from charm3r.data import read_label
from charm3r.errors import ConfigError
from charm3r.eval.metrics import depth_errors

# the MDE (and study_why) match detections at this score and above
MDE_FLOOR = inspect.signature(depth_errors).parameters["min_score"].default


def _fmt(x: float | None) -> str:
    return "-" if x is None or x != x else f"{x:+.3f}"


def table(runs: Path, method: str) -> list[str]:
    root = runs / "tests" / method
    dirs = sorted((p for p in root.glob("height*") if (p / "metrics.json").is_file()),
                  key=lambda p: int(re.sub(r"^height", "", p.name)))
    if not dirs:
        raise ConfigError(f"{root}: no tested heights (height*/metrics.json)")
    lines = [f"## {method}", "", "| dH | MDE (n) | regressed | ground | Car detections | at score >= 0.2 | mean score |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for d in dirs:
        doc = json.loads((d / "metrics.json").read_text())
        mde = doc["mde"]["all"]
        branch = [_fmt(doc[k]["all"]["mean"]) if k in doc else "" for k in ("mde_reg", "mde_ground")]
        scores = [o.score for f in sorted((d / "data").glob("*.txt")) for o in read_label(f) if o.cls == "Car"]
        mean = sum(scores) / len(scores) if scores else float("nan")
        lines.append(f"| {doc['dh_inches']:+d} | {_fmt(mde['mean'])} ({mde['count']}) | {branch[0]} | {branch[1]} | "
                     f"{len(scores)} | {sum(s >= MDE_FLOOR for s in scores)} | {mean:.3f} |")
    return lines + [""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, help="a folder with tests/NAME/heightH/ (charm3r heights --out)")
    ap.add_argument("--methods", required=True, help="comma-separated test folder names")
    args = ap.parse_args()
    print("\n".join(line for m in args.methods.split(",") for line in table(args.runs, m)))


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
