import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from charm3r.data import MultiHeightDataset, read_label
from charm3r.geometry import Camera, dh_inches_to_m
from charm3r.synth import GenerateConfig, generate
from charm3r.synth.generate import scene_seed
from charm3r.synth.presets import PRESETS
from charm3r.synth.render import Renderer, occlusion_level
from charm3r.synth.scene import build_scene

PRESET = PRESETS["cpu"]


def tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_occlusion_levels():
    assert [occlusion_level(f) for f in (1.0, 0.8, 0.79, 0.5, 0.49, 0.1, 0.09)] == [0, 0, 1, 1, 2, 2, None]


def test_every_label_sits_on_the_ground(small_dataset):
    root, cfg = small_dataset
    n = 0
    for split in ("train", "val"):
        for dh in cfg.heights(split):
            for s in MultiHeightDataset(root, split=split, dh_inches=dh):
                H = PRESET.base_height_m + dh_inches_to_m(dh)
                assert s.cam_height_m == pytest.approx(H, abs=1e-9)
                for o in s.objects:
                    assert abs(o.location[1] - H) <= 1e-3
                    assert o.location[2] >= 2.0
                    n += 1
    assert n > 100


def test_heights_share_the_layout(small_dataset):
    root, cfg = small_dataset
    base = {s.frame_id: s.objects for s in MultiHeightDataset(root, split="val", dh_inches=0)}
    matched = 0
    for dh in cfg.val_heights:
        for s in MultiHeightDataset(root, split="val", dh_inches=dh):
            ref = base[s.frame_id]
            for o in s.objects:
                same = [r for r in ref if r.cls == o.cls and np.allclose(r.location[[0, 2]], o.location[[0, 2]], atol=1e-9)]
                if not same:
                    continue  # visible at this height only
                r = same[0]
                np.testing.assert_array_equal(r.dims_hwl, o.dims_hwl)
                assert r.rotation_y == o.rotation_y
                assert o.location[1] - r.location[1] == pytest.approx(dh_inches_to_m(dh), abs=1e-9)
                matched += 1
    assert matched > 50


def assert_pixels_inside_boxes(frame):
    assert frame.objects
    for o, body in zip(frame.objects, frame.body_ids):
        ys, xs = np.nonzero(frame.segmentation == body)
        x1, y1, x2, y2 = o.box2d
        # rasterisation decides pixel coverage to within half a pixel
        assert xs.min() >= x1 - 1 and xs.max() <= x2 + 1, o.to_line()
        assert ys.min() >= y1 - 1 and ys.max() <= y2 + 1, o.to_line()


def test_segmentation_pixels_lie_inside_2d_boxes():
    with Renderer(PRESET.width, PRESET.height) as r:
        for i in range(3):
            scene = build_scene("val", np.random.SeedSequence(100 + i))
            r.load(scene)
            for dh in (-27, 30):
                assert_pixels_inside_boxes(r.render(Camera.level(PRESET.K, PRESET.base_height_m + dh_inches_to_m(dh))))


_FRESH = """
import sys, numpy as np
from charm3r.synth.render import Renderer
from charm3r.synth.scene import build_scene
from charm3r.synth.presets import PRESETS
from charm3r.geometry import Camera
p = PRESETS["cpu"]
r = Renderer(p.width, p.height)
r.load(build_scene("val", np.random.SeedSequence(int(sys.argv[1]))))
f = r.render(Camera.level(p.K, p.base_height_m))
np.save(sys.argv[2], f.image)
open(sys.argv[3], "w").write("".join(o.to_line() + "\\n" for o in f.objects))
"""


def test_a_scene_leaves_nothing_behind(tmp_path):
    with Renderer(PRESET.width, PRESET.height) as r:
        for seed in (1, 2, 3):  # earlier scenes, full of cars
            r.load(build_scene("train", np.random.SeedSequence(seed)))
            r.render(Camera.level(PRESET.K, PRESET.base_height_m))
        r.load(build_scene("val", np.random.SeedSequence(42)))
        frame = r.render(Camera.level(PRESET.K, PRESET.base_height_m))
    subprocess.run([sys.executable, "-c", _FRESH, "42", tmp_path / "img.npy", tmp_path / "lab.txt"], check=True)
    np.testing.assert_array_equal(frame.image, np.load(tmp_path / "img.npy"))
    assert "".join(o.to_line() + "\n" for o in frame.objects) == (tmp_path / "lab.txt").read_text()


