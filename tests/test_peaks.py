"""scripts/peaks.py: the ground branch's row error and its split into the box bottom edge and the
centre-and-alpha term, on hand-made detections whose errors are known."""
import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from charm3r.data import Object3D
from charm3r.geometry import Camera, project_points

_SPEC = importlib.util.spec_from_file_location("peaks", Path(__file__).parents[1] / "scripts" / "peaks.py")
peaks = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(peaks)

W, H = 448, 192


def _frame(K):
    car = Object3D("Car", box2d=(200.0, 90.0, 240.0, 118.0), dims_hwl=(1.5, 1.7, 4.2), location=(1.0, 1.5, 15.0))
    sample = SimpleNamespace(image=np.zeros((H, W, 3), np.uint8), image_path=Path("frame.png"), objects=[car],
                             camera=Camera(K, 1.5))
    v_gt = project_points(car.location, K)[1]
    v_c_gt = project_points(car.location - np.array([0.0, 0.75, 0.0]), K)[1]
    return sample, car, v_gt, v_c_gt


def _detection(box, v_c, v_b, z_ground):
    return {"box2d": torch.tensor([box], dtype=torch.float32), "uv_c": torch.tensor([[220.0, v_c]]),
            "v_b": torch.tensor([v_b]), "z_ground": torch.tensor([z_ground])}


@pytest.mark.parametrize("d_y2, d_term, d_vc, d_y1", [(0.0, 0.0, 0.0, 0.0), (0.5, -0.25, 0.1, 0.5),
                                                     (-0.3, 0.8, -0.4, 1.2)])
def test_the_row_error_splits_into_the_box_edge_and_the_rest(K_cpu, d_y2, d_term, d_vc, d_y1):
    sample, car, v_gt, v_c_gt = _frame(K_cpu)
    box = [car.box2d[0], car.box2d[1] + d_y1, car.box2d[2], car.box2d[3] + d_y2]
    det = _detection(box, v_c_gt + d_vc, v_gt + d_y2 + d_term, 15.0 * 1.02)
    matches = []
    peaks._ground_rows(sample, det, torch.tensor([True]), matches, (W, H))
    (row, depth, *parts), = matches
    assert row == pytest.approx(d_y2 + d_term, abs=1e-4)
    assert depth == pytest.approx(0.02, abs=1e-6)
    assert parts == pytest.approx([d_y2, d_term, d_vc, d_y1], abs=1e-4)


def test_a_peak_that_matches_no_car_adds_nothing(K_cpu):
    sample, car, v_gt, v_c_gt = _frame(K_cpu)
    det = _detection([20.0, 20.0, 60.0, 50.0], v_c_gt, v_gt, 15.0)  # IoU 0 with the car
    matches = []
    peaks._ground_rows(sample, det, torch.tensor([True]), matches, (W, H))
    assert matches == []
