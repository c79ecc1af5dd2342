import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from charm3r.errors import GeometryError
from charm3r.geometry import (
    Camera,
    affine_intrinsics,
    alpha_from_rotation_y,
    backproject,
    box2d_of_corners,
    box3d_corners,
    ground_depth_lemma1,
    ground_depth_lemma2,
    ground_depth_pitch,
    heading_bin,
    heading_from_bin,
    height_from_gd_to_cam,
    pitch_rotation,
    pixel_shift_for_height_change,
    project_points,
    rotation_y_from_alpha,
)

K = np.array([[353.9, 0.0, 224.0], [0.0, 353.9, 80.0], [0.0, 0.0, 1.0]])
finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(u=st.floats(0, 447, **finite), v=st.floats(81, 191, **finite), H=st.floats(0.3, 3.0, **finite))
def test_lemma1_equals_lemma2_when_R_is_identity(u, v, H):
    z1 = ground_depth_lemma1(np.float64(u), np.float64(v), K, np.eye(3), np.zeros(3), H)
    z2 = ground_depth_lemma2(v, K[1, 1], K[1, 2], H)
    assert z1 == pytest.approx(z2, rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-20, 20, **finite), z=st.floats(1, 80, **finite), H=st.floats(0.3, 3.0, **finite),
       pitch_deg=st.floats(-8, 8, **finite))
def test_ground_depth_of_a_ground_pixel_is_its_depth(x, z, H, pitch_deg):
    cam = Camera.level(K, H, math.radians(pitch_deg))
    p_world = np.array([x, H, z])  # on the ground (level frame: ground is y = H)
    p_cam = cam.world_to_cam(p_world)
    if p_cam[2] < 0.5:
        return
    u, v = project_points(p_cam, K)
    z_lemma1 = ground_depth_lemma1(u, v, K, cam.R, cam.T, H)
    z_pitch = ground_depth_pitch(v, K[1, 1], K[1, 2], H, cam.pitch_rad)
    assert z_lemma1 == pytest.approx(p_cam[2], rel=1e-9)
    assert z_pitch == pytest.approx(p_cam[2], rel=1e-9)


def test_pitch_form_reduces_to_lemma2_at_zero_pitch():
    v = np.linspace(81, 191, 50)
    np.testing.assert_allclose(ground_depth_pitch(v, 353.9, 80.0, 1.5, 0.0), ground_depth_lemma2(v, 353.9, 80.0, 1.5))


def test_pitch_form_known_value():
    # camera 1.5 m up, pitched down 5 deg: the principal point's ray meets the ground at H / sin(d)
    d = math.radians(5)
    assert ground_depth_pitch(80.0, 353.9, 80.0, 1.5, d) == pytest.approx(1.5 / math.sin(d))


def test_lemma2_hand_value():
    # 100 px below the principal point with f = 353.9 and H = 1.511: z = 1.511 * 353.9 / 100
    assert ground_depth_lemma2(180.0, 353.9, 80.0, 1.511) == pytest.approx(5.347429)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-15, 15, **finite), y=st.floats(-2, 2, **finite), z=st.floats(2, 80, **finite),
       dh=st.floats(-0.7, 0.8, **finite))
def test_pixel_shift_equals_reprojection(x, y, z, dh):
    u0, v0 = project_points(np.array([x, y, z]), K)
    # raising the camera by dh moves a fixed world point dh further down in the camera frame
    u1, v1 = project_points(np.array([x, y + dh, z]), K)
    assert u1 == pytest.approx(u0, abs=1e-9)
    assert pixel_shift_for_height_change(v0, z, K[1, 1], dh) == pytest.approx(v1, abs=1e-9)


def test_ground_depth_torch_matches_numpy_and_has_gradients():
    v_np = np.array([100.0, 150.0, 190.0])
    u_np = np.array([10.0, 224.0, 400.0])
    v = torch.tensor(v_np, dtype=torch.float64, requires_grad=True)
    u = torch.tensor(u_np, dtype=torch.float64)
    R = torch.tensor(pitch_rotation(0.03))
    z_t = ground_depth_lemma1(u, v, torch.tensor(K), R, torch.zeros(3, dtype=torch.float64), 1.6)
    z_n = ground_depth_lemma1(u_np, v_np, K, pitch_rotation(0.03), np.zeros(3), 1.6)
    np.testing.assert_allclose(z_t.detach().numpy(), z_n, rtol=1e-12)
    assert torch.autograd.gradcheck(
        lambda vv: ground_depth_lemma1(u, vv, torch.tensor(K), R, torch.zeros(3, dtype=torch.float64), 1.6), (v,))
    assert torch.autograd.gradcheck(lambda vv: ground_depth_pitch(vv, 353.9, 80.0, 1.6, 0.02), (v,))