def test_same_seed_same_bytes_whatever_workers_or_shards(tmp_path, small_dataset):
    root, cfg = small_dataset
    generate(tmp_path / "w2", cfg, workers=2, progress=False)
    assert tree_digest(tmp_path / "w2") == tree_digest(root)
    for i in range(2):
        out = generate(tmp_path / "sh", cfg, workers=1, shard=(i, 2), progress=False)
        assert (out is None) == (i == 0)
    assert tree_digest(tmp_path / "sh") == tree_digest(root)


def test_different_settings_in_the_same_folder_are_refused(tmp_path):
    from charm3r.errors import ConfigError

    cfg = GenerateConfig(train_scenes=1, val_scenes=0)
    generate(tmp_path, cfg, progress=False)
    with pytest.raises(ConfigError, match="seed: 0 != 1"):
        generate(tmp_path, GenerateConfig(train_scenes=1, val_scenes=0, seed=1), progress=False)


def _generate_cmd(out):
    exe = Path(sys.executable).with_name("charm3r")
    return [str(exe), "generate", "--out", str(out), "--train-scenes", "6", "--val-scenes", "2",
            "--val-heights=-27,0,30", "--seed", "3", "--quiet"]


def test_killed_generate_resumes_to_identical_files(tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    subprocess.run(_generate_cmd(full), check=True)
    proc = subprocess.Popen(_generate_cmd(killed))
    labels = killed / "height0" / "training" / "label"
    deadline = time.time() + 60
    while time.time() < deadline and len(list(labels.glob("*.txt")) if labels.is_dir() else []) < 2:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "dataset.json").exists(), "the run finished before it was killed"
    subprocess.run(_generate_cmd(killed), check=True)
    assert tree_digest(killed) == tree_digest(full)


@pytest.mark.slow
def test_generate_cli_layout_and_read_back(tmp_path):
    out = tmp_path / "D"
    exe = Path(sys.executable).with_name("charm3r")
    run = subprocess.run([str(exe), "generate", "--train-scenes", "20", "--val-scenes", "10", "--val-heights", "all",
                          "--out", str(out), "--workers", "2", "--quiet"], check=True, capture_output=True, text=True)
    # the pool's closing SIGTERM ends its workers quietly (it once printed a KeyboardInterrupt per worker)
    assert "Traceback" not in run.stderr and "KeyboardInterrupt" not in run.stderr, run.stderr
    import json

    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["preset"]["name"] == "cpu" and manifest["val_heights"] == [-27, -24, -18, -12, -6, 0, 6, 12, 18, 24, 30]
    assert (out / "ImageSets" / "train.txt").read_text().split() == [f"{i:06d}" for i in range(20)]
    assert (out / "ImageSets" / "val.txt").read_text().split() == [f"{i:06d}" for i in range(10)]
    assert sorted(p.name for p in out.iterdir() if p.name.startswith("height")) == sorted(
        f"height{h}" for h in manifest["val_heights"])
    assert not (out / "height30" / "training").exists()
    for h in manifest["val_heights"]:
        d = out / f"height{h}" / "validation"
        for sub, suffix in (("image", ".png"), ("calib", ".txt"), ("label", ".txt")):
            assert sorted(p.name for p in (d / sub).iterdir()) == [f"{i:06d}{suffix}" for i in range(10)]
    assert not list(out.rglob(".tmp-*"))
    # the dataset class reads back exactly the objects the renderer produced
    cfg = GenerateConfig(train_scenes=20, val_scenes=10)
    with Renderer(PRESET.width, PRESET.height) as r:
        for idx in (0, 7):
            r.load(build_scene("val", scene_seed(cfg, "val", idx)))
            for dh in (-27, 30):
                frame = r.render(Camera.level(PRESET.K, PRESET.base_height_m + dh_inches_to_m(dh)))
                s = MultiHeightDataset(out, split="val", dh_inches=dh)[idx]
                assert [o.cls for o in s.objects] == [o.cls for o in frame.objects]
                for a, b in zip(s.objects, frame.objects):
                    np.testing.assert_allclose(a.location, b.location, atol=5e-5)
                    np.testing.assert_allclose(a.dims_hwl, b.dims_hwl, atol=5e-5)
                    np.testing.assert_allclose(a.box2d, b.box2d, atol=5e-3)
                    assert a.occluded == b.occluded
                np.testing.assert_array_equal(s.image, frame.image)
    total = sum(manifest["counts"]["val"]["objects"].values())
    assert total == sum(len(s.objects) for h in manifest["val_heights"]
                        for s in MultiHeightDataset(out, split="val", dh_inches=h))


