"""Linear-Gaussian upper-level policy π(ω | s) = N(ω | a + A s, Σ) (Eq. 6 of the seed paper),
optionally linear in fixed context features ψ(s) instead of s."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import torch
from torch import nn

from ..warnings import NumericalWarning
from .weighted_fit import (
    COVARIANCE_ESTIMATES,
    _all_finite,
    _floored_cholesky,
    _mahalanobis,
    _scatter_about,
    _weighted_mean_and_scatter,
    bound_entropy_loss,
    check_covariance,
    project_onto_trust_region,
    weighted_residual_covariance,
)

__all__ = [
    "COVARIANCE_ESTIMATES",
    "LinearGaussianPolicy",
    "bound_entropy_loss",
    "project_onto_trust_region",
    "weighted_residual_covariance",
]


def as_contexts(contexts: torch.Tensor | int, context_dim: int, ref: torch.Tensor) -> torch.Tensor:
    """Contexts `* x d_s` on ``ref``'s device and dtype; an int n stands for n empty contexts
    (only when ``context_dim`` is 0)."""
    if isinstance(contexts, int):
        if context_dim != 0:
            raise ValueError("an integer batch size is only valid for context_dim = 0")
        return ref.new_zeros(contexts, 0)
    if not isinstance(contexts, torch.Tensor) or contexts.shape[-1:] != (context_dim,):
        shape = tuple(contexts.shape) if isinstance(contexts, torch.Tensor) else contexts
        raise ValueError(f"contexts must have shape (..., {context_dim}), got {shape}")
    return contexts.to(ref)


class LinearGaussianPolicy(nn.Module):
    """π(ω | s) = N(ω | a + A s, Σ); with ``context_dim = 0`` a plain Gaussian search distribution.

    Args:
        context_dim: d_s (≥ 0).
        param_dim: d_ω (≥ 1).
        mean: initial a, `d_ω` (zeros if ``None``).
        cov: initial Σ, `d_ω x d_ω` (``init_std² I`` if ``None``).
        init_std: initial standard deviation when ``cov`` is ``None``.
        ridge: λ of the ridge penalty λ‖A‖² in :meth:`fit` (not applied to a).
        min_eigenvalue: floor on the eigenvalues of Σ after every fit.
        context_features: a fixed map ψ (`* x d_s` → `* x F`, e.g.
            :class:`~torchreps.features.CenteredQuadratic`); the mean is then a + A ψ(s), still
            fitted by weighted least squares (default: ψ(s) = s, Eq. 6).
        covariance_estimate: how :meth:`fit` estimates Σ (see
            :func:`weighted_residual_covariance`): ``"reliability"`` (default: Σ w̃ r rᵀ /
            (1 − Σ w̃²), the normalisation of the seed paper), ``"leverage"`` (Σ w̃ r rᵀ /
            (1 − Σ w̃_i h_ii), unbiased for the regression's degrees of freedom) or
            ``"guarded"`` (leverage-corrected, with the previous Σ as a (d + 1)-sample prior and
            an unbiased log-determinant, so that an update loses no entropy to sampling noise
            in expectation). The guard prevents premature collapse (the 6-D linear-quadratic
            test: 10 of 10 seeds within 1 % of the initial regret, against 7 of 10) but slows
            hockey, see below. Hence opt-in.
        entropy_loss_bound: γ ≥ 0, the most entropy (nats) one :meth:`fit` may remove,
            H(π_old) − H(π_new) ≤ γ (see :func:`bound_entropy_loss`); ``None`` (default): no
            bound. With γ = ε (the learner's KL bound) contextual REPS on the 6-D
            linear-quadratic task reaches ≤ 1 % of the initial regret in 10 of 10 seeds
            (default: 7 of 10) but slows hockey, see below. Opt-in.
        dtype, device: of the buffers.

    Buffers (follow ``.to()`` and ``state_dict()``):
        a: `d_ω`; A: `d_ω x F` (F = d_s without features); cov: `d_ω x d_ω`; scale_tril:
        Cholesky factor of cov.

    Why the seed paper's covariance stays the default (contextual REPS, ε = 0.5, measured per
    update and averaged over updates 6 to the end; 6-D linear-quadratic task with 60 samples,
    seeds 0–9; hockey, d_ω = 15, d_s = 3, 50 samples, seeds 0–2): with ν effective degrees of
    freedom the fit loses about d(d + 1)/(4ν) nats of entropy per update to sampling noise
    alone (:func:`weighted_residual_covariance`), 0.37 nats on the linear-quadratic task
    (ν ≈ 29) and 2.5 nats on hockey (ν ≈ 24; 3.3 with the exact Wishart expectation). The
    fit's entropy falls 0.48 and 1.4 nats per update, and its KL from the old policy is 0.90
    and 3.0 nats (ε = 0.5). With the log-determinant bias removed (the ``"leverage"``
    estimate scaled by exp(b/d), b the exact bias) the linear-quadratic entropy still falls
    0.52 nats per update, while hockey's rises 0.17: there the weights ask for a wider
    search, and the default's convergence in 25 updates comes from the sampling noise, the
    same loss that stalls the linear-quadratic task. Greedy hockey return / median miss after
    25 × 50 episodes, seeds 0 / 1 / 2: default −0.078 / 7.6 cm, −0.021 / 6.5 cm,
    −0.056 / 9.3 cm; ``"guarded"`` −0.081 / 15 cm, −0.309 / 27 cm, −0.118 / 21 cm; γ = ε
    −1.19 / 18 cm, −0.185 / 23 cm, −0.116 / 20 cm; the trust-region projection of
    :class:`~torchreps.learners.ContextualREPS` −0.094 / 18 cm, −0.132 / 19 cm,
    −0.067 / 12 cm (linear-quadratic: 8 of 10); the unbiased log-determinant alone
    −0.45 / 58 cm, −0.57 / 76 cm, −0.21 / 32 cm (linear-quadratic: 10 of 10, one at 0.96 %).
    On hockey seed 1 (one seed measured) the guarded estimate is slower, not stuck: it
    reaches −0.028 / 7.9 cm after 50–60 updates (entropy −86 nats, still exploring), where the
    default stays at −0.02 / 5.9 cm from update 20 on (entropy −141). The learners
    (:class:`~torchreps.learners.ContextualREPS`, :class:`~torchreps.learners.REPS`) keep this
    covariance and, by default, scale it after the fit by the evolution-path step-size control
    of :mod:`torchreps.learners.step_size`, which tells the two cases apart: it widens the
    search while the mean still travels (linear-quadratic: 20 of seeds 0–19 within 1 %) and
    stays near 1 where the mean's steps look like noise (hockey: as fast as the fit alone).
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        mean: torch.Tensor | None = None,
        cov: torch.Tensor | None = None,
        init_std: float = 1.0,
        ridge: float = 1e-6,
        min_eigenvalue: float = 1e-10,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        context_features: Callable[[torch.Tensor], torch.Tensor] | None = None,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
    ) -> None:
        super().__init__()
        if entropy_loss_bound is not None:
            gamma = float(entropy_loss_bound)
            if not gamma >= 0 or math.isinf(gamma):
                raise ValueError(
                    f"entropy_loss_bound must be finite and >= 0 (or None), got {gamma}"
                )
            entropy_loss_bound = gamma
        self.entropy_loss_bound = entropy_loss_bound
        if covariance_estimate not in COVARIANCE_ESTIMATES:
            raise ValueError(
                f"covariance_estimate must be one of {COVARIANCE_ESTIMATES}, "
                f"got {covariance_estimate!r}"
            )
        self.covariance_estimate = covariance_estimate
        if int(context_dim) < 0:
            raise ValueError(f"context_dim must be >= 0, got {context_dim}")
        if int(param_dim) < 1:
            raise ValueError(f"param_dim must be >= 1, got {param_dim}")
        if not 0 < float(init_std) < math.inf:
            raise ValueError(f"init_std must be finite and > 0, got {init_std}")
        if not dtype.is_floating_point:
            raise TypeError(f"dtype must be a floating-point dtype, got {dtype}")
        if float(ridge) < 0 or float(min_eigenvalue) <= 0:
            raise ValueError("ridge must be >= 0 and min_eigenvalue > 0")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.ridge, self.min_eigenvalue = float(ridge), float(min_eigenvalue)
        kw = {"dtype": dtype, "device": device}
        if context_features is not None and not callable(context_features):
            raise TypeError("context_features must be a callable ψ(s)")
        self.context_features = context_features
        self.feature_dim = self.context_dim
        if context_features is not None:
            probe = context_features(torch.zeros(1, self.context_dim, **kw))
            if not bool(torch.isfinite(probe).all()):
                raise ValueError("context_features returned non-finite values at s = 0")
            self.feature_dim = int(probe.shape[-1])
        a = torch.zeros(param_dim, **kw) if mean is None else torch.as_tensor(mean).to(**kw)
        if a.shape != (param_dim,):
            raise ValueError(f"mean must have shape ({param_dim},), got {tuple(a.shape)}")
        if not bool(torch.isfinite(a).all()):
            raise ValueError("mean must be finite")
        if cov is None:
            cov = float(init_std) ** 2 * torch.eye(param_dim, **kw)
        cov = torch.as_tensor(cov).to(**kw)
        if cov.shape != (param_dim, param_dim):
            raise ValueError(f"cov must have shape ({param_dim}, {param_dim}), got {cov.shape}")
        check_covariance(cov, "cov")
        cov, chol = _floored_cholesky(cov, self.min_eigenvalue)
        self.register_buffer("a", a.clone())
        self.register_buffer("A", torch.zeros(param_dim, self.feature_dim, **kw))
        self.register_buffer("cov", cov)
        self.register_buffer("scale_tril", chol)

    @classmethod
    def with_std(
        cls,
        context_dim: int,
        param_dim: int,
        mean: torch.Tensor | None,
        std: float | torch.Tensor,
        cov: torch.Tensor | None = None,
        **kwargs,
    ) -> LinearGaussianPolicy:
        """N(mean, diag(std²)) with A = 0; ``std`` a scalar or `d_ω`, all > 0 (the initial
        policy of the learners); a full ``cov`` (`d_ω x d_ω`, symmetric positive definite)
        replaces diag(std²) when given; ``kwargs`` as for the constructor."""
        if int(context_dim) < 0 or int(param_dim) < 1:
            raise ValueError(
                f"context_dim must be >= 0 and param_dim >= 1, got {context_dim} and {param_dim}"
            )
        if cov is not None:
            cov = torch.as_tensor(cov, dtype=kwargs.get("dtype", torch.float64))
            d = int(param_dim)
            if cov.shape != (d, d) or not torch.isfinite(cov).all():
                raise ValueError(f"init_cov must be a finite ({d}, {d}) matrix, got {cov.shape}")
            if not torch.allclose(cov, cov.mT, rtol=1e-8, atol=0.0) or (
                torch.linalg.eigvalsh(cov).min() <= 0
            ):
                raise ValueError("init_cov must be symmetric positive definite")
            return cls(context_dim, param_dim, mean=mean, cov=cov, **kwargs)
        std = torch.as_tensor(std, dtype=kwargs.get("dtype", torch.float64))
        std = std.expand(int(param_dim))
        if not (std > 0).all():
            raise ValueError(f"init_std must be > 0, got {std.tolist()}")
        return cls(context_dim, param_dim, mean=mean, cov=torch.diag(std**2), **kwargs)

    # -- evaluation -------------------------------------------------------------------------
    def _contexts(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """ψ(s) (s itself without ``context_features``), `* x F`."""
        s = as_contexts(contexts, self.context_dim, self.a)
        return s if self.context_features is None else self.context_features(s)

    def mean(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """a + A ψ(s) for contexts `* x d_s` (or a batch size for context-free policies);
        `* x d_ω`."""
        s = self._contexts(contexts)
        return self.a + s @ self.A.mT

    def average_mean(self, contexts: torch.Tensor | int, weights: torch.Tensor) -> torch.Tensor:
        """Σ_i w̃_i μ(s_i) = a + A Σ_i w̃_i ψ(s_i), w̃ the normalised ``weights`` (`n`): the mean
        is affine in the features, so one pass over them and none over `n x d_ω` means;
        `d_ω`."""
        w = weights / weights.sum()
        return self.a + self.A @ (w @ self._contexts(contexts))

    def sample(
        self, contexts: torch.Tensor | int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """ω ~ N(a + A s, Σ), `* x d_ω`."""
        mu = self.mean(contexts)
        z = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device="cpu").to(mu.device)
        return mu + z @ self.scale_tril.mT

    def log_prob(self, contexts: torch.Tensor | int, params: torch.Tensor) -> torch.Tensor:
        """log N(ω | a + A s, Σ), `*`."""
        mu = self.mean(contexts if not isinstance(contexts, int) else params.shape[0])
        params = params.to(mu)
        if params.shape[-1] != self.param_dim:
            raise ValueError(f"params must have shape (..., {self.param_dim}), got {params.shape}")
        try:
            torch.broadcast_shapes(params.shape[:-1], mu.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"params must broadcast with one row per context, {tuple(mu.shape[:-1])}, got "
                f"{tuple(params.shape)}"
            ) from err
        diff = params - mu
        log_norm = self.scale_tril.diagonal().log().sum() + 0.5 * self.param_dim * math.log(
            2 * math.pi
        )
        return -0.5 * _mahalanobis(self.scale_tril, diff) - log_norm

    def entropy(self) -> torch.Tensor:
        """Differential entropy ½ log det(2πe Σ) (the same for every context)."""
        half_logdet = self.scale_tril.diagonal().log().sum()
        return half_logdet + 0.5 * self.param_dim * (1.0 + math.log(2 * math.pi))

    def kl(self, other: LinearGaussianPolicy, contexts: torch.Tensor | int) -> torch.Tensor:
        """Mean over contexts of KL(π_self(·|s) ‖ π_other(·|s)) (closed form for Gaussians)."""
        if other.param_dim != self.param_dim or other.context_dim != self.context_dim:
            raise ValueError("other policy must have the same context_dim and param_dim")
        if self.feature_dim == 0 and other.feature_dim == 0:  # the same for every context
            contexts = 1 if isinstance(contexts, int) else contexts[..., :1, :]
        diff = other.mean(contexts) - self.mean(contexts)
        trace = torch.cholesky_solve(self.cov, other.scale_tril).diagonal().sum()
        logdet_other = other.scale_tril.diagonal().log().sum()
        logdet = 2.0 * (logdet_other - self.scale_tril.diagonal().log().sum())
        kl = 0.5 * (trace + _mahalanobis(other.scale_tril, diff) - self.param_dim + logdet)
        return kl.mean()

    def project_onto_trust_region_(
        self,
        old: LinearGaussianPolicy,
        contexts: torch.Tensor | int,
        epsilon: float,
        weights: torch.Tensor | None = None,
    ) -> tuple[float, float]:
        """Move this policy (a fit) in place to the closest one, in E_s KL(· ‖ fit), with
        E_s KL(π(·|s) ‖ π_old(·|s)) ≤ ε (:func:`project_onto_trust_region`; a no-op where the
        fit is inside).

        Args:
            old: the policy before the update (same dimensions and features).
            contexts: `n x d_s` (or n for context-free policies).
            epsilon: ε > 0.
            weights: `n` non-negative weights of the contexts in E_s (the REPS weights p_i,
                under which the dual bounds the conditional KL); uniform if ``None``.

        Returns:
            (t, KL of the fit): t = 1 where the fit is inside the trust region.
        """
        if not float(epsilon) > 0:
            raise ValueError(f"epsilon must be > 0, got {epsilon}")
        if old.param_dim != self.param_dim or old.feature_dim != self.feature_dim:
            raise ValueError("old policy must have the same param_dim and features")
        s = self._contexts(contexts)
        if s.ndim != 2:
            raise ValueError(f"contexts must have shape (n, {self.context_dim})")
        n = s.shape[0]
        X = torch.cat([s.new_ones(n, 1), s], 1)
        if weights is None:
            w = s.new_full((n,), 1.0 / max(n, 1))
        else:
            if not isinstance(weights, torch.Tensor) or weights.shape != (n,):
                raise ValueError(f"weights must have shape ({n},)")
            w = weights.to(s)
            if not (_all_finite(w) and float(w.sum()) > 0 and float(w.min()) >= 0):
                raise ValueError("weights must be finite, non-negative, with a positive sum")
            w = w / w.sum()
        second_moment = (X.mT * w) @ X
        beta = torch.cat([self.a[None], self.A.mT], 0)
        old_beta = torch.cat([old.a[None], old.A.mT], 0)
        beta, cov, t, kl_fit = project_onto_trust_region(
            beta, self.cov, old_beta, old.cov, second_moment, float(epsilon)
        )
        if t < 1.0:
            cov, chol = _floored_cholesky(cov, self.min_eigenvalue)
            self.a.copy_(beta[0])
            self.A.copy_(beta[1:].mT)
            self.cov.copy_(cov)
            self.scale_tril.copy_(chol)
        return t, kl_fit

    def scale_covariance_(self, factor: float) -> LinearGaussianPolicy:
        """Σ ← factor · Σ in place (eigenvalues floored at ``min_eigenvalue``), the mean kept:
        the step-size control of :mod:`torchreps.learners.step_size`."""
        if not (float(factor) > 0 and math.isfinite(float(factor))):
            raise ValueError(f"factor must be finite and > 0, got {factor}")
        cov, chol = _floored_cholesky(self.cov * float(factor), self.min_eigenvalue)
        self.cov.copy_(cov)
        self.scale_tril.copy_(chol)
        return self

    # -- weighted maximum likelihood ----------------------------------------------------------
    def fit(
        self, contexts: torch.Tensor | int, params: torch.Tensor, weights: torch.Tensor
    ) -> LinearGaussianPolicy:
        """Weighted ML update in place.

        [a, A] = argmin Σ_i w_i ‖ω_i − a − A s_i‖² + λ‖A‖² (ridge on A only), then Σ from the
        weighted scatter Σ_i w̃_i r_i r_iᵀ of the residuals r_i = ω_i − a − A s_i of the *new* mean
        (w̃ the normalised weights), normalised for the degrees of freedom the regression used
        and, by default, guarded against losing entropy to sampling noise
        (:func:`weighted_residual_covariance`, ``covariance_estimate``); eigenvalues are floored
        at ``min_eigenvalue``.

        Args:
            contexts: `n x d_s` (or n for context-free policies).
            params: `n x d_ω`.
            weights: `n` non-negative weights (e.g. REPS weights p_i).

        Returns:
            ``self``.
        """
        n = params.shape[0] if isinstance(params, torch.Tensor) and params.ndim == 2 else -1
        if n < 1 or params.shape[1] != self.param_dim:
            raise ValueError(f"params must have shape (n, {self.param_dim}) with n >= 1")
        s = self._contexts(n if isinstance(contexts, int) else contexts)
        if s.shape[0] != n or s.ndim != 2:
            raise ValueError(f"contexts must have shape ({n}, {self.context_dim})")
        if not isinstance(weights, torch.Tensor) or weights.shape != (n,):
            raise ValueError(f"weights must have shape ({n},)")
        w = weights.to(self.a)
        omega = params.to(self.a)
        message = "contexts, params and weights must be finite"
        if not (_all_finite(w) and _all_finite(s)):
            raise ValueError(message)
        total = float(w.sum())
        if not total > 0 or float(w.min()) < 0:
            raise ValueError("weights must be non-negative with a positive sum")
        w = w / total
        if self.feature_dim == 0:  # the weighted mean and scatter in one pass; X = 1, G = 1
            mean, scatter = _weighted_mean_and_scatter(omega, w)
            if not _all_finite(mean) and not _all_finite(omega):  # NaN/inf reach the mean
                raise ValueError(message)
            beta, gram = mean[None], w.new_ones(1, 1)
            X = w.new_ones(n, 1) if self.covariance_estimate != "reliability" else None
        else:
            if not _all_finite(omega):
                raise ValueError(message)
            X = torch.cat([s.new_ones(n, 1), s], 1)  # `n x (1 + d_s)`
            reg = torch.full((1 + self.feature_dim,), self.ridge, dtype=w.dtype, device=w.device)
            reg[0] = 0.0
            weighted = X.T * w
            gram = weighted @ X + torch.diag(reg)
            beta = torch.linalg.pinv(gram, hermitian=True) @ (weighted @ omega)  # `(1+F) x d_ω`
            scatter = _scatter_about(omega, w, X, beta)[0]
        a, A = beta[0], beta[1:].T
        cov, denom, _ = weighted_residual_covariance(
            X, w, None, gram, self.cov, self.covariance_estimate, scatter=scatter
        )
        support = int((w > 0).sum())
        if denom <= 1e-12:
            warnings.warn(
                "the weights leave no degrees of freedom for the covariance (all weight on as "
                "few samples as the mean has coefficients); using the floor",
                NumericalWarning,
                stacklevel=2,
            )
        elif support - (1 + self.feature_dim) < self.param_dim:
            # Residuals of `support` samples about a mean with 1 + d_s coefficients span at most
            # support − 1 − d_s directions: the others get the eigenvalue floor, the entropy
            # collapses in them, and nothing in the data asked for it.
            warnings.warn(
                f"the covariance is fitted from {support} weighted samples, too few for "
                f"{self.param_dim} parameters with {1 + self.feature_dim} mean coefficients per "
                "parameter: the directions they do not span get the eigenvalue floor (use more "
                "samples per update, or history > 1)",
                NumericalWarning,
                stacklevel=2,
            )
        if self.entropy_loss_bound is not None:
            cov = bound_entropy_loss(cov, self.cov, self.entropy_loss_bound, self.min_eigenvalue)
        cov, chol = _floored_cholesky(cov, self.min_eigenvalue)
        self.a.copy_(a)
        self.A.copy_(A)
        self.cov.copy_(cov)
        self.scale_tril.copy_(chol)
        return self
