"""Losses of the GUP Net recipe: CenterNet focal loss, Laplacian aleatoric depth loss, heading
bin/residual loss."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .heads import NUM_HEADING_BINS


def focal_loss(logits: torch.Tensor, target: torch.Tensor, *, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss on heatmap logits against Gaussian targets in [0, 1],
    normalised by the number of peaks (targets equal to 1)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).to(p.dtype)
    neg = 1 - pos
    pos_loss = torch.log(p) * (1 - p) ** alpha * pos
    neg_loss = torch.log(1 - p) * p ** alpha * (1 - target) ** beta * neg
    n = pos.sum().clamp(min=1.0)
    return -(pos_loss.sum() + neg_loss.sum()) / n


def laplacian_aleatoric_loss(pred: torch.Tensor, target: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """``sqrt(2) exp(-log_var / 2) |pred - target| + log_var / 2``, averaged (GUP's depth loss)."""
    return (math.sqrt(2.0) * torch.exp(-0.5 * log_var) * (pred - target).abs() + 0.5 * log_var).mean()


def heading_loss(heading: torch.Tensor, bin_target: torch.Tensor, res_target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over 12 bins plus L1 on the residual of the target bin.

    ``heading (N, 24)``: 12 bin logits then 12 residuals (radians); targets from
    :func:`charm3r.geometry.heading_bin` of the observation angle.
    """
    if heading.shape[0] == 0:
        return heading.sum() * 0
    cls = F.cross_entropy(heading[:, :NUM_HEADING_BINS], bin_target)
    res = heading[:, NUM_HEADING_BINS:].gather(1, bin_target[:, None])[:, 0]
    return cls + F.l1_loss(res, res_target)
