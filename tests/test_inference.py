"""Peak decoding, detections back to KITTI objects, and the ``charm3r test`` / ``predict`` commands."""

import math
import shutil

import numpy as np
import pytest
import torch

from charm3r.cli import main
from charm3r.data import MultiHeightDataset, Object3D, read_calib, read_label
from charm3r.geometry import box3d_center, project_points
from charm3r.model.decode import decode_heading, decode_peaks
from charm3r.engine import detections_to_objects
from charm3r.train.data import resize_to_input

from test_train import REPO, tiny_overrides


def test_decode_peaks_finds_the_planted_boxes():
    heat = torch.full((1, 3, 12, 20), -8.0)
    off = torch.zeros(1, 2, 12, 20)
    size = torch.zeros(1, 2, 12, 20)  # log of the size in cells
    # a Car peak at cell (x=5, y=4) with offset (0.25, 0.5) and size 8 x 4 cells; its neighbour is lower
    heat[0, 0, 4, 5], heat[0, 0, 4, 6] = 2.0, 1.0
    off[0, :, 4, 5] = torch.tensor([0.25, 0.5])
    size[0, :, 4, 5] = torch.log(torch.tensor([8.0, 4.0]))
    heat[0, 2, 10, 15] = 0.0  # a Cyclist peak
    scores, cls, boxes = decode_peaks(heat, off, size, topk=3, stride=4, image_wh=(80, 48))
    assert scores[0, 0] == pytest.approx(torch.sigmoid(torch.tensor(2.0)).item())
    assert cls[0, :2].tolist() == [0, 2]
    cx, cy = (5 + 0.25) * 4, (4 + 0.5) * 4
    torch.testing.assert_close(boxes[0, 0], torch.tensor([cx - 16, cy - 8, cx + 16, cy + 8]))
    assert scores[0, 2] < 0.01  # the lower neighbour of the Car peak was suppressed by the max-pool


def test_decode_heading_inverts_the_bin_coding():
    from charm3r.geometry import heading_bin

    alpha = torch.tensor([-3.0, -1.2, 0.0, 0.4, 2.9])
    k, res = heading_bin(alpha)
    h = torch.zeros(5, 24)
    h[torch.arange(5), k] = 5.0
    h[torch.arange(5), 12 + k] = res
    torch.testing.assert_close(decode_heading(h), alpha)


