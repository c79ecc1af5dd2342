"""Dense heads (heatmap, 2D offset and size) and the ROI head of GUP Net."""

from __future__ import annotations

import torch
from torch import nn
from torchvision.ops import roi_align

NUM_HEADING_BINS = 12
# ROI outputs: 3D centre offset (2), size residual (3) + log-variance of h (1), heading bins and
# residuals (24), depth residual + log-variance (2), CHARM3R alpha + log-variance (2), lambda (1)
ROI_LAYOUT = {"offset3d": 2, "size3d": 3, "h_logvar": 1, "heading": 2 * NUM_HEADING_BINS, "depth": 1,
              "depth_logvar": 1, "alpha": 1, "alpha_logvar": 1, "lam": 1}


def _head(cin: int, cout: int, hidden: int, bias: float = 0.0) -> nn.Sequential:
    h = nn.Sequential(nn.Conv2d(cin, hidden, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(hidden, cout, 1))
    nn.init.constant_(h[-1].bias, bias)
    return h


class DenseHeads(nn.Module):
    """``heatmap (B, num_classes, h, w)`` (logits), ``offset2d (B, 2, h, w)``, ``size2d (B, 2, h, w)``
    (log of the 2D box width and height in stride cells), all on the stride-4 map.

    The size is regressed in log space (CenterNet and GUP regress it linearly): an L1 loss on the log
    is a relative error, which is what the depth ``z_geo = f h3d / h2d`` inherits, and small boxes
    learn as fast as large ones (README "Design notes")."""

    def __init__(self, *, channels: int, num_classes: int = 3, hidden: int = 64):
        super().__init__()
        self.heatmap = _head(channels, num_classes, hidden, bias=-2.19)  # prior 0.1, as CenterNet
        self.offset2d = _head(channels, 2, hidden)
        self.size2d = _head(channels, 2, hidden, bias=2.0)  # exp(2) ~ 7 cells ~ 30 px

    def forward(self, feat):
        return {"heatmap": self.heatmap(feat), "offset2d": self.offset2d(feat), "size2d": self.size2d(feat)}


class RoiHead(nn.Module):
    """Per-object outputs from 7x7 ``roi_align`` features with camera-ray coordinates and class one-hot
    (``rays``: ``uv`` both ray coordinates, ``u`` the horizontal one alone).

    Args to forward:
        feat: ``(B, C, h, w)`` stride-4 features.
        boxes: ``(N, 5)`` ``(batch index, x1, y1, x2, y2)`` in input-image pixels.
        K: ``(B, 3, 3)`` intrinsics of the input images.
        cls_onehot: ``(N, num_classes)``.
    Returns: ``{name: (N, d)}`` as ``ROI_LAYOUT``.
    """

    def __init__(self, *, channels: int, num_classes: int = 3, hidden: int = 128, stride: int = 4, roi: int = 7,
                 rays: str = "uv"):
        super().__init__()
        self.stride, self.roi, self.rays = stride, roi, rays
        cin = channels + len(rays) + num_classes
        self.trunk = nn.Sequential(nn.Conv2d(cin, hidden, 3, padding=1, bias=False), nn.BatchNorm2d(hidden),
                                   nn.ReLU(inplace=True), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.out = nn.Linear(hidden, sum(ROI_LAYOUT.values()))
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, feat, boxes, K, cls_onehot):
        n = boxes.shape[0]
        pooled = roi_align(feat, boxes, output_size=self.roi, spatial_scale=1.0 / self.stride, sampling_ratio=2,
                           aligned=True)
        # camera-ray coordinates of the 7x7 sample points: ((u - cx) / fx, (v - cy) / fy)
        t = (torch.arange(self.roi, device=feat.device, dtype=feat.dtype) + 0.5) / self.roi
        b = boxes[:, 1:]
        u = b[:, 0:1] + (b[:, 2:3] - b[:, 0:1]) * t[None]
        v = b[:, 1:2] + (b[:, 3:4] - b[:, 1:2]) * t[None]
        Kb = K[boxes[:, 0].long()]
        ru = ((u - Kb[:, 0, 2:3]) / Kb[:, 0, 0:1])[:, None, None, :].expand(n, 1, self.roi, self.roi)
        rays = [ru]
        if "v" in self.rays:
            rays.append(((v - Kb[:, 1, 2:3]) / Kb[:, 1, 1:2])[:, None, :, None].expand(n, 1, self.roi, self.roi))
        onehot = cls_onehot[:, :, None, None].expand(-1, -1, self.roi, self.roi)
        x = self.out(self.trunk(torch.cat([pooled, *rays, onehot.to(pooled.dtype)], dim=1)))
        return dict(zip(ROI_LAYOUT, torch.split(x, list(ROI_LAYOUT.values()), dim=1)))
