"""Analytic contextual objectives with known optima, for tests, examples and quick runs.

Both tasks are batched, deterministic and cheap; they implement :class:`ContextualTask`.
"""

from __future__ import annotations

import torch

from .base import ContextualTask, check_batch

__all__ = ["ContextualRosenbrock", "LinearQuadratic"]


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    return n


class LinearQuadratic(ContextualTask):
    """R(s, ω) = −‖ω − (M s + c)‖² with s ~ U[low, high]^{d_s}.

    The optimal policy is linear in the context, ω*(s) = M s + c, with return 0, so a
    linear-Gaussian policy can represent it exactly.

    Args:
        context_dim: d_s (0 gives a context-free quadratic bowl).
        param_dim: d_ω.
        low, high: bounds of the uniform context distribution.
        seed: seed of the random M (entries N(0, 1/d_s)) and c (entries N(0, 1)).
    """

    def __init__(
        self,
        context_dim: int = 2,
        param_dim: int = 3,
        low: float = -1.0,
        high: float = 1.0,
        seed: int = 0,
    ) -> None:
        if context_dim < 0:
            raise ValueError(f"context_dim must be >= 0, got {context_dim}")
        if param_dim < 1:
            raise ValueError(f"param_dim must be >= 1, got {param_dim}")
        if not high > low:
            raise ValueError(f"high must exceed low, got low={low}, high={high}")
        self.context_dim = context_dim
        self.param_dim = param_dim
        self.low, self.high = float(low), float(high)
        g = torch.Generator().manual_seed(seed)
        scale = 1.0 / max(context_dim, 1) ** 0.5
        self.M = torch.randn(param_dim, context_dim, generator=g, dtype=torch.float64) * scale
        self.c = torch.randn(param_dim, generator=g, dtype=torch.float64)

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        u = torch.rand(_check_n(n), self.context_dim, generator=generator, dtype=torch.float64)
        return self.low + (self.high - self.low) * u

    def optimal_params(self, contexts: torch.Tensor) -> torch.Tensor:
        """ω*(s) = M s + c, `n x param_dim`."""
        contexts = contexts.to(torch.float64)
        return contexts @ self.M.T + self.c

    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        check_batch(self, contexts, params)
        diff = params.to(torch.float64) - self.optimal_params(contexts)
        return -(diff**2).sum(-1)

    def optimum(self, contexts: torch.Tensor) -> torch.Tensor:
        return torch.zeros(contexts.shape[0], dtype=torch.float64)


class ContextualRosenbrock(ContextualTask):
    """Rosenbrock valley whose minimum moves with the context.

    R(s, ω) = −Σ_j [100 (y_{j+1} − y_j²)² + (1 − y_j)²] with y = ω − B s, so the optimum is
    ω*(s) = 1 + B s with return 0. The optimum is linear in s but the valley is curved, which makes
    this a harder test of the search distribution's covariance adaptation.

    Args:
        context_dim: d_s.
        param_dim: d_ω (≥ 2).
        seed: seed of the random shift matrix B (entries N(0, 0.25/d_s)).
    """

    def __init__(self, context_dim: int = 1, param_dim: int = 2, seed: int = 0) -> None:
        if context_dim < 0:
            raise ValueError(f"context_dim must be >= 0, got {context_dim}")
        if param_dim < 2:
            raise ValueError(f"param_dim must be >= 2, got {param_dim}")
        self.context_dim = context_dim
        self.param_dim = param_dim
        g = torch.Generator().manual_seed(seed)
        scale = 0.5 / max(context_dim, 1) ** 0.5
        self.B = torch.randn(param_dim, context_dim, generator=g, dtype=torch.float64) * scale

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        u = torch.rand(_check_n(n), self.context_dim, generator=generator, dtype=torch.float64)
        return 2.0 * u - 1.0

    def optimal_params(self, contexts: torch.Tensor) -> torch.Tensor:
        return 1.0 + contexts.to(torch.float64) @ self.B.T

    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        check_batch(self, contexts, params)
        y = params.to(torch.float64) - contexts.to(torch.float64) @ self.B.T
        valley = 100.0 * (y[:, 1:] - y[:, :-1] ** 2) ** 2 + (1.0 - y[:, :-1]) ** 2
        return -valley.sum(-1)

    def optimum(self, contexts: torch.Tensor) -> torch.Tensor:
        return torch.zeros(contexts.shape[0], dtype=torch.float64)
