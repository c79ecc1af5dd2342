"""GUP's training ROIs and CHARM3R's alpha started from the training labels."""

import dataclasses

import numpy as np
import pytest
import torch

from charm3r.data import Calibration, Object3D, Sample
from charm3r.data.targets import TargetConfig, build_targets
from charm3r.geometry import Camera, box3d_center, project_points
from charm3r.model import Detector, DetectorConfig
from charm3r.model.ground import bottom_centre_v
from charm3r.model.heads import ROI_LAYOUT
from charm3r.train.data import alpha_prior_from_labels, label_sizes_from_labels, training_objects
from charm3r.train.objective import gather_rois, loss_terms

K = np.array([[353.9, 0, 224], [0, 353.9, 80], [0, 0, 1.0]])


def _batch():
    objs = [Object3D("Car", 0.0, 0, -1.6, [100.0, 80.0, 180.0, 130.0], [1.5, 1.8, 4.2], [-3.0, 1.511, 12.0], -1.8),
            Object3D("Car", 0.0, 0, 0.2, [260.0, 84.0, 300.0, 110.0], [1.5, 1.8, 4.2], [4.0, 1.511, 25.0], 0.35)]
    items = [build_targets(objs[:1], K, (192, 448)), build_targets(objs, K, (192, 448))]
    b = {k: torch.from_numpy(np.stack([t[k] for t in items])) for k in items[0]}
    b["K"] = torch.tensor(K, dtype=torch.float32).expand(2, 3, 3)
    b["cam_height"] = torch.tensor([1.511, 1.511])
    b["image"] = torch.randn(2, 3, 192, 448)
    return b


@pytest.mark.parametrize("rois, reaches", [("predicted", True), ("gt", False)])
def test_depth_loss_reaches_size2d_only_through_predicted_rois(rois, reaches):
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(depth_mode="regress", neck_channels=16))
    b = _batch()
    boxes, cls, mask, cells = gather_rois(b)
    out = m(b["image"], boxes, cls, b["K"], b["cam_height"], roi_cells=cells if rois == "predicted" else None)
    r = out.rois
    if rois == "predicted":
        # the ROIs are the boxes the dense heads predict at the GT centre cells, not the GT boxes
        assert not torch.allclose(r.box2d, boxes[:, 1:])
    else:
        torch.testing.assert_close(r.box2d, boxes[:, 1:])
    loss_terms(out, b)["depth"].backward()
    g = m.dense.size2d[-1].weight.grad
    assert (g is not None and g.abs().sum() > 0) == reaches


def test_offset3d_target_follows_the_roi():
    """With any ROI, u_c and v_c at zero loss are the projected GT 3D centre."""
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(depth_mode="regress", neck_channels=16))
    b = _batch()
    boxes, cls, mask, cells = gather_rois(b)
    out = m(b["image"], boxes, cls, b["K"], b["cam_height"], roi_cells=cells)
    roi = out.rois.box2d.detach()
    size = (roi[:, 2:] - roi[:, :2]).clamp(min=1.0)
    gt_box = b["box2d"][mask]
    c3d = (gt_box[:, :2] + gt_box[:, 2:]) / 2 + b["offset3d"][mask] * (gt_box[:, 2:] - gt_box[:, :2])
    perfect = (c3d - (roi[:, :2] + roi[:, 2:]) / 2) / size
    out.rois.offset3d = perfect
    assert float(loss_terms(out, b)["offset3d"]) == pytest.approx(0.0, abs=1e-6)


class _Frames:
    def __init__(self, frames):
        self.frames = frames

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, i):
        return self.frames[i]


def _car_with_alpha(alpha, x, z, h2d=40.0, cls="Car"):
    """A labelled object whose 2D box makes eq. 4's alpha exactly ``alpha``."""
    loc, dims = np.array([x, 1.511, z]), np.array([1.5, 1.8, 4.2])
    v_c = project_points(box3d_center(loc, dims), K)[1]
    v_b = project_points(loc, K)[1]
    v_c2d = v_c - (v_b - v_c - h2d / 2) / alpha
    return Object3D(cls, 0.0, 0, 0.0, [200.0, v_c2d - h2d / 2, 260.0, v_c2d + h2d / 2], dims, loc, 0.0)


