"""The environment classes: one per file."""

from .ema_degradation import EMADegradationEnv

__all__ = ["EMADegradationEnv"]
