"""Backbones created by name through timm (``pretrained=False``; local weight files load for real),
and a neck that fuses their pyramid into one stride-4 feature map."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from .pretrained import load_backbone_weights
from .ses import CARLA_SCALES, SESBackbone


SES_SUFFIX = "_ses"


def build_backbone(name: str, *, weights_path: str | None = None, in_chans: int = 3,
                   ses_scales: tuple[float, ...] = CARLA_SCALES, ses_init: str = "projected") -> nn.Module:
    """A timm model in ``features_only`` mode. ``weights_path``: ``imagenet`` (the packaged ImageNet
    weights of ``tf_efficientnet_lite0/1/2``) or a local ``state_dict`` file of the timm model, which
    must fit it whole (:mod:`charm3r.model.pretrained`); for an SES backbone they load into the
    plain network before its convolutions are made scale-equivariant, and with ``ses_init:
    projected`` its ``k x k`` kernels are fitted in the SES basis (DEVIANT's start from ImageNet;
    :func:`charm3r.model.ses.basis_coefficients`); with ``random`` only its ``1 x 1`` convolutions
    and norms keep them.

    ``NAME_ses`` (``dla34_ses``, ``regnetx_002_ses``, any timm CNN with 'same'-padded convolutions):
    the timm model ``NAME`` with its ``k x k`` convolutions made scale-equivariant at ``ses_scales``
    and a max over scales at each output (:class:`charm3r.model.ses.SESBackbone`; DEVIANT)."""
    import timm

    ses = name.endswith(SES_SUFFIX)
    timm_name = name[: -len(SES_SUFFIX)] if ses else name
    try:
        model = timm.create_model(timm_name, pretrained=False, features_only=True, in_chans=in_chans)
    except RuntimeError as exc:
        raise ConfigError(f"unknown backbone {name!r}: {exc}") from None
    if weights_path is not None:
        load_backbone_weights(model, timm_name, weights_path)
    if ses:
        try:
            model = SESBackbone(model, scales=ses_scales, transfer=weights_path is not None and ses_init == "projected")
        except ValueError as exc:
            raise ConfigError(f"backbone {name!r}: {exc}") from None
    return model


class StrideFourNeck(nn.Module):
    """Top-down fusion of the stride 4, 8, 16, 32 features to ``out_channels`` at stride 4.

    Input: the backbone's feature list; output ``(B, C, H/4, W/4)``.
    """

    def __init__(self, *, in_channels: list[int], reductions: list[int], out_channels: int = 64):
        super().__init__()
        keep = [i for i, r in enumerate(reductions) if r >= 4]
        if not keep or reductions[keep[0]] != 4:
            raise ConfigError(f"backbone must give a stride-4 feature map, has strides {reductions}")
        self.keep = keep
        self.lateral = nn.ModuleList(nn.Conv2d(in_channels[i], out_channels, 1) for i in keep)
        self.smooth = nn.Sequential(nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False),
                                    nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        feats = [feats[i] for i in self.keep]
        x = self.lateral[-1](feats[-1])
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(feats[:-1])):
            x = lat(f) + F.interpolate(x, size=f.shape[-2:], mode="bilinear", align_corners=False)
        return self.smooth(x)