def test_detections_to_objects_reproduces_the_gt(small_dataset):
    root, _ = small_dataset
    s = MultiHeightDataset(root, split="val", dh_inches=30)[0]
    gt = [o for o in s.objects if o.cls in ("Car", "Pedestrian", "Cyclist")]
    # the network sees a resized image: 320 x 128 with K' = A K
    image, K_in, objs_in, A = resize_to_input(s.image, s.camera.K, gt, (320, 128))
    uv = np.stack([project_points(box3d_center(o.location, o.dims_hwl), K_in) for o in gt])
    det = {"cls": torch.tensor([("Car", "Pedestrian", "Cyclist").index(o.cls) for o in gt]),
           "score": torch.full((len(gt),), 0.9), "box2d": torch.tensor(np.stack([o.box2d for o in objs_in])),
           "uv_c": torch.tensor(uv), "z": torch.tensor([o.location[2] for o in gt]),
           "dims_hwl": torch.tensor(np.stack([o.dims_hwl for o in gt])), "alpha": torch.tensor([o.alpha for o in gt])}
    out = detections_to_objects(det, K_in, A, (s.image.shape[1], s.image.shape[0]))
    for o, g in zip(out, gt):
        assert o.cls == g.cls
        np.testing.assert_allclose(o.location, g.location, atol=1e-6)
        W, H = s.image.shape[1], s.image.shape[0]
        if g.box2d[0] > 1 and g.box2d[1] > 1 and g.box2d[2] < W - 2 and g.box2d[3] < H - 2:
            # (boxes at the border were clipped at the resized image's first pixel centre)
            np.testing.assert_allclose(o.box2d, g.box2d, atol=1e-6)
        d = (o.rotation_y - g.rotation_y + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 2e-4  # labels store alpha and ry to 4 decimals


@pytest.fixture(scope="module")
def checkpoint(small_dataset, tmp_path_factory):
    from charm3r.train import load_config, train

    root, _ = small_dataset
    out = tmp_path_factory.mktemp("ckpt")
    cfg = load_config(REPO / "configs" / "cpu.yaml", tiny_overrides(root, **{"optim.epochs": 1, "test.score_threshold": 0.0}))
    return train(cfg, out, progress=False)


def test_test_command_writes_16_field_predictions_and_metrics(small_dataset, checkpoint, tmp_path, capsys):
    root, _ = small_dataset
    assert main(["test", str(checkpoint), "--data", str(root), "--height=-27", "--out", str(tmp_path), "--quiet"]) == 0
    ds = MultiHeightDataset(root, split="val", dh_inches=-27)
    files = sorted(p.stem for p in (tmp_path / "data").glob("*.txt"))
    assert files == sorted(ds.frame_ids)
    preds = read_label(tmp_path / "data" / f"{files[0]}.txt", with_score=True)
    assert len(preds) == 50  # top-50 peaks, nothing dropped at threshold 0
    assert all(len(o.to_line().split()) == 16 for o in preds)
    import json

    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["dh_inches"] == -27 and doc["frames"] == len(ds)
    assert doc["cam_height_m"] == pytest.approx(1.511 - 27 * 0.0254, abs=1e-3)
    assert set(doc["results"]) == {"Car", "Pedestrian", "Cyclist"} and "mde_reg" in doc
    assert "Car" in capsys.readouterr().out


def _predict_inputs(small_dataset, tmp_path):
    root, _ = small_dataset
    base = root / "height0" / "validation"
    images, calibs = tmp_path / "images", tmp_path / "calib"
    shutil.copytree(base / "image", images)
    shutil.copytree(base / "calib", calibs)
    return images, calibs


def test_predict_on_a_folder(small_dataset, checkpoint, tmp_path):
    images, calibs = _predict_inputs(small_dataset, tmp_path)
    out = tmp_path / "out"
    assert main(["predict", str(checkpoint), "--images", str(images), "--calib", str(calibs), "--out", str(out),
                 "--draw", "--score-threshold", "0", "--quiet"]) == 0
    stems = sorted(p.stem for p in images.iterdir())
    assert sorted(p.stem for p in (out / "data").glob("*.txt")) == stems
    assert sorted(p.stem for p in (out / "draw").glob("*.png")) == stems
    # one calib for all images, and a camera height given on the command line
    one = next(calibs.iterdir())
    out2 = tmp_path / "out2"
    assert main(["predict", str(checkpoint), "--images", str(images), "--calib", str(one), "--camera-height", "2.2",
                 "--out", str(out2), "--score-threshold", "0", "--quiet"]) == 0
    a = read_label(out / "data" / f"{stems[0]}.txt", with_score=True)
    b = read_label(out2 / "data" / f"{stems[0]}.txt", with_score=True)
    assert len(a) == len(b) == 50
    # the camera height moves only the ground branch, whose depth is proportional to it: with the
    # same boxes, CHARM3R's z = (z_reg + z_ground) / 2 is affine in H (a third height checks it)
    out3 = tmp_path / "out3"
    assert main(["predict", str(checkpoint), "--images", str(images), "--calib", str(one), "--camera-height", "3.0",
                 "--out", str(out3), "--score-threshold", "0", "--quiet"]) == 0
    c = read_label(out3 / "data" / f"{stems[0]}.txt", with_score=True)
    h0 = read_calib(calibs / f"{stems[0]}.txt").cam_height_m()
    near = [k for k in range(50) if max(a[k].location[2], b[k].location[2], c[k].location[2]) < 90]
    assert len(near) >= 10
    for k in near:
        np.testing.assert_allclose([a[k].box2d, b[k].box2d], [c[k].box2d, c[k].box2d], atol=0.01)
        slope_ab = (b[k].location[2] - a[k].location[2]) / (2.2 - h0)
        slope_bc = (c[k].location[2] - b[k].location[2]) / (3.0 - 2.2)
        # 4-decimal files: each z to 5e-5 m, so each slope to about 2e-4 m per m
        assert slope_ab == pytest.approx(slope_bc, abs=5e-4)
        assert abs(slope_ab) > 0.05  # and the height does move the depth


def test_predict_gives_the_camera_pitch_to_a_pitch_aware_ground_branch(small_dataset, checkpoint):
    """With ``ground_pitch`` the ground depth takes each camera's pitch: its disparity becomes
    ``cos(d) / z_level + sin(d) / H``, the pitch form of the same bottom-centre rows."""
    import dataclasses

    from charm3r.engine import predict_samples
    from charm3r.geometry import Camera
    from charm3r.train import model_from_checkpoint

    model, cfg = model_from_checkpoint(checkpoint)
    d, H = math.radians(2.5), 1.511
    samples = [dataclasses.replace(s, camera=Camera.level(s.camera.K, H, d))
               for s in MultiHeightDataset(small_dataset[0], split="val", dh_inches=0)]
    kw = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=0.0, extras=True)
    level = [det for _, _, det in predict_samples(model, samples, ground_pitch=False, **kw)]
    pitched = [det for _, _, det in predict_samples(model, samples, ground_pitch=True, **kw)]
    assert not cfg.model.ground_pitch  # the default: as the paper, every camera level
    default = [det for _, _, det in predict_samples(model, samples, **kw)]
    assert all(torch.equal(a["z_ground"], b["z_ground"]) for a, b in zip(default, level))
    zl = torch.cat([x["z_ground"] for x in level]).double()
    zp = torch.cat([x["z_ground"] for x in pitched]).double()
    far = cfg.model.far_depth_m
    ok = (zl < far * 0.99) & (zp < far * 0.99) & (zl > 0)
    assert ok.sum() >= 20
    np.testing.assert_allclose((1 / zp[ok]).numpy(), (math.cos(d) / zl[ok] + math.sin(d) / H).numpy(), rtol=1e-4)


