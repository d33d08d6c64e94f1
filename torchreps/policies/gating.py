"""Gaussian gating π(o | s) ∝ π(o) N(s | μ_o, Σ_o) of a hierarchical policy (seed paper, Eq. 7)."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from .weighted_fit import check_covariance

__all__ = ["GaussianGating"]


def _floored(cov: torch.Tensor, min_eigenvalue: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetrise, floor the eigenvalues and return (Σ, its Cholesky factor), batched."""
    cov = 0.5 * (cov + cov.mT)
    evals, evecs = torch.linalg.eigh(cov)
    cov = (evecs * evals.clamp_min(min_eigenvalue)[..., None, :]) @ evecs.mT
    cov = 0.5 * (cov + cov.mT)
    return cov, torch.linalg.cholesky(cov)


class GaussianGating(nn.Module):
    """Gating policy π(o | s) = π(o) N(s | μ_o, Σ_o) / Σ_o' π(o') N(s | μ_o', Σ_o').

    Each option o has a prior weight π(o) and a Gaussian over the contexts in which it is chosen;
    with ``context_dim = 0`` the gating is the prior alone. All probabilities are computed in log
    space. :meth:`fit` is weighted maximum likelihood from per-option sample weights (the
    HiREPS weights p(s_i, ω_i, o) of Eq. 11).

    Args:
        context_dim: d_s (≥ 0).
        num_options: O (≥ 1).
        prior: π(o), `O` (uniform if ``None``; normalised inside).
        means: μ_o, `O x d_s` (zeros if ``None``).
        covs: Σ_o, `O x d_s x d_s` (``init_std² I`` if ``None``).
        init_std: initial context standard deviation of every option.
        min_eigenvalue: floor on the eigenvalues of every Σ_o (in squared context units).
        dtype, device: of the buffers.

    Buffers (follow ``.to()`` and ``state_dict()``):
        log_prior: log π(o), `O`; means: μ_o, `O x d_s`; covs: Σ_o, `O x d_s x d_s`;
        scale_tril: Cholesky factors of Σ_o, `O x d_s x d_s`.
    """

    def __init__(
        self,
        context_dim: int,
        num_options: int,
        prior: torch.Tensor | None = None,
        means: torch.Tensor | None = None,
        covs: torch.Tensor | None = None,
        init_std: float = 1.0,
        min_eigenvalue: float = 1e-6,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if int(context_dim) < 0:
            raise ValueError(f"context_dim must be >= 0, got {context_dim}")
        if int(num_options) < 1:
            raise ValueError(f"num_options must be >= 1, got {num_options}")
        if not 0 < float(init_std) < math.inf:
            raise ValueError(f"init_std must be finite and > 0, got {init_std}")
        if not 0 < float(min_eigenvalue) < math.inf:
            raise ValueError(f"min_eigenvalue must be finite and > 0, got {min_eigenvalue}")
        self.context_dim, self.min_eigenvalue = int(context_dim), float(min_eigenvalue)
        o, d = int(num_options), int(context_dim)
        kw = {"dtype": dtype, "device": device}
        if prior is None:
            prior = torch.full((o,), 1.0 / o, **kw)
        prior = torch.as_tensor(prior).to(**kw)
        if (
            prior.shape != (o,)
            or not bool(torch.isfinite(prior).all())
            or (prior < 0).any()
            or prior.sum() <= 0
        ):
            raise ValueError(
                f"prior must be finite and non-negative with shape ({o},) and a positive sum"
            )
        means = torch.zeros(o, d, **kw) if means is None else torch.as_tensor(means).to(**kw)
        if means.shape != (o, d):
            raise ValueError(f"means must have shape ({o}, {d}), got {tuple(means.shape)}")
        if not bool(torch.isfinite(means).all()):
            raise ValueError("means must be finite")
        if covs is None:
            covs = float(init_std) ** 2 * torch.eye(d, **kw).expand(o, d, d)
        covs = torch.as_tensor(covs).to(**kw)
        if covs.shape != (o, d, d):
            raise ValueError(f"covs must have shape ({o}, {d}, {d}), got {tuple(covs.shape)}")
        check_covariance(covs, "covs")
        covs, chol = _floored(covs, self.min_eigenvalue)
        self.register_buffer("log_prior", torch.log(prior / prior.sum()))
        self.register_buffer("means", means.clone())
        self.register_buffer("covs", covs)
        self.register_buffer("scale_tril", chol)

    @property
    def num_options(self) -> int:
        return self.log_prior.shape[0]

    @property
    def prior(self) -> torch.Tensor:
        """π(o), `O`."""
        return torch.exp(self.log_prior)

    def _contexts(self, contexts: torch.Tensor) -> torch.Tensor:
        if not isinstance(contexts, torch.Tensor) or contexts.shape[-1:] != (self.context_dim,):
            shape = tuple(contexts.shape) if isinstance(contexts, torch.Tensor) else contexts
            raise ValueError(f"contexts must have shape (..., {self.context_dim}), got {shape}")
        return contexts.to(self.means)

    def log_context_densities(self, contexts: torch.Tensor) -> torch.Tensor:
        """log N(s | μ_o, Σ_o) for contexts `* x d_s`; `* x O` (0 for ``context_dim = 0``)."""
        s = self._contexts(contexts)
        diff = (s[..., None, :] - self.means).unsqueeze(-1)  # `* x O x d_s x 1`
        tril = self.scale_tril.expand(*diff.shape[:-2], self.context_dim, self.context_dim)
        white = torch.linalg.solve_triangular(tril, diff, upper=False).squeeze(-1)
        half_logdet = self.scale_tril.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        return (
            -0.5 * (white**2).sum(-1) - half_logdet - 0.5 * self.context_dim * math.log(2 * math.pi)
        )

    def log_probs(self, contexts: torch.Tensor) -> torch.Tensor:
        """log π(o | s), normalised over o, `* x O`."""
        joint = self.log_prior + self.log_context_densities(contexts)
        return joint - torch.logsumexp(joint, -1, keepdim=True)

    def probs(self, contexts: torch.Tensor) -> torch.Tensor:
        """π(o | s), `* x O`."""
        return torch.exp(self.log_probs(contexts))

    def sample(
        self, contexts: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """o ~ π(o | s) for contexts `n x d_s`; returns option indices `n` (long)."""
        probs = self.probs(contexts).reshape(-1, self.num_options)
        options = torch.multinomial(probs.cpu(), 1, generator=generator)[:, 0]
        return options.reshape(contexts.shape[:-1]).to(self.means.device)

    def fit(self, contexts: torch.Tensor, weights: torch.Tensor) -> GaussianGating:
        """Weighted ML in place: π(o) ∝ Σ_i w_io, μ_o and Σ_o the w_{·o}-weighted mean and
        covariance of the contexts (eigenvalues floored). Options without weight keep μ_o, Σ_o
        and get π(o) = 0.

        Args:
            contexts: `n x d_s`.
            weights: `n x O` non-negative weights (e.g. p(s_i, ω_i, o)).

        Returns:
            ``self``.
        """
        s = self._contexts(contexts)
        if s.ndim != 2:
            raise ValueError(f"contexts must have shape (n, {self.context_dim})")
        n, o = s.shape[0], self.num_options
        if not isinstance(weights, torch.Tensor) or weights.shape != (n, o):
            raise ValueError(f"weights must have shape ({n}, {o})")
        w = weights.to(self.means)
        if not torch.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError("weights must be finite and non-negative with a positive sum")
        mass = w.sum(0)  # `O`
        has = mass > 0
        wn = w / mass.clamp_min(torch.finfo(w.dtype).tiny)  # column-normalised
        means = torch.where(has[:, None], wn.T @ s, self.means)
        diff = s[None] - means[:, None]  # `O x n x d_s`
        covs = torch.einsum("no,oni,onj->oij", wn, diff, diff)
        covs = torch.where(has[:, None, None], covs, self.covs)
        covs, chol = _floored(covs, self.min_eigenvalue)
        self.log_prior.copy_(torch.log(mass / mass.sum()))
        self.means.copy_(means)
        self.covs.copy_(covs)
        self.scale_tril.copy_(chol)
        return self

    def select(self, index: torch.Tensor) -> GaussianGating:
        """A new gating with the options ``index`` (priors renormalised)."""
        index = torch.as_tensor(index, dtype=torch.long, device=self.means.device)
        if index.numel() == 0:
            raise ValueError("index must select at least one option")
        return GaussianGating(
            self.context_dim,
            index.numel(),
            torch.exp(self.log_prior[index]),
            self.means[index],
            self.covs[index],
            min_eigenvalue=self.min_eigenvalue,
            dtype=self.means.dtype,
            device=self.means.device,
        )

    def _resize(self, num_options: int) -> None:
        o, d = int(num_options), self.context_dim
        kw = {"dtype": self.means.dtype, "device": self.means.device}
        self.log_prior = torch.zeros(o, **kw)
        self.means = torch.zeros(o, d, **kw)
        self.covs = torch.eye(d, **kw).repeat(o, 1, 1)
        self.scale_tril = torch.eye(d, **kw).repeat(o, 1, 1)

    def load_state_dict(
        self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False
    ):
        """:meth:`torch.nn.Module.load_state_dict`, resizing to the stored number of options."""
        key = next((k for k in state_dict if k.endswith("log_prior")), None)
        if key is not None and state_dict[key].shape[0] != self.num_options:
            self._resize(state_dict[key].shape[0])
        return super().load_state_dict(state_dict, strict=strict, assign=assign)
