"""The study's report: the paper's tables as Markdown and its figures, from the metrics files."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from ..viz import new_figure, save_figure

# paper Table 6 rows: our method name -> the row's label
ABLATION_NAMES = {"source": "regress only (Source)", "ground": "ground only", "offline_merge": "offline merge",
                  "learned": "learned average", "no_relu": "no ReLU", "sum": "sum instead of product",
                  "charm3r_official": "the authors' code's sum", "charm3r": "CHARM3R (simple average)"}
ABLATION_ONLY = {"offline_merge", "learned", "no_relu", "sum"}


def _cell(values: list[float], digits: int, signed: bool = False) -> str:
    vals = [v for v in values if v == v]  # drop NaN
    if not vals:
        return "-"
    fmt = f"{{:{'+' if signed else ''}.{digits}f}}"
    med = fmt.format(statistics.median(vals))
    if len(vals) == 1:
        return med
    return f"{med} ({fmt.format(min(vals))}..{fmt.format(max(vals))})"


def _hs(heights) -> str:
    return " / ".join(f"{h:+d}" if h else "0" for h in heights)


def table_md(rows: list[dict], heights=(-27, 0, 30), labels: dict | None = None) -> str:
    """The paper's Table 3 layout: Car AP3D40 Moderate at 0.7 and 0.5, MDE, at three heights; the
    median over seeds, with the range in brackets when there are several."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    hs = _hs(heights)
    lines = [f"| method | AP3D@0.7 at {hs} in | AP3D@0.5 at {hs} in | MDE (m) at {hs} in |",
             "| --- | --- | --- | --- |"]
    for m in methods:
        cells = []
        for key, digits, signed in (("ap3d_70", 2, False), ("ap3d_50", 2, False), ("mde_mean", 2, True)):
            per_h = []
            for h in heights:
                vals = [float(r[key]) for r in rows if r["method"] == m and int(r["dh_inches"]) == h]
                per_h.append(_cell(vals, digits, signed))
            cells.append(" / ".join(per_h))
        lines.append(f"| {(labels or {}).get(m, m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def by_height_md(rows: list[dict], counts: dict | None = None) -> str:
    """Every test height: Car AP3D@0.7, AP3D@0.5 and MDE per method (median over seeds), one table
    each; ``counts[(method, dh)]``: the predictions behind the MDE (summed over seeds), shown under it."""
    heights = sorted({int(r["dh_inches"]) for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    out = []
    for key, title, digits, signed in (("ap3d_70", "Car AP3D@0.7 Moderate (%)", 2, False),
                                       ("ap3d_50", "Car AP3D@0.5 Moderate (%)", 2, False),
                                       ("mde_mean", "MDE (m), mean", 2, True)):
        out += [f"### {title}", "", "| method | " + " | ".join(f"{h:+d}" if h else "0" for h in heights) + " |",
                "| --- |" + " --- |" * len(heights)]
        for m in methods:
            cells = []
            for h in heights:
                vals = [float(r[key]) for r in rows if r["method"] == m and int(r["dh_inches"]) == h]
                cell = _cell(vals, digits, signed) if vals else ""
                if key == "mde_mean" and counts is not None and (m, h) in counts:
                    cell += f" (n={counts[m, h]})"
                cells.append(cell)
            out.append(f"| {m} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def ablation_md(rows: list[dict], heights=(-27, 0, 30)) -> str:
    """The paper's Table 6: the CHARM3R variants in its order."""
    order = [m for m in ABLATION_NAMES if any(r["method"] == m for r in rows)]
    rows = sorted(rows, key=lambda r: order.index(r["method"]))
    return table_md(rows, heights, labels=ABLATION_NAMES)


def error_analysis_md(docs: dict, heights=(-27, 0, 30)) -> str:
    """The paper's Table 2 on the Source model: Car AP3D / APBEV (Moderate, IoU 0.7) after replacing
    the predicted parameters by the nearest GT's (within 4 m); the median over seeds."""
    per = {}
    for (method, seed, h), path in docs.items():
        if method != "source" or h not in heights or not Path(path).is_file():
            continue
        ea = json.loads(Path(path).read_text()).get("error_analysis")
        for combo, v in (ea or {}).items():
            for metric in ("3d", "bev"):
                per.setdefault((combo, metric, h), []).append(v[metric])
    order = ("x", "y", "z", "l", "w", "h", "ry")  # the paper's row order: none, single ones, then groups

    def rank(combo):
        parts = [] if combo == "none" else combo.split("+")
        return len(parts), [order.index(p) if p in order else len(order) for p in parts]

    combos = sorted(dict.fromkeys(k[0] for k in per), key=rank)
    hs = _hs(heights)
    lines = [f"| GT replaced | AP3D@0.7 at {hs} in | APBEV@0.7 at {hs} in |", "| --- | --- | --- |"]
    for c in combos:
        cells = [" / ".join(_cell(per.get((c, m, h), []), 2) for h in heights) for m in ("3d", "bev")]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def method_styles(methods) -> dict[str, dict]:
    """A distinct matplotlib style per method, for up to 20: tab20's ten dark hues with solid lines,
    then its ten light ones dashed with another marker (the default cycle repeats after ten)."""
    from matplotlib import colormaps

    tab20 = colormaps["tab20"].colors
    order = [*range(0, 20, 2), *range(1, 20, 2)]
    styles = {}
    for i, m in enumerate(methods):
        light = i % 20 >= 10
        styles[m] = {"color": tab20[order[i % 20]], "linestyle": "--" if light else "-", "marker": "^" if light else "o"}
    return styles


def plot_against_height(rows: list[dict], path: Path, key: str, ylabel: str) -> None:
    """One line per method (the median over seeds) against the height change (paper figure 7)."""
    fig, ax = new_figure((7.5, 4))
    styles = method_styles(dict.fromkeys(r["method"] for r in rows))
    for m, style in styles.items():
        hs = sorted({int(r["dh_inches"]) for r in rows if r["method"] == m})
        ys = []
        for h in hs:
            vals = [float(r[key]) for r in rows if r["method"] == m and int(r["dh_inches"]) == h]
            vals = [v for v in vals if v == v]
            ys.append(statistics.median(vals) if vals else float("nan"))
        # the Oracle is one model per height: points, not a line through heights it was not tested at
        if m == "oracle":
            style = {**style, "marker": "s", "linestyle": "none"}
        ax.plot(hs, ys, label=m, **style)
    ax.set_xlabel("height change dH (inches)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def plot_analysis(docs: dict, path: Path, key: str, xlabel: str, heights) -> None:
    """Car AP3D@0.7 Moderate against GT distance or IoU threshold (paper figures 9, 10), one panel
    per height, one line per method (median over seeds)."""
    fig, axes = new_figure((4.5 * len(heights), 3.6), ncols=len(heights), squeeze=False)
    methods = list(dict.fromkeys(k[0] for k in docs))
    styles = method_styles(methods)
    for ax, h in zip(axes[0], heights):
        for m in methods:
            curves = [json.loads(Path(p).read_text()).get(key) for (mm, _, hh), p in docs.items()
                      if mm == m and hh == h and Path(p).is_file()]
            curves = [c for c in curves if c]
            if not curves:
                continue
            xs = list(curves[0])
            ax.plot(range(len(xs)), [statistics.median(c[x] for c in curves) for x in xs], label=m, **styles[m])
            ax.set_xticks(range(len(xs)), xs)
        ax.set_title(f"dH = {h:+d} in" if h else "dH = 0")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("Car AP3D Moderate (%)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def qualitative_figure(data_root, dh_inches: int, pred_dirs: dict, out: Path, *, min_score: float = 0.3) -> None:
    """The validation frame with the most Moderate cars at ``dh_inches``: GT and each method's boxes,
    image and bird's-eye view (paper figure 11)."""
    from ..data import MultiHeightDataset, read_label
    from ..data.kitti import DETECTION_CLASSES, shift_objects
    from ..eval.kitti_ap import within_difficulty
    from ..viz import draw_scene

    ds = MultiHeightDataset(data_root, split="val", dh_inches=dh_inches)

    def moderate(s):
        return sum(1 for o in s.objects if o.cls == "Car" and within_difficulty(o, "moderate"))

    best = max(range(len(ds)), key=lambda i: (moderate(ds[i]), -i))
    s = ds[best]
    groups = {"GT": [o for o in s.objects if o.cls in DETECTION_CLASSES]}
    for name, d in pred_dirs.items():
        p = Path(d) / f"{s.frame_id}.txt"
        groups[name] = [o for o in read_label(p, with_score=True) if o.score >= min_score] if p.is_file() else []
    groups = {k: shift_objects(v, s.calib.offset_m) for k, v in groups.items()}  # into the camera's frame
    draw_scene(s.image, s.camera, groups, out,
               title=f"val {s.frame_id} at dH = {dh_inches:+d} in (camera {s.cam_height_m:.3f} m), score >= {min_score}")