@pytest.mark.parametrize("height_from", ["folder", "image"])
def test_predict_with_an_estimated_camera_height(small_dataset, checkpoint, tmp_path, capsys, height_from):
    """``--camera-height auto`` detects as ``--camera-height`` of the estimate it reports would."""
    import json

    images, calibs = _predict_inputs(small_dataset, tmp_path)
    one = next(calibs.iterdir())
    lines = one.read_text().splitlines()  # a calib without gd_to_cam: no height known at all
    one.write_text("".join(line + "\n" for line in lines if not line.startswith("gd_to_cam")))
    out = tmp_path / "auto"
    assert main(["predict", str(checkpoint), "--images", str(images), "--calib", str(one), "--camera-height", "auto",
                 "--height-from", height_from, "--fallback-height", "1.7", "--out", str(out), "--score-threshold", "0",
                 "--height-min-score", "0", "--quiet"]) == 0
    doc = json.loads((out / "camera_height.json").read_text())
    rows = doc["frames"]
    assert [r["frame"] for r in rows] == sorted(p.stem for p in images.iterdir()) and doc["from"] == height_from
    assert "camera height of" in capsys.readouterr().err
    # the one-epoch model's boxes (all 50 of an image, whatever their score) give some height
    assert all(not r["fallback"] and r["n_used"] >= 3 and r["height_m"] != 1.7 for r in rows)
    if height_from == "folder":
        assert len({r["height_m"] for r in rows}) == 1
    for r in rows:
        fixed = tmp_path / f"fixed_{r['frame']}"
        assert main(["predict", str(checkpoint), "--images", str(images / f"{r['frame']}.png"), "--calib", str(one),
                     "--camera-height", repr(r["height_m"]), "--out", str(fixed), "--score-threshold", "0",
                     "--quiet"]) == 0
        name = f"{r['frame']}.txt"
        assert (fixed / "data" / name).read_text() == (out / "data" / name).read_text()
    # with no confident detection (the default score floor, 0.3), the fallback height, said so
    out = tmp_path / "none"
    assert main(["predict", str(checkpoint), "--images", str(images), "--calib", str(one), "--camera-height", "auto",
                 "--height-from", height_from, "--fallback-height", "1.7", "--out", str(out), "--quiet"]) == 0
    rows = json.loads((out / "camera_height.json").read_text())["frames"]
    assert all(r["fallback"] and r["height_m"] == 1.7 for r in rows)
    assert "usable objects, fewer than" in capsys.readouterr().err


