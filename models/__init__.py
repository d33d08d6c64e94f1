"""Learned models (``torchreps.models``), usable without any policy-search code.

The model interfaces (:class:`ForwardModel`, :class:`ReturnModel`) and the models of GPREPS
(the seed paper's model-based contextual REPS; Kupcsik et al., AAAI 2013): a multi-output
exact GP forward model, a batched trajectory sampler that draws from a one-step model's
predictive distribution, context densities μ̂(s), and the
reward GP of the "GP direct" baseline (:class:`GPRewardModel`, and :class:`GPDirect`, the same
GP as a :class:`ReturnModel`).

The GPyTorch-backed names (``GPForwardModel``, ``FitResult``, ``GPRewardModel``, ``GPDirect``)
load on first access, so the interfaces can be imported without importing gpytorch.
"""

from __future__ import annotations

import importlib
from typing import Any

from .base import ForwardModel, ReturnModel
from .density import ContextDensity, GaussianContextDensity, UniformBoxContextDensity
from .trajectories import TrajectoryBatch, sample_trajectories

_LAZY = {
    "FitResult": ".gp",
    "GPForwardModel": ".gp",
    "GPRewardModel": ".reward",
    "GPDirect": ".reward",
}

__all__ = [
    "ContextDensity",
    "FitResult",
    "ForwardModel",
    "GPDirect",
    "GPForwardModel",
    "GPRewardModel",
    "GaussianContextDensity",
    "ReturnModel",
    "TrajectoryBatch",
    "UniformBoxContextDensity",
    "sample_trajectories",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
