"""Safe and honest under bad input (issue 14): checkpoints read as data, no writes outside the
output, numbers and data checked, KITTI frames handled as the labels mean them."""

import os
from pathlib import Path

import pytest
import torch

from charm3r.errors import ConfigError
from charm3r.train.loop import model_from_checkpoint


class _Payload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_a_crafted_checkpoint_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"model": {}, "config": {}, "x": _Payload(str(marker))}, tmp_path / "evil.pt")
    with pytest.raises(ConfigError, match="evil.pt: not a charm3r checkpoint"):
        model_from_checkpoint(tmp_path / "evil.pt")
    assert not marker.exists()


# ---- paths -------------------------------------------------------------------------------------

@pytest.mark.parametrize("fid", ["../../../../x", "..", ".", "a/b", "/etc/passwd", "a\\b"])
def test_a_frame_id_that_leaves_its_folder_is_refused(tmp_path, fid):
    from charm3r.data import read_image_set
    from charm3r.errors import DataFormatError

    listing = tmp_path / "val.txt"
    listing.write_text(f"000000\n{fid}\n")
    with pytest.raises(DataFormatError, match=r"val\.txt:2: bad frame id"):
        read_image_set(listing)


def _tiny_checkpoint(root, path, *, config=None, state=None):
    from charm3r.model import Detector
    from charm3r.train import load_config
    from test_train import tiny_overrides

    cfg = load_config("configs/cpu.yaml", tiny_overrides(root))
    state = Detector(config=cfg.model).state_dict() if state is None else state
    torch.save({"model": state, "config": (config or cfg).to_dict()}, path)
    return state


def test_test_command_writes_nothing_outside_out_for_a_hostile_split(small_dataset, tmp_path):
    import shutil

    from charm3r.cli import main

    root = tmp_path / "a" / "b" / "ds"
    shutil.copytree(small_dataset[0], root)
    (root / "ImageSets" / "val.txt").write_text("000000\n../../../../escaped\n")
    _tiny_checkpoint(small_dataset[0], tmp_path / "m.pt")
    before = set(tmp_path.rglob("*"))
    assert main(["test", str(tmp_path / "m.pt"), "--data", str(root), "--height", "0", "--out",
                 str(tmp_path / "a" / "T"), "--quiet"]) != 0
    assert set(tmp_path.rglob("*")) == before


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_respect_the_umask(tmp_path, umask, mode):
    import os

    from charm3r._io import atomic_write_text

    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "out.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "out.txt").stat().st_mode & 0o777 == mode


# ---- numbers -----------------------------------------------------------------------------------

def test_1e_minus_3_is_a_number():
    from charm3r.train import load_config

    assert load_config("configs/cpu.yaml", ["optim.lr=1e-3"]).optim.lr == 1e-3
    assert load_config("configs/cpu.yaml", ["loss.bottom_weight=2E+1"]).loss.bottom_weight == 20.0


@pytest.mark.parametrize("item, says", [
    ("optim.lr=.inf", "optim.lr: expected a finite number, got inf"),
    ("optim.lr=-1", "lr must be > 0, got -1.0"),
    ("optim.lr=0", "lr must be > 0"),
    ("train.workers=-3", "workers must be >= 0, got -3"),
    ("data.max_frames=0", "max_frames must be >= 1, got 0"),
    ("optim.batch_size=0", "batch_size must be >= 1"),
    ("optim.lr=abc", "expected a number, got 'abc'"),
])
def test_a_bad_set_is_named_and_leaves_nothing_behind(tmp_path, item, says):
    from charm3r.cli import main
    from charm3r.train import load_config

    with pytest.raises(ConfigError) as err:
        load_config("configs/cpu.yaml", ["optim.epochs=2", item])
    assert str(err.value).startswith(f"--set {item}: ") and says in str(err.value)
    assert main(["train", "configs/cpu.yaml", "--set", item, "--out", str(tmp_path / "run")]) != 0
    assert not (tmp_path / "run").exists()


def test_a_bad_file_value_blames_the_file(tmp_path):
    from charm3r.train import load_config

    bad = tmp_path / "bad.yaml"
    bad.write_text("optim:\n  lr: -1\n")
    with pytest.raises(ConfigError, match=r"^.*bad\.yaml: optim: lr must be > 0"):
        load_config(bad, ["optim.epochs=2"])


