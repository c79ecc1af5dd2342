import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from charm3r.eval.iou import bev_corners, bev_intersection, bev_iou, box2d_overlap, iou_3d
from charm3r.geometry import box3d_corners

finite = dict(allow_nan=False, allow_infinity=False)
bev_box = st.tuples(st.floats(-5, 5, **finite), st.floats(-5, 5, **finite), st.floats(0.3, 6, **finite),
                    st.floats(0.3, 3, **finite), st.floats(-math.pi, math.pi, **finite))


@settings(max_examples=300, deadline=None)
@given(a=bev_box, b=bev_box)
def test_iou_properties(a, b):
    a, b = np.array([a]), np.array([b])
    assert bev_iou(a, a)[0, 0] == pytest.approx(1.0, abs=1e-9)
    ab, ba = bev_iou(a, b)[0, 0], bev_iou(b, a)[0, 0]
    assert ab == pytest.approx(ba, abs=1e-9)
    assert 0.0 <= ab <= 1.0 + 1e-9


def test_disjoint_boxes_have_zero_iou():
    a = np.array([[0.0, 0.0, 4.0, 2.0, 0.3]])
    b = np.array([[10.0, 0.0, 4.0, 2.0, -1.0]])
    assert bev_iou(a, b)[0, 0] == 0.0
    # touching only along an edge: zero area
    c = np.array([[4.0, 0.0, 4.0, 2.0, 0.0]])
    assert bev_iou(np.array([[0.0, 0.0, 4.0, 2.0, 0.0]]), c)[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_square_rotated_by_90_degrees_is_itself():
    a = np.array([[1.0, 2.0, 3.0, 3.0, 0.2]])
    b = a.copy()
    b[0, 4] += math.pi / 2
    assert bev_iou(a, b)[0, 0] == pytest.approx(1.0, abs=1e-12)
    # a 2x1 rectangle turned 90 degrees about its centre overlaps itself in a 1x1 square: 1 / 3
    r = np.array([[0.0, 0.0, 2.0, 1.0, 0.0]])
    r90 = r.copy()
    r90[0, 4] = math.pi / 2
    assert bev_iou(r, r90)[0, 0] == pytest.approx(1 / 3)


def test_square_rotated_by_45_degrees_known_area():
    # unit square and itself rotated 45 deg about the centre: a regular octagon of area 2(sqrt 2 - 1)
    a = np.array([[0.0, 0.0, 1.0, 1.0, 0.0]])
    b = np.array([[0.0, 0.0, 1.0, 1.0, math.pi / 4]])
    assert bev_intersection(a, b)[0, 0] == pytest.approx(2 * (math.sqrt(2) - 1), abs=1e-12)


def test_agrees_with_shapely_on_random_pairs():
    rng = np.random.default_rng(0)
    n = 4000
    a = np.c_[rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(0.5, 5, n), rng.uniform(0.5, 3, n),
              rng.uniform(-math.pi, math.pi, n)]
    b = np.c_[rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(0.5, 5, n), rng.uniform(0.5, 3, n),
              rng.uniform(-math.pi, math.pi, n)]
    ca, cb = bev_corners(a), bev_corners(b)
    ref = np.empty(n)
    for i in range(n):
        pa, pb = Polygon(ca[i]), Polygon(cb[i])
        inter = pa.intersection(pb).area
        ref[i] = inter / (pa.area + pb.area - inter)
    ours = np.array([bev_iou(a[i:i + 1], b[i:i + 1])[0, 0] for i in range(n)])
    assert (ref > 0).mean() > 0.3
    np.testing.assert_allclose(ours, ref, atol=1e-6, rtol=0)


def test_bev_corners_match_box3d_corners_footprint():
    box = np.array([[1.0, 20.0, 4.2, 1.8, 0.7]])
    c3 = box3d_corners(np.array([1.0, 1.5, 20.0]), np.array([1.5, 1.8, 4.2]), np.array(0.7))
    np.testing.assert_allclose(bev_corners(box)[0], c3[:4][:, [0, 2]])


def test_iou_3d_height_overlap():
    a = np.array([[0.0, 1.5, 10.0, 1.5, 1.6, 4.0, 0.3]])
    b = a.copy()
    b[0, 1] += 0.3
    assert iou_3d(a, b)[0, 0] == pytest.approx(1.2 / 1.8)
    b[0, 1] += 2.0
    assert iou_3d(a, b)[0, 0] == 0.0
    assert iou_3d(a, a)[0, 0] == pytest.approx(1.0)


def test_box2d_overlap_criteria():
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 0.0, 15.0, 10.0]])
    assert box2d_overlap(a, b)[0, 0] == pytest.approx(50 / 150)
    assert box2d_overlap(a, b, criterion=0)[0, 0] == pytest.approx(0.5)
    assert box2d_overlap(a, np.array([[0.0, 0.0, 20.0, 20.0]]), criterion=1)[0, 0] == pytest.approx(0.25)


def test_nested_rotated_and_degenerate_boxes():
    # a 1x1 square turned 30 degrees well inside a 4x4 one: the whole small square, either way round
    big = np.array([[0.0, 0.0, 4.0, 4.0, 0.0]])
    small = np.array([[0.3, -0.2, 1.0, 1.0, math.pi / 6]])
    assert bev_intersection(big, small)[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert bev_intersection(small, big)[0, 0] == pytest.approx(1.0, abs=1e-12)
    # a box of zero width has no area and overlaps nothing
    flat = np.array([[0.0, 0.0, 2.0, 0.0, 0.4]])
    assert bev_intersection(big, flat)[0, 0] == 0.0 and bev_intersection(flat, big)[0, 0] == 0.0
    # a corner of one square just touching the other's edge: zero area
    diamond = np.array([[2.0 + math.sqrt(0.5), 0.0, 1.0, 1.0, math.pi / 4]])
    assert bev_intersection(big, diamond)[0, 0] == pytest.approx(0.0, abs=1e-12)
