import pytest
import torch

from charm3r.errors import ConfigError
from charm3r.model import DEPTH_MODES, Detector, DetectorConfig
from charm3r.model.heads import ROI_LAYOUT

K = torch.tensor([[353.9, 0, 224], [0, 353.9, 80], [0, 0, 1.0]]).expand(2, 3, 3)
BOXES = torch.tensor([[0, 100, 80, 160, 120], [1, 200, 90, 230, 110.0], [1, 300, 85, 340, 140.0]])
CLS = torch.tensor([0, 1, 2])
HEIGHTS = torch.tensor([1.511, 2.273])


@pytest.fixture(scope="module", params=["regnetx_002", "resnet18", "regnetx_002_ses"])
def backbone(request):
    return request.param


@pytest.mark.parametrize("mode", DEPTH_MODES)
def test_detector_contract(backbone, mode):
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(backbone=backbone, depth_mode=mode))
    with torch.no_grad():  # away from the zero init, where v_c = v_c2d and d v_b / d alpha = 0
        m.roi.out.bias.normal_(0.0, 0.1)
    out = m(torch.randn(2, 3, 192, 448), BOXES, CLS, K, HEIGHTS)
    assert out.heatmap.shape == (2, 3, 48, 112)
    assert out.offset2d.shape == out.size2d.shape == (2, 2, 48, 112)
    r = out.rois
    assert r.z.shape == (3,) and r.dims_hwl.shape == (3, 3) and r.heading.shape == (3, 24)
    assert torch.isfinite(r.z).all() and torch.isfinite(r.z_logvar).all()
    if mode == "charm3r":
        torch.testing.assert_close(r.z, (r.z_reg + r.z_ground) / 2)
    r.z.sum().backward()
    g = m.roi.out.weight.grad
    alpha_row = list(ROI_LAYOUT).index("alpha")
    start = sum(list(ROI_LAYOUT.values())[:alpha_row])
    if mode in ("charm3r", "charm3r_official", "learned", "ground", "precision"):
        assert g[start].abs().sum() > 0  # gradients reach the alpha head
    else:
        assert g[start].abs().sum() == 0
    # and inference: top-k peaks per image, each a box inside the image with a finite depth and a
    # score in [0, 1]; the ROI head on those boxes gives the same depths through heads_on
    m.eval()
    x = torch.randn(2, 3, 192, 448)
    dets = m.detect(x, K, HEIGHTS, topk=7)
    assert len(dets) == 2
    for b, d in enumerate(dets):
        assert d["box2d"].shape == (7, 4) and d["uv_c"].shape == (7, 2) and d["dims_hwl"].shape == (7, 3)
        assert torch.isfinite(d["z"]).all() and ((d["score"] >= 0) & (d["score"] <= 1)).all()
        assert (d["box2d"][:, [0, 2]] >= 0).all() and (d["box2d"][:, [0, 2]] <= 447).all()
        assert (d["box2d"][:, [1, 3]] >= 0).all() and (d["box2d"][:, [1, 3]] <= 191).all()
        rois = torch.cat([torch.zeros(7, 1), d["box2d"]], 1)  # image b alone, as batch index 0
        again = m.heads_on(x[b:b + 1], rois, d["cls"], K[b:b + 1], HEIGHTS[b:b + 1])
        torch.testing.assert_close(again.z, d["z"], rtol=1e-5, atol=1e-5)


def test_ground_depth_uses_each_images_camera_height():
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(depth_mode="ground"))
    boxes = torch.tensor([[0, 100, 80, 160, 120], [1, 100, 80, 160, 120.0]])
    out = m(torch.zeros(2, 3, 192, 448), boxes, torch.tensor([0, 0]), K, HEIGHTS).rois
    # same pixels, same features (zero images), different heights: depth scales with H
    ratio = (out.z_ground[1] / out.z_ground[0]).detach()
    assert float(ratio) == pytest.approx(2.273 / 1.511, rel=1e-5)


def test_bad_config_and_backbone():
    with pytest.raises(ValueError, match="depth_mode must be one of"):
        DetectorConfig(depth_mode="avg")
    with pytest.raises(ConfigError, match="unknown backbone"):
        Detector(config=DetectorConfig(backbone="no_such_net"))


def test_plucker_input_sees_the_camera_height():
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(plucker=True, depth_mode="regress")).eval()
    stem = next(mod for mod in m.backbone.modules() if isinstance(mod, torch.nn.Conv2d))
    assert stem.in_channels == 9  # RGB and the 6 ray channels
    x = torch.zeros(2, 3, 192, 448)
    with torch.no_grad():
        a = m.forward_features(x, K, torch.tensor([1.511, 1.511]))
        b = m.forward_features(x, K, HEIGHTS)
    # same images and intrinsics: only the height differs, and the features follow it
    assert torch.equal(a[0], b[0]) and not torch.allclose(a[1], b[1])


def test_heads_stay_float32_under_bfloat16_autocast():
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(depth_mode="charm3r")).eval()
    x = torch.randn(2, 3, 192, 448)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        feat = m.forward_features(x, K, HEIGHTS)
        out = m(x, BOXES, CLS, K, HEIGHTS)
    assert feat.dtype == torch.bfloat16  # the backbone and neck do run in bfloat16
    assert out.heatmap.dtype == torch.float32
    assert all(v.dtype == torch.float32 for v in out.rois.tensors())
    # the fused depth keeps float32 resolution: not on bfloat16's grid (8 bits: 0.25 m steps at 40 m)
    z = out.rois.z
    assert (z.to(torch.bfloat16).float() != z).any()


@pytest.mark.parametrize("rays", ["uv", "u"])
def test_roi_rays_u_does_not_read_the_image_row(rays):
    """Moving the principal point down by 20 px gives every ROI other vertical ray coordinates and
    the same horizontal ones: the ``uv`` head's outputs change, the ``u`` head's do not."""
    from charm3r.model.heads import RoiHead

    torch.manual_seed(0)
    head = RoiHead(channels=8, rays=rays).eval()
    with torch.no_grad():
        head.out.weight.normal_(0.0, 0.1)  # away from the zero init, whose output is constant
    feat, onehot = torch.randn(2, 8, 48, 112), torch.eye(3)[CLS]
    moved = K.clone()
    moved[:, 1, 2] += 20.0
    a, b = head(feat, BOXES, K, onehot), head(feat, BOXES, moved, onehot)
    diff = max(float((a[k] - b[k]).detach().abs().max()) for k in a)
    assert (diff == 0.0) if rays == "u" else (diff > 1e-3)
    assert head.trunk[0].in_channels == 8 + len(rays) + 3
