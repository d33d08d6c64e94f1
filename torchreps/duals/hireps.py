"""HiREPS dual: contextual REPS with latent options and an entropy bound (SPEC §1; Eq. 7–11).

Given responsibilities p̃(o | s_i, ω_i) from the E-step (Eq. 9), the M-step maximises the expected
return of p(s, ω, o) subject to KL(p ‖ q p̃) ≤ ε (Eq. 8), the expected responsibility entropy
−Σ p log p̃ ≤ κ (Eq. 10) and the context-feature constraint of contextual REPS. Its dual is

    g(η, ξ, θ) = η ε + ξ κ + θᵀφ̂ + η log Σ_i q_i Σ_o p̃_io^{1+ξ/η} exp((R_i − θᵀφ(s_i)) / η),

η > 0, ξ ≥ 0, with p(s_i, ω_i, o) ∝ q_i p̃_io^{1+ξ/η} exp((R_i − V(s_i)) / η) (Eq. 11).

The solver uses the structure of ξ ≥ 0: with ξ = 0 the option factor is p̃_io itself, so summing
over o (Σ_o p̃_io = 1) leaves exactly the contextual REPS dual (Eq. 5) and p_io = p_i^{REPS} p̃_io.
That solution is optimal whenever it already satisfies the entropy bound; otherwise the optimal ξ
is positive (the dual is convex and ∂g/∂ξ = κ − H < 0 at ξ = 0) and the joint (η, ξ, θ) problem
is solved by damped Newton from there. Both are the K = 1 case of the time-indexed solver
(:mod:`~torchreps.duals.sequential`), run on the same standardised problem. With one option
HiREPS is contextual REPS (:func:`~torchreps.duals.solve_creps`; tested to 1e-8).
"""

from __future__ import annotations

import math

import torch

from ._checks import check_epsilon, check_features, check_returns, log_sample_weights
from ._sequential_core import _solve, _standardise
from .result import DualResult
from .sequential import _kappa_vector, _result, log_responsibilities

__all__ = ["hireps_dual", "responsibility_entropy", "solve_hireps"]


def hireps_dual(
    eta: torch.Tensor,
    xi: torch.Tensor,
    theta: torch.Tensor,
    returns: torch.Tensor,
    features: torch.Tensor,
    responsibilities: torch.Tensor,
    epsilon: float,
    kappa: float | None,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
) -> torch.Tensor:
    """HiREPS dual g(η, ξ, θ) of Eq. 11, differentiable in all inputs (reference implementation).

    Zero responsibilities contribute nothing (p̃^{1+ξ/η} = 0); they are masked before the
    exponent, so gradients stay finite.

    Args:
        eta: η > 0 (scalar tensor).
        xi: ξ ≥ 0 (scalar tensor); unused when ``kappa`` is ``None``/inf.
        theta: θ, `F`.
        returns: R_i, `N`.
        features: φ(s_i), `N x F`.
        responsibilities: p̃(o | s_i, ω_i), `N x O`.
        epsilon: KL bound ε.
        kappa: entropy bound κ (``None``/inf: none).
        sample_weights: q_i, `N` (uniform if ``None``).
        ridge: ρ of ρ‖θ‖².

    Returns:
        Scalar g.
    """
    n = returns.shape[0]
    log_q = (
        torch.full_like(returns, -math.log(n)) if sample_weights is None
        else torch.log(sample_weights / sample_weights.sum())
    )  # fmt: skip
    mask = responsibilities > 0
    log_resp = torch.log(torch.where(mask, responsibilities, torch.ones_like(responsibilities)))
    adv = returns - features @ theta
    bounded = kappa is not None and math.isfinite(float(kappa))
    exponent = (1.0 + xi / eta) * log_resp if bounded else log_resp
    z = torch.where(mask, log_q[:, None] + exponent + adv[:, None] / eta, -math.inf)
    phi_hat = torch.exp(log_q) @ features
    value = eta * epsilon + theta @ phi_hat + eta * torch.logsumexp(z.reshape(-1), 0)
    if bounded:
        value = value + xi * float(kappa)
    return value + ridge * theta @ theta