def test_calibrate_height_then_predict_through_the_calibration(small_dataset, checkpoint, tmp_path, capsys):
    """``calibrate-height`` pairs the folder estimates of frames at known heights with those
    heights; ``predict --height-calibration`` maps its estimate back through them."""
    import json

    from charm3r.engine.height import (HeightCalibration, calibrate_height_estimator, calibrate_height_estimators,
                                       estimate_camera_heights)
    from charm3r.geometry import BASE_HEIGHT_M
    from charm3r.train import model_from_checkpoint

    root, _ = small_dataset
    cal_file = tmp_path / "cal.json"
    assert main(["calibrate-height", str(checkpoint), "--data", str(root), "--split", "val", "--heights=-27,30",
                 "--every", "1", "--height-min-score", "0", "--out", str(cal_file), "--quiet"]) == 0
    doc = json.loads(cal_file.read_text())
    model, cfg = model_from_checkpoint(checkpoint)
    want = []
    for dh in (-27, 30):
        samples = list(MultiHeightDataset(root, split="val", dh_inches=dh))
        est = estimate_camera_heights(model, samples, min_score=0.0, fallback_m=BASE_HEIGHT_M,
                                      sizes_hwl=doc_sizes(checkpoint, cfg), input_wh=cfg.data.input_wh,
                                      topk=cfg.test.topk, score_threshold=0.0)[0]
        want.append((est.height_m, samples[0].cam_height_m))
    assert doc["true_m"] == pytest.approx([1.511 - 27 * 0.0254, 1.511 + 30 * 0.0254])
    assert doc["estimated_m"] == pytest.approx([e for e, _ in want], abs=1e-12)
    assert doc["frames"] == [2, 2] and "estimated" in capsys.readouterr().out
    # several readings, one pass of the model per folder, folders in any order: each reading's
    # points are those of the reading alone
    folders = [list(MultiHeightDataset(root, split="val", dh_inches=dh)) for dh in (30, -27)]
    kw = dict(min_score=0.0, sizes_hwl=doc_sizes(checkpoint, cfg), input_wh=cfg.data.input_wh, topk=cfg.test.topk)
    cals = calibrate_height_estimators(model, folders, priors=("class", "segment"), **kw)
    assert cals["class"].estimated_m == pytest.approx(doc["estimated_m"], abs=1e-12)
    assert cals["segment"] == calibrate_height_estimator(model, folders, prior="segment", **kw)
    assert cals["segment"].true_m == pytest.approx(doc["true_m"]) and cals["segment"] != cals["class"]
    with pytest.raises(ValueError, match="one or more of .*'roofs'"):
        calibrate_height_estimators(model, folders, priors=("class", "roofs"), **kw)

    images, calibs = _predict_inputs(small_dataset, tmp_path)
    one = next(calibs.iterdir())
    args = ["predict", str(checkpoint), "--images", str(images), "--calib", str(one), "--camera-height", "auto",
            "--score-threshold", "0", "--height-min-score", "0", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "raw")]) == 0
    # a calibration by hand: the true heights 1.2x the estimates' distance from 1 m, plus 0.1
    (tmp_path / "hand.json").write_text(json.dumps({"estimated_m": [1.0, 2.0], "true_m": [1.1, 2.3]}))
    assert main(args + ["--out", str(tmp_path / "cal"), "--height-calibration", str(tmp_path / "hand.json")]) == 0
    raw = json.loads((tmp_path / "raw" / "camera_height.json").read_text())
    cal = json.loads((tmp_path / "cal" / "camera_height.json").read_text())
    assert cal["calibration"] == {"estimated_m": [1.0, 2.0], "true_m": [1.1, 2.3]} and raw["calibration"] is None
    for r, c in zip(raw["frames"], cal["frames"]):
        assert not r["fallback"] and c["height_m"] == pytest.approx(1.1 + 1.2 * (r["height_m"] - 1.0), abs=1e-12)
        assert c["height_se_m"] == pytest.approx(1.2 * r["height_se_m"])
    assert HeightCalibration.load(tmp_path / "hand.json")(1.5) == pytest.approx(1.7)
    # the calibration made above, with this estimate's settings (class reading, min score 0): taken
    assert main(args + ["--out", str(tmp_path / "made"), "--height-calibration", str(cal_file)]) == 0
    # a calibration made with other settings than this estimate's: refused, the file and setting named
    (tmp_path / "other.json").write_text(json.dumps({**doc, "prior": "box"}))
    assert main(args + ["--out", str(tmp_path / "other"), "--height-calibration", str(tmp_path / "other.json")]) == 2
    assert "other.json was made with prior 'box', and this estimate with 'class'" in capsys.readouterr().err
    assert not (tmp_path / "other").exists()
    # a calibration file that is not one: the file named, nothing detected
    (tmp_path / "bad.json").write_text("[1, 2]")
    assert main(args + ["--out", str(tmp_path / "bad"), "--height-calibration", str(tmp_path / "bad.json")]) == 2
    assert "bad.json: not a height calibration" in capsys.readouterr().err


def doc_sizes(checkpoint, cfg):
    from charm3r.engine import training_label_sizes
    from charm3r.train import load_checkpoint

    return training_label_sizes(load_checkpoint(checkpoint), cfg)