def test_training_stops_before_a_non_finite_step(small_dataset, tmp_path):
    from charm3r.errors import NonFiniteError
    from charm3r.train import load_config, train
    from charm3r.train.loop import load_checkpoint
    from test_train import tiny_overrides

    cfg = load_config("configs/cpu.yaml", tiny_overrides(small_dataset[0], **{"optim.lr": 1e30, "optim.warmup_epochs": 0,
                                                                             "loss.htl": "false"}))
    with pytest.raises(NonFiniteError, match="before the optimiser step, so no weight changed") as err:
        train(cfg, tmp_path / "run", device="cpu", progress=False)
    assert "Lower optim.lr" in str(err.value)
    assert not (tmp_path / "run" / "model.pt").exists()
    if (tmp_path / "run" / "last.pt").exists():  # the last checkpoint holds the last finite weights
        state = load_checkpoint(tmp_path / "run" / "last.pt")["model"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_inference_refuses_non_finite_weights(small_dataset, tmp_path):
    from charm3r.errors import NonFiniteError
    from charm3r.train.loop import model_from_checkpoint

    state = _tiny_checkpoint(small_dataset[0], tmp_path / "ok.pt")
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name] = state[name] * float("nan")
    _tiny_checkpoint(small_dataset[0], tmp_path / "nan.pt", state=state)
    with pytest.raises(NonFiniteError, match=rf"nan\.pt: 1 of {len(state)} tensors hold NaN or inf \(first: {name}\)"):
        model_from_checkpoint(tmp_path / "nan.pt")


def test_a_checkpoint_that_does_not_fit_its_config_is_an_error(small_dataset, tmp_path):
    from charm3r.train import load_config
    from charm3r.train.loop import model_from_checkpoint

    _tiny_checkpoint(small_dataset[0], tmp_path / "other.pt", config=load_config("configs/cpu.yaml"))
    with pytest.raises(ConfigError, match=r"other\.pt: its weights do not fit the model its config describes"):
        model_from_checkpoint(tmp_path / "other.pt")


# ---- KITTI frames: labels in rectified camera 0, P2 = K [I | t] ------------------------------

