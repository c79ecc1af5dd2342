"""Array-library dispatch so each geometry formula is written once.

Every public geometry function accepts numpy arrays or torch tensors (with gradients) and returns
the same kind it was given. Only the handful of operations below differ between the two libraries.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

import sys


class _LazyTorch:
    """Imports torch on first use, so numpy-only users (the renderer's workers) never load it."""

    def __getattr__(self, name):
        import torch as _torch

        return getattr(_torch, name)


torch = _LazyTorch()


def is_torch(x: Any) -> bool:
    # a tensor can only exist once torch is imported; avoid importing it to find out
    mod = sys.modules.get("torch")
    return mod is not None and isinstance(x, mod.Tensor)


def asarray(x: Any, like: Any = None):
    """Convert ``x`` to the array kind of ``like`` (numpy when ``like`` is None or numpy)."""
    if like is not None and is_torch(like):
        if is_torch(x):
            return x.to(dtype=like.dtype, device=like.device)
        return torch.as_tensor(np.asarray(x), dtype=like.dtype, device=like.device)
    if is_torch(x):
        return x
    x = np.asarray(x)
    return x if x.dtype.kind == "f" else x.astype(np.float64)


def stack(xs, axis: int = -1):
    if is_torch(xs[0]):
        return torch.stack(list(xs), dim=axis)
    return np.stack(xs, axis=axis)


def concat(xs, axis: int = -1):
    if is_torch(xs[0]):
        return torch.cat(list(xs), dim=axis)
    return np.concatenate(xs, axis=axis)


def atan2(y, x):
    return torch.atan2(y, x) if is_torch(y) else np.arctan2(y, x)


def cos(x):
    return torch.cos(x) if is_torch(x) else np.cos(x)


def sin(x):
    return torch.sin(x) if is_torch(x) else np.sin(x)


def where(cond, a, b):
    return torch.where(cond, a, b) if is_torch(cond) else np.where(cond, a, b)


def clamp_min(x, lo: float):
    return torch.clamp(x, min=lo) if is_torch(x) else np.maximum(x, lo)


def matmul(a, b):
    return a @ b


def ones_like(x):
    return torch.ones_like(x) if is_torch(x) else np.ones_like(x)


def zeros_like(x):
    return torch.zeros_like(x) if is_torch(x) else np.zeros_like(x)


def wrap_angle(theta):
    """Wrap angles (radians) to [-pi, pi)."""
    return (theta + math.pi) % (2 * math.pi) - math.pi


def all_finite(x) -> bool:
    return bool(torch.isfinite(x).all()) if is_torch(x) else bool(np.isfinite(x).all())


def inv(x):
    return torch.linalg.inv(x) if is_torch(x) else np.linalg.inv(x)
