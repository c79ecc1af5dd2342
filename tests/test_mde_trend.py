"""scripts/mde_trend.py: the MDE per height, its scene bootstrap and the slope's verdict, on
hand-made label and prediction folders whose errors are known."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from charm3r.data import Object3D, write_label
from charm3r.errors import ConfigError

_SPEC = importlib.util.spec_from_file_location("mde_trend", Path(__file__).parents[1] / "scripts" / "mde_trend.py")
mde_trend = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(mde_trend)


def _car(x1, z, score=None):
    return Object3D("Car", box2d=(x1, 80, x1 + 40, 110), dims_hwl=(1.5, 1.7, 4.2), location=(0, 1.5, z),
                    score=score)


def _folders(tmp_path, error_of, *, method="m", heights=(-10, 0, 10), scenes=2):
    """Two scenes, two cars each, at heights -10 / 0 / +10; a prediction's depth is off by
    ``error_of(dh, scene, car)``; a third prediction per frame scores below the MDE's 0.2 floor."""
    data, runs = tmp_path / "data", tmp_path / "runs"
    for dh in heights:
        (data / f"height{dh}" / "validation" / "label").mkdir(parents=True, exist_ok=True)
        (runs / "tests" / method / f"height{dh}" / "data").mkdir(parents=True)
        for scene in range(scenes):
            name = f"{scene:06d}.txt"
            write_label(data / f"height{dh}" / "validation" / "label" / name, [_car(100, 10.0), _car(300, 20.0)])
            write_label(runs / "tests" / method / f"height{dh}" / "data" / name,
                        [_car(100, 10.0 + error_of(dh, scene, 0), 0.9), _car(300, 20.0 + error_of(dh, scene, 1), 0.9),
                         _car(300, 25.0, 0.1)])
    return runs, data


def test_an_exact_linear_error_gives_its_slope_and_a_zero_width_interval(tmp_path):
    runs, data = _folders(tmp_path, lambda dh, scene, car: 0.02 * dh)
    rows, (slope, lo, hi) = mde_trend.trend(runs, data, "m", boot=200, seed=0)
    assert [(h, n) for h, n, *_ in rows] == [(-10, 4), (0, 4), (10, 4)]  # the low-score box is not matched
    for h, _, mde, a, b in rows:
        assert mde == pytest.approx(0.02 * h, abs=1e-4) and a == pytest.approx(mde) and b == pytest.approx(mde)
    assert slope == pytest.approx(0.02, abs=1e-5) and lo == pytest.approx(0.02, abs=1e-5)
    assert "| m | +0.200 (+0.200 .. +0.200) | 4 | rising |" in mde_trend.report(runs, data, ["m"], boot=200, seed=0)


def test_the_bootstrap_resamples_whole_scenes_across_heights(tmp_path):
    # scene 0 is off by +1 m at every height, scene 1 by -1 m: each height's MDE is 0, and a draw of
    # scenes moves every height together, so the slope stays 0 in every draw while each MDE's
    # interval spans the two scenes
    runs, data = _folders(tmp_path, lambda dh, scene, car: 1.0 if scene == 0 else -1.0)
    rows, (slope, lo, hi) = mde_trend.trend(runs, data, "m", boot=400, seed=1)
    for _, _, mde, a, b in rows:
        assert mde == pytest.approx(0.0, abs=1e-4) and a == pytest.approx(-1.0, abs=1e-4) and b == pytest.approx(1.0, abs=1e-4)
    assert slope == pytest.approx(0.0, abs=1e-6) and lo == pytest.approx(0.0, abs=1e-6) and hi == pytest.approx(0.0, abs=1e-6)
    assert "flat (holds 0)" in mde_trend.report(runs, data, ["m"], boot=400, seed=1)


def test_a_prediction_without_its_label_is_named(tmp_path):
    runs, data = _folders(tmp_path, lambda dh, scene, car: 0.0)
    (data / "height0" / "validation" / "label" / "000001.txt").unlink()
    with pytest.raises(ConfigError, match="000001.txt: no label"):
        mde_trend.trend(runs, data, "m", boot=100, seed=0)
    np.testing.assert_equal(mde_trend.tested_heights(runs, "m"), [-10, 0, 10])


def test_pooled_sets_add_their_scenes_at_the_heights_they_hold(tmp_path):
    # set A: 2 scenes at -10 / 0 / +10, off by 0.02 m per inch; set B: 3 more scenes at -10 only,
    # off by +1 m. At -10 the pooled MDE is (4 * -0.2 + 6 * 1.0) / 10 = +0.52 on n = 10; elsewhere A's
    a = _folders(tmp_path / "a", lambda dh, scene, car: 0.02 * dh)
    b = _folders(tmp_path / "b", lambda dh, scene, car: 1.0, heights=(-10,), scenes=3)
    rows, _ = mde_trend.trend([a[0], b[0]], [a[1], b[1]], "m", boot=300, seed=0)
    assert [(h, n) for h, n, *_ in rows] == [(-10, 10), (0, 4), (10, 4)]
    assert rows[0][2] == pytest.approx(0.52, abs=1e-4) and rows[2][2] == pytest.approx(0.2, abs=1e-4)
    # the bootstrap draws each set's scenes from that set, as many as it holds
    w = mde_trend.draw_weights([2, 3], boot=50, seed=0)
    assert (w[:, :2].sum(1) == 2).all() and (w[:, 2:].sum(1) == 3).all()
    assert "(scenes pooled)" in mde_trend.report([a[0], b[0]], [a[1], b[1]], ["m"], boot=100, seed=0)


def test_the_median_over_seeds_is_taken_per_height(tmp_path):
    # three "seeds" off by 0.01 / 0.05 / 0.02 m per inch: the median curve is 0.02 m per inch exactly,
    # and the median's n is the smallest count (seed s2 drops its second car everywhere)
    runs = data = None
    for name, a in (("s0", 0.01), ("s1", 0.05), ("s2", 0.02)):
        runs, data = _folders(tmp_path, lambda dh, scene, car, a=a: a * dh, method=name)
    for h in (-10, 0, 10):
        for scene in range(2):
            write_label(runs / "tests" / "s2" / f"height{h}" / "data" / f"{scene:06d}.txt", [_car(100, 10.0 + 0.02 * h, 0.9)])
    rows, (slope, lo, hi) = mde_trend.median_trend(runs, data, ["s0", "s1", "s2"], boot=200, seed=0)
    assert [(h, n) for h, n, *_ in rows] == [(-10, 2), (0, 2), (10, 2)]
    for h, _, mde, a, b in rows:
        assert mde == pytest.approx(0.02 * h, abs=1e-4) and a == pytest.approx(mde, abs=1e-4)
    assert slope == pytest.approx(0.02, abs=1e-5) and lo == pytest.approx(0.02, abs=1e-5)
    text = mde_trend.report(runs, data, [], boot=200, seed=0, medians={"g": ["s0", "s1", "s2"]})
    assert "| g: median of s0, s1, s2 | +0.200 (+0.200 .. +0.200) | 2 | rising |" in text
