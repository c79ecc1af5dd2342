"""The height-robustness study: testing checkpoints across heights (and, later, sweeps and reports)."""

from .testing import evaluate_checkpoint, write_predictions

__all__ = ["evaluate_checkpoint", "write_predictions"]
