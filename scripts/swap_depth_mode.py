"""A trained checkpoint's weights under another depth mode, for a test-time fusion experiment
(README, the humps study with the ground branch's own uncertainty: "Tried: the branches weighted by
their predicted precision at test time").

Writes a copy of CHECKPOINT whose ``model.depth_mode`` is ``--mode`` (weights, and everything else,
unchanged), which ``charm3r heights`` then tests like any other.

    .venv/bin/python scripts/swap_depth_mode.py runs/study-humps015-row/models/charm3r-s1/model.pt \
        --mode precision --out runs/why/precision/charm3r-s1.pt
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

from charm3r.errors import ConfigError
from charm3r.model.ground import DEPTH_MODE_TABLE, FUSED_DEPTH_MODES
from charm3r.train.config import config_from_dict
from charm3r.train.loop import _save, load_checkpoint, model_from_checkpoint


def swapped(path: Path, mode: str) -> dict:
    """``path``'s checkpoint with ``model.depth_mode`` set to ``mode``; the two modes must both fuse a
    regressed and a ground branch, so that every weight means the same."""
    ckpt = load_checkpoint(path)
    old = config_from_dict(ckpt["config"], source=str(path)).model.depth_mode
    if old not in FUSED_DEPTH_MODES or mode not in FUSED_DEPTH_MODES:
        raise ConfigError(f"{path}: depth mode {old!r} to {mode!r}: both must fuse the two "
                          f"branches ({', '.join(FUSED_DEPTH_MODES)})")
    config = copy.deepcopy(ckpt["config"])
    config.setdefault("model", {})["depth_mode"] = mode
    doc = ckpt | {"config": config}
    model_from_checkpoint(path, loaded=doc)  # the copy loads as the mode it names; a diverged file stops here
    return doc


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--mode", required=True, choices=sorted(DEPTH_MODE_TABLE))
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    doc = swapped(args.checkpoint, args.mode)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _save(args.out, doc)
    print(f"{args.out}: {args.checkpoint} with model.depth_mode {args.mode}")


if __name__ == "__main__":
    main()
