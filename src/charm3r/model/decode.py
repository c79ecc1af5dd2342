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
    log_size = size2d.reshape(B, 2, -1).gather(2, gather)
    return scores, classes, boxes_from_cells(xs, ys, off[:, 0], off[:, 1], log_size[:, 0], log_size[:, 1],
                                             stride=stride, image_wh=image_wh)


def boxes_from_cells(xs, ys, off_x, off_y, log_w, log_h, *, stride: int, image_wh):
    """2D boxes ``(..., 4)`` (x1, y1, x2, y2, input pixels, clipped to the image) predicted at cells
    ``(xs, ys)`` from the ``offset2d`` and ``size2d`` read there; differentiable in both."""
    w = torch.exp(log_w.clamp(-3.0, 8.0)) * stride
    h = torch.exp(log_h.clamp(-3.0, 8.0)) * stride
    cx, cy = (xs + off_x) * stride, (ys + off_y) * stride
    W, H = image_wh
    return torch.stack([(cx - w / 2).clamp(0, W - 1), (cy - h / 2).clamp(0, H - 1),
                        (cx + w / 2).clamp(0, W - 1), (cy + h / 2).clamp(0, H - 1)], dim=-1)


def predicted_rois(offset2d, size2d, batch_index, cell_index, *, stride: int, image_wh):
    """GUP's training ROIs: ``(N, 5)`` (batch, x1, y1, x2, y2) boxes that the dense heads predict at
    the flat cells ``cell_index (N,)`` of images ``batch_index (N,)`` (the GT heatmap centres).
    Gradients reach ``offset2d`` and ``size2d`` through the box coordinates."""
    B, _, h, w = offset2d.shape
    off = offset2d.reshape(B, 2, -1)[batch_index, :, cell_index]
    log_size = size2d.reshape(B, 2, -1)[batch_index, :, cell_index]
    ys, xs = (cell_index // w).to(off.dtype), (cell_index % w).to(off.dtype)
    boxes = boxes_from_cells(xs, ys, off[:, 0], off[:, 1], log_size[:, 0], log_size[:, 1], stride=stride,
                             image_wh=image_wh)
    return torch.cat([batch_index.to(boxes.dtype)[:, None], boxes], dim=1)


def decode_heading(heading: torch.Tensor) -> torch.Tensor:
    """Observation angle alpha from ``(N, 24)`` bin logits and residuals: the best bin plus its residual."""
    k = heading[:, :NUM_HEADING_BINS].argmax(1)
    res = heading[:, NUM_HEADING_BINS:].gather(1, k[:, None])[:, 0]
    return heading_from_bin(k.to(res.dtype), res, NUM_HEADING_BINS)