def test_pitch_jitter_is_written_into_the_calib(tmp_path):
    import math

    from charm3r.data import read_calib

    cfg = GenerateConfig(train_scenes=2, val_scenes=0, pitch_jitter_deg=3.0, seed=5)
    generate(tmp_path, cfg, progress=False)
    pitches = []
    for i in range(2):
        calib = read_calib(tmp_path / "height0" / "training" / "calib" / f"{i:06d}.txt")
        cam = calib.camera()
        assert cam.cam_height_m == pytest.approx(PRESET.base_height_m, abs=1e-9)
        pitches.append(cam.pitch_rad)
        want = build_scene("train", scene_seed(cfg, "train", i), pitch_jitter_deg=3.0).pitch_rad
        assert cam.pitch_rad == pytest.approx(want, abs=1e-9)
    assert all(0 < abs(p) <= math.radians(3.0) for p in pitches)


def test_frames_of_a_scene_follow_the_ego_lane(tmp_path):
    """Several frames per scene: the camera moves along the road, each frame at every height,
    frame ids scene * n + f, and a parked object's label moves by the camera's motion exactly."""
    import math

    cfg = GenerateConfig(train_scenes=2, val_scenes=1, train_heights=(0, 30), val_heights=(0,), seed=3,
                         train_frames_per_scene=3, frame_step_m=4.0)
    generate(tmp_path, cfg, workers=1, progress=False)
    assert (tmp_path / "ImageSets" / "train.txt").read_text().split() == [f"{i:06d}" for i in range(6)]
    assert (tmp_path / "ImageSets" / "val.txt").read_text().split() == ["000000"]
    for dh in (0, 30):
        assert len(MultiHeightDataset(tmp_path, split="train", dh_inches=dh)) == 6
    scene = build_scene("train", scene_seed(cfg, "train", 1), frames=3, frame_step_m=4.0)
    assert len(scene.ego_poses) == 3 and scene.ego_poses[0] == (0.0, 0.0, 0.0)
    ds = MultiHeightDataset(tmp_path, split="train", dh_inches=0)
    first, last = ds[3], ds[5]  # scene 1, frames 0 and 2
    x0, y0, yaw = scene.ego_poses[2]
    assert math.hypot(x0, y0) == pytest.approx(8.0, abs=0.05)  # 8 m of road (an arc when curved)
    c, s = math.cos(yaw), math.sin(yaw)
    moved = 0
    for o in first.objects:
        # the same world point seen from the third pose: translate, then rotate by -yaw
        wx, wy = o.location[0], o.location[2]
        ex, ey = c * (wx - x0) + s * (wy - y0), -s * (wx - x0) + c * (wy - y0)
        same = [p for p in last.objects if p.cls == o.cls and np.allclose(p.location[[0, 2]], [ex, ey], atol=1e-6)]
        if same:
            assert same[0].rotation_y == pytest.approx(
                (o.rotation_y + yaw + math.pi) % (2 * math.pi) - math.pi, abs=1e-9)
            moved += 1
    assert moved >= 2


def test_one_frame_per_scene_is_the_old_dataset():
    """The default (one frame) builds the same scene from a seed as before frames existed."""
    cfg = GenerateConfig(seed=5)
    a = build_scene("train", scene_seed(cfg, "train", 0))
    assert a.ego_poses == ((0.0, 0.0, 0.0),)
    layout = repr([(o.cls, o.xy, o.yaw, o.dims_hwl.tolist() if hasattr(o.dims_hwl, "tolist") else o.dims_hwl)
                   for o in a.objects])
    # the digest of this layout as the code before multi-frame scenes built it
    assert hashlib.sha256(layout.encode()).hexdigest() == \
        "66b167dbba8166deaf647a7d9173757ba97743622b83217ce4b0f184d18e79cf"
    several = build_scene("train", scene_seed(cfg, "train", 0), frames=4)
    # nothing stands where a later frame puts the camera
    from charm3r.synth.parts import footprints_overlap
    from charm3r.synth.scene import EGO_CLEARANCE

    for x, y, yaw in several.ego_poses:
        rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        box = EGO_CLEARANCE @ rot.T + [x, y]
        assert not any(footprints_overlap(box, o.footprint(0.0)) for o in several.objects)


