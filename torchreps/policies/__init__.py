"""Upper-level policies π(ω | s)."""

from .gating import GaussianGating
from .hierarchical import HierarchicalPolicy
from .linear_gaussian import LinearGaussianPolicy

__all__ = ["GaussianGating", "HierarchicalPolicy", "LinearGaussianPolicy"]
