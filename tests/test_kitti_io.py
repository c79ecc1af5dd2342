import numpy as np
import pytest

from charm3r.data import (
    Calibration,
    KittiDataset,
    MultiHeightDataset,
    Object3D,
    calib_from_camera,
    read_calib,
    read_image,
    read_label,
    write_calib,
    write_label,
)
from charm3r.errors import DataFormatError
from charm3r.geometry import Camera

# A real KITTI training calib (000000.txt of the object benchmark), written by hand.
KITTI_CALIB = """P0: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 0.000000000000e+00 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 -3.797842000000e+02 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 4.575831000000e+01 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 -3.454157000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.981016000000e-03
P3: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 -3.341081000000e+02 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 2.330660000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.201153000000e-03
R0_rect: 9.999128000000e-01 1.009263000000e-02 -8.511932000000e-03 -1.012729000000e-02 9.999406000000e-01 -4.037671000000e-03 8.470675000000e-03 4.123522000000e-03 9.999556000000e-01
Tr_velo_to_cam: 6.927964000000e-03 -9.999722000000e-01 -2.757829000000e-03 -2.457729000000e-02 -1.162982000000e-03 2.749836000000e-03 -9.999955000000e-01 -6.127237000000e-02 9.999753000000e-01 6.931141000000e-03 -1.143899000000e-03 -3.321029000000e-01
Tr_imu_to_velo: 9.999976000000e-01 7.553071000000e-04 -2.035826000000e-03 -8.086759000000e-01 -7.854027000000e-04 9.998898000000e-01 -1.482298000000e-02 3.195559000000e-01 2.024406000000e-03 1.482454000000e-02 9.998881000000e-01 -7.997231000000e-01
"""
KITTI_LABEL = """Pedestrian 0.00 0 -0.20 712.40 143.00 810.73 307.92 1.89 0.48 1.20 1.84 1.47 8.41 0.01
Car 0.88 3 -0.69 0.00 192.37 402.31 374.00 1.60 1.57 3.23 -2.70 1.74 3.68 -1.29
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10
"""


def test_hand_written_kitti_calib_parses(tmp_path):
    p = tmp_path / "000000.txt"
    p.write_text(KITTI_CALIB)
    c = read_calib(p)
    assert c.P2.shape == (3, 4) and c.P2[0, 0] == 707.0493 and c.P2[1, 2] == 180.5066
    assert c.P2[0, 3] == 45.75831 and c.P1[0, 3] == -379.7842
    assert c.R0_rect[0, 1] == pytest.approx(0.01009263)
    assert c.Tr_velo_to_cam[2, 3] == pytest.approx(-0.3321029)
    assert c.gd_to_cam is None and c.intrinsics is None
    np.testing.assert_array_equal(c.K, [[707.0493, 0, 604.0814], [0, 707.0493, 180.5066], [0, 0, 1]])
    with pytest.raises(DataFormatError, match="no gd_to_cam"):
        c.cam_height_m()
    assert c.camera(default_height_m=1.65).cam_height_m == 1.65
    assert c.camera(default_height_m=1.65, height_override_m=2.0).cam_height_m == 2.0


def test_hand_written_kitti_label_parses(tmp_path):
    p = tmp_path / "000000.txt"
    p.write_text(KITTI_LABEL)
    objs = read_label(p)
    assert [o.cls for o in objs] == ["Pedestrian", "Car", "DontCare"]
    ped = objs[0]
    assert ped.truncated == 0.0 and ped.occluded == 0 and ped.alpha == -0.2
    np.testing.assert_array_equal(ped.box2d, [712.40, 143.00, 810.73, 307.92])
    np.testing.assert_array_equal(ped.dims_hwl, [1.89, 0.48, 1.20])
    np.testing.assert_array_equal(ped.location, [1.84, 1.47, 8.41])
    assert ped.rotation_y == 0.01 and ped.score is None
    assert objs[1].occluded == 3 and objs[1].truncated == 0.88


def test_calib_with_height_lines_round_trip(tmp_path):
    cam = Camera.level(np.array([[353.9, 0, 224], [0, 353.9, 80], [0, 0, 1.0]]), 1.511 + 30 * 0.0254)
    write_calib(tmp_path / "c.txt", calib_from_camera(cam))
    text = (tmp_path / "c.txt").read_text()
    assert text.splitlines()[7].startswith("gd_to_cam:") and text.splitlines()[8].startswith("intrinsics:")
    c = read_calib(tmp_path / "c.txt")
    assert c.cam_height_m() == pytest.approx(2.273)
    assert c.gd_to_cam[1, 3] == pytest.approx(2.273)
    np.testing.assert_allclose(c.intrinsics, cam.K)


