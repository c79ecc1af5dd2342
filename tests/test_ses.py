"""Scale-equivariant steerable convolutions (DEVIANT's backbone): equivariance, gradients, plumbing."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from charm3r.errors import ConfigError
from charm3r.model.backbone import build_backbone
from charm3r.model.ses import SESBackbone, SESConv2d, basis_coefficients, hermite_gaussian_basis, ses_convert

SCALES = (0.83, 1.0)
A = SCALES[1] / SCALES[0]  # enlarging the image by this moves the response one scale step
H = 96
INNER = slice(16, H - 16)  # away from the zero padding, which no rescaling commutes with


def smooth_image(seed: int, blur_px: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, 1, H, H, generator=g, dtype=torch.float64)
    k = torch.exp(-torch.arange(-6, 7.0, dtype=torch.float64) ** 2 / (2 * blur_px ** 2))
    k = k / k.sum()
    return F.conv2d(F.conv2d(x, k.view(1, 1, 1, -1), padding=(0, 6)), k.view(1, 1, -1, 1), padding=(6, 0))


def resize(t: torch.Tensor, size: int) -> torch.Tensor:
    return F.interpolate(t, size=(size, size), mode="bicubic", align_corners=False)


def rel_err(got: torch.Tensor, ref: torch.Tensor) -> float:
    got, ref = got[..., INNER, INNER], ref[..., INNER, INNER]
    return float((got - ref).norm() / ref.norm())


def responses(layer, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The layer's response (S, C, H, W) to x and to x enlarged by A (resized back to H), and the error
    that the bicubic resampling alone makes on the response of x (the floor of any such comparison)."""
    big = resize(x, round(H * A))
    with torch.no_grad():
        y = layer(x.repeat(len(SCALES), 1, 1, 1))
        y_big = resize(layer(big.repeat(len(SCALES), 1, 1, 1)), H)
    floor = rel_err(resize(resize(y[:1], round(H * A)), H)[0], y[0])
    return y, y_big, floor


@pytest.mark.parametrize("seed", [0, 1])
def test_enlarging_the_image_moves_the_response_one_scale_step(seed):
    torch.manual_seed(seed)
    layer = SESConv2d(1, 4, scales=SCALES, bias=False).double()
    x = smooth_image(seed)
    y, y_big, floor = responses(layer, x)
    # theory: response(enlarged, scale 1.0) = response(original, scale 0.83), enlarged. What remains
    # is discretisation: the resampling (floor, ~3.5% here) plus a sampled 0.83 px Gaussian (~1.5%);
    # twice the floor bounds both. The same layer without the scale shift misses by ~30%.
    err = rel_err(y_big[1], y[0])
    assert err < 2 * floor, (err, floor)
    assert rel_err(y_big[1], y[1]) > 4 * err
    # a plain convolution (one fixed kernel, no scale axis) fails the same test
    plain = nn.Conv2d(1, 4, 3, padding=1, bias=False).double()
    with torch.no_grad():
        p, p_big = plain(x), resize(plain(resize(x, round(H * A))), H)
    assert rel_err(p_big[0], p[0]) > 2 * err  # measured: 3x to 4x


def test_a_stack_of_ses_layers_stays_equivariant():
    torch.manual_seed(2)
    stack = nn.Sequential(SESConv2d(1, 6, scales=SCALES), nn.ReLU(), SESConv2d(6, 3, scales=SCALES)).double()
    y, y_big, floor = responses(stack, smooth_image(3))
    err = rel_err(y_big[1], y[0])
    assert err < 2.5 * floor, (err, floor)  # two layers: two samplings of the small Gaussian
    assert rel_err(y_big[1], y[1]) > 3 * err


def test_basis_is_the_scale_one_basis_stretched():
    # psi_sigma(x) = sigma^-2 psi_1(x / sigma), with one normalisation for all scales: the scale-2
    # functions at the even grid points -6, -4, ..., 6 are the scale-1 functions at -3 ... 3, over 4
    b = hermite_gaussian_basis((1.0, 2.0), effective_size=3, kernel_size=13, base_width=1.0)
    assert b.shape == (2, 9, 13, 13)
    torch.testing.assert_close(b[1][:, ::2, ::2], b[0][:, 3:10, 3:10] / 4)
    # order (0, 0) is the Gaussian; function 1 (y order 1) is odd in y, function 3 (x order 1) in x
    g = b[0, 0]
    assert torch.allclose(g, g.T) and torch.argmax(g) == 6 * 13 + 6
    assert torch.allclose(b[0, 1], -b[0, 1].flip(-2)) and torch.allclose(b[0, 3], -b[0, 3].flip(-1))