def test_more_scenes_extend_a_folder_to_what_one_run_gives(tmp_path):
    from charm3r.errors import ConfigError

    small = GenerateConfig(train_scenes=1, val_scenes=1, val_heights=(0,), seed=2)
    big = GenerateConfig(train_scenes=2, val_scenes=2, val_heights=(0,), seed=2)
    generate(tmp_path / "grown", small, progress=False)
    generate(tmp_path / "grown", big, progress=False)
    generate(tmp_path / "once", big, progress=False)
    assert tree_digest(tmp_path / "grown") == tree_digest(tmp_path / "once")
    with pytest.raises(ConfigError, match="val_scenes: 2 != 1"):  # fewer is refused
        generate(tmp_path / "grown", small, progress=False)


def test_more_heights_extend_a_folder_to_what_one_run_gives(tmp_path):
    from charm3r.errors import ConfigError

    small = GenerateConfig(train_scenes=1, val_scenes=1, train_heights=(0,), val_heights=(0,), seed=4)
    big = GenerateConfig(train_scenes=1, val_scenes=1, train_heights=(-27, 0), val_heights=(0, 30), seed=4)
    generate(tmp_path / "grown", small, progress=False)
    before = (tmp_path / "grown" / "height0" / "training" / "image" / "000000.png").stat().st_mtime_ns
    generate(tmp_path / "grown", big, progress=False)
    generate(tmp_path / "once", big, progress=False)
    assert tree_digest(tmp_path / "grown") == tree_digest(tmp_path / "once")
    # the frames already there are kept, not rendered again
    assert (tmp_path / "grown" / "height0" / "training" / "image" / "000000.png").stat().st_mtime_ns == before
    # the same heights in another order are the same settings; fewer heights are refused
    generate(tmp_path / "grown", GenerateConfig(train_scenes=1, val_scenes=1, train_heights=(0, -27),
                                                val_heights=(30, 0), seed=4), progress=False)
    with pytest.raises(ConfigError, match="train_heights"):
        generate(tmp_path / "grown", small, progress=False)


def test_generate_cleans_only_its_own_half_written_files(tmp_path):
    from charm3r.errors import ConfigError

    cfg = GenerateConfig(train_scenes=2, val_scenes=0)
    generate(tmp_path, cfg, progress=False)
    d = tmp_path / "height0" / "training"
    (d / "label" / "000001.txt").unlink()  # scene 1 was killed mid-write
    stray = d / "image" / ".tmp-000001.png-k3x_9a2b"
    stray.write_bytes(b"half a png")
    keep = [tmp_path / ".tmp-notes", d / "image" / ".tmp-mine.png-abcdefgh",
            d / "image" / ".tmp-000000.png-abcdefgh"]  # a user's file, a foreign name, a done frame's
    for p in keep:
        p.write_text("not charm3r's")
    with pytest.raises(ConfigError):  # a refused run touches nothing
        generate(tmp_path, GenerateConfig(train_scenes=2, val_scenes=0, seed=1), progress=False)
    assert stray.exists()
    generate(tmp_path, cfg, progress=False)
    assert not stray.exists() and (d / "label" / "000001.txt").is_file()
    assert all(p.read_text() == "not charm3r's" for p in keep)


def test_rolling_ground_keeps_the_layout_and_the_labels_stand_on_it(tmp_path):
    """``terrain_m``: the same layout as the flat scene of the seed; the camera rides the ground
    (the calib's height is H above the ground under it, the ground near it is the calib's plane);
    every label's bottom centre lies on the ground, which departs from that plane farther away."""
    from charm3r.data import read_calib
    from charm3r.synth.render import _world_to_level_matrix

    cfg = GenerateConfig(train_scenes=2, val_scenes=0, train_heights=(0, 30), seed=3, terrain_m=1.5,
                         train_frames_per_scene=3, frame_step_m=6.0)
    generate(tmp_path, cfg, progress=False)
    n, off_plane = 0, 0
    for i in range(2):
        scene = build_scene("train", scene_seed(cfg, "train", i), frames=3, frame_step_m=6.0, terrain_m=1.5)
        flat = build_scene("train", scene_seed(cfg, "train", i), frames=3, frame_step_m=6.0)
        assert [(o.xy, o.yaw) for o in scene.objects] == [(o.xy, o.yaw) for o in flat.objects]
        assert scene.ego_poses == flat.ego_poses and 0 < scene.terrain.amplitude_m <= 1.5
        t = scene.terrain
        curv = t.amplitude_m * (2 * np.pi / t.wavelength_m) ** 2  # max |e''|
        for f, pose in enumerate(scene.ego_poses):
            for dh in (0, 30):
                H = PRESET.base_height_m + dh_inches_to_m(dh)
                d = tmp_path / f"height{dh}" / "training"
                fid = f"{i * 3 + f:06d}"
                assert read_calib(d / "calib" / f"{fid}.txt").camera().cam_height_m == pytest.approx(H, abs=1e-9)
                M = _world_to_level_matrix(H, pose, t)
                # ground points within 3 m of the camera: on the calib's plane, to e'' d^2 / 2
                g = np.array([[pose[0] + dx, pose[1] + dy, float(t.z(pose[1] + dy))]
                              for dx in (-3, 0, 3) for dy in (-3, 0, 3)])
                level = g @ M[:3, :3].T + M[:3, 3]
                assert np.all(np.abs(level[:, 1] - H) <= curv * 18 / 2 + 1e-9)
                inv = np.linalg.inv(M)
                for o in read_label(d / "label" / f"{fid}.txt"):
                    w = inv[:3, :3] @ o.location + inv[:3, 3]
                    # labels are written to 4 decimals
                    assert w[2] == pytest.approx(float(t.z(w[1])), abs=1e-3), o.to_line()
                    assert min(np.hypot(*(np.subtract(w[:2], ob.xy))) for ob in scene.objects) < 1e-3
                    off_plane += abs(o.location[1] - H) > 0.05
                    n += 1
    assert n > 50 and off_plane > 5
    from charm3r.study.shipped import generate_command

    assert generate_command(tmp_path).endswith(" --seed 3 --terrain 1.5")  # a model card's data command


