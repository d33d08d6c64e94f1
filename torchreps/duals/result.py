"""Result object shared by all dual solvers."""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["DualResult"]


@dataclass(frozen=True)
class DualResult:
    """What a dual solve achieved.

    Attributes:
        weights: normalised sample weights p_i (`N`, or `N x O` for HiREPS; `K x N x O` for the
            sequential dual), summing to one (per step for the sequential dual).
        eta: temperature η of the KL bound (``inf`` when the bound is inactive, e.g. all returns
            equal); a tensor of shape `K` for the sequential dual.
        theta: value-function parameters θ (`F`; `K x F` sequential); empty for episodic REPS.
        kl: achieved KL(p || q) = Σ_i p_i log(p_i / q_i) (per step for the sequential dual).
        feature_error: ‖φ̂ − Σ_i p_i φ(s_i)‖ (0 for episodic REPS).
        iterations: Newton iterations taken.
        converged: whether |KL − ε| ≤ tol·ε (or KL ≤ ε with the bound inactive) and the feature
            constraints hold.
        dual_value: value of the dual g at the solution, in the units of the returns.
        xi: multiplier ξ of the entropy bound (HiREPS only).
        entropy: achieved expected responsibility entropy (HiREPS only).
        option_kl: achieved KL(p(o) ‖ q(o)) of the marginal over options (HiREPS only).
    """

    weights: torch.Tensor
    eta: float | torch.Tensor
    theta: torch.Tensor
    kl: float | torch.Tensor
    feature_error: float | torch.Tensor
    iterations: int
    converged: bool
    dual_value: float | torch.Tensor
    xi: float | torch.Tensor | None = None
    entropy: float | torch.Tensor | None = None
    option_kl: float | torch.Tensor | None = None
