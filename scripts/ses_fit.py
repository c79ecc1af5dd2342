"""How well DEVIANT's SES backbone keeps ImageNet's kernels (README, DEVIANT; charm3r.model.ses).

Prints the relative residual ``|B c - W| / |W|`` of each ``k x k`` kernel of the ImageNet
``tf_efficientnet_lite0`` fitted in the SES basis at the smallest scale (what ``model.ses_init:
projected`` does), its median, and the cosine similarity, level by level, between the features of
the plain pretrained network and those of the SES network started from the fit or at random, on
rendered frames.

    .venv/bin/python scripts/ses_fit.py --images data/study/height0/validation/image
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import timm
import torch
import torch.nn.functional as F
from PIL import Image

from charm3r.model.pretrained import IMAGENET_MEAN, IMAGENET_STD, load_backbone_weights
from charm3r.model.ses import CARLA_SCALES, SESBackbone, SESConv2d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", required=True, help="a folder of PNG frames (the first --count are used)")
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--size", type=int, nargs=2, default=(448, 192), metavar=("W", "H"))
    args = ap.parse_args()
    files = sorted(Path(args.images).glob("*.png"))[:args.count]
    if not files:
        raise SystemExit(f"--images {args.images}: no .png files")
    torch.manual_seed(0)
    plain = timm.create_model("tf_efficientnet_lite0", pretrained=False, features_only=True)
    load_backbone_weights(plain, "tf_efficientnet_lite0", "imagenet")
    plain.eval()
    kernels = {n: c.weight.detach() for n, c in plain.named_modules()
               if isinstance(c, torch.nn.Conv2d) and c.kernel_size[0] > 1}

    fitted = SESBackbone(copy.deepcopy(plain), scales=CARLA_SCALES, transfer=True).eval()
    residuals = []
    for name, ses in fitted.body.named_modules():
        if isinstance(ses, SESConv2d):
            basis = ses.basis[ses.scales.index(min(ses.scales))].double()
            w = kernels[name].double()
            m = (basis.shape[-1] - w.shape[-1]) // 2
            target = F.pad(w, (m, m, m, m))
            fit = torch.einsum("oif,fyx->oiyx", ses.weight.detach().double(), basis)  # the transfer's fit
            residuals.append(((fit - target).norm() / target.norm()).item())
            print(f"{name}: {tuple(w.shape)}, relative residual {residuals[-1]:.3f}")
    print(f"median relative residual over {len(residuals)} kernels: {np.median(residuals):.2f}")

    x = torch.stack([torch.from_numpy(np.asarray(Image.open(f).convert("RGB").resize(tuple(args.size)),
                                                 dtype=np.float32) / 255).permute(2, 0, 1) for f in files])
    x = (x - torch.tensor(IMAGENET_MEAN)[:, None, None]) / torch.tensor(IMAGENET_STD)[:, None, None]
    random_start = SESBackbone(copy.deepcopy(plain), scales=CARLA_SCALES, transfer=False).eval()
    with torch.no_grad():
        ref = plain(x)
        for label, model in (("fitted", fitted), ("random", random_start)):
            cos = [F.cosine_similarity(a, r, dim=1).mean().item() for a, r in zip(model(x), ref)]
            print(f"{label} SES start: feature cosine to the plain network by level "
                  + " / ".join(f"{c:.2f}" for c in cos))


if __name__ == "__main__":
    main()
