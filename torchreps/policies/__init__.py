"""Upper-level policies π(ω | s)."""

from .gating import GaussianGating
from .hierarchical import HierarchicalPolicy
from .kernel import CrKRPolicy
from .linear_gaussian import LinearGaussianPolicy

__all__ = ["CrKRPolicy", "GaussianGating", "HierarchicalPolicy", "LinearGaussianPolicy"]