def _kitti_frame(root, *, offset=True):
    """A KITTI-layout frame with a real calib (P2's fourth column kept or zeroed) and a car whose
    label box is the exact projection of its 3D box through the whole P2."""
    import numpy as np
    from PIL import Image

    from charm3r.data.kitti import Object3D, write_label
    from charm3r.geometry import box2d_of_corners, box3d_corners
    from test_kitti_io import KITTI_CALIB

    base = root / "training"
    for sub in ("image_2", "label_2", "calib"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    lines = KITTI_CALIB.splitlines()
    if not offset:
        p2 = lines[2].split()
        p2[4] = p2[8] = p2[12] = "0"
        lines[2] = " ".join(p2)
    (base / "calib" / "000000.txt").write_text("\n".join(lines) + "\n")
    Image.fromarray(np.full((375, 1242, 3), 90, np.uint8)).save(base / "image_2" / "000000.png")
    from charm3r.data import read_calib

    P2 = read_calib(base / "calib" / "000000.txt").P2
    loc, dims, ry = np.array([2.0, 1.65, 14.0]), np.array([1.5, 1.6, 3.9]), 0.4
    box, _ = box2d_of_corners(box3d_corners(loc[None], dims[None], np.array([ry])), P2)
    write_label(base / "label_2" / "000000.txt", [Object3D("Car", 0.0, 0, 0.0, box[0], dims, loc, ry)])
    return base


def test_a_kitti_label_projects_to_its_box_through_the_training_targets(tmp_path):
    import numpy as np

    from charm3r.data import KittiDataset
    from charm3r.data.targets import TargetConfig
    from charm3r.geometry import box3d_center, project_points
    from charm3r.train.data import TrainSet, resize_to_input

    _kitti_frame(tmp_path)
    ds = KittiDataset(tmp_path)
    s = ds[0]
    assert np.abs(s.calib.offset_m - [0.0605, -0.0018, 0.0050]).max() < 1e-3
    item = TrainSet([ds], input_wh=(448, 192), augment=None, targets=TargetConfig(), seed=0)[(0, 0)]
    o = s.objects[0]
    _, _, _, A = resize_to_input(s.image, s.calib.K, [], (448, 192))
    # the projected 3D centre the targets use is the whole P2's projection of the label, in input px
    c = project_points(box3d_center(o.location, o.dims_hwl), s.calib.P2)
    expected = A[:, :2] @ c + A[:, 2]
    got = item["center3d"][item["mask"]][0].numpy()
    assert np.abs(got - expected).max() < 1.0 * A[1, 1]  # within 1 px of the original image
    # and so does the 2D box: the label frame shifted into camera 2 projects onto the label box
    from charm3r.data.kitti import shift_objects
    from charm3r.geometry import box2d_of_corners, box3d_corners

    m = shift_objects([o], s.calib.offset_m)[0]
    P = np.concatenate([s.calib.K, np.zeros((3, 1))], 1)
    box, _ = box2d_of_corners(box3d_corners(m.location[None], m.dims_hwl[None], np.array([m.rotation_y])), P)
    assert np.abs(box[0] - o.box2d).max() < 1.0
    unshifted, _ = box2d_of_corners(box3d_corners(o.location[None], o.dims_hwl[None], np.array([o.rotation_y])), P)
    assert np.abs(unshifted[0] - o.box2d).max() > 2.0  # what dropping P2[:, 3] did


def test_predict_writes_the_label_frame(tmp_path):
    import numpy as np

    from charm3r.data import KittiDataset
    from charm3r.model import Detector, DetectorConfig
    from charm3r.engine import predict_samples

    _kitti_frame(tmp_path / "with")
    _kitti_frame(tmp_path / "without", offset=False)
    torch.manual_seed(0)
    model = Detector(config=DetectorConfig(neck_channels=16))
    runs = []
    for name in ("with", "without"):
        s = KittiDataset(tmp_path / name)[0]
        (_, objs), = predict_samples(model, [s], input_wh=(448, 192), score_threshold=0.0, topk=5)
        runs.append(np.array([o.location for o in objs]))
    # the same image and intrinsics give the same camera-frame boxes; written out, they differ by
    # exactly the label frame's offset from camera 2
    assert len(runs[0]) == 5
    offset = KittiDataset(tmp_path / "with")[0].calib.offset_m
    np.testing.assert_allclose(runs[0], runs[1] - offset, atol=1e-9)


# ---- data --------------------------------------------------------------------------------------

def test_a_16_bit_greyscale_png_is_scaled_not_clipped(tmp_path):
    import numpy as np
    from PIL import Image

    from charm3r.data import read_image

    grey = np.array([[0, 257, 32768, 65535]], np.uint16)
    Image.fromarray(grey).save(tmp_path / "g16.png")
    rgb = read_image(tmp_path / "g16.png")
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 4, 3)
    np.testing.assert_array_equal(rgb[..., 0], [[0, 1, 128, 255]])
    assert (rgb[..., 0] == rgb[..., 2]).all()


def test_a_floating_point_image_is_refused(tmp_path):
    import numpy as np
    from PIL import Image

    from charm3r.data import read_image
    from charm3r.errors import DataFormatError

    Image.fromarray(np.zeros((4, 4), np.float32)).save(tmp_path / "f.tiff")
    with pytest.raises(DataFormatError, match=r"f\.tiff: floating-point image"):
        read_image(tmp_path / "f.tiff")


def test_camera_height_inf_is_named(small_dataset):
    from charm3r.errors import Charm3rError
    from charm3r.data import ImageFolder

    d = small_dataset[0] / "height0" / "validation"
    with pytest.raises(Charm3rError, match=r"--camera-height must be > 0 m and finite, got inf"):
        ImageFolder(d / "image", d / "calib", float("inf"))


def _corrupt_png(src, dst):
    """``src`` with its pixel data replaced by garbage under valid chunk CRCs: Pillow's verify()
    accepts it, decoding fails."""
    import struct
    import zlib

    data = bytearray(open(src, "rb").read())
    i = data.index(b"IDAT") - 4
    n = struct.unpack(">I", data[i:i + 4])[0]
    junk = bytes((k * 37) % 251 for k in range(n))
    data[i + 8:i + 8 + n] = junk
    data[i + 8 + n:i + 12 + n] = struct.pack(">I", zlib.crc32(b"IDAT" + junk))
    open(dst, "wb").write(bytes(data))