def test_alpha_prior_is_the_labels_median():
    cars = [_car_with_alpha(a, x, z) for a, x, z in ((1.0, -2, 10), (1.5, 3, 15), (2.5, 1, 20))]
    small = _car_with_alpha(100.0, 0, 30, h2d=20.0)  # under 25 px: not a training target
    ped = _car_with_alpha(0.7, 2, 8, cls="Pedestrian")
    frames = [Sample(f"{i:06d}", None, Calibration(P2=np.c_[K, np.zeros(3)]), Camera.level(K, 1.511), objs)
              for i, objs in enumerate([cars[:2], [cars[2], small, ped]])]
    prior, n = alpha_prior_from_labels(training_objects([_Frames(frames)], TargetConfig()), mode="product")
    assert prior == pytest.approx([1.5, 0.7, 0.0]) and n == [3, 1, 0]
    # and the detector starts with v_b on the GT bottom centre of the median car
    m = Detector(config=DetectorConfig(depth_mode="charm3r", neck_channels=16))
    with torch.no_grad():
        m.alpha_prior.copy_(torch.tensor(prior))
    o = cars[1]
    v_c = project_points(box3d_center(o.location, o.dims_hwl), K)[1]
    v_b = bottom_centre_v(torch.tensor(v_c), torch.tensor((o.box2d[1] + o.box2d[3]) / 2), torch.tensor(40.0),
                          m.alpha_prior[0].double())
    assert float(v_b) == pytest.approx(project_points(o.location, K)[1], abs=1e-3)


def test_label_sizes_are_the_kept_labels_means():
    # the camera-height estimator's class sizes: the mean size of the training targets, per class
    cars = [_car_with_alpha(1.0, x, z) for x, z in ((-2, 10), (3, 15))]
    cars[1] = dataclasses.replace(cars[1], dims_hwl=np.array([1.7, 2.0, 4.6]))
    small = dataclasses.replace(_car_with_alpha(1.0, 0, 30, h2d=20.0), dims_hwl=np.array([9.0, 9.0, 9.0]))
    ped = dataclasses.replace(_car_with_alpha(0.7, 2, 8, cls="Pedestrian"), dims_hwl=np.array([1.8, 0.5, 0.4]))
    frames = [Sample(f"{i:06d}", None, Calibration(P2=np.c_[K, np.zeros(3)]), Camera.level(K, 1.511), objs)
              for i, objs in enumerate([cars[:1], [cars[1], small, ped]])]
    sizes = label_sizes_from_labels(training_objects([_Frames(frames)], TargetConfig()))
    assert set(sizes) == {"Car", "Pedestrian"}  # no cyclist labelled: none given
    assert sizes["Car"] == pytest.approx([1.6, 1.9, 4.4]) and sizes["Pedestrian"] == pytest.approx([1.8, 0.5, 0.4])


def test_old_checkpoints_without_alpha_prior_load_with_zero():
    m = Detector(config=DetectorConfig(depth_mode="charm3r", neck_channels=16))
    state = {k: v for k, v in m.state_dict().items() if k != "alpha_prior"}
    m.alpha_prior.fill_(3.0)
    m.load_state_dict(state)
    assert torch.equal(m.alpha_prior, torch.zeros(3))


def test_learning_curve_and_compare_on_a_tiny_run(small_dataset, tmp_path):
    from test_train import REPO, tiny_overrides

    from charm3r.study.recipe import compare_models, learning_curve, parse_named
    from charm3r.train import load_config, train

    root, _ = small_dataset
    cfg = load_config(REPO / "configs" / "cpu.yaml",
                      tiny_overrides(root, **{"train.snapshot_every_steps": 2, "optim.epochs": 2}))
    final = train(cfg, tmp_path / "run", progress=False)  # 3 frames, batch 2: 2 steps an epoch
    rows = learning_curve(tmp_path / "run", root, tmp_path / "curve.csv", progress=False, plot=tmp_path / "c.png")
    # the snapshot at step 4 is the final model, tested once
    assert [(r["step"], r["images"]) for r in rows] == [("2", "4"), ("4", "8")]
    assert (tmp_path / "c.png").stat().st_size > 0
    assert (tmp_path / "curve.csv").read_text().splitlines()[0] == \
        "step,images,ap2d_70,ap3d_50,ap3d_70,mde_mean,mde_n"
    named = parse_named([f"a={final}", f"b={tmp_path / 'run' / 'snapshots' / 'step0000002.pt'}"])
    table = compare_models(named, root, tmp_path / "dh0.csv", tmp_path / "work", progress=False)
    assert [r["model"] for r in table] == ["a", "b"]
    assert table[0]["ap3d_70"] == rows[-1]["ap3d_70"]  # the same model on the same frames
    key = (tmp_path / "work" / "a" / "key.json").read_text()
    (tmp_path / "work" / "a" / "metrics.json").write_text('{"car_moderate": {"ap2d_70": 1, "ap3d_50": 2, '
                                                        '"ap3d_70": 3}, "mde": {"all": {"mean": 0.5, "count": 7}}}')
    again = compare_models(named, root, tmp_path / "dh0.csv", tmp_path / "work", progress=False)
    assert again[0]["ap3d_70"] == "3.00"  # reused: same checkpoint, same validation frames
    assert (tmp_path / "work" / "a" / "key.json").read_text() == key
    # keep_rows: b's old row stays in its place, a is re-measured, c goes last
    table_csv = tmp_path / "dh0.csv"
    table_csv.write_text(table_csv.read_text().replace("\nb,", "\nb_old,", 1))
    kept = compare_models(parse_named([f"c={final}", f"a={final}"]), root, table_csv, tmp_path / "work",
                          progress=False, keep_rows=True)
    assert [r["model"] for r in kept] == ["a", "b_old", "c"]
    assert kept[1] == table[1] | {"model": "b_old"}
    assert table_csv.read_text().splitlines()[1:] == [",".join(r[c] for c in r) for r in kept]
    from charm3r.errors import ConfigError

    table_csv.write_text("name,ap\nx,1\n")
    with pytest.raises(ConfigError, match="dh0.csv: header"):
        compare_models(named[:1], root, table_csv, tmp_path / "work", progress=False, keep_rows=True)
    assert table_csv.read_text() == "name,ap\nx,1\n"  # refused before anything is written

    with pytest.raises(ConfigError, match="given twice"):
        parse_named([f"a={final}", f"a={final}"])


