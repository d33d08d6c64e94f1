"""A contextual objective with two equally good, well separated optima (tests of HiREPS options).

A single Gaussian search distribution must pick one of the two solutions (or sit between them
and score badly); a mixture of options can keep both, which is what HiREPS is for (Section
"Learning Versatile Motor Skills with Hierarchical REPS" of the seed paper, the tetherball task's
left and right solutions).
"""

from __future__ import annotations

import torch

from .base import ContextualTask, check_batch

__all__ = ["Bimodal"]


class Bimodal(ContextualTask):
    """R(s, ω) = −min_j ‖ω − ω*_j(s)‖² / w_j², optima ω*_{1,2}(s) = M s + c ± (separation/2) e_1.

    Both optima have return 0 for every context, and they are ``separation`` apart along the
    first parameter axis (return −separation²/4 half-way between them for equal widths).
    Unequal ``widths`` w_j make one optimum narrower: equally good, but a search distribution
    of a given spread scores worse around it. Contexts are uniform on [−1, 1]^{d_s}.

    Args:
        context_dim: d_s (≥ 0).
        param_dim: d_ω (≥ 1).
        separation: distance between the two optima (> 0).
        widths: (w_1, w_2) > 0, the widths of the two optima (j = 0: +e_1 side).
        seed: seed of the random shared part M (entries N(0, 0.25/d_s)) and c (N(0, 0.25), with
            c_1 = 0 so that the optima lie symmetrically about ω_1 = 0 at s = 0).
    """

    def __init__(
        self,
        context_dim: int = 1,
        param_dim: int = 2,
        separation: float = 4.0,
        seed: int = 0,
        widths: tuple[float, float] = (1.0, 1.0),
    ) -> None:
        if int(context_dim) < 0:
            raise ValueError(f"context_dim must be >= 0, got {context_dim}")
        if int(param_dim) < 1:
            raise ValueError(f"param_dim must be >= 1, got {param_dim}")
        if not float(separation) > 0:
            raise ValueError(f"separation must be > 0, got {separation}")
        widths = tuple(float(w) for w in widths)
        if len(widths) != 2 or not all(w > 0 for w in widths):
            raise ValueError(f"widths must be two positive numbers, got {widths}")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.separation = float(separation)
        self.widths = torch.tensor(widths, dtype=torch.float64)
        g = torch.Generator().manual_seed(seed)
        scale = 0.5 / max(self.context_dim, 1) ** 0.5
        self.M = scale * torch.randn(
            self.param_dim, self.context_dim, generator=g, dtype=torch.float64
        )
        self.c = 0.5 * torch.randn(self.param_dim, generator=g, dtype=torch.float64)
        self.c[0] = 0.0  # the optima are symmetric about ω_1 = (M s)_1
        self.offset = torch.zeros(self.param_dim, dtype=torch.float64)
        self.offset[0] = 0.5 * self.separation

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")
        u = torch.rand(n, self.context_dim, generator=generator, dtype=torch.float64)
        return 2.0 * u - 1.0

    def optimal_params(self, contexts: torch.Tensor) -> torch.Tensor:
        """Both optima ω*_j(s), `2 x n x d_ω` (j = 0: +e_1 side, j = 1: −e_1 side)."""
        centre = contexts.to(torch.float64) @ self.M.T + self.c
        return torch.stack([centre + self.offset, centre - self.offset])

    def distances(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """‖ω − ω*_j(s)‖ to both optima, `n x 2`."""
        check_batch(self, contexts, params)
        diff = params.to(torch.float64)[None] - self.optimal_params(contexts)
        return torch.linalg.vector_norm(diff, dim=-1).T

    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        return -((self.distances(contexts, params) / self.widths).amin(1) ** 2)

    def optimum(self, contexts: torch.Tensor) -> torch.Tensor:
        return torch.zeros(contexts.shape[0], dtype=torch.float64)
