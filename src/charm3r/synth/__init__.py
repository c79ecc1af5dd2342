"""The rendered multi-height dataset (pybullet TinyRenderer)."""

from .generate import GenerateConfig, generate, parse_heights, parse_shard
from .presets import PRESETS, RenderPreset

__all__ = ["GenerateConfig", "generate", "parse_heights", "parse_shard", "PRESETS", "RenderPreset"]