def _fused_outputs(alpha_grad, *, perturb=True, **config):
    """A small CHARM3R model, a batch and its training outputs; ``perturb``: random ROI output
    biases (a 3D centre off the 2D box centre: alpha's lever is 0 at initialisation)."""
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(depth_mode="charm3r", neck_channels=16, alpha_grad=alpha_grad, **config))
    if perturb:
        with torch.no_grad():
            m.roi.out.bias.uniform_(-0.3, 0.3)
    b = _batch()
    boxes, cls, mask, cells = gather_rois(b)
    return m, b, m(b["image"], boxes, cls, b["K"], b["cam_height"], roi_cells=cells)


def _grads(loss, *tensors):
    return [g if g is not None else torch.zeros_like(t)
            for g, t in zip(torch.autograd.grad(loss, tensors, retain_graph=True, allow_unused=True), tensors)]


@pytest.mark.parametrize("alpha_grad", ["depth", "bottom"])
def test_alpha_grad_decides_what_trains_alpha(alpha_grad):
    m, b, out = _fused_outputs(alpha_grad)
    r = out.rois
    depth_only = loss_terms(out, b)["depth"]
    bottom_only = loss_terms(out, b, bottom_weight=1.0)["depth"] - depth_only
    size2d = out.size2d
    g_alpha_depth, g_size_depth = _grads(depth_only, r.alpha, size2d)
    g_alpha_bottom, g_size_bottom = _grads(bottom_only, r.alpha, size2d)
    # the fused depth trains the 2D box through the ground depth either way
    assert g_size_depth.abs().sum() > 0
    assert g_alpha_bottom.abs().sum() > 0
    if alpha_grad == "depth":
        assert g_alpha_depth.abs().sum() > 0 and g_size_bottom.abs().sum() > 0
    else:
        # alpha learns from the bottom-centre term alone, and that term reaches nothing else
        assert g_alpha_depth.abs().sum() == 0 and g_size_bottom.abs().sum() == 0


def test_alpha_grad_leaves_the_outputs_unchanged():
    _, _, a = _fused_outputs("depth")
    _, _, b = _fused_outputs("bottom")
    for k in ("z", "z_ground", "z_reg", "v_b", "v_b_loss", "alpha"):
        torch.testing.assert_close(getattr(a.rois, k), getattr(b.rois, k))


def test_alpha_grad_bottom_needs_the_bottom_term():
    from charm3r.train.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match="bottom_weight"):
        config_from_dict({"model": {"alpha_grad": "bottom"}})
    assert config_from_dict({"model": {"alpha_grad": "bottom", "depth_mode": "regress"}}).model.alpha_grad == "bottom"
    assert config_from_dict({"model": {"alpha_grad": "bottom"}, "loss": {"bottom_weight": 1.0}}).loss.bottom_weight == 1.0