def test_segmentation_pixels_lie_inside_2d_boxes_on_rolling_ground():
    """The 2D box of a road user tilted by the slope under it holds its pixels."""
    with Renderer(PRESET.width, PRESET.height) as r:
        for i in range(3):
            scene = build_scene("val", np.random.SeedSequence(200 + i), terrain_m=1.5)
            r.load(scene)
            assert_pixels_inside_boxes(r.render(Camera.level(PRESET.K, PRESET.base_height_m)))


@pytest.mark.parametrize("amplitude, wavelength", [(1.5, 120.0), (0.2, 20.0)])
def test_draped_slabs_follow_the_ground(amplitude, wavelength):
    """Every piece of a draped road layer lies on the ground to within its flatness bound, raised
    by the layer's lifted offset; the ground itself becomes one mesh on it. A short wave gets
    smaller pieces, so that the bound stays at FLAT_TOL_M."""
    from charm3r.synth.parts import Part, euler_matrix
    from charm3r.synth.terrain import DRAPE_STEP_M, FLAT_TOL_M, LAYER_LIFT, Terrain, drape, drape_step

    t = Terrain(amplitude_m=amplitude, wavelength_m=wavelength, phase_rad=0.7)
    curv = amplitude * (2 * np.pi / wavelength) ** 2
    step = drape_step(t)
    assert step == (DRAPE_STEP_M if wavelength >= 120 else pytest.approx(np.sqrt(2 * FLAT_TOL_M / curv)))
    road = Part("box", (55.0, 4.0, 0.01), pos=(1.0, 40.0, 0.004 - 0.01), euler=(0.0, 0.0, 1.4))
    ground = Part("box", (200.0, 200.0, 0.1), pos=(0.0, 60.0, -0.1))
    bodies = drape([[road], [ground]], t)
    pieces = [p for b in bodies for p in b if p.kind == "box"]
    assert len(pieces) > 40 and all(len(b) <= 60 for b in bodies)
    for p in pieces:
        top = p.pos + euler_matrix(p.euler) @ [0.0, 0.0, p.size[2]]
        # the piece's top centre: the layer's offset above the ground there
        assert top[2] - float(t.z(top[1])) == pytest.approx(0.004 * LAYER_LIFT, abs=1e-6)
        # its corners: on the ground to within e'' (half its extent in Y)^2 / 2
        hx, hy, hz = p.size
        up = np.array([[sx * hx, sy * hy, hz] for sx in (-1, 1) for sy in (-1, 1)]) @ euler_matrix(p.euler).T + p.pos
        half_y = np.ptp(up[:, 1]) / 2
        assert np.all(np.abs(up[:, 2] - t.z(up[:, 1]) - 0.004 * LAYER_LIFT) <= curv * half_y ** 2 / 2 + 1e-3)
        assert half_y <= step + 0.1  # at most the step (+ the overlap) along each side
    mesh = [p for b in bodies for p in b if p.kind == "mesh"]
    assert len(mesh) == 1
    v = np.asarray(mesh[0].profile[0])
    np.testing.assert_allclose(v[:, 2], t.z(v[:, 1]), atol=1e-12)