def test_project_backproject_round_trip():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-10, 10, 100), rng.uniform(-2, 2, 100), rng.uniform(1, 70, 100)]
    uv = project_points(pts, K)
    np.testing.assert_allclose(backproject(uv, pts[:, 2], K), pts, atol=1e-9)


def test_project_known_value_and_depth_check():
    np.testing.assert_allclose(project_points(np.array([1.0, 0.5, 10.0]), K), [224 + 35.39, 80 + 17.695])
    with pytest.raises(GeometryError, match="z > 0.1"):
        project_points(np.array([[0.0, 0.0, 0.05]]), K, min_depth_m=0.1)


def test_camera_validation():
    with pytest.raises(GeometryError, match="cam_height_m must be > 0"):
        Camera(K=K, cam_height_m=0.0)
    with pytest.raises(GeometryError, match="focal lengths must be > 0"):
        Camera(K=np.diag([-1.0, 1.0, 1.0]), cam_height_m=1.0)
    with pytest.raises(GeometryError, match=r"\(3, 3\) or \(3, 4\)"):
        Camera(K=np.eye(2), cam_height_m=1.0)
    with pytest.raises(GeometryError, match="NaN"):
        Camera(K=np.full((3, 3), np.nan), cam_height_m=1.0)


@pytest.mark.parametrize("pitch", [0.0, 0.05, -0.1])
def test_gd_to_cam_height_round_trip(pitch):
    cam = Camera.level(K, 1.73, pitch)
    g = cam.gd_to_cam()
    assert height_from_gd_to_cam(g) == pytest.approx(1.73)
    if pitch == 0.0:
        assert g[1, 3] == pytest.approx(1.73)
    # the ground point under the camera maps to the camera-frame point (0, H, 0) rotated
    np.testing.assert_allclose(g @ np.array([0, 0, 0, 1.0]), cam.world_to_cam(np.array([0, 1.73, 0])))
    assert cam.pitch_rad == pytest.approx(pitch)


def test_box_corners_known_values():
    c = box3d_corners(np.array([1.0, 1.5, 10.0]), np.array([1.5, 2.0, 4.0]), np.array(0.0))
    np.testing.assert_allclose(c[0], [3.0, 1.5, 11.0])
    np.testing.assert_allclose(c[6], [-1.0, 0.0, 9.0])
    # yaw of +pi/2: the front (+x) turns to -z
    c = box3d_corners(np.zeros(3), np.array([1.0, 2.0, 4.0]), np.array(math.pi / 2))
    np.testing.assert_allclose(c[0], [1.0, 0.0, -2.0], atol=1e-12)


def test_box2d_known_value_and_near_plane_clip():
    loc, dims = np.array([[0.0, 1.5, 10.0]]), np.array([[1.5, 2.0, 4.0]])
    corners = box3d_corners(loc, dims, np.array([0.0]))
    boxes, ok = box2d_of_corners(corners, K)
    # ry = 0: length along x (-2..2), width along z (9..11). Nearest face z = 9 gives the left,
    # right and bottom (y = 1.5) edges; the top (y = 0) projects to the principal row at any z
    np.testing.assert_allclose(boxes[0], [224 - 353.9 * 2 / 9, 80.0, 224 + 353.9 * 2 / 9, 80 + 353.9 * 1.5 / 9],
                               atol=1e-9)
    assert ok[0]
    # a box straddling the camera plane gets a finite box, clipped to the image
    corners = box3d_corners(np.array([[3.0, 1.5, 0.5]]), dims, np.array([0.0]))
    boxes, ok = box2d_of_corners(corners, K, image_size_wh=(448, 192))
    assert ok[0] and np.isfinite(boxes).all() and boxes[0, 2] == 447
    behind = box3d_corners(np.array([[0.0, 1.5, -10.0]]), dims, np.array([0.0]))
    assert not box2d_of_corners(behind, K)[1][0]


