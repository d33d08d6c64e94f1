"""Cost-regularised kernel regression (CrKR) as an ask/tell learner, a baseline of SPEC §6.

Each update refits :class:`~torchreps.policies.CrKRPolicy` on the samples of the last
``history`` iterations, with costs from the returns:

    c_i = exp(β (max_j R_j − R_i) / (max_j R_j − min_j R_j))       ∈ [1, e^β]

so the best sample costs 1 and the worst e^β (all costs are 1 when the returns are equal).
Invariant to shifting and scaling the returns; β sets how strongly bad samples are discounted.
"""

from __future__ import annotations

import copy

import torch

from ..policies.kernel import CrKRPolicy
from .base import Learner, SampleBuffer, check_episodes

__all__ = ["CrKR", "returns_to_costs"]


def returns_to_costs(returns: torch.Tensor, beta: float) -> torch.Tensor:
    """The costs ``exp(β (max R − R) / (max R − min R))`` of the module docstring."""
    spread = returns.max() - returns.min()
    if not float(spread) > 0:
        return torch.ones_like(returns)
    return torch.exp(beta * (returns.max() - returns) / spread)


class CrKR(Learner):
    """CrKR over ω given contexts s (Kober et al. 2012), ask/tell.

    Args:
        context_dim, param_dim: d_s, d_ω.
        init_mean: prior mean ω₀ of the policy (`d_ω`), e.g. a task's demonstration parameters.
        init_std: exploration units per coordinate (scalar or `d_ω`): before any data the
            policy's standard deviation is ``init_std · sqrt(k(s, s) + λ)``.
        kernel: ``"gaussian"`` or ``"linear"`` (see :class:`~torchreps.policies.CrKRPolicy`).
        bandwidth: Gaussian kernel width (``None``: median heuristic at every update).
        lam: λ, weight of the costs (noise variance of a sample of cost 1).
        beta: cost sharpness β > 0 of :func:`returns_to_costs`.
        history: number of past iterations whose samples the regression uses.
        dtype, device: of the policy.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        init_mean: torch.Tensor | None = None,
        init_std: float | torch.Tensor = 1.0,
        kernel: str = "gaussian",
        bandwidth: float | None = None,
        lam: float = 0.5,
        beta: float = 10.0,
        history: int = 20,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        if not float(beta) > 0:
            raise ValueError(f"beta must be > 0, got {beta}")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.beta = float(beta)
        self.policy = CrKRPolicy(
            context_dim, param_dim, prior_mean=init_mean, scale=init_std, kernel=kernel,
            bandwidth=bandwidth, lam=lam, dtype=dtype, device=device,
        )  # fmt: skip
        self.buffer = SampleBuffer(history)
        self.iteration = 0

    def ask(self, contexts: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.policy.sample(contexts, generator=generator)

    def tell(
        self, contexts: torch.Tensor, params: torch.Tensor, returns: torch.Tensor
    ) -> dict[str, float]:
        """Refit on the kept samples. Returns ``mean_return`` (this batch), ``policy_kl`` (mean
        KL(new ‖ old) over this batch's contexts), ``entropy`` (mean over them), ``bandwidth``,
        ``samples``."""
        contexts, params, returns = check_episodes(
            contexts, params, returns, self.context_dim, self.param_dim, self.policy.prior_mean
        )
        self.buffer.add(contexts, params, returns)
        s, omega, r = self.buffer.data()
        old = copy.deepcopy(self.policy)
        self.policy.fit(s, omega, returns_to_costs(r, self.beta))
        self.iteration += 1
        return {
            "mean_return": float(returns.mean()),
            "policy_kl": float(self.policy.kl(old, contexts)),
            "entropy": float(self.policy.entropy(contexts)),
            "bandwidth": float(self.policy.bandwidth),
            "samples": float(len(r)),
        }
