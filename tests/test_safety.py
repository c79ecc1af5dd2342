"""Checkpoints are read as data: a crafted pickle cannot run code."""

import pytest
import torch

from charm3r.errors import ConfigError
from charm3r.train.loop import model_from_checkpoint


class _Payload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_a_crafted_checkpoint_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"model": {}, "config": {}, "x": _Payload(str(marker))}, tmp_path / "evil.pt")
    with pytest.raises(ConfigError, match="evil.pt: not a charm3r checkpoint"):
        model_from_checkpoint(tmp_path / "evil.pt")
    assert not marker.exists()
