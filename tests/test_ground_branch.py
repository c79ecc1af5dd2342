import math

import numpy as np
import pytest
import torch

from charm3r.data import MultiHeightDataset
from charm3r.data.augment import flip_sample, scale_shift_affine, warp_sample
from charm3r.geometry import box3d_center, project_points
from charm3r.model.ground import bottom_centre_v, fit_alpha, fuse_depth, ground_depth


def _pixels(o, K):
    centre = box3d_center(o.location, o.dims_hwl)
    u_c, v_c = project_points(centre, K)
    _, v_b = project_points(o.location, K)
    return u_c, v_c, v_b


@pytest.mark.parametrize("dh", [-27, 0, 30])
@pytest.mark.parametrize("aug", ["none", "flip", "crop_scale", "flip+crop_scale"])
def test_ground_branch_returns_gt_depth(small_dataset, dh, aug):
    root, _ = small_dataset
    ds = MultiHeightDataset(root, split="val", dh_inches=dh)
    rng = np.random.default_rng(dh + 100)
    checked = 0
    for s in ds:
        image, K, objs = s.image, s.camera.K, s.objects
        # bottom-centre and 3D-centre rows measured in the ORIGINAL image, then moved by the same
        # pixel maps as the image, so a wrong K' would show
        pix = [_pixels(o, K) for o in objs]
        W, H = image.shape[1], image.shape[0]
        if "flip" in aug:
            image, K, objs = flip_sample(image, K, objs)
        if "crop_scale" in aug:
            A = scale_shift_affine((W, H), (W, H), scale=float(rng.uniform(0.7, 1.3)),
                                   shift_frac=(float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.1, 0.1))))
        else:
            A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
        image, K2, objs = warp_sample(image, K, objs, A, (W, H))
        for o, (u_c, v_c, v_b) in zip(objs, pix):
            x1, y1, x2, y2 = o.box2d
            if y2 - y1 < 4 or o.truncated > 0:
                continue  # clipped boxes need their unclipped rows; covered untruncated
            v_c2 = A[1, 1] * v_c + A[1, 2]
            v_b2 = A[1, 1] * v_b + A[1, 2]
            v_c2d, h2d = (y1 + y2) / 2, y2 - y1
            if abs(v_c2 - v_c2d) < 0.05:
                continue
            t = lambda x: torch.tensor(float(x), dtype=torch.float64)
            alpha = fit_alpha(t(v_b2), t(v_c2), t(v_c2d), t(h2d))
            vb = bottom_centre_v(t(v_c2), t(v_c2d), t(h2d), alpha)
            z = ground_depth(vb, K2[1, 1], K2[1, 2], s.cam_height_m)
            # exact geometry in float64; what is left is the labels' rounding to 1e-4 m and the
            # 2-decimal pixel boxes, well under 1e-3 of the depth (measured: under 2e-4)
            assert float(z) == pytest.approx(o.location[2], rel=1e-3)
            checked += 1
    assert checked >= 5


def test_charm3r_fusion_is_the_average_and_gradients_reach_alpha():
    alpha = torch.tensor([0.3, -0.2], dtype=torch.float64, requires_grad=True)
    v_c = torch.tensor([120.0, 140.0], dtype=torch.float64)
    v_c2d = torch.tensor([115.0, 130.0], dtype=torch.float64)
    h2d = torch.tensor([30.0, 50.0], dtype=torch.float64)
    vb = bottom_centre_v(v_c, v_c2d, h2d, alpha)
    zg = ground_depth(vb, 353.9, 80.0, 1.511)
    z_geo = torch.tensor([15.0, 10.0], dtype=torch.float64)
    z_res = torch.tensor([2.0, 1.0], dtype=torch.float64)
    z = fuse_depth("charm3r", z_geo=z_geo, z_res=z_res, z_ground=zg)
    torch.testing.assert_close(z, (z_geo + z_res + zg) / 2)
    z.sum().backward()
    assert alpha.grad is not None and (alpha.grad.abs() > 0).all()
    # hand value of the ground depth: v_b = 120 + 15 + 0.3 * 5 = 136.5 -> z = 1.511 * 353.9 / 56.5
    assert float(zg[0].detach()) == pytest.approx(1.511 * 353.9 / 56.5)


def test_sum_mode_and_other_fusions():
    vb = bottom_centre_v(torch.tensor(100.0), torch.tensor(90.0), torch.tensor(20.0), torch.tensor(2.0), mode="sum")
    assert float(vb) == 112.0
    zg, zgeo, zres = torch.tensor(10.0), torch.tensor(8.0), torch.tensor(3.0)
    assert float(fuse_depth("regress", z_geo=zgeo, z_res=zres, z_ground=zg)) == 11.0
    assert float(fuse_depth("ground", z_geo=zgeo, z_res=zres, z_ground=zg)) == 10.0
    assert float(fuse_depth("charm3r_official", z_geo=zgeo, z_res=zres, z_ground=zg)) == 8 + 4.5 + 1.5
    assert float(fuse_depth("learned", z_geo=zgeo, z_res=zres, z_ground=zg, lam=torch.tensor(2.0))) == pytest.approx(
        0.99 * 11 + 0.01 * 10)
    with pytest.raises(ValueError, match="depth mode must be one of"):
        fuse_depth("average", z_geo=zgeo, z_res=zres, z_ground=zg)