def test_label_write_read_round_trip_with_score(tmp_path):
    objs = [Object3D("Car", 0.1, 1, -1.5, [1, 2, 30, 40], [1.5, 1.6, 3.9], [1.0, 1.5, 20.0], -1.52, score=0.93),
            Object3D("Cyclist", 0.0, 0, 0.5, [5, 6, 7, 8], [1.7, 0.6, 1.8], [-3.0, 1.5, 9.5], 0.4, score=0.25)]
    write_label(tmp_path / "p.txt", objs)
    back = read_label(tmp_path / "p.txt", with_score=True)
    for a, b in zip(objs, back):
        assert a.cls == b.cls and a.score == pytest.approx(b.score)
        np.testing.assert_allclose(a.location, b.location)
        np.testing.assert_allclose(a.box2d, b.box2d)
    assert len((tmp_path / "p.txt").read_text().splitlines()[0].split()) == 16


@pytest.mark.parametrize("line, message", [
    ("Car 0.00 0 -1.5 1 2 3 4 1.5 1.6 3.9 1.0 1.5 20.0", "expected 15 or 16 fields, got 14"),
    ("Car 0.00 0 -1.5 1 2 3 4 1.5 1.6 3.9 1.0 1.5 abc -1.5", "non-numeric"),
    ("Bus 0.00 0 -1.5 1 2 3 4 1.5 1.6 3.9 1.0 1.5 20.0 -1.5", "unknown class 'Bus'"),
])
def test_bad_label_lines_name_file_and_line(tmp_path, line, message):
    p = tmp_path / "000007.txt"
    p.write_text("Car 0.00 0 -1.5 1 2 3 4 1.5 1.6 3.9 1.0 1.5 20.0 -1.5\n" + line + "\n")
    with pytest.raises(DataFormatError, match=message) as e:
        read_label(p)
    assert str(e.value).startswith(f"{p}:2: ")


def test_unknown_class_accepted_when_asked(tmp_path):
    p = tmp_path / "l.txt"
    p.write_text("Bus 0.00 0 -1.5 1 2 3 4 1.5 1.6 3.9 1.0 1.5 20.0 -1.5\n")
    assert read_label(p, known_classes=None)[0].cls == "Bus"


def test_calib_without_p2_is_an_error(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("\n".join(l for l in KITTI_CALIB.splitlines() if not l.startswith("P2")))
    with pytest.raises(DataFormatError, match="no P2 line") as e:
        read_calib(p)
    assert str(p) in str(e.value)


def test_calib_bad_value_names_line(tmp_path):
    p = tmp_path / "calib.txt"
    lines = KITTI_CALIB.splitlines()
    lines[4] = "R0_rect: 1 0 0 0 1 0 0 0"
    p.write_text("\n".join(lines))
    with pytest.raises(DataFormatError, match=r"calib.txt:5: R0_rect needs 9 values, got 8"):
        read_calib(p)


def test_missing_image_is_an_error(tmp_path):
    with pytest.raises(DataFormatError, match="image file not found") as e:
        read_image(tmp_path / "nope.png")
    assert "nope.png" in str(e.value)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(DataFormatError, match="cannot read image"):
        read_image(tmp_path / "bad.png")


def test_plain_kitti_layout_loads_with_default_height(tmp_path):
    from PIL import Image

    base = tmp_path / "training"
    for d in ("image_2", "label_2", "calib"):
        (base / d).mkdir(parents=True)
    Image.new("RGB", (1242, 375)).save(base / "image_2" / "000000.png")
    (base / "calib" / "000000.txt").write_text(KITTI_CALIB)
    (base / "label_2" / "000000.txt").write_text(KITTI_LABEL)
    ds = KittiDataset(tmp_path)
    s = ds[0]
    assert len(ds) == 1 and s.cam_height_m == 1.65 and len(s.objects) == 3
    assert s.image.shape == (375, 1242, 3)
    assert KittiDataset(tmp_path, height_override_m=2.2)[0].cam_height_m == 2.2
    # a frame whose image is missing is reported, not skipped
    (base / "calib" / "000001.txt").write_text(KITTI_CALIB)
    (base / "label_2" / "000001.txt").write_text(KITTI_LABEL)
    (tmp_path / "ImageSets").mkdir()
    (tmp_path / "ImageSets" / "val.txt").write_text("000000\n000001\n")
    with pytest.raises(DataFormatError, match="no image for frame 000001"):
        KittiDataset(tmp_path, image_set="val")[1]


def test_multi_height_missing_height_lists_available(small_dataset):
    root, _ = small_dataset
    with pytest.raises(DataFormatError, match=r"no height 5 .*-27, -24"):
        MultiHeightDataset(root, split="val", dh_inches=5)
