"""Cost-regularised kernel regression policy (CrKR; Kober et al., "Reinforcement learning to adjust
parametrized motor primitives to new situations", Autonomous Robots 2012), a baseline of the
seed paper.

From samples (s_i, ω_i) with costs c_i > 0, kernel matrix K_ij = k(s_i, s_j) and C = diag(c):

    mean(s)     = ω₀ + k(s)ᵀ (K + λC)⁻¹ (Γ − ω₀)          Γ = [ω_1 … ω_N]ᵀ
    variance(s) = k(s, s) + λ − k(s)ᵀ (K + λC)⁻¹ k(s)
    π(ω | s)    = N(ω | mean(s), variance(s) · S Sᵀ),     S = diag(scale) or a full factor

The cost acts as a per-sample noise variance: costly samples hardly pull the mean and leave the
variance high, so exploration stays wide where only bad samples were seen. ω₀ is the prior mean
(the mean far from all data; 0 in the original formulation), ``scale`` per-coordinate units of
the exploration (the original uses one σ² for all coordinates), or a lower-triangular S that
shapes it (S Sᵀ a task's exploration covariance).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import torch

from ..warnings import NumericalWarning
from .linear_gaussian import as_contexts

__all__ = ["CrKRPolicy"]

KERNELS = ("gaussian", "linear")


class CrKRPolicy:
    """The CrKR policy for contexts of dimension ``context_dim`` and parameters of ``param_dim``.

    Args:
        context_dim, param_dim: d_s (≥ 0), d_ω (≥ 1).
        prior_mean: ω₀, `d_ω` (default 0). scale: exploration units, scalar or `d_ω` (default 1),
            or a lower-triangular `d_ω x d_ω` factor S with positive diagonal (full covariance).
        kernel: ``"gaussian"`` ``exp(−‖s − s'‖² / (2 h²))`` or ``"linear"`` ``1 + sᵀs'``.
        bandwidth: h of the Gaussian kernel (``None``: median pairwise distance of the fitted
            contexts, recomputed at every :meth:`fit`).
        lam: λ > 0, the weight of the costs.
        dtype, device: of all tensors.

    Samples are stored after :meth:`fit`; with none the policy is ``N(ω₀, (k(s, s) + λ)
    S Sᵀ)``. The state round-trips through :meth:`state_dict` whatever the number of
    samples.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        prior_mean: torch.Tensor | None = None,
        scale: float | torch.Tensor = 1.0,
        kernel: str = "gaussian",
        bandwidth: float | None = None,
        lam: float = 0.5,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        if int(context_dim) < 0 or int(param_dim) < 1:
            raise ValueError("context_dim must be >= 0 and param_dim >= 1")
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        if bandwidth is not None and not float(bandwidth) > 0:
            raise ValueError(f"bandwidth must be > 0, got {bandwidth}")
        if not float(lam) > 0:
            raise ValueError(f"lam must be > 0, got {lam}")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.kernel, self.lam = kernel, float(lam)
        self.fixed_bandwidth = None if bandwidth is None else float(bandwidth)
        self.bandwidth = 1.0 if bandwidth is None else float(bandwidth)
        kw = {"dtype": dtype, "device": device}
        mean = torch.zeros(param_dim, **kw) if prior_mean is None else torch.as_tensor(prior_mean)
        self.prior_mean = mean.to(**kw).clone()
        if self.prior_mean.shape != (self.param_dim,):
            raise ValueError(f"prior_mean must have shape ({param_dim},)")
        if not bool(torch.isfinite(self.prior_mean).all()):
            raise ValueError("prior_mean must be finite")
        scale = torch.as_tensor(scale).to(**kw)
        d = self.param_dim
        if scale.ndim == 2:
            if scale.shape != (d, d) or not torch.equal(scale, scale.tril()):
                raise ValueError(f"scale: a matrix must be lower-triangular ({d}, {d})")
            if not (scale.diagonal() > 0).all() or not torch.isfinite(scale).all():
                raise ValueError("scale: a factor needs a finite matrix with a positive diagonal")
            self.scale_tril = scale.clone()
        else:
            if not (scale > 0).all():
                raise ValueError(f"scale must be > 0, got {scale}")
            self.scale_tril = torch.diag(scale.expand(d))
        self.contexts = torch.zeros(0, self.context_dim, **kw)
        self.alpha = torch.zeros(0, self.param_dim, **kw)  # (K + λC)⁻¹ (Γ − ω₀)
        self.chol = torch.zeros(0, 0, **kw)  # Cholesky factor of K + λC

    @property
    def num_samples(self) -> int:
        return self.contexts.shape[0]

    def _as_contexts(self, contexts: torch.Tensor | int) -> torch.Tensor:
        return as_contexts(contexts, self.context_dim, self.prior_mean)

    def gram(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """k(x_i, y_j), `... x n x m`."""
        if self.kernel == "linear":
            return 1.0 + x @ y.mT
        sq = (x.unsqueeze(-2) - y.unsqueeze(-3)).square().sum(-1)
        return torch.exp(-0.5 * sq / self.bandwidth**2)

    def _diag(self, s: torch.Tensor) -> torch.Tensor:
        """k(s, s), `*`."""
        if self.kernel == "linear":
            return 1.0 + s.square().sum(-1)
        return s.new_ones(s.shape[:-1])

    def mean(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """ω₀ + k(s)ᵀ (K + λC)⁻¹ (Γ − ω₀), `* x d_ω`."""
        s = self._as_contexts(contexts)
        return self.prior_mean + self.gram(s, self.contexts) @ self.alpha

    def variance(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """k(s, s) + λ − k(s)ᵀ (K + λC)⁻¹ k(s) (≥ λ), `*`."""
        s = self._as_contexts(contexts)
        var = self._diag(s) + self.lam
        if self.num_samples:
            k = self.gram(s.reshape(-1, self.context_dim), self.contexts)  # m x N
            white = torch.linalg.solve_triangular(self.chol, k.mT, upper=False)  # N x m
            var = var - white.square().sum(0).reshape(var.shape)
        return var.clamp_min(self.lam)  # exact bound; rounding could dip below it

    def sample(
        self, contexts: torch.Tensor | int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """ω ~ N(mean(s), variance(s) S Sᵀ), `* x d_ω`."""
        mu = self.mean(contexts)
        std = self.variance(contexts).sqrt().unsqueeze(-1)
        z = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device="cpu").to(mu.device)
        return mu + std * (z @ self.scale_tril.mT)

    def _log_det_scale(self) -> torch.Tensor:
        """log det S Sᵀ."""
        return 2.0 * self.scale_tril.diagonal().log().sum()

    def log_prob(self, contexts: torch.Tensor | int, params: torch.Tensor) -> torch.Tensor:
        """log π(ω | s), `*`."""
        mu = self.mean(contexts)
        var = self.variance(contexts)  # *
        diff = (params.to(mu) - mu).unsqueeze(-1)
        white = torch.linalg.solve_triangular(self.scale_tril, diff, upper=False).squeeze(-1)
        d = self.param_dim
        log_det = d * var.log() + self._log_det_scale()
        return -0.5 * (white.square().sum(-1) / var + log_det + d * math.log(2 * math.pi))

    def entropy(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """Mean over contexts of the differential entropy of π(· | s)."""
        d = self.param_dim
        log_det = d * self.variance(contexts).log() + self._log_det_scale()
        return (0.5 * (log_det + d * (1.0 + math.log(2 * math.pi)))).mean()

    def kl(self, other: CrKRPolicy, contexts: torch.Tensor | int) -> torch.Tensor:
        """Mean over contexts of KL(π_self(·|s) ‖ π_other(·|s)) (Gaussians with covariances
        v₁ S₁S₁ᵀ and v₀ S₀S₀ᵀ)."""
        mu1, mu0 = self.mean(contexts), other.mean(contexts)
        v1, v0 = self.variance(contexts), other.variance(contexts)
        m = torch.linalg.solve_triangular(other.scale_tril, self.scale_tril, upper=False)
        diff = (mu1 - mu0).unsqueeze(-1)
        white = torch.linalg.solve_triangular(other.scale_tril, diff, upper=False).squeeze(-1)
        d = self.param_dim
        trace = v1 / v0 * m.square().sum()
        log_det = d * (v0 / v1).log() + other._log_det_scale() - self._log_det_scale()
        kl = 0.5 * (trace + white.square().sum(-1) / v0 - d + log_det)
        return kl.mean()

    def fit(self, contexts: torch.Tensor, params: torch.Tensor, costs: torch.Tensor) -> CrKRPolicy:
        """Store the samples and factor K + λC (replaces any earlier samples).

        Args:
            contexts: `N x d_s`. params: `N x d_ω`. costs: `N`, finite and > 0.
        """
        n = params.shape[0] if isinstance(params, torch.Tensor) and params.ndim == 2 else -1
        if n < 1 or params.shape[1] != self.param_dim:
            raise ValueError(f"params must have shape (N, {self.param_dim}) with N >= 1")
        s = self._as_contexts(n if isinstance(contexts, int) else contexts)
        if s.shape != (n, self.context_dim):
            raise ValueError(f"contexts must have shape ({n}, {self.context_dim})")
        c = torch.as_tensor(costs).to(self.prior_mean)
        if c.shape != (n,):
            raise ValueError(f"costs must have shape ({n},), got {tuple(c.shape)}")
        omega = params.to(self.prior_mean)
        if not all(torch.isfinite(t).all() for t in (s, omega, c)):
            raise ValueError("contexts, params and costs must be finite")
        if not (c > 0).all():
            raise ValueError("costs must be > 0")
        if self.kernel == "gaussian" and self.fixed_bandwidth is None:
            dist = torch.cdist(s, s)
            off = dist[~torch.eye(n, dtype=torch.bool, device=s.device)]
            median = float(off.median()) if off.numel() else 1.0
            self.bandwidth = median if median > 0 else 1.0
        m = self.gram(s, s) + torch.diag(self.lam * c)
        chol, info = torch.linalg.cholesky_ex(m)
        if int(info) != 0:  # only rounding can make K + λC (λC > 0) indefinite
            jitter = 1e-10 * float(m.diagonal().mean())
            warnings.warn(
                f"K + λC not numerically positive definite; adding {jitter:.3g} to the diagonal",
                NumericalWarning,
                stacklevel=2,
            )
            chol = torch.linalg.cholesky(m + jitter * torch.eye(n, dtype=m.dtype, device=m.device))
        self.contexts, self.chol = s.clone(), chol
        self.alpha = torch.cholesky_solve(omega - self.prior_mean, chol)
        return self

    def state_dict(self) -> dict[str, Any]:
        return {
            "contexts": self.contexts,
            "alpha": self.alpha,
            "chol": self.chol,
            "bandwidth": self.bandwidth,
            "prior_mean": self.prior_mean,
            "scale_tril": self.scale_tril,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        ref = self.prior_mean
        for key in ("contexts", "alpha", "chol", "prior_mean", "scale_tril"):
            setattr(self, key, state[key].to(ref))
        self.bandwidth = float(state["bandwidth"])