@settings(max_examples=200, deadline=None)
@given(ry=st.floats(-math.pi, math.pi - 1e-9, **finite), x=st.floats(-30, 30, **finite), z=st.floats(0.5, 80, **finite))
def test_alpha_rotation_y_round_trip(ry, x, z):
    a = alpha_from_rotation_y(ry, x, z)
    assert -math.pi <= a < math.pi
    back = rotation_y_from_alpha(a, x, z)
    assert math.cos(back - ry) == pytest.approx(1.0, abs=1e-9)


def test_alpha_known_value():
    # straight ahead alpha equals ry; 45 deg to the right alpha = ry - pi/4
    assert alpha_from_rotation_y(0.3, 0.0, 10.0) == pytest.approx(0.3)
    assert alpha_from_rotation_y(0.3, 10.0, 10.0) == pytest.approx(0.3 - math.pi / 4)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-math.pi, math.pi - 1e-9, **finite))
def test_heading_bin_round_trip(a):
    k, r = heading_bin(np.array([a]))
    assert 0 <= k[0] < 12 and abs(r[0]) <= math.pi / 12 + 1e-9
    assert math.cos(heading_from_bin(k, r)[0] - a) == pytest.approx(1.0, abs=1e-9)


def test_affine_intrinsics_flip_and_scale_keep_ground_depth_exact():
    W = 448
    # horizontal flip u' = W - 1 - u, then scale by 0.5 (downsampling to a stride-2 map)
    A = np.array([[-0.5, 0.0, (W - 1) * 0.5], [0.0, 0.5, 0.0]])
    K2 = affine_intrinsics(K, A)
    p = np.array([3.0, 1.511, 17.0])
    u, v = project_points(p, K)
    u2, v2 = A @ np.array([u, v, 1.0])
    z = ground_depth_lemma2(v2, K2[1, 1], K2[1, 2], 1.511)
    assert z == pytest.approx(17.0)


def test_plucker_rays_are_unit_directions_with_orthogonal_moments():
    from charm3r.geometry import backproject, plucker_rays

    K = np.array([[353.9, 0, 224.0], [0, 353.9, 80.0], [0, 0, 1.0]])
    r = plucker_rays(K, 1.6, (192, 448))
    assert r.shape == (6, 192, 448)
    d, m = r[:3], r[3:]
    np.testing.assert_allclose((d * d).sum(0), 1.0, atol=1e-12)
    np.testing.assert_allclose((d * m).sum(0), 0.0, atol=1e-12)  # a Plucker moment is orthogonal to d
    # the direction of pixel (u, v) is that of its back-projected point
    p = backproject(np.array([300.0, 150.0]), 1.0, K)
    np.testing.assert_allclose(d[:, 150, 300], p / np.linalg.norm(p), atol=1e-12)
    # the moment is o x d with o = (0, -H, 0): doubling H doubles it, the direction is unchanged
    r2 = plucker_rays(K, 3.2, (192, 448))
    np.testing.assert_allclose(r2[3:], 2 * m, atol=1e-12)
    np.testing.assert_allclose(m[:, 150, 300], np.cross([0.0, -1.6, 0.0], d[:, 150, 300]), atol=1e-12)


def test_unidrive_row_map():
    from charm3r.geometry import unidrive_source_row

    fy, cy, hs, ht, D = 353.9, 80.0, 1.511, 2.273, 20.0
    v = np.linspace(0, 191, 400)
    np.testing.assert_allclose(unidrive_source_row(v, fy, cy, hs, hs, D), v)  # no height change: identity
    rows = unidrive_source_row(v, fy, cy, hs, ht, D)
    assert np.all(np.diff(rows) > 0)  # increasing, so boxes keep their order
    # a ground point nearer than D: its source-height row maps onto its target-height row exactly
    for z in (4.0, 10.0, 19.0):
        np.testing.assert_allclose(unidrive_source_row(cy + fy * hs / z, fy, cy, hs, ht, D), cy + fy * ht / z)
    # any point at distance D (above the ground too) moves by fy dH / D; the map is continuous there
    for y in (-1.0, 0.0, 1.0):
        v_src = cy + fy * y / D
        np.testing.assert_allclose(unidrive_source_row(v_src, fy, cy, hs, ht, D), v_src + fy * (ht - hs) / D)
    b = cy + fy * hs / D
    np.testing.assert_allclose(unidrive_source_row(b - 1e-9, fy, cy, hs, ht, D),
                               unidrive_source_row(b + 1e-9, fy, cy, hs, ht, D), atol=1e-6)