def test_predict_decodes_every_image_before_it_writes(small_dataset, tmp_path, capsys):
    import shutil

    from PIL import Image

    from charm3r.cli import main

    d = small_dataset[0] / "height0" / "validation"
    images = tmp_path / "images"
    images.mkdir()
    for p in sorted((d / "image").glob("*.png")):
        shutil.copy(p, images / p.name)
    _corrupt_png(images / "000000.png", images / "zzz.png")
    shutil.copy(d / "calib" / "000000.txt", tmp_path / "calib.txt")
    with Image.open(images / "zzz.png") as im:
        im.verify()  # the old up-front check passed this file
    _tiny_checkpoint(small_dataset[0], tmp_path / "m.pt")
    rc = main(["predict", str(tmp_path / "m.pt"), "--images", str(images), "--calib", str(tmp_path / "calib.txt"),
               "--out", str(tmp_path / "P"), "--quiet"])
    assert rc == 2 and "zzz.png: cannot read image" in capsys.readouterr().err
    assert not (tmp_path / "P").exists() or not any((tmp_path / "P").rglob("*.txt"))


def test_predict_warns_when_the_focal_length_is_far_from_the_training_one(small_dataset, tmp_path, capsys):
    from charm3r.cli import main

    base = _kitti_frame(tmp_path / "kitti")
    _tiny_checkpoint(small_dataset[0], tmp_path / "m.pt")  # trained on the rendered data: 353.9 px
    args = ["predict", str(tmp_path / "m.pt"), "--camera-height", "1.65", "--quiet"]
    assert main(args + ["--images", str(base / "image_2"), "--calib", str(base / "calib"), "--out", str(tmp_path / "P")]) == 0
    err = capsys.readouterr().err
    # 707 px x 0.361 (1242 px fitted into 448) = 255 px, 28% under 353.9
    assert "warning: 1 image(s) (000000) reach the network at a focal length of 255 px" in err and "-28%" in err
    d = small_dataset[0] / "height0" / "validation"
    assert main(args + ["--images", str(d / "image"), "--calib", str(d / "calib"), "--out", str(tmp_path / "R")]) == 0
    assert "warning" not in capsys.readouterr().err


def test_resizing_keeps_pixels_square():
    import numpy as np

    from charm3r.data.augment import scale_shift_affine

    A = scale_shift_affine((1242, 375), (448, 192))
    assert A[0, 0] == A[1, 1] == pytest.approx(448 / 1242)
    corners = A[:, :2] @ np.array([[0, 1241], [0, 374]]) + A[:, 2:]
    assert corners.min() >= -0.5 and corners[0].max() <= 447.5 and corners[1].max() <= 191.5  # all of it, padded
    np.testing.assert_array_equal(scale_shift_affine((448, 192), (448, 192)), [[1, 0, 0], [0, 1, 0]])


def test_training_without_labels_is_an_error_and_writes_nothing(small_dataset, tmp_path):
    import shutil

    from charm3r.errors import DataFormatError
    from charm3r.train import load_config, train
    from test_train import tiny_overrides

    root = tmp_path / "ds"
    shutil.copytree(small_dataset[0], root)
    shutil.rmtree(root / "height0" / "training" / "label")
    cfg = load_config("configs/cpu.yaml", tiny_overrides(root))
    with pytest.raises(DataFormatError, match=r"has no label folder; training needs labels"):
        train(cfg, tmp_path / "run", device="cpu", progress=False)
    assert not (tmp_path / "run").exists()


def test_evaluating_an_empty_gt_folder_is_an_error(tmp_path, capsys):
    from charm3r.cli import main

    (tmp_path / "gt").mkdir()
    (tmp_path / "pred").mkdir()
    assert main(["evaluate", "--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred")]) == 2
    assert "the ground-truth folder has no .txt labels" in capsys.readouterr().err


# ---- output paths ------------------------------------------------------------------------------

def test_output_paths_are_checked_before_work(small_dataset, tmp_path, capsys):
    from charm3r.cli import main

    (tmp_path / "a_file").write_text("x")
    (tmp_path / "a_folder").mkdir()
    cases = [
        (["train", "configs/cpu.yaml", "--out", str(tmp_path / "a_file")], "--out", "is a file; expected a folder"),
        (["evaluate", "--gt", str(tmp_path / "a_folder"), "--pred", str(tmp_path / "a_folder"),
          "--json", str(tmp_path / "a_folder")], "--json", "is a folder; expected a file name"),
        (["generate", "--out", str(tmp_path / "a_file" / "ds"), "--train-scenes", "1"], "--out",
         "is a file, so nothing can be created under it"),
    ]
    for argv, name, says in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"error: {name} " in err and says in err, err
    assert (tmp_path / "a_file").read_text() == "x" and not any((tmp_path / "a_folder").iterdir())


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write anywhere")
def test_a_read_only_output_folder_is_an_error(tmp_path, capsys):
    from charm3r.cli import main

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["train", "configs/cpu.yaml", "--out", str(ro / "run")]) == 2
        assert "is not writable" in capsys.readouterr().err
    finally:
        ro.chmod(0o755)


