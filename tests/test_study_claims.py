"""scripts/study_claims.py: the issue's MDE targets on hand-made per-height results, including heights
where no detection matched (the MDE is NaN there, as `charm3r test` writes it)."""
import importlib.util
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location("study_claims", Path(__file__).parents[1] / "scripts" / "study_claims.py")
claims = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(claims)

HEIGHTS = [-27, -24, -18, -12, -6, 0, 6, 12, 18, 24, 30]


def _results(per_method: dict) -> "claims.Results":
    """A Results holding one seed per (method, height): per_method maps a method to {h: (mde, n)}."""
    res = object.__new__(claims.Results)
    res.by = {(m, h): [{"ap3d_70": 0.0, "ap3d_50": 0.0, "mde": mde, "n": n}] for m, rows in per_method.items()
              for h, (mde, n) in rows.items()}
    res.heights = sorted({h for _, h in res.by})
    return res


def _target(res, start: str) -> str:
    (row,) = [line for line in claims.targets(res) if line.startswith(f"| {start}")]
    return row


def test_a_rising_ground_trend_with_enough_matches_is_met():
    res = _results({"ground": {h: (0.01 * h, 60) for h in HEIGHTS}})  # 0.1 m per 10 in
    row = _target(res, "Ground-only")
    assert "slope +0.100 m per 10 in over the 11 heights with a match, min n 60" in row
    assert "no match" not in row and row.endswith("| **met** |")


def test_heights_without_a_match_are_named_and_the_target_is_not_met():
    rows = {h: (0.01 * h, 60) for h in HEIGHTS}
    rows[-27] = rows[-24] = (float("nan"), 0)
    row = _target(_results({"ground": rows}), "Ground-only")
    # the slope comes from the 9 heights with a match, still 0.1 m per 10 in, and prints no NaN
    assert "- at -27 to +0.30 at +30, slope +0.100 m per 10 in over the 9 heights with a match, min n 0" in row
    assert "no match at -27, -24" in row and "nan" not in row
    assert row.endswith("| not met |")


def test_a_height_where_only_some_seeds_match_is_named_with_their_mdes():
    # three seeds; at -18 seed 0 has no match, so the median over seeds is undefined there (NaN),
    # and the row says so with the two seeds' MDEs, instead of "no match"
    res = _results({"ground": {h: (0.01 * h, 60) for h in HEIGHTS}})
    for h in HEIGHTS:
        res.by["ground", h] = [dict(res.by["ground", h][0]) for _ in range(3)]
    res.by["ground", -27] = [{"ap3d_70": 0.0, "ap3d_50": 0.0, "mde": float("nan"), "n": 0}] * 3
    res.by["ground", -18][0].update(mde=float("nan"), n=0)
    res.by["ground", -18][1].update(mde=-1.19, n=2)
    res.by["ground", -18][2].update(mde=-0.61, n=3)
    row = _target(res, "Ground-only")
    assert "over the 9 heights with a match, min n 0; no match at -27" in row
    assert "; no median, a seed without a match, at -18 (2 of 3 seeds: -1.19, -0.61)" in row
    assert "no match at -27, -18" not in row and row.endswith("| not met |")


def test_the_charm3r_row_names_its_largest_error_past_a_missing_height():
    rows = {h: (0.05, 40) for h in HEIGHTS}
    rows[-27] = (float("nan"), 0)
    rows[12] = (-0.4, 40)
    row = _target(_results({"charm3r": rows}), "CHARM3R \\|MDE\\|")
    assert "largest -0.40 at +12; -27 / 0 / +30: - / +0.05 / +0.05; no match at -27" in row
    assert row.endswith("| not met |")


@pytest.mark.parametrize("worst, met", [(0.15, True), (0.16, False)])
def test_the_charm3r_bound_is_inclusive(worst, met):
    rows = {h: (0.05, 40) for h in HEIGHTS}
    rows[30] = (worst, 40)
    row = _target(_results({"charm3r": rows}), "CHARM3R \\|MDE\\|")
    assert row.endswith("| **met** |" if met else "| not met |")
