"""Learned forward models (``torchreps.models``), usable without any policy-search code.

The GPREPS models of SPEC §5: a multi-output exact GP forward model, a batched trajectory
sampler that draws from a one-step model's predictive distribution, context densities μ̂(s)
and the reward GP of the "GP direct" baseline.
"""

from .base import ForwardModel
from .density import ContextDensity, GaussianContextDensity, UniformBoxContextDensity
from .gp import FitResult, GPForwardModel
from .reward import GPRewardModel
from .trajectories import TrajectoryBatch, sample_trajectories

__all__ = [
    "ContextDensity",
    "FitResult",
    "ForwardModel",
    "GPForwardModel",
    "GPRewardModel",
    "GaussianContextDensity",
    "TrajectoryBatch",
    "UniformBoxContextDensity",
    "sample_trajectories",
]
