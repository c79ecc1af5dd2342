"""The README's study tables are copies of the committed report files, so a hand-edit that drifts
from ``table.md`` (a digit mistyped, a part landed but its row not updated) fails here."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RANGE = re.compile(r" \([^()]*\.\.[^()]*\)")  # the seeds' range after a median: " (0.51..1.01)"

# README section heading -> the report whose table its "method | AP3D@0.7 ..." table copies
SECTIONS = {
    "### Results: the height study on the recipe (issue 13)": "docs/results/study/table.md",
    "### Results: the height study on the 0.15 m humps (issue 13)":
        "docs/results/study-humps015/table.md",
    "### Results: the humps study with the ground branch's own uncertainty (issue 13)":
        "docs/results/study-humps015-row/table.md",
}


def table_rows(lines):
    """{method: [cells]} of the markdown table rows in ``lines`` (header and rule rows left out)."""
    rows = {}
    for line in lines:
        if not line.startswith("| ") or line.startswith("| ---") or line.startswith("| method"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def section(readme, heading):
    lines = readme.splitlines()
    start = lines.index(heading)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("### ")), len(lines))
    return lines[start + 1:end]


@pytest.mark.parametrize("heading", sorted(SECTIONS))
def test_readme_results_table_is_the_report_medians(heading):
    readme = (ROOT / "README.md").read_text()
    report = (ROOT / SECTIONS[heading]).read_text()
    ours = {m: [RANGE.sub("", c) for c in cells] for m, cells in table_rows(report.splitlines()).items()}
    shown = {m: cells for m, cells in table_rows(section(readme, heading)).items() if m in ours}
    # the README shows at least Source and CHARM3R, and every method it shows is the report's row
    assert {"source", "charm3r"} <= set(shown), heading
    for method, cells in shown.items():
        assert cells == ours[method], f"README {heading!r}, row {method!r} differs from {SECTIONS[heading]}"


def test_range_strip_keeps_medians():
    # the regex must remove only the parenthesised ranges, never a median or its sign
    cell = "+1.61 (+1.58..+1.63) / -0.06 (-0.12..+0.01) / -1.50 (-1.57..-1.43)"
    assert RANGE.sub("", cell) == "+1.61 / -0.06 / -1.50"