def responsibility_entropy(
    responsibilities: torch.Tensor, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Expected entropy of the responsibilities, −Σ_i w_i Σ_o p̃_io log p̃_io (the left side of
    Eq. 10 with p = w p̃; 0 log 0 = 0).

    Args:
        responsibilities: p̃, `N x O`.
        weights: w_i, `N` (normalised inside; uniform if ``None``).

    Returns:
        Scalar entropy in nats (float64).
    """
    resp = responsibilities.to(torch.float64)
    plogp = torch.where(resp > 0, resp * torch.log(resp.clamp_min(1e-300)), 0.0).sum(-1)
    if weights is None:
        return -plogp.mean()
    w = weights.to(resp)
    return -(w / w.sum()) @ plogp


def solve_hireps(
    returns: torch.Tensor,
    features: torch.Tensor,
    responsibilities: torch.Tensor,
    epsilon: float,
    kappa: float | None,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
    max_iter: int = 100,
) -> DualResult:
    """Solve the HiREPS dual (Eq. 11) for η, ξ, θ and return p(s_i, ω_i, o).

    Args:
        returns: R_i, `N` (any float dtype; float64 inside).
        features: context features φ(s_i), `N x F`.
        responsibilities: p̃(o | s_i, ω_i) of the E-step (Eq. 9), `N x O`, rows summing to 1;
            zeros are allowed (log 0 is handled exactly).
        epsilon: KL bound ε > 0 of Eq. 8.
        kappa: bound κ ≥ 0 on the expected responsibility entropy (Eq. 10); ``None`` or inf for
            no bound (then ξ = 0). The learners set it to a fraction of the current entropy
            (:func:`responsibility_entropy`).
        sample_weights: q_i ≥ 0, `N`; uniform if ``None``.
        ridge: ρ ≥ 0 of an optional penalty ρ‖θ‖².
        max_iter: Newton iteration limit.

    Returns:
        :class:`DualResult` with ``weights`` p(s_i, ω_i, o) (`N x O`, summing to 1, dtype of
        ``returns``), ``eta``, ``xi`` (≥ 0; 0 when the entropy bound is inactive), ``theta`` (`F`),
        the achieved ``kl`` = KL(p ‖ q p̃), ``entropy`` = −Σ p log p̃ and ``feature_error``, and
        ``converged`` (|KL − ε| ≤ 1e-3·ε or the bound inactive, H ≤ κ (1 + 1e-3), features
        matched); otherwise a :class:`~torchreps.ConvergenceWarning` is issued. With one option
        the result is that of :func:`~torchreps.duals.solve_creps`.

    Raises:
        ValueError: on non-finite inputs, ε ≤ 0, κ < 0, bad responsibilities or mismatched shapes
            (the message names the argument).
    """
    out_dtype = returns.dtype if returns.is_floating_point() else torch.float64
    r64 = check_returns(returns)
    n = r64.shape[0]
    epsilon = check_epsilon(epsilon)
    phi64 = check_features(features, n).to(r64.device)
    if not isinstance(responsibilities, torch.Tensor) or responsibilities.ndim != 2 \
            or responsibilities.shape[0] != n or responsibilities.shape[1] < 1:
        shape = getattr(responsibilities, "shape", type(responsibilities))
        raise ValueError(f"responsibilities must have shape ({n}, O) with O >= 1, got {shape}")
    log_resp = log_responsibilities(responsibilities).to(r64.device)
    kap = _kappa_vector(kappa, 1)
    ridge = float(ridge)
    if not math.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be finite and >= 0, got {ridge}")
    log_q = log_sample_weights(sample_weights, n, r64.device)

    zeros = r64.new_zeros(n)
    problem, scaling = _standardise(
        r64[None], phi64[None], phi64[None][:0], zeros, log_q[None], log_resp[None], epsilon, kap,
        ridge,
    )  # fmt: skip
    # ξ = 0 first (contextual REPS on the option-marginal); ξ joins the unknowns only if the
    # entropy bound is then violated, and the joint (η, ξ, θ) Newton starts from that solution.
    eta, xi, theta, iterations, done = _solve(problem, max_iter)
    res = _result(
        problem, scaling, eta, xi, theta, phi64[None], phi64[None][:0], log_q[None],
        iterations, done, out_dtype, label="HiREPS",
    )  # fmt: skip
    return DualResult(
        weights=res.weights[0], eta=float(res.eta[0]), theta=res.theta[0], kl=float(res.kl[0]),
        feature_error=float(res.feature_error[0]), iterations=res.iterations,
        converged=res.converged, dual_value=res.dual_value, xi=float(res.xi[0]),
        entropy=float(res.entropy[0]),
    )  # fmt: skip

