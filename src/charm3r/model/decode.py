"""Decoding the dense maps and the heading of the GUP-style detector."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import heading_from_bin
from .heads import NUM_HEADING_BINS


def decode_peaks(heatmap, offset2d, size2d, *, topk: int, stride: int, image_wh):
    """Top-``topk`` heatmap peaks of each image as 2D boxes.

    A peak is a cell equal to the 3x3 max-pool of the sigmoid heatmap. ``offset2d`` is the sub-cell
    position of the box centre, ``size2d`` the log of its width and height in stride cells (see
    :func:`charm3r.data.targets.build_targets`). Returns ``scores (B, k)``, ``classes (B, k)`` and
    ``boxes (B, k, 4)`` (x1, y1, x2, y2) in input pixels, clipped to the image.
    """
    B, C, h, w = heatmap.shape
    heat = torch.sigmoid(heatmap)
    heat = heat * (F.max_pool2d(heat, 3, stride=1, padding=1) == heat)
    k = min(topk, C * h * w)
    scores, idx = heat.reshape(B, -1).topk(k)
    classes = idx // (h * w)
    cell = idx % (h * w)
    ys, xs = (cell // w).to(heat.dtype), (cell % w).to(heat.dtype)
    gather = cell[:, None, :].expand(-1, 2, -1)
    off = offset2d.reshape(B, 2, -1).gather(2, gather)
    size = torch.exp(size2d.reshape(B, 2, -1).gather(2, gather).clamp(-3.0, 8.0)) * stride
    cx, cy = (xs + off[:, 0]) * stride, (ys + off[:, 1]) * stride
    W, H = image_wh
    boxes = torch.stack([(cx - size[:, 0] / 2).clamp(0, W - 1), (cy - size[:, 1] / 2).clamp(0, H - 1),
                         (cx + size[:, 0] / 2).clamp(0, W - 1), (cy + size[:, 1] / 2).clamp(0, H - 1)], dim=-1)
    return scores, classes, boxes


def decode_heading(heading: torch.Tensor) -> torch.Tensor:
    """Observation angle alpha from ``(N, 24)`` bin logits and residuals: the best bin plus its residual."""
    k = heading[:, :NUM_HEADING_BINS].argmax(1)
    res = heading[:, NUM_HEADING_BINS:].gather(1, k[:, None])[:, 0]
    return heading_from_bin(k.to(res.dtype), res, NUM_HEADING_BINS)
