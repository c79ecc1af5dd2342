import math

import numpy as np
import pytest
import torch

from charm3r.geometry import heading_bin
from charm3r.model.losses import focal_loss, heading_loss, laplacian_aleatoric_loss


def test_focal_loss_hand_values():
    target = torch.tensor([[1.0, 0.0]])
    # a logit of 0 gives p = 0.5 on both: positive term log(0.5) * 0.25, negative log(0.5) * 0.25 * 1
    loss = focal_loss(torch.zeros(1, 2), target)
    assert float(loss) == pytest.approx(-2 * math.log(0.5) * 0.25)
    # near-Gaussian-peak negatives are discounted by (1 - target)^4
    soft = focal_loss(torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 0.9]]))
    assert float(soft) == pytest.approx(-math.log(0.5) * 0.25 * (1 + 0.1 ** 4))
    good = focal_loss(torch.tensor([[8.0, -8.0]]), target)
    assert float(good) < 1e-3


def test_laplacian_loss_hand_value_and_minimum():
    pred, tgt = torch.tensor([10.0]), torch.tensor([12.0])
    assert float(laplacian_aleatoric_loss(pred, tgt, torch.tensor([0.0]))) == pytest.approx(2 * math.sqrt(2))
    # minimised over log_var at log_var = 2 log(sqrt(2) |e|)
    lv = torch.linspace(-2, 6, 801)
    losses = torch.stack([laplacian_aleatoric_loss(pred, tgt, v[None]) for v in lv])
    assert float(lv[losses.argmin()]) == pytest.approx(2 * math.log(math.sqrt(2) * 2), abs=0.01)


def test_heading_loss_small_when_right():
    angles = np.array([0.1, -2.0, 3.0])
    k, r = heading_bin(angles)
    logits = torch.full((3, 24), -10.0)
    logits[torch.arange(3), torch.as_tensor(k)] = 10.0
    logits[torch.arange(3), 12 + torch.as_tensor(k)] = torch.as_tensor(r, dtype=torch.float32)
    assert float(heading_loss(logits, torch.as_tensor(k), torch.as_tensor(r, dtype=torch.float32))) < 1e-6
    wrong = logits.clone()
    wrong[:, 12:] += 0.5
    assert float(heading_loss(wrong, torch.as_tensor(k), torch.as_tensor(r, dtype=torch.float32))) == pytest.approx(0.5, abs=1e-4)
    assert float(heading_loss(torch.zeros(0, 24), torch.zeros(0, dtype=torch.long), torch.zeros(0))) == 0.0