@pytest.mark.parametrize("box_grad", [True, False])
def test_ground_box_grad_decides_whether_the_ground_depth_trains_the_box(box_grad):
    m, b, out = _fused_outputs("bottom", ground_box_grad=box_grad)
    g_reg, = _grads(out.rois.z_reg.sum(), out.size2d)
    assert g_reg.abs().sum() > 0  # z_geo = f h3d / h2d reaches the box either way
    if box_grad:
        assert _grads(out.rois.z_ground.sum(), out.size2d)[0].abs().sum() > 0
    else:  # v_c, alpha and the box all detached: the fused loss trains nothing through the ground depth
        assert not out.rois.z_ground.requires_grad
    # the bottom-centre term never reaches the box with alpha_grad: bottom
    bottom = loss_terms(out, b, bottom_weight=1.0)["depth"] - loss_terms(out, b)["depth"]
    assert _grads(bottom, out.size2d)[0].abs().sum() == 0


@pytest.mark.parametrize("geo_grad", [True, False])
def test_geo_box_grad_decides_whether_the_geometric_depth_trains_the_box(geo_grad):
    m, b, out = _fused_outputs("bottom", ground_box_grad=False, geo_box_grad=geo_grad)
    for value in (out.rois.z, out.rois.z_logvar):  # the depth and its log-variance, the two inputs of the depth loss
        g, = _grads(value.sum(), out.size2d)
        assert (g.abs().sum() > 0) == geo_grad
    g, = _grads(out.rois.z.sum(), out.offset2d)  # the box centre never reaches z_geo
    assert g.abs().sum() == 0
    # the 3D height still learns from the depth either way
    assert _grads(out.rois.z.sum(), out.rois.size3d)[0].abs().sum() > 0


def test_ground_logvar_row_carries_the_rows_variance_through_lemma_2():
    torch.manual_seed(0)
    kw = dict(depth_mode="charm3r", neck_channels=16, alpha_grad="bottom", ground_box_grad=False)
    m_depth = Detector(config=DetectorConfig(**kw))
    m_row = Detector(config=DetectorConfig(**kw, ground_logvar="row"))
    m_row.load_state_dict(m_depth.state_dict())  # the same weights: only the reading of the head differs
    with torch.no_grad():
        m_depth.roi.out.bias.uniform_(-0.3, 0.3)
        m_row.roi.out.bias.copy_(m_depth.roi.out.bias)
    b = _batch()
    boxes, cls, mask, cells = gather_rois(b)
    a = m_depth(b["image"], boxes, cls, b["K"], b["cam_height"], roi_cells=cells).rois
    r = m_row(b["image"], boxes, cls, b["K"], b["cam_height"], roi_cells=cells).rois
    fy = b["K"][boxes[:, 0].long(), 1, 1]
    H = b["cam_height"][boxes[:, 0].long()]
    slope = a.z_ground ** 2 / (fy * H)  # |dz / dv_b| of z = f H / (v_b - c_y), by hand
    torch.testing.assert_close(r.z_ground, a.z_ground)
    torch.testing.assert_close(torch.exp(r.lv_ground), torch.exp(a.lv_ground) * slope ** 2, rtol=1e-5, atol=0)
    # a 1 px row error moves the ground depth by the slope: the finite difference f H / (d (d + 1)), d the
    # row's distance below the horizon, is d / (d + 1) of it, within 20 % for d >= 4 px
    z1 = fy * H / (a.v_b + 1.0 - b["K"][boxes[:, 0].long(), 1, 2])
    torch.testing.assert_close((a.z_ground - z1).abs(), slope, rtol=0.2, atol=0)


@pytest.mark.parametrize("reading", ["depth", "row"])
def test_the_ground_log_variance_learns_apart_from_the_residuals_only_when_read_as_the_rows(reading):
    # both output units start at zero; read as the ground depth's own log-variance, the average gives
    # them the same gradient, so no training can tell them apart (the defect ground_logvar: row mends)
    m, b, out = _fused_outputs("bottom", perturb=False, ground_box_grad=False, ground_logvar=reading)
    loss_terms(out, b, bottom_weight=1.0)["depth"].backward()
    names = list(ROI_LAYOUT)
    start = {k: sum(ROI_LAYOUT[n] for n in names[:names.index(k)]) for k in ("depth_logvar", "alpha_logvar")}
    g = m.roi.out.weight.grad
    g_res, g_ground = g[start["depth_logvar"]], g[start["alpha_logvar"]]
    rel = float((g_res - g_ground).abs().max() / g_res.abs().max())
    if reading == "depth":
        assert rel < 1e-5  # equal but for float32 rounding in logaddexp's backward (measured 1.4e-7)
    else:
        assert rel > 0.1
