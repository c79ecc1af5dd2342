"""Rendered frames per second per worker, for each preset.

Run: .venv/bin/python benchmarks/render.py [--scenes N]
Renders N validation-style scenes at 3 heights each in one process (one worker) and reports
frames/s for render + labels, and for scene building (loading bodies into pybullet) separately.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from charm3r.geometry import Camera, dh_inches_to_m
from charm3r.synth.presets import PRESETS
from charm3r.synth.render import Renderer
from charm3r.synth.scene import build_scene


def bench(preset_name: str, scenes: int) -> dict:
    p = PRESETS[preset_name]
    t_load = t_render = 0.0
    frames = objects = 0
    with Renderer(p.width, p.height) as r:
        for i in range(scenes):
            scene = build_scene("val", np.random.SeedSequence(1000 + i))
            t0 = time.perf_counter()
            r.load(scene)
            t1 = time.perf_counter()
            for dh in (-27, 0, 30):
                f = r.render(Camera.level(p.K, p.base_height_m + dh_inches_to_m(dh)))
                frames += 1
                objects += len(f.objects)
            t2 = time.perf_counter()
            t_load += t1 - t0
            t_render += t2 - t1
    return {"preset": preset_name, "frames": frames, "render_fps": frames / t_render,
            "fps_with_scene_build": frames / (t_render + t_load), "labels_per_frame": objects / frames}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenes", type=int, default=10)
    args = ap.parse_args()
    print(f"{'preset':8s} {'frames':>6s} {'render fps':>10s} {'fps incl. build':>15s} {'labels/frame':>12s}")
    for name in ("cpu", "carla"):
        b = bench(name, args.scenes)
        print(f"{b['preset']:8s} {b['frames']:6d} {b['render_fps']:10.2f} {b['fps_with_scene_build']:15.2f} "
              f"{b['labels_per_frame']:12.1f}")


if __name__ == "__main__":
    main()
