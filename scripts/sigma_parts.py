"""Where a fused model's depth uncertainty comes from, by height (README, the humps study's
"Tried: the box's height detached in the geometric depth").

A detection's score is its heatmap peak times ``exp(-sigma)``, sigma the fused depth's standard
deviation. In the ``charm3r`` mode its variance is a quarter of the sum of the regressed branch's
and the ground branch's, and the regressed branch's is the sum of the geometric depth's (GUP:
``h_logvar + 2 log(f / h2d)``, the 3D height's log-variance carried through ``z_geo = f h3d / h2d``)
and the residual's. For the Car peaks whose heatmap is at least ``--min-heatmap`` on the validation
split, prints the median of each standard deviation (m) and of ``exp(-sigma)``.

    .venv/bin/python scripts/sigma_parts.py charm3r=models/charm3r-humps015-s0.pt --data data/study-humps015
"""

from __future__ import annotations

import numpy as np
import torch

from charm3r.data import MultiHeightDataset
from charm3r.engine.inference import predict_samples
from charm3r.errors import ConfigError
from charm3r.model import detector as detector_module
from charm3r.study.recipe import parse_named
from charm3r.train.loop import model_from_checkpoint
from peaks import CAR, peak_arguments  # scripts/, on the path when run as a script

decode_peaks_unwrapped = detector_module.decode_peaks
COLUMNS = ("sigma", "exp(-sigma)", "sigma_reg", "sigma_geo", "sigma_res", "sigma_ground")


def _capture(model, store: list, peaks: list):
    """Wrap ``model.forward_head`` so that each call appends its ROIs' standard deviations (m),
    in :data:`COLUMNS`' order less ``exp(-sigma)``, to ``store``, and the peak decoding so that each
    call appends its peaks' ``(heatmap score, class)`` to ``peaks``, in the same order."""
    head = model.forward_head
    decode = decode_peaks_unwrapped

    def decode_wrapped(*a, **kw):
        heat, cls, boxes = decode(*a, **kw)
        peaks.append(torch.stack([heat.reshape(-1), cls.reshape(-1).to(heat.dtype)], 1))
        return heat, cls, boxes

    detector_module.decode_peaks = decode_wrapped

    def wrapped(feat, boxes, cls_idx, K, cam_height_m, cam_pitch_rad=None):
        r = head(feat, boxes, cls_idx, K, cam_height_m, cam_pitch_rad)
        fy = K[boxes[:, 0].long(), 1, 1]
        h2d = (boxes[:, 4] - boxes[:, 2]).clamp(min=1.0)
        lv_geo = r.h_logvar + 2 * torch.log(fy / h2d)
        lv_res = lv_geo + torch.log(torch.expm1(r.lv_reg - lv_geo).clamp(min=1e-30))  # lv_reg = logaddexp(lv_geo, lv_res)
        store.append(torch.stack([torch.exp(0.5 * v) for v in (r.z_logvar, r.lv_reg, lv_geo, lv_res, r.lv_ground)], 1))
        return r

    model.forward_head = wrapped


def main() -> None:
    args = peak_arguments(__doc__.split("\n\n")[0], data="data/study-humps015").parse_args()
    print("| model | dH | Car peaks | " + " | ".join(f"median {c}" for c in COLUMNS) + " |\n"
          + "| --- " * (3 + len(COLUMNS)) + "|")
    for name, ckpt in parse_named(args.models):
        model, cfg = model_from_checkpoint(ckpt)
        if cfg.model.depth_mode != "charm3r":
            raise ConfigError(f"{ckpt}: depth mode {cfg.model.depth_mode!r}; this split is the charm3r average's")
        store: list = []
        peaks: list = []
        _capture(model, store, peaks)
        for h in (int(v) for v in args.heights.split(",")):
            store.clear()
            peaks.clear()
            ds = MultiHeightDataset(args.data, split="val", dh_inches=h)
            for _ in predict_samples(model, (ds[i] for i in range(len(ds))), input_wh=cfg.data.input_wh):
                pass
            sig, peak = torch.cat(store), torch.cat(peaks)
            keep = (peak[:, 1] == CAR) & (peak[:, 0] >= args.min_heatmap)
            s = sig[keep].numpy()
            med = [np.median(s[:, 0]), np.median(np.exp(-s[:, 0])), *np.median(s[:, 1:], 0)]
            print(f"| {name} | {h:+d} | {int(keep.sum())} | " + " | ".join(f"{m:.3f}" for m in med) + " |", flush=True)


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