def test_precision_fusion_weights_each_branch_by_the_others_variance():
    from charm3r.model.ground import depth_mode

    zg, zgeo, zres = torch.tensor(10.0), torch.tensor(8.0), torch.tensor(3.0)  # z_reg 11
    lv_reg, lv_ground = torch.log(torch.tensor(1.0)), torch.log(torch.tensor(4.0))  # variances 1 and 4 m^2
    # by hand: weights 4 / 5 and 1 / 5, the variance 1 / (1 / 1 + 1 / 4) = 0.8
    z = fuse_depth("precision", z_geo=zgeo, z_res=zres, z_ground=zg, lv_reg=lv_reg, lv_ground=lv_ground)
    assert float(z) == pytest.approx(0.8 * 11 + 0.2 * 10)
    lv = depth_mode("precision").logvar(None, None, lv_reg, lv_ground)
    assert float(torch.exp(lv)) == pytest.approx(0.8)
    # equal variances: the paper's average, at half the variance of one branch
    same = fuse_depth("precision", z_geo=zgeo, z_res=zres, z_ground=zg, lv_reg=lv_ground, lv_ground=lv_ground)
    assert float(same) == pytest.approx(float(fuse_depth("charm3r", z_geo=zgeo, z_res=zres, z_ground=zg)))
    with pytest.raises(ValueError, match="needs lv_reg and lv_ground"):
        fuse_depth("precision", z_geo=zgeo, z_res=zres, z_ground=zg)


def test_relu_off_handles_negative_denominator_without_nan():
    v_b = torch.tensor([60.0, 80.0, 80.0001, 200.0], dtype=torch.float64, requires_grad=True)  # above, at, below horizon
    z_on = ground_depth(v_b, 353.9, 80.0, 1.5, relu=True, far_depth_m=200.0)
    z_off = ground_depth(v_b, 353.9, 80.0, 1.5, relu=False, far_depth_m=200.0)
    assert torch.isfinite(z_on).all() and torch.isfinite(z_off).all()
    on, off = z_on.detach(), z_off.detach()
    assert float(on[0]) == 200.0 and float(on[1]) == 200.0
    assert float(off[0]) == pytest.approx(-1.5 * 353.9 / 20)  # the sign is kept
    assert float(off[3]) == pytest.approx(float(on[3])) == pytest.approx(1.5 * 353.9 / 120)
    # where the disparity is above the floor the two are the same numbers (why no_relu can equal CHARM3R)
    assert torch.equal(off[2:], on[2:])
    (z_off.sum() + z_on.sum()).backward()
    assert torch.isfinite(v_b.grad).all()


def test_warp_moves_pixels_as_the_affine_says():
    img = np.zeros((60, 80, 3), dtype=np.uint8)
    img[20, 30] = 255
    A = scale_shift_affine((80, 60), (80, 60), scale=1.0, shift_frac=(0.1, 0.0))  # shift by 8 px
    out, K2, _ = warp_sample(img, np.eye(3), [], A, (80, 60))
    v, u = np.unravel_index(out[..., 0].argmax(), out.shape[:2])
    assert (u, v) == (22, 20)
    img2, K, _ = flip_sample(img, np.array([[100.0, 0, 30], [0, 100, 20], [0, 0, 1]]), [])
    assert img2[20, 80 - 1 - 30, 0] == 255 and K[0, 2] == 49


@pytest.mark.parametrize("pitch_deg", [-3.0, 2.0])
def test_pitch_aware_ground_depth_is_the_depth_of_a_pitched_camera(pitch_deg):
    # bottom centres on the ground seen by a camera pitched by pitch_deg: the pitch form gives their
    # depths (the model's ground branch with cam_pitch_rad); Lemma 2 is off by metres
    from charm3r.geometry import Camera

    K = np.array([[353.9, 0.0, 224.0], [0.0, 353.9, 80.0], [0.0, 0.0, 1.0]])
    cam = Camera.level(K, 1.511, math.radians(pitch_deg))
    z = np.linspace(8, 50, 12)
    p_cam = cam.world_to_cam(np.stack([np.linspace(-5, 5, 12), np.full(12, 1.511), z], 1))
    v = torch.tensor(project_points(p_cam, K)[:, 1])
    args = (v, torch.tensor(353.9, dtype=torch.float64), torch.tensor(80.0, dtype=torch.float64),
            torch.full((12,), 1.511, dtype=torch.float64))
    pitched = ground_depth(*args, pitch_rad=torch.full((12,), math.radians(pitch_deg), dtype=torch.float64))
    np.testing.assert_allclose(pitched.numpy(), p_cam[:, 2], rtol=1e-9)
    level = ground_depth(*args)
    assert np.abs(level.numpy() - p_cam[:, 2]).max() > 1.0
    zero = ground_depth(*args, pitch_rad=torch.zeros(12, dtype=torch.float64))
    np.testing.assert_allclose(zero.numpy(), level.numpy(), rtol=1e-12)  # pitch 0 is Lemma 2