def test_height_estimate_falls_back_from_the_horizon_fit_to_the_level_camera_to_the_default():
    from charm3r.engine.height import _fit

    rng = np.random.default_rng(0)
    z, h3d = rng.uniform(8, 40, 12), np.full(12, 1.5)
    y, h2d = 350.0 * 1.6 / z, 350.0 * h3d / z  # rows below the principal point of a level camera at 1.6 m
    # the line's reading (v_bottom, h2d, h3d) and the box reading (bottom, top, h3d, half depth)
    for prior, reading in (("segment", (y, h2d, h3d)), ("class", (y, y - h2d, h3d, np.zeros(12)))):
        full = _fit(prior, reading, 350.0, 9.9, fit_horizon=True)
        assert full.height_m == pytest.approx(1.6) and full.horizon_v == pytest.approx(0.0, abs=1e-3)
        assert full.n_used == 12
        # too few to fit a horizon: the level camera's
        level = _fit(prior, tuple(a[:4] for a in reading), 350.0, 9.9, fit_horizon=True)
        assert level.height_m == pytest.approx(1.6) and level.horizon_v == 0.0 and not level.fallback
        none = _fit(prior, tuple(a[:1] for a in reading), 350.0, 9.9, fit_horizon=False)
        assert none.fallback and none.height_m == 9.9 and "1 usable objects" in none.reason


@pytest.mark.parametrize("case", ["missing_calib", "malformed_calib", "unreadable_image", "bad_height",
                                  "word_height", "no_height_in_calib", "empty_folder"])
def test_predict_bad_inputs_are_clear_errors(small_dataset, checkpoint, tmp_path, capsys, case):
    images, calibs = _predict_inputs(small_dataset, tmp_path)
    stems = sorted(p.stem for p in images.iterdir())
    extra, expect = [], None
    if case == "missing_calib":
        (calibs / f"{stems[1]}.txt").unlink()
        expect = f"{stems[1]}.txt: no calib for image {stems[1]}"
    elif case == "malformed_calib":
        lines = (calibs / f"{stems[0]}.txt").read_text().splitlines()
        lines[2] = "P2: 1 2 3"
        (calibs / f"{stems[0]}.txt").write_text("\n".join(lines) + "\n")
        expect = f"{stems[0]}.txt:3:"
    elif case == "unreadable_image":
        bad = images / "zzz_broken.png"
        bad.write_bytes(b"not a png at all")
        shutil.copy(calibs / f"{stems[0]}.txt", calibs / "zzz_broken.txt")
        expect = "zzz_broken.png: cannot read image"
    elif case == "bad_height":
        extra, expect = ["--camera-height", "-1"], "--camera-height must be > 0"
    elif case == "word_height":
        extra, expect = ["--camera-height", "tall"], "--camera-height must be a number of metres or 'auto', got 'tall'"
    elif case == "no_height_in_calib":
        p = calibs / f"{stems[0]}.txt"
        p.write_text("".join(line + "\n" for line in p.read_text().splitlines() if not line.startswith("gd_to_cam")))
        expect = "has no gd_to_cam line"
    elif case == "empty_folder":
        shutil.rmtree(images)
        images.mkdir()
        expect = "no images"
    out = tmp_path / "out"
    rc = main(["predict", str(checkpoint), "--images", str(images), "--calib", str(calibs), "--out", str(out),
               "--quiet", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and expect in err, err
    assert not (out / "data").exists()  # nothing predicted: no half-done output


def test_offline_merge_with_itself_changes_nothing(small_dataset, checkpoint, tmp_path):
    from charm3r.study import evaluate_checkpoint

    root, _ = small_dataset
    evaluate_checkpoint(checkpoint, root, 0, tmp_path / "a", device="cpu", progress=False)
    evaluate_checkpoint(checkpoint, root, 0, tmp_path / "b", device="cpu", progress=False, merge_with=checkpoint)
    files = sorted((tmp_path / "a" / "data").iterdir())
    assert files and all(f.read_text() == (tmp_path / "b" / "data" / f.name).read_text() for f in files)


def test_test_and_predict_do_not_import_the_study(small_dataset, checkpoint, tmp_path):
    """``charm3r test`` and ``predict`` run on the engine alone (nothing of charm3r.study is loaded)."""
    import subprocess
    import sys

    root = small_dataset[0]
    d = root / "height0" / "validation"
    code = (
        "import sys\n"
        "from charm3r.cli import main\n"
        f"assert main(['test', {str(checkpoint)!r}, '--data', {str(root)!r}, '--height', '0', '--out', "
        f"{str(tmp_path / 'T')!r}, '--quiet']) == 0\n"
        f"assert main(['predict', {str(checkpoint)!r}, '--images', {str(d / 'image')!r}, '--calib', "
        f"{str(d / 'calib')!r}, '--out', {str(tmp_path / 'P')!r}, '--quiet']) == 0\n"
        "study = sorted(m for m in sys.modules if m.startswith('charm3r.study'))\n"
        "assert not study, study\n"
        "assert 'charm3r.engine' in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert (tmp_path / "T" / "metrics.json").is_file() and any((tmp_path / "P" / "data").iterdir())
