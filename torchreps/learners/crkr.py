"""Cost-regularised kernel regression (CrKR) as an ask/tell learner, a baseline of the seed paper.

Each update refits :class:`~torchreps.policies.CrKRPolicy` on the samples of the last
``history`` iterations, with costs from the ranks of the returns:

    c_i = exp(β · #{j : R_j > R_i} / (N − 1))       ∈ [1, e^β]

so the best sample costs 1 and the worst e^β, and equal returns cost the same. Ranks make the
costs invariant to any increasing transformation of the returns, and a few penalised episodes
(a return of −10 where the others lie in [−1, 0]) do not squash the costs of all the others
together, as a transform of the returns' values would; β sets how strongly worse samples are
discounted.
"""

from __future__ import annotations

import copy

import torch

from ..policies.kernel import CrKRPolicy
from ..timing import phase
from .base import Learner, SampleBuffer

__all__ = ["CrKR", "returns_to_costs"]


def returns_to_costs(returns: torch.Tensor, beta: float) -> torch.Tensor:
    """The rank costs ``exp(β · #{j : R_j > R_i} / (N − 1))`` of the module docstring."""
    n = returns.numel()
    if n < 2:
        return torch.ones_like(returns)
    ascending = torch.sort(returns).values
    better = n - torch.searchsorted(ascending, returns, right=True)  # strictly larger returns
    return torch.exp(beta * better.to(returns.dtype) / (n - 1))


class CrKR(Learner):
    """CrKR over ω given contexts s (Kober et al. 2012), ask/tell.

    Args:
        context_dim, param_dim: d_s, d_ω.
        init_mean: prior mean ω₀ of the policy (`d_ω`), e.g. a task's demonstration parameters.
        init_std: exploration units per coordinate (scalar or `d_ω`): before any data the
            policy's standard deviation is ``init_std · sqrt(k(s, s) + λ)``.
        init_cov: a full `d_ω x d_ω` covariance in place of diag(init_std²) (e.g. a task's
            ``exploration_cov()``): the policy's covariance is ``(k(s, s) + λ) init_cov`` before
            any data, its variance(s) times ``init_cov`` after.
        kernel: ``"gaussian"`` or ``"linear"`` (see :class:`~torchreps.policies.CrKRPolicy`).
        bandwidth: Gaussian kernel width (``None``: median heuristic at every update).
        lam: λ, weight of the costs (noise variance of a sample of cost 1; 0.1 did better than
            0.5 on hockey: mean return −0.13 against −0.29 after 2,000 episodes).
        beta: cost sharpness β > 0 of :func:`returns_to_costs` (the worst sample costs e^β).
        history: number of past iterations whose samples the regression uses.
        dtype, device: of the policy.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        init_mean: torch.Tensor | None = None,
        init_std: float | torch.Tensor = 1.0,
        init_cov: torch.Tensor | None = None,
        kernel: str = "gaussian",
        bandwidth: float | None = None,
        lam: float = 0.1,
        beta: float = 5.0,
        history: int = 20,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        if not float(beta) > 0:
            raise ValueError(f"beta must be > 0, got {beta}")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.beta = float(beta)
        scale = init_std
        if init_cov is not None:
            cov = torch.as_tensor(init_cov, dtype=torch.float64)
            if cov.shape != (self.param_dim, self.param_dim):
                raise ValueError(f"init_cov must have shape ({param_dim}, {param_dim})")
            scale, info = torch.linalg.cholesky_ex(0.5 * (cov + cov.mT))
            if int(info) != 0:
                raise ValueError("init_cov must be symmetric positive definite")
        self.policy = CrKRPolicy(
            context_dim,
            param_dim,
            prior_mean=init_mean,
            scale=scale,
            kernel=kernel,
            bandwidth=bandwidth,
            lam=lam,
            dtype=dtype,
            device=device,
        )
        self.buffer = SampleBuffer(history)
        self.iteration = 0

    def _update(self, batch, info=None) -> dict[str, float]:
        """Refit on the kept samples. Returns ``policy_kl`` (mean KL(new ‖ old) over this
        batch's contexts), ``entropy`` (mean over them) and ``bandwidth``."""
        contexts = batch[0]
        s, omega, r = self.buffer.data()
        old = copy.deepcopy(self.policy)
        with phase("fit"):
            self.policy.fit(s, omega, returns_to_costs(r, self.beta))
        with phase("diagnostics"):
            return {
                "policy_kl": float(self.policy.kl(old, contexts)),
                "entropy": float(self.policy.entropy(contexts)),
                "bandwidth": float(self.policy.bandwidth),
            }