def test_gradcheck_float64():
    torch.manual_seed(0)
    layer = SESConv2d(2, 3, scales=SCALES, kernel_size=5, stride=2, groups=1).double()
    x = torch.randn(2 * len(SCALES), 2, 7, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, w, b: _call(layer, x, w, b), (x, layer.weight, layer.bias))


def _call(layer, x, w, b):
    return torch.func.functional_call(layer, {"weight": w, "bias": b}, (x,))


def test_conv_shapes_groups_and_errors():
    layer = SESConv2d(8, 16, scales=(0.83, 0.9, 1.0), stride=2, groups=4)
    assert layer.weight.shape == (16, 2, 9) and layer.kernels().shape == (3, 16, 2, 7, 7)
    assert layer(torch.randn(6, 8, 20, 30)).shape == (6, 16, 10, 15)  # as a 3x3, stride 2, padding 1 conv
    with pytest.raises(ValueError, match="multiple of the 3 scales"):
        layer(torch.randn(4, 8, 20, 30))
    with pytest.raises(ValueError, match="not divisible by groups"):
        SESConv2d(6, 16, groups=4)
    with pytest.raises(ValueError, match="'same'-padded"):
        ses_convert(nn.Sequential(nn.Conv2d(3, 4, 3, padding=0)))


@pytest.mark.parametrize("size", [(8, 8), (9, 7)])
@pytest.mark.parametrize("stride", [1, 2])
def test_same_pad_is_tensorflows_padding(size, stride):
    # a TF-padded SES layer at one scale is timm's Conv2dSame with the SES kernel: the 7x7 kernel's
    # "same" padding is the 3x3's plus the margin on both sides, the odd pixel after
    from timm.layers import Conv2dSame

    torch.manual_seed(0)
    ses = ses_convert(nn.Sequential(Conv2dSame(4, 6, 3, stride=stride, bias=True)), scales=(1.0,))[0]
    assert isinstance(ses, SESConv2d) and ses.same_pad
    ref = Conv2dSame(4, 6, 7, stride=stride, bias=True)
    with torch.no_grad():
        ses.bias.normal_()
        ref.weight.copy_(ses.kernels()[0])
        ref.bias.copy_(ses.bias)
    x = torch.randn(2, 4, *size)
    torch.testing.assert_close(ses(x), ref(x))
    assert ses(x).shape == Conv2dSame(4, 6, 3, stride=stride)(x).shape


