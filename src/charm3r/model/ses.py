"""Scale-equivariant steerable (SES) convolutions and SES backbones (DEVIANT's base detector).

Written from the descriptions in Sosnovik, Szmaja and Smeulders, "Scale-Equivariant Steerable
Networks" (ICLR 2020), and Kumar, Brazil, Corona, Parchami, Liu, "DEVIANT: Depth EquiVarIAnt
NeTwork for Monocular 3D Object Detection" (ECCV 2022).

An SES convolution does not learn a ``k x k`` kernel: it learns the coefficients of a fixed basis
of Hermite-Gaussian functions, and the basis exists at several scales ``sigma``:

    psi_{sigma,n,m}(x, y) = sigma^-2 H_n(x / (b sigma)) H_m(y / (b sigma)) exp(-(x^2 + y^2) / (2 b^2 sigma^2))

(``H_n`` the physicists' Hermite polynomials, ``b`` the base width in pixels, orders
``0 <= n, m < effective_size``). Every scale shares the coefficients, so the kernel at scale
``sigma`` is the kernel at scale 1 stretched by ``sigma``, and ``psi_sigma(x) = sigma^-2 psi_1(x / sigma)``
gives the equivariance: enlarging the image by ``a`` and filtering it at scale ``a sigma`` equals
filtering the original at scale ``sigma``, enlarged by ``a``. A network of such layers carries a
scale axis ``S``; an enlargement of the input by ``sigma_{i+1} / sigma_i`` moves the response one
step along it. DEVIANT's argument is that a depth translation of an object is such a rescaling of
its image.

Layout: the scale axis is folded into the batch, ``(B*S, C, H, W)`` with index ``b*S + s``, so that
batch norm shares its statistics over the scales (required for equivariance), element-wise layers,
residual sums and pooling act on each scale alike, and any timm CNN can be made scale-equivariant by
replacing its ``k x k`` convolutions (``k > 1``) with :class:`SESConv2d`; ``1 x 1`` convolutions are
scale-equivariant as they are. Inter-scale mixing (SESN's ``scale_size > 1``) is not used, as in
DEVIANT. :class:`SESBackbone` lifts the image to ``S`` copies at its input and projects each
feature map over scales by a max before the neck.

Pretrained weights: a ``k x k`` kernel is not a basis expansion, so :func:`basis_coefficients` fits
one (least squares over the basis grid, the kernel centred and zero outside it) at the smallest
scale, as DEVIANT starts its SES-DLA-34 from ImageNet (SESN's weight transfer; DEVIANT's configs set
``scale_index_for_init: 0``). The fit is not exact: the smooth basis misses part of a 3 x 3 kernel
(a median relative residual of 0.35 over the ImageNet ``tf_efficientnet_lite0``'s kernels).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from numpy.polynomial import hermite
from torch import nn

# the scales of DEVIANT's configs: CARLA (used here by default) and KITTI
CARLA_SCALES = (0.83, 1.0)
KITTI_SCALES = (0.83, 0.9, 1.0)


def hermite_gaussian_basis(scales, *, effective_size: int = 3, kernel_size: int = 7,
                           base_width: float | None = None) -> torch.Tensor:
    """The multi-scale basis, ``(S, effective_size**2, kernel_size, kernel_size)`` float64.

    ``base_width`` (pixels, default ``effective_size / 3``) is the Gaussian's standard deviation at
    scale 1. All scales share one normalisation (the ``sigma^-2`` of the continuous functions, then
    one constant so that the scale-1 functions have unit mean norm), which keeps the scales
    comparable: a per-scale normalisation would break the equivariance.
    """
    if kernel_size % 2 != 1 or kernel_size < effective_size:
        raise ValueError(f"kernel_size must be odd and >= effective_size, got {kernel_size}")
    b = effective_size / 3 if base_width is None else base_width
    r = (kernel_size - 1) / 2
    grid = np.arange(kernel_size, dtype=np.float64) - r
    out = np.empty((len(scales), effective_size ** 2, kernel_size, kernel_size))
    for i, sigma in enumerate(scales):
        t = grid / (b * sigma)
        env = np.exp(-t ** 2 / 2)
        h = np.stack([hermite.hermval(t, np.eye(effective_size)[n]) * env for n in range(effective_size)])
        out[i] = np.einsum("nx,my->nmyx", h, h).reshape(-1, kernel_size, kernel_size) / sigma ** 2
    ref = np.linalg.norm(out[list(scales).index(max(scales))].reshape(effective_size ** 2, -1), axis=1).mean()
    return torch.from_numpy(out / ref)


class SESConv2d(nn.Module):
    """A scale-equivariant convolution on ``(B*S, C_in, H, W)`` -> ``(B*S, C_out, H', W')``.

    Parameters ``weight (C_out, C_in / groups, effective_size**2)``: the basis coefficients, shared
    by all scales; the kernel at scale ``s`` is ``weight @ basis[s]``. Stride, dilation and groups as
    in ``nn.Conv2d``; the padding keeps the output size of a ``effective_size`` convolution with
    padding ``effective_size // 2``, or with ``same_pad`` TensorFlow's "same" padding (as timm's
    ``Conv2dSame``: the odd pixel after, not before), both widened by the larger kernel's margin.
    """

    def __init__(self, in_channels: int, out_channels: int, *, scales=CARLA_SCALES, effective_size: int = 3,
                 kernel_size: int | None = None, stride=1, dilation=1, groups: int = 1, bias: bool = True,
                 base_width: float | None = None, same_pad: bool = False):
        super().__init__()
        if in_channels % groups or out_channels % groups:
            raise ValueError(f"channels {in_channels}->{out_channels} not divisible by groups {groups}")
        self.in_channels, self.out_channels, self.groups = in_channels, out_channels, groups
        self.scales = tuple(float(s) for s in scales)
        self.stride, self.dilation = stride, dilation
        self.effective_size, self.same_pad = effective_size, same_pad
        self.kernel_size = effective_size + 4 if kernel_size is None else kernel_size
        self.register_buffer("basis", hermite_gaussian_basis(self.scales, effective_size=effective_size,
                                                             kernel_size=self.kernel_size,
                                                             base_width=base_width).float())
        nf = effective_size ** 2
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels // groups, nf))
        # He initialisation of the effective kernel: each basis function has unit mean norm
        nn.init.normal_(self.weight, 0.0, math.sqrt(2.0 / (in_channels // groups * nf)))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None

    @property
    def num_scales(self) -> int:
        return len(self.scales)

    def kernels(self) -> torch.Tensor:
        """``(S, C_out, C_in / groups, k, k)``: the kernel at each scale."""
        return torch.einsum("oif,sfyx->soiyx", self.weight, self.basis.to(self.weight.dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        S = self.num_scales
        if x.shape[0] % S:
            raise ValueError(f"batch {x.shape[0]} is not a multiple of the {S} scales")
        pad = self.dilation * (self.kernel_size - 1) // 2
        if self.same_pad:
            from timm.layers import get_same_padding, to_2tuple

            margin = self.dilation * (self.kernel_size - self.effective_size) // 2
            ph, pw = (get_same_padding(n, self.effective_size, s, self.dilation)
                      for n, s in zip(x.shape[-2:], to_2tuple(self.stride)))
            x = F.pad(x, (pw // 2 + margin, pw - pw // 2 + margin, ph // 2 + margin, ph - ph // 2 + margin))
            pad = 0
        w = self.kernels()
        xs = x.unflatten(0, (-1, S))
        ys = [F.conv2d(xs[:, s], w[s], self.bias, stride=self.stride, padding=pad, dilation=self.dilation,
                       groups=self.groups) for s in range(S)]
        return torch.stack(ys, 1).flatten(0, 1)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, scales={self.scales}, kernel_size={self.kernel_size}, "
                f"stride={self.stride}, groups={self.groups}, bias={self.bias is not None}"
                + (", same_pad=True" if self.same_pad else ""))


def basis_coefficients(kernel: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """The coefficients ``(C_out, C_in, F)`` whose expansion in one scale's basis ``(F, K, K)`` is
    nearest, in the least-squares sense over the ``K x K`` grid, to ``kernel (C_out, C_in, k, k)``
    centred in it (``K - k`` even, zero outside); float64 inside, ``kernel``'s dtype out.

    A kernel that is an expansion in the basis gives back its coefficients:

    >>> b = hermite_gaussian_basis((1.0,), effective_size=3, kernel_size=7)[0]
    >>> c = torch.randn(2, 1, 9, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    >>> torch.allclose(basis_coefficients(torch.einsum("oif,fyx->oiyx", c, b), b), c)
    True
    """
    k, K = kernel.shape[-1], basis.shape[-1]
    if kernel.shape[-2] != k or (K - k) % 2 or K < k:
        raise ValueError(f"a square k x k kernel with K - k even is needed, got {tuple(kernel.shape)} in {K} x {K}")
    m = (K - k) // 2
    target = F.pad(kernel.detach().double(), (m, m, m, m)).flatten(2)  # (O, I, K*K)
    A = basis.double().flatten(1)  # (F, K*K)
    coef = torch.linalg.lstsq(A.T, target.flatten(0, 1).T).solution.T  # (O*I, F)
    return coef.reshape(*kernel.shape[:2], -1).to(kernel.dtype)


def ses_convert(module: nn.Module, *, scales=CARLA_SCALES, transfer: bool = False) -> nn.Module:
    """Replace, in place, every ``k x k`` ``nn.Conv2d`` (``k > 1``, square) of ``module`` by an
    :class:`SESConv2d` of effective size ``k`` with the same channels, stride, dilation, groups and
    bias; timm's ``Conv2dSame`` (the ``tf_`` models' strided convolutions) keeps its TensorFlow
    padding. With ``transfer`` each new layer starts from the old one's kernel, fitted at the
    smallest scale (:func:`basis_coefficients`), and its bias; without, from a He initialisation.
    Returns ``module``; the result takes and gives ``(B*S, C, H, W)``."""
    from timm.layers import Conv2dSame

    for name, child in module.named_children():
        if isinstance(child, nn.Conv2d) and max(child.kernel_size) > 1:
            k = child.kernel_size
            tf_same = isinstance(child, Conv2dSame) and child.padding == (0, 0)
            if k[0] != k[1] or child.padding_mode != "zeros" or child.dilation[0] != child.dilation[1] or (
                    not tf_same and child.padding != (k[0] // 2 * child.dilation[0],) * 2):
                raise ValueError(f"cannot make {name} ({child}) scale-equivariant: needs a square, 'same'-padded kernel")
            ses = SESConv2d(child.in_channels, child.out_channels, scales=scales, effective_size=k[0],
                            stride=child.stride, dilation=child.dilation[0], groups=child.groups,
                            bias=child.bias is not None, same_pad=tf_same)
            if transfer:
                with torch.no_grad():
                    ses.weight.copy_(basis_coefficients(child.weight, ses.basis[ses.scales.index(min(ses.scales))]))
                    if child.bias is not None:
                        ses.bias.copy_(child.bias)
            setattr(module, name, ses)
        else:
            ses_convert(child, scales=scales, transfer=transfer)
    return module


class SESBackbone(nn.Module):
    """A timm ``features_only`` CNN made scale-equivariant: ``(B, C, H, W)`` in, the list of feature
    maps ``(B, C_i, H / r_i, W / r_i)`` out, each the max over the ``S`` scales. ``feature_info`` is the
    wrapped model's, so the neck sees the same channels and strides as for the plain backbone."""

    def __init__(self, features: nn.Module, *, scales=CARLA_SCALES, transfer: bool = False):
        """``transfer``: the SES layers start from ``features``' kernels (:func:`ses_convert`)."""
        super().__init__()
        self.scales = tuple(scales)
        self.body = ses_convert(features, scales=self.scales, transfer=transfer)
        self.feature_info = features.feature_info

    def forward_scales(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The feature maps before the projection: ``(B, S, C_i, h_i, w_i)``."""
        S = len(self.scales)
        feats = self.body(x.repeat_interleave(S, dim=0))
        return [f.unflatten(0, (-1, S)) for f in feats]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return [f.amax(1) for f in self.forward_scales(x)]