def test_a_study_config_path_is_relative_to_the_study_file(tmp_path, monkeypatch):
    from charm3r.study.sweep import Study

    (tmp_path / "studies").mkdir()
    (tmp_path / "cpu.yaml").write_text("optim:\n  epochs: 2\n")
    study = tmp_path / "studies" / "s.yaml"
    study.write_text("data: data/x\nconfig: ../cpu.yaml\nmethods: [source]\n")
    elsewhere = tmp_path / "w" / "sub"
    elsewhere.mkdir(parents=True)
    (tmp_path / "w" / "cpu.yaml").write_text("unrelated: true\n")  # ../cpu.yaml from the working directory
    monkeypatch.chdir(elsewhere)
    assert Path(Study.load(study).config).resolve() == (tmp_path / "cpu.yaml").resolve()
    study.write_text("data: data/x\nconfig: ../nope.yaml\nmethods: [source]\n")
    with pytest.raises(ConfigError, match=r"s\.yaml: config \.\./nope\.yaml not found"):
        Study.load(study)


@pytest.mark.parametrize("what", ["truncated", "foreign"])
def test_a_truncated_or_foreign_checkpoint_is_an_error(small_dataset, tmp_path, what):
    from charm3r.train.loop import model_from_checkpoint

    _tiny_checkpoint(small_dataset[0], tmp_path / "ok.pt")
    data = (tmp_path / "ok.pt").read_bytes()
    (tmp_path / "bad.pt").write_bytes(data[: len(data) // 2] if what == "truncated" else b"PK\x03\x04 not a model")
    with pytest.raises(ConfigError, match=r"bad\.pt: not a charm3r checkpoint"):
        model_from_checkpoint(tmp_path / "bad.pt")


@pytest.mark.parametrize("p2, says", [
    ("1e-30 0 600 0 0 1e-30 180 0 0 0 1 0", "are not a camera's"),
    ("700 0 600 0 0 300 180 0 0 0 1 0", "nearly square pixels"),
    ("700 0 600 0 0 nan 180 0 0 0 1 0", "NaN or inf in P2"),
    ("-700 0 600 0 0 700 180 0 0 0 1 0", "non-positive focal length"),
])
def test_an_implausible_calib_is_refused(tmp_path, p2, says):
    from charm3r.data import read_calib
    from charm3r.errors import DataFormatError

    (tmp_path / "c.txt").write_text(f"P2: {p2}\n")
    with pytest.raises(DataFormatError, match=r"c\.txt.*" + says):
        read_calib(tmp_path / "c.txt")


@pytest.mark.parametrize("h", ["nan", "-inf"])
def test_camera_height_nan_is_named(small_dataset, h):
    from charm3r.errors import Charm3rError
    from charm3r.data import ImageFolder

    d = small_dataset[0] / "height0" / "validation"
    with pytest.raises(Charm3rError, match=r"--camera-height must be > 0 m and finite"):
        ImageFolder(d / "image", d / "calib", float(h))


def test_an_empty_training_split_is_an_error(small_dataset, tmp_path):
    import shutil

    from charm3r.errors import DataFormatError
    from charm3r.train import load_config, train
    from test_train import tiny_overrides

    root = tmp_path / "ds"
    shutil.copytree(small_dataset[0], root)
    (root / "ImageSets" / "train.txt").write_text("")
    cfg = load_config("configs/cpu.yaml", tiny_overrides(root))
    with pytest.raises(DataFormatError, match=r"the train split at height \+0 has no frames"):
        train(cfg, tmp_path / "run", device="cpu", progress=False)
    assert not (tmp_path / "run").exists()


def test_testing_a_split_without_labels_is_an_error(small_dataset, tmp_path, capsys):
    import shutil

    from charm3r.cli import main

    root = tmp_path / "ds"
    shutil.copytree(small_dataset[0], root)
    shutil.rmtree(root / "height0" / "validation" / "label")
    _tiny_checkpoint(small_dataset[0], tmp_path / "m.pt")
    assert main(["test", str(tmp_path / "m.pt"), "--data", str(root), "--height", "0", "--out", str(tmp_path / "T"),
                 "--quiet"]) == 2
    assert "the val split at height +0 has no label folder; nothing to test against" in capsys.readouterr().err
    assert not (tmp_path / "T").exists()
