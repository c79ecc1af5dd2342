import math

import numpy as np
import pytest

from charm3r.data import Object3D
from charm3r.data.targets import TargetConfig, build_targets, gaussian_radius
from charm3r.geometry import project_points

K = np.array([[353.9, 0, 224], [0, 353.9, 80], [0, 0, 1.0]])


def obj(cls="Car", box=(100.0, 90.0, 180.0, 140.0), z=12.0, occ=0, trunc=0.0):
    return Object3D(cls, trunc, occ, -1.6, list(box), [1.5, 1.8, 4.2], [1.0, 1.511, z], -1.52)


def test_peak_offsets_and_3d_centre():
    t = build_targets([obj()], K, (192, 448), TargetConfig(heatmap_centre="2d"))
    # 2D centre (140, 115) -> stride-4 cell (35, 28) with offset (0, 0.75)
    assert t["mask"].sum() == 1 and t["index"][0] == 28 * 112 + 35
    np.testing.assert_allclose(t["offset2d"][0], [0.0, 0.75])
    assert t["heatmap"][0, 28, 35] == 1.0 and t["heatmap"][0].max() == 1.0 and t["heatmap"][1:].max() == 0
    np.testing.assert_allclose(t["size2d"][0], [80, 50])
    uc, vc = project_points(np.array([1.0, 1.511 - 0.75, 12.0]), K)
    np.testing.assert_allclose(t["offset3d"][0], [(uc - 140) / 80, (vc - 115) / 50], rtol=1e-6)
    k, r = int(t["heading_bin"][0]), float(t["heading_res"][0])
    assert math.cos(k * math.pi / 6 + r - (-1.6)) == pytest.approx(1.0)


def test_heatmap_at_the_projected_3d_centre():
    t = build_targets([obj()], K, (192, 448))  # the default, as the authors' configs
    uc, vc = project_points(np.array([1.0, 1.511 - 0.75, 12.0]), K)
    cu, cv = int(uc // 4), int(vc // 4)
    assert t["index"][0] == cv * 112 + cu and t["heatmap"][0, cv, cu] == 1.0
    # the 2D box centre is regressed relative to that cell
    np.testing.assert_allclose(t["offset2d"][0], [140 / 4 - cu, 115 / 4 - cv], rtol=1e-6)
    np.testing.assert_allclose(t["bottom_v"][0], project_points(np.array([1.0, 1.511, 12.0]), K)[1], rtol=1e-6)
    # an object whose 3D centre projects off the map is no target
    off = obj(box=(0.0, 90.0, 30.0, 140.0))
    off.location = np.array([-12.0, 1.511, 6.0])
    assert build_targets([off], K, (192, 448))["mask"].sum() == 0


def test_off_map_clip_keeps_what_drop_drops():
    """``off_map: clip`` (the cpu-era behaviour) keeps an off-map centre at the edge cell, truncated
    toward 0: u = 353.9 * -12 / 6 + 224 = -483.8 px -> cell -120.95 -> 0; v = 353.9 * 0.761 / 6 + 80
    = 124.886 px -> cell 31.22 -> 31. A box of no area is kept as well."""
    off = obj(box=(0.0, 90.0, 30.0, 140.0))
    off.location = np.array([-12.0, 1.511, 6.0])
    t = build_targets([off], K, (192, 448), TargetConfig(off_map="clip"))
    assert t["mask"].sum() == 1 and t["index"][0] == 31 * 112 + 0 and t["heatmap"][0, 31, 0] == 1.0
    np.testing.assert_allclose(t["offset2d"][0], [15 / 4 - 0, 115 / 4 - 31], rtol=1e-6)
    flat = obj(box=(100.0, 90.0, 100.0, 140.0))  # no width
    cfg2d = dict(heatmap_centre="2d", filter_on="augmented")
    assert build_targets([flat], K, (192, 448), TargetConfig(**cfg2d))["mask"].sum() == 0
    assert build_targets([flat], K, (192, 448), TargetConfig(off_map="clip", **cfg2d))["mask"].sum() == 1
    with pytest.raises(ValueError, match="off_map"):
        TargetConfig(off_map="keep")


def test_an_object_shrunk_by_a_crop_stays_a_positive():
    """GUP filters the original labels: a 30 px car zoomed out to 18 px is still a target."""
    from charm3r.data import Calibration, Sample
    from charm3r.geometry import Camera
    from charm3r.train.data import TrainSet

    class One:
        def __init__(self, o):
            self.sample = Sample("000000", None, Calibration(P2=np.c_[K, np.zeros(3)]),
                                 Camera.level(K, 1.511), [o])
            self.sample.__dict__["image"] = np.zeros((192, 448, 3), np.uint8)

        def __len__(self):
            return 1

        def __getitem__(self, i):
            return self.sample

    car = obj(box=(200.0, 85.0, 250.0, 115.0), z=30.0)  # 30 px tall
    counts = {}
    for rule in ("original", "augmented"):
        # the warp here is the resize to a half-size input (deterministic); a crop's zoom acts the same
        ts = TrainSet([One(car)], input_wh=(224, 96), augment=None, targets=TargetConfig(filter_on=rule), seed=0)
        item = ts[(0, 0)]
        counts[rule] = int(item["mask"].sum())
        if counts[rule]:
            assert float(item["box2d"][0, 3] - item["box2d"][0, 1]) == pytest.approx(15.0, abs=0.01)
    assert counts == {"original": 1, "augmented": 0}


def test_recipe_filters():
    objs = [obj(cls="Van"), obj(box=(0, 0, 50, 20)), obj(trunc=0.6), obj(occ=3), obj(z=1.5), obj(cls="Cyclist")]
    t = build_targets(objs, K, (192, 448))
    assert t["mask"].sum() == 1 and t["cls"][0] == 2


def test_gaussian_radius_hand_value():
    # CenterNet's third case governs a 20 x 40 box at IoU 0.7:
    # (-b3 + sqrt(b3^2 - 4 a3 c3)) / 2 with a3 = 2.8, b3 = -84, c3 = -240
    assert gaussian_radius(20, 40) == pytest.approx((-84 + math.sqrt(84 ** 2 + 4 * 2.8 * 240)) / 2)