@pytest.mark.parametrize("name", ["regnetx_002_ses", "dla34_ses", "tf_efficientnet_lite0_ses"])  # cpu, paper, recipe
def test_ses_backbone_projects_over_scales(name):
    torch.manual_seed(0)
    bb = build_backbone(name)
    assert isinstance(bb, SESBackbone)
    convs = [m for m in bb.modules() if isinstance(m, nn.Conv2d)]
    assert convs and all(c.kernel_size == (1, 1) for c in convs)  # every k x k conv became SES
    x = torch.randn(2, 3, 64, 96)
    per_scale = bb.forward_scales(x)
    out = bb(x)
    assert [f.shape[1] for f in per_scale] == [2] * len(per_scale)
    for f, o, c, r in zip(per_scale, out, bb.feature_info.channels(), bb.feature_info.reduction()):
        assert o.shape == (2, c, 64 // r, 96 // r)
        torch.testing.assert_close(o, f.amax(1))
    # sample independence: the batch is folded with the scales, yet image 1 does not change image 0,
    # bit for bit at one batch size. A batch of one may run other kernels (it does on an AVX2 CPU),
    # equal only to float32 rounding; dla34's untrained features reach 1e6, so the bound is 1e-4 of
    # each map's largest value (measured: 6e-6 at most; an image leaking into another moves it by ~1)
    bb.eval()
    other = x.clone()
    other[1] = torch.randn(3, 64, 96)
    with torch.no_grad():
        both, changed, alone = bb(x), bb(other), bb(x[:1])
    for f, g, one in zip(both, changed, alone):
        assert torch.equal(f[:1], g[:1])
        torch.testing.assert_close(one, f[:1], rtol=0, atol=1e-4 * f.abs().max().item())
    with pytest.raises(ConfigError, match="unknown backbone"):
        build_backbone("nonsense_ses")


@pytest.mark.parametrize("k, groups", [(3, 1), (5, 4)])
def test_transfer_keeps_a_kernel_the_basis_holds(k, groups):
    # the transfer fits a k x k conv's kernel in the smallest scale's basis and keeps its bias; without
    # it the layer is a fresh one. The source kernel is the k x k centre of a known expansion
    torch.manual_seed(0)
    scales = (0.83, 1.0)
    K = k + 4
    basis = hermite_gaussian_basis(scales, effective_size=k, kernel_size=K)[0]
    coef = torch.randn(8, 8 // groups, k * k, dtype=torch.float64)
    conv = nn.Conv2d(8, 8, K, padding=K // 2, groups=groups, bias=True)
    with torch.no_grad():
        conv.weight.copy_(torch.einsum("oif,fyx->oiyx", coef, basis))
        conv.bias.normal_()
    for transfer in (True, False):
        src = nn.Sequential(nn.Conv2d(8, 8, k, padding=k // 2, groups=groups, bias=True))
        with torch.no_grad():  # the k x k centre of the expansion is not the expansion: fit the K x K one
            src[0].weight.copy_(conv.weight[..., 2:-2, 2:-2])
            src[0].bias.copy_(conv.bias)
        ses = ses_convert(src, scales=scales, transfer=transfer)[0]
        if transfer:
            torch.testing.assert_close(ses.bias, conv.bias)
            # the fit is of the centre: its kernel is nearest the centre, closer than any other
            # expansion, in particular closer than the true one (which has a margin)
            got = ses.kernels()[0].double()
            centre = F.pad(conv.weight[..., 2:-2, 2:-2].double(), (2, 2, 2, 2))
            assert (got - centre).norm() <= (conv.weight.double() - centre).norm() + 1e-9
        else:
            assert not torch.allclose(ses.bias, conv.bias)
    # a kernel the grid holds whole (K x K, margin included) is recovered exactly
    fitted = basis_coefficients(conv.weight.detach(), basis)
    torch.testing.assert_close(fitted.double(), coef, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="K - k even"):
        basis_coefficients(torch.zeros(1, 1, 4, 4), basis)


def test_imagenet_ses_backbone_starts_from_the_fitted_kernels():
    # with ImageNet weights the SES layers hold the basis fit of the pretrained kernels (ses_init:
    # projected), and the network's features start nearer the pretrained one's than with random
    # k x k layers (measured on noise images: cosine 0.2-0.3 at the first levels, against ~0)
    torch.manual_seed(0)
    plain = build_backbone("tf_efficientnet_lite0", weights_path="imagenet").eval()
    fitted = build_backbone("tf_efficientnet_lite0_ses", weights_path="imagenet", ses_init="projected").eval()
    random = build_backbone("tf_efficientnet_lite0_ses", weights_path="imagenet", ses_init="random").eval()
    kernels = {n: m.weight for n, m in plain.named_modules() if isinstance(m, nn.Conv2d) and m.kernel_size[0] > 1}
    ses = {n.removeprefix("body."): m for n, m in fitted.named_modules() if isinstance(m, SESConv2d)}
    assert set(ses) == set(kernels) and len(kernels) == 17
    for n, m in ses.items():
        torch.testing.assert_close(m.weight, basis_coefficients(kernels[n], m.basis[0]))
    x = smooth_image(1).float().expand(2, 3, H, H) + 0.1 * torch.randn(2, 3, H, H)
    with torch.no_grad():
        ref, a, b = plain(x), fitted(x), random(x)
    cos = [[F.cosine_similarity(f, r, dim=1).mean().item() for f, r in zip(out, ref)] for out in (a, b)]
    assert all(cf > cr + 0.05 for cf, cr in zip(cos[0][:3], cos[1][:3])), cos
