"""Upper-level policies π(ω | s)."""

from .linear_gaussian import LinearGaussianPolicy

__all__ = ["LinearGaussianPolicy"]
