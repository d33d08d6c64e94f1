"""HiREPS dual: contextual REPS with latent options and an entropy bound (seed paper, Eq. 7–11).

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

``option_epsilon`` adds the bound KL(p(o) ‖ q(o)) ≤ ε_o on the marginal over options, which keeps
the option prior from collapsing faster than the options converge (the dual, its derivation and
solver are in :mod:`~torchreps.duals._option_marginal`); ``None`` is the seed paper's problem.
"""

from __future__ import annotations

import math
import warnings

import torch

from ..warnings import ConvergenceWarning
from ._checks import (
    check_epsilon,
    check_features,
    check_max_iter,
    check_returns,
    log_sample_weights,
)
from ._option_marginal import _Problem as _MarginalProblem
from ._option_marginal import per_option_problem, solve_option_marginal, solve_per_option
from ._sequential_core import _solve, _standardise
from .reps import KL_TOL
from .result import DualResult
from .sequential import ENTROPY_TOL, _kappa_vector, _result, log_responsibilities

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
    option_lambda: torch.Tensor | None = None,
    zeta: torch.Tensor | None = None,
    option_epsilon: float | None = None,
) -> torch.Tensor:
    """HiREPS dual g(η, ξ, θ) of Eq. 11, differentiable in all inputs (reference implementation).

    With ``option_lambda`` λ (`O`) it is the dual with the bound KL(p(o) ‖ q(o)) ≤ ε_o on the
    marginal over options (see :mod:`~torchreps.duals._option_marginal`): the exponent gets
    −λ_o/η and g gets ζ ε_o + ζ log Σ_o q_o exp(λ_o/ζ) (``zeta`` ζ > 0), or Σ_o q_o λ_o for the
    equality (``option_epsilon`` = 0, ``zeta`` unused).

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
        option_lambda: λ, `O` (``None``: no option-marginal bound).
        zeta: ζ (scalar tensor), for ``option_epsilon`` > 0.
        option_epsilon: ε_o ≥ 0.

    Returns:
        Scalar g.
    """
    n = returns.shape[0]
    log_q = (
        torch.full_like(returns, -math.log(n))
        if sample_weights is None
        else torch.log(sample_weights / sample_weights.sum())
    )
    mask = responsibilities > 0
    log_resp = torch.log(torch.where(mask, responsibilities, torch.ones_like(responsibilities)))
    adv = returns - features @ theta
    bounded = kappa is not None and math.isfinite(float(kappa))
    exponent = (1.0 + xi / eta) * log_resp if bounded else log_resp
    shift = adv[:, None] if option_lambda is None else adv[:, None] - option_lambda
    z = torch.where(mask, log_q[:, None] + exponent + shift / eta, -math.inf)
    phi_hat = torch.exp(log_q) @ features
    value = eta * epsilon + theta @ phi_hat + eta * torch.logsumexp(z.reshape(-1), 0)
    if bounded:
        value = value + xi * float(kappa)
    if option_lambda is not None:
        q_o = torch.exp(log_q) @ responsibilities
        if float(option_epsilon) == 0.0:
            value = value + q_o @ option_lambda
        else:
            log_q_o = torch.log(q_o)
            value = (
                value
                + zeta * float(option_epsilon)
                + zeta * torch.logsumexp(log_q_o + option_lambda / zeta, 0)
            )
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
    if not isinstance(responsibilities, torch.Tensor) or responsibilities.ndim != 2:
        shape = getattr(responsibilities, "shape", type(responsibilities))
        raise ValueError(f"responsibilities must have shape (N, O), got {shape}")
    if not bool(torch.isfinite(responsibilities).all()):
        raise ValueError("responsibilities must be finite")
    log_resp = log_responsibilities(responsibilities)  # checks p̃ ≥ 0 and the rows' sums
    resp = torch.exp(log_resp)
    plogp = torch.where(resp > 0, resp * log_resp, 0.0).sum(-1)
    n = resp.shape[0]
    w = torch.exp(log_sample_weights(weights, n, resp.device, "weights"))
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
    option_epsilon: float | None = None,
    option_targets: torch.Tensor | None = None,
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
        option_epsilon: ε_o ≥ 0 of the bound KL(p(o) ‖ q(o)) ≤ ε_o on the marginal over options
            (q(o) = Σ_i q_i p̃_io); 0 keeps it fixed, p(o) = q(o) (each option is improved
            against its own baseline λ_o); ``None`` (default): no bound, the seed paper's
            problem. With one option the bound is void and the result that of contextual REPS.
        option_targets: for ``option_epsilon = 0``: non-negative weights t_io, `N x O`
            (normalised inside), of the joint over (s_i, o) whose option marginal and per-option
            feature averages p keeps; ``None``: q_i p̃_io. The learner passes q_i p̃_io rescaled
            per option to the marginal Σ_i q_i π(o | s_i) of its gating, the noise-free
            (Rao–Blackwellised) value of the average responsibility: the M-step then does not
            move the option prior by the sampling noise of ω either.

    Returns:
        :class:`DualResult` with ``weights`` p(s_i, ω_i, o) (`N x O`, summing to 1, dtype of
        ``returns``), ``eta``, ``xi`` (≥ 0; 0 when the entropy bound is inactive), ``theta`` (`F`),
        the achieved ``kl`` = KL(p ‖ q p̃), ``entropy`` = −Σ p log p̃, ``option_kl`` =
        KL(p(o) ‖ q(o)) and ``feature_error``, and ``converged`` (|KL − ε| ≤ 1e-3·ε or the bound
        inactive, H ≤ κ (1 + 1e-3), option_kl ≤ ε_o (1 + 1e-3) + 1e-9, features matched);
        otherwise a :class:`~torchreps.ConvergenceWarning` is issued. With one option
        the result is that of :func:`~torchreps.duals.solve_creps`.

    Raises:
        ValueError: on non-finite inputs, ε ≤ 0, κ < 0, bad responsibilities or mismatched shapes
            (the message names the argument).
    """
    out_dtype = returns.dtype if returns.is_floating_point() else torch.float64
    r64 = check_returns(returns)
    n = r64.shape[0]
    epsilon = check_epsilon(epsilon)
    max_iter = check_max_iter(max_iter)
    phi64 = check_features(features, n).to(r64.device)
    if (
        not isinstance(responsibilities, torch.Tensor)
        or responsibilities.ndim != 2
        or responsibilities.shape[0] != n
        or responsibilities.shape[1] < 1
    ):
        shape = getattr(responsibilities, "shape", type(responsibilities))
        raise ValueError(f"responsibilities must have shape ({n}, O) with O >= 1, got {shape}")
    log_resp = log_responsibilities(responsibilities).to(r64.device)
    kap = _kappa_vector(kappa, 1)
    ridge = float(ridge)
    if not math.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be finite and >= 0, got {ridge}")
    log_q = log_sample_weights(sample_weights, n, r64.device)
    if option_epsilon is not None:
        option_epsilon = float(option_epsilon)
        if not option_epsilon >= 0 or math.isnan(option_epsilon):
            raise ValueError(f"option_epsilon must be >= 0 (or None), got {option_epsilon}")
    if option_targets is not None:
        if option_epsilon != 0:
            raise ValueError(
                f"option_targets is used with option_epsilon = 0 only, got {option_epsilon}"
            )
        option_targets = torch.as_tensor(option_targets).to(torch.float64)
        if (
            not torch.isfinite(option_targets).all()
            or (option_targets < 0).any()
            or option_targets.sum() <= 0
        ):
            raise ValueError("option_targets must be finite and non-negative with a positive sum")
        if option_targets.shape != responsibilities.shape:
            raise ValueError(
                f"option_targets must have shape {tuple(responsibilities.shape)}, "
                f"got {tuple(option_targets.shape)}"
            )
        option_targets = option_targets.to(r64.device)

    zeros = r64.new_zeros(n)
    problem, scaling = _standardise(
        r64[None],
        phi64[None],
        phi64[None][:0],
        zeros,
        log_q[None],
        log_resp[None],
        epsilon,
        kap,
        ridge,
    )
    if option_epsilon == 0.0 and log_resp.shape[1] > 1:
        return _solve_per_option(
            problem, scaling, phi64, max_iter, out_dtype, log_q, option_targets
        )
    if option_epsilon is not None and log_resp.shape[1] > 1:
        return _solve_with_option_bound(
            problem, scaling, phi64, option_epsilon, max_iter, out_dtype
        )
    # ξ = 0 first (contextual REPS on the option-marginal); ξ joins the unknowns only if the
    # entropy bound is then violated, and the joint (η, ξ, θ) Newton starts from that solution.
    eta, xi, theta, iterations, done = _solve(problem, max_iter)
    res = _result(
        problem,
        scaling,
        eta,
        xi,
        theta,
        phi64[None],
        phi64[None][:0],
        log_q[None],
        iterations,
        done,
        out_dtype,
        label="HiREPS",
    )
    return DualResult(
        weights=res.weights[0],
        eta=float(res.eta[0]),
        theta=res.theta[0],
        kl=float(res.kl[0]),
        feature_error=float(res.feature_error[0]),
        iterations=res.iterations,
        converged=res.converged,
        dual_value=res.dual_value,
        xi=float(res.xi[0]),
        entropy=float(res.entropy[0]),
        option_kl=_option_kl(res.weights[0], problem.log_w[0]),
    )


def _option_kl(weights: torch.Tensor, log_w: torch.Tensor) -> float:
    """KL(p(o) ‖ q(o)) with p(o) = Σ_i p_io and q(o) = Σ_i q_i p̃_io (log_w = log q_i p̃_io)."""
    p_o = weights.to(torch.float64).sum(0)
    log_q_o = torch.logsumexp(log_w, 0)
    return float(torch.where(p_o > 0, p_o * (torch.log(p_o) - log_q_o), 0.0).sum())


def _solve_per_option(problem, scaling, phi64, max_iter, out_dtype, log_q, option_targets):
    """ε_o = 0: the marginal over options (on context-feature averages) fixed and one KL bound
    per option (:class:`~torchreps.duals._option_marginal._PerOptionProblem`); ``eta`` and
    ``theta`` of the result are the p(o)-weighted averages of the per-option η_o and V_o."""
    # An option with no more effective samples 1/Σ_i q(i|o)² than its value function V_o has
    # coefficients plus one cannot be reweighted meaningfully (V_o can explain its returns
    # exactly, or its KL bound cannot be reached): it keeps p(·|o) = q(·|o). Options without
    # responsibility (q(o) = 0) keep p(o) = 0. The others are solved for.
    log_w_all = problem.log_w[0]
    log_q_o = torch.logsumexp(log_w_all, 0)
    ess = 1.0 / torch.exp(torch.logsumexp(2.0 * (log_w_all - log_q_o), 0))
    active = torch.isfinite(log_q_o) & (ess > int(scaling.keep[0].sum()) + 1.5)
    if not bool(active.any()):
        active = torch.isfinite(log_q_o)
    # the joint over (s_i, o) to keep: q_i p̃_io, or q_i t_io; options without samples get none
    q_w = torch.exp(log_w_all)
    target = q_w if option_targets is None else option_targets
    target = torch.where(torch.isfinite(log_q_o), target, 0.0)
    target = target / target.sum()
    t_o = target.sum(0)
    log_w = log_w_all[:, active]
    per = per_option_problem(
        problem.r[0],
        problem.phi[0],
        log_w,
        problem.log_resp[0][:, active],
        problem.ridge[0],
        problem.epsilon,
        float(problem.kappa[0]),
        target[:, active],
    )
    per, x, iterations, done = solve_per_option(per, max_iter)
    eta, xi, lam = per.unpack(x)
    # options left as they are: q(·|o) with the target's mass t(o)
    p = torch.where(torch.isfinite(log_q_o), torch.exp(log_w_all - log_q_o) * t_o, 0.0)
    p[:, active] = torch.exp(per.weights(x))
    epsilon, kappa = problem.epsilon, per.kappa
    # per-option KL(p(·|o) ‖ q(·|o)) = Σ_i p_io log(p_io / q_i p̃_io) / q_o (marginals equal)
    terms = torch.where(p > 0, p * (torch.log(p) - torch.where(p > 0, log_w_all, 0.0)), 0.0)
    q_o = torch.exp(log_q_o)
    kl_o = (terms.sum(0)[active] - t_o[active] * torch.log(t_o[active] / q_o[active])) / t_o[active]
    kl = float(terms.sum())
    entropy = float(-(p * problem.log_resp[0]).sum())
    gap = (target.T @ phi64 - p.T @ phi64)[active]  # per option, `O' x F`
    feature_error = float(torch.linalg.vector_norm(gap.sum(0)))
    keep = scaling.keep[0]
    feat_grad = torch.where(keep, gap / scaling.sd[0], 0.0) / t_o[active, None]
    kl_ok = ((kl_o - epsilon).abs() <= KL_TOL * epsilon) | ((kl_o <= epsilon) & (eta < 1e-5))
    ent_ok = entropy <= kappa * (1 + ENTROPY_TOL) + 1e-12
    converged = bool(kl_ok.all()) and ent_ok and bool((feat_grad.abs() <= 1e-6).all())
    if not converged:
        warnings.warn(
            f"HiREPS dual (fixed option marginal) did not converge: per-option KL = "
            f"{kl_o.tolist()} for epsilon = {epsilon:.6g}, entropy = {entropy:.6g} for kappa = "
            f"{kappa:.6g}, feature error = {feature_error:.3g} after {iterations} iterations "
            f"(done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    s = scaling.scale
    theta = torch.where(keep, s * (per.q_o @ lam / per.q_o.sum()) / scaling.sd[0], 0.0)
    return DualResult(
        weights=p.to(out_dtype),
        eta=float(per.q_o @ eta / per.q_o.sum()) * s,
        theta=theta,
        kl=kl,
        feature_error=feature_error,
        iterations=iterations,
        converged=converged,
        dual_value=s * float(per.dual(x)) + float(scaling.shifts[0]),
        xi=float(xi) * s,
        entropy=entropy,
        option_kl=_option_kl(p, log_w_all),
    )


def _solve_with_option_bound(problem, scaling, phi64, option_epsilon, max_iter, out_dtype):
    """The dual with the option-marginal bound (:mod:`~torchreps.duals._option_marginal`) on
    the standardised problem; the result in original units."""
    log_w = problem.log_w[0]
    log_q_o = torch.logsumexp(log_w, 0)
    marginal = _MarginalProblem(
        problem.r[0],
        problem.phi[0],
        log_w,
        problem.log_resp[0],
        log_q_o,
        problem.ridge[0],
        problem.epsilon,
        float(problem.kappa[0]),
        option_epsilon,
        int(log_q_o.argmax()),
    )
    marginal, x, iterations, done = solve_option_marginal(marginal, max_iter)
    eta, xi, _, theta, _ = marginal.unpack(x)
    log_p = marginal.weights(x)
    p = torch.exp(log_p)
    epsilon, kappa = problem.epsilon, marginal.kappa
    kl = float(torch.where(p > 0, p * (log_p - torch.where(p > 0, log_w, 0.0)), 0.0).sum())
    entropy = float(-(p * marginal.log_resp).sum())
    option_kl = _option_kl(p, log_w)
    gap = torch.exp(torch.logsumexp(log_w, 1)) @ phi64 - p.sum(1) @ phi64
    feature_error = float(torch.linalg.vector_norm(gap))
    keep = scaling.keep[0]
    feat_grad = torch.where(keep, gap / scaling.sd[0] + 2.0 * marginal.ridge * theta, 0.0)
    s = scaling.scale
    kl_ok = abs(kl - epsilon) <= KL_TOL * epsilon or (kl <= epsilon and float(eta) < 1e-5)
    ent_ok = entropy <= kappa * (1 + ENTROPY_TOL) + 1e-12
    opt_ok = option_kl <= option_epsilon * (1 + KL_TOL) + 1e-9
    converged = kl_ok and ent_ok and opt_ok and bool((feat_grad.abs() <= 1e-6).all())
    if not converged:
        warnings.warn(
            f"HiREPS dual (option-marginal bound) did not converge: KL = {kl:.6g} for epsilon = "
            f"{epsilon:.6g}, entropy = {entropy:.6g} for kappa = {kappa:.6g}, option KL = "
            f"{option_kl:.3g} for option_epsilon = {option_epsilon:.3g}, feature error = "
            f"{feature_error:.3g} after {iterations} iterations (done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    return DualResult(
        weights=p.to(out_dtype),
        eta=float(eta) * s,
        theta=torch.where(keep, s * theta / scaling.sd[0], 0.0),
        kl=kl,
        feature_error=feature_error,
        iterations=iterations,
        converged=converged,
        dual_value=s * float(marginal.dual(x)) + float(scaling.shifts[0]),
        xi=float(xi) * s,
        entropy=entropy,
        option_kl=option_kl,
    )
