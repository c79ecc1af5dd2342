"""The camera height and horizon from objects on the ground (geometry.height), and the pitch form."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from charm3r.geometry import Camera, ground_depth_lemma1, ground_depth_pitch, pitch_rotation, project_points
from charm3r.geometry import box2d_of_corners, box3d_corners
from charm3r.geometry.height import box_camera_heights, fit_box_camera_height, fit_camera_height

K = np.array([[353.9, 0.0, 224.0], [0.0, 353.9, 80.0], [0.0, 0.0, 1.0]])
finite = dict(allow_nan=False, allow_infinity=False)


def standing(rng, n, cam, h3d_mean=1.53):
    """Vertical segments of height ~h3d standing on the ground, seen by ``cam``: (v_bottom, h2d, h3d)."""
    H = cam.cam_height_m
    x, z = rng.uniform(-10, 10, n), rng.uniform(6, 60, n)
    h3d = h3d_mean * rng.uniform(0.9, 1.1, n)
    bottom = project_points(cam.world_to_cam(np.stack([x, np.full(n, H), z], 1)), cam.K)[:, 1]
    top = project_points(cam.world_to_cam(np.stack([x, H - h3d, z], 1)), cam.K)[:, 1]
    return bottom, bottom - top, h3d


@pytest.mark.parametrize("H", [1.511 - 0.686, 1.511, 1.511 + 0.762])
def test_exact_on_noise_free_objects_of_a_level_camera(H):
    # the principal point's row (the horizon) off the image centre, unknown to the fit
    K2 = K.copy()
    K2[1, 2] = 97.3
    v, h2d, h3d = standing(np.random.default_rng(0), 40, Camera.level(K2, H))
    est = fit_camera_height(v, h2d, h3d)
    assert est.height_m == pytest.approx(H, abs=1e-9) and est.horizon_v == pytest.approx(97.3, abs=1e-7)
    assert est.n_used == 40 and not est.fallback and est.pitch_rad(K2[1, 1], 97.3) == pytest.approx(0, abs=1e-9)
    known = fit_camera_height(v[:3], h2d[:3], h3d[:3], horizon=97.3)  # one image's few objects
    assert known.height_m == pytest.approx(H, abs=1e-9) and known.horizon_v == 97.3


def test_noisy_boxes_and_heights_with_outliers():
    rng = np.random.default_rng(1)
    H, n = 1.511, 300
    v, h2d, _ = standing(rng, n, Camera.level(K, H))
    h3d = np.full(n, 1.53)  # a class prior; the objects' true heights scatter 10% around it
    v = v + rng.normal(0, 1.0, n)  # 1 px box noise
    h2d = h2d + rng.normal(0, 1.0, n)
    bad = rng.random(n) < 0.1  # 10% wrong detections: anywhere, any size
    v[bad], h2d[bad] = rng.uniform(80, 192, bad.sum()), rng.uniform(5, 100, bad.sum())
    est = fit_camera_height(v, h2d, h3d)
    assert abs(est.height_m - H) < 0.03 and abs(est.horizon_v - 80.0) < 1.5
    assert abs(est.height_m - H) < 4 * est.height_se_m  # the stated spread covers the error
    assert est.n_used < n - bad.sum() // 2  # the outliers were left out
    level = fit_camera_height(v, h2d, h3d, horizon=80.0)
    assert abs(level.height_m - H) < 0.02 and abs(level.height_m - H) < 4 * level.height_se_m


@settings(max_examples=30, deadline=None)
@given(pitch_deg=st.floats(-3, 3, **finite), H=st.floats(0.8, 2.4, **finite))
def test_pitched_camera_gives_its_pitch_and_height(pitch_deg, H):
    # the line holds to first order in the pitch: within a few millimetres and hundredths of a degree
    cam = Camera.level(K, H, math.radians(pitch_deg))
    v, h2d, h3d = standing(np.random.default_rng(2), 200, cam)
    est = fit_camera_height(v, h2d, h3d)
    assert math.degrees(est.pitch_rad(K[1, 1], K[1, 2])) == pytest.approx(pitch_deg, abs=0.05)
    assert est.height_m == pytest.approx(H, abs=0.01)


def boxes_on_the_ground(rng, n, H, K_):
    """2D boxes of random 3D boxes (cars to vans, any heading) on the ground before a level camera of
    height ``H``: (v_bottom, v_top, h3d, half depth extent)."""
    dims = np.stack([rng.uniform(1.3, 2.2, n), rng.uniform(1.5, 2.0, n), rng.uniform(3.5, 5.5, n)], 1)
    ry = rng.uniform(-np.pi, np.pi, n)
    loc = np.stack([rng.uniform(-8, 8, n), np.full(n, H), rng.uniform(8, 50, n)], 1)
    box, ok = box2d_of_corners(box3d_corners(loc, dims, ry), K_)
    assert ok.all()
    half = dims[:, 2] / 2 * np.abs(np.sin(ry)) + dims[:, 1] / 2 * np.abs(np.cos(ry))
    return box[:, 3], box[:, 1], dims[:, 0], half


@pytest.mark.parametrize("H", [1.511 - 0.686, 1.511, 1.511 + 0.762])  # below, about at and above the roofs
def test_box_reading_is_exact_on_the_boxes_of_3d_boxes(H):
    K2 = K.copy()
    K2[1, 2] = 97.3
    v, top, h3d, half = boxes_on_the_ground(np.random.default_rng(3), 60, H, K2)
    per = box_camera_heights(v - 97.3, top - 97.3, h3d, half, K2[1, 1])
    np.testing.assert_allclose(per, H, atol=1e-9)
    level = fit_box_camera_height(v, top, h3d, half, K2[1, 1], horizon=97.3)
    assert level.height_m == pytest.approx(H, abs=1e-9) and not level.fallback
    # the horizon unknown: found where the objects agree, to a thousandth of a pixel
    est = fit_box_camera_height(v, top, h3d, half, K2[1, 1])
    assert est.horizon_v == pytest.approx(97.3, abs=1e-3) and est.height_m == pytest.approx(H, abs=1e-4)
    # the segment's line on the same boxes: biased where the camera looks down on the roofs
    line = fit_camera_height(v, v - top, h3d)
    if H > 2.2:
        assert abs(line.height_m - H) > 0.05


def test_box_reading_on_noisy_boxes():
    # 1 px box noise: the horizon within half a pixel and with it the height within 3 cm (0.4 px
    # of horizon is 2.7 cm here); with the horizon known, within 1 cm and the stated spread
    rng = np.random.default_rng(4)
    H = 2.273
    v, top, h3d, half = boxes_on_the_ground(rng, 400, H, K)
    v, top = v + rng.normal(0, 1.0, 400), top + rng.normal(0, 1.0, 400)
    est = fit_box_camera_height(v, top, h3d, half, K[1, 1])
    assert abs(est.height_m - H) < 0.03 and abs(est.horizon_v - 80.0) < 0.5
    level = fit_box_camera_height(v, top, h3d, half, K[1, 1], horizon=80.0)
    assert abs(level.height_m - H) < 0.01 and abs(level.height_m - H) < 4 * level.height_se_m
    # one prior for heights that scatter +-25% (the objects' mean height): with the horizon known the
    # scatter averages out, exactly on clean boxes (the implied heights' mean is the true one) and
    # within a centimetre with the box noise; the segment's line does not. Fitting the horizon too,
    # the scatter hides the trend with distance that places it, and a folder fit is off by several cm
    clean_v, clean_top, _, _ = boxes_on_the_ground(np.random.default_rng(4), 400, H, K)
    prior = np.full(400, h3d.mean())
    assert fit_box_camera_height(clean_v, clean_top, prior, half, K[1, 1], horizon=80.0).height_m == pytest.approx(H, abs=1e-9)
    assert abs(fit_box_camera_height(v, top, prior, half, K[1, 1], horizon=80.0).height_m - H) < 0.01
    assert abs(fit_camera_height(v, v - top, prior).height_m - H) > 0.2
    assert abs(fit_box_camera_height(v, top, prior, half, K[1, 1]).height_m - H) > 0.03


def test_too_few_objects_fall_back_to_the_default():
    est = fit_camera_height([120.0, 130.0], [20.0, 30.0], [1.5, 1.5], default_height_m=1.65, default_horizon=80.0)
    assert est.fallback and est.height_m == 1.65 and est.horizon_v == 80.0 and "2 usable objects" in est.reason
    # non-positive or non-finite heights are not objects
    est = fit_camera_height([120.0, 130.0, 140.0], [20.0, 0.0, np.nan], [1.5, 1.5, 1.5], horizon=80.0)
    assert est.fallback and math.isnan(est.height_m) and est.n_objects == 3
    with pytest.raises(ValueError, match="differ in length"):
        fit_camera_height([1.0], [1.0, 2.0], [1.0])


@settings(max_examples=200, deadline=None)
@given(u=st.floats(0, 447, **finite), v=st.floats(0, 191, **finite), H=st.floats(0.3, 3.0, **finite),
       pitch_deg=st.floats(-8, 8, **finite))
def test_pitch_form_equals_lemma1_with_the_same_rotation(u, v, H, pitch_deg):
    d = math.radians(pitch_deg)
    z1 = ground_depth_lemma1(np.float64(u), np.float64(v), K, pitch_rotation(d), np.zeros(3), H)
    zp = ground_depth_pitch(np.float64(v), K[1, 1], K[1, 2], H, d)
    if abs(zp) < 1e6:  # away from the horizon, where both are infinite
        assert zp == pytest.approx(z1, rel=1e-9)


@settings(max_examples=100, deadline=None)
@given(est=st.lists(st.floats(0.3, 3.0, **finite), min_size=2, max_size=5, unique=True),
       gaps=st.lists(st.floats(0.05, 0.8, **finite), min_size=5, max_size=5), t=st.floats(0.0, 1.0, **finite))
def test_height_calibration_passes_through_its_points_and_is_linear_between(est, gaps, t):
    from charm3r.engine.height import HeightCalibration

    est = sorted(est)
    if min(np.diff(est)) < 1e-3:  # points this close make the slope ill-conditioned, not wrong
        return
    true = list(0.5 + np.cumsum(gaps[:len(est)]))
    cal = HeightCalibration(estimated_m=tuple(est), true_m=tuple(true))
    for e, h in zip(est, true):
        assert cal(e) == pytest.approx(h, abs=1e-9)
    # between two points: the same fraction of the way in the true heights
    mid = est[0] + t * (est[1] - est[0])
    assert cal(mid) == pytest.approx(true[0] + t * (true[1] - true[0]), abs=1e-9)
    # past the ends: along the end segments
    below, above = est[0] - 0.2, est[-1] + 0.2
    assert cal(below) == pytest.approx(true[0] - 0.2 * (true[1] - true[0]) / (est[1] - est[0]), abs=1e-9)
    assert cal(above) == pytest.approx(true[-1] + 0.2 * (true[-1] - true[-2]) / (est[-1] - est[-2]), abs=1e-9)


def test_height_calibration_undoes_a_linear_drift_toward_the_training_height():
    """An estimator that reports H0 + k (H - H0) (k < 1: pulled toward the training height H0)
    is exact at every height once calibrated at two of them."""
    from charm3r.engine.height import HeightCalibration
    from charm3r.geometry import HeightEstimate

    H0, k = 1.511, 0.85
    drift = lambda H: H0 + k * (H - H0)  # noqa: E731
    cal = HeightCalibration(estimated_m=(drift(0.8252), drift(2.273)), true_m=(0.8252, 2.273))
    for H in (0.6, 0.9014, 1.511, 1.9682, 2.6):
        assert cal(drift(H)) == pytest.approx(H, abs=1e-12)
    # apply: the height mapped back and its standard error scaled by 1 / k; a fallback left alone
    ests = [HeightEstimate(drift(2.1206), 80.0, 0.01, 0.0, 40, 35),
            HeightEstimate(1.7, 80.0, math.nan, math.nan, 2, 0, fallback=True, reason="2 usable objects")]
    done = cal.apply(ests)
    assert done[0].height_m == pytest.approx(2.1206) and done[0].height_se_m == pytest.approx(0.01 / k)
    assert done[0].n_used == 35 and done[1] is ests[1]


def test_height_calibration_rejects_what_cannot_be_mapped_back(tmp_path):
    from charm3r.engine.height import HeightCalibration
    from charm3r.errors import Charm3rError

    with pytest.raises(ValueError, match="rise in both"):  # a higher camera estimated lower
        HeightCalibration(estimated_m=(1.2, 1.1), true_m=(0.8, 2.3))
    with pytest.raises(ValueError, match=">= 2"):
        HeightCalibration(estimated_m=(1.2,), true_m=(0.8,))
    with pytest.raises(ValueError, match="> 0 m and finite"):
        HeightCalibration(estimated_m=(1.2, math.nan), true_m=(0.8, 2.3))
    bad = tmp_path / "cal.json"
    bad.write_text('{"estimated_m": [1.0, 2.0]}')
    with pytest.raises(Charm3rError, match="cal.json: not a height calibration"):
        HeightCalibration.load(bad)
    good = tmp_path / "good.json"
    good.write_text('{"estimated_m": [1.0, 2.0], "true_m": [0.9, 2.2], "checkpoint": "m.pt"}')
    assert HeightCalibration.load(good) == HeightCalibration(estimated_m=(1.0, 2.0), true_m=(0.9, 2.2))
