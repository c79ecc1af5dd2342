"""The height-robustness study: checkpoints tested across heights, sweeps, the recipe tables and reports."""

from .testing import OfflineMerge, evaluate_checkpoint

__all__ = ["OfflineMerge", "evaluate_checkpoint"]
