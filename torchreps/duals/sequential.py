"""Time-indexed (sequential) HiREPS dual (Eq. 12–15 of the seed paper).

An episode has K decision steps. Step k has samples (s_k, ω_k, r_k, s'_k) with sample weights
q_k, responsibilities p̃_k(o | s, ω) (`N x O`) and a value function V_k(s) = θ_kᵀφ_k(s). The
state-transition constraints of Eq. 14, matched on feature averages with the single observed
successor s'_k, turn the step reward into the advantage

    A_k(i) = r_k(i) + V_{k+1}(s'_{k,i}) − V_k(s_{k,i}),     V_{K+1}(s) := r_F(s)      (Eq. 15)

and give the joint dual over all steps

    g = θ_1ᵀφ̂_1 + Σ_k [η_k ε + ξ_k κ_k + η_k log Σ_i q_ki Σ_o p̃_kio^{1+ξ_k/η_k} exp(A_k(i)/η_k)]

with η_k > 0, ξ_k ≥ 0 and p_k(s, ω, o) ∝ q_k p̃_k^{1+ξ_k/η_k} exp(A_k / η_k) (Eq. 15). The gradient
is the constraint violation: ∂g/∂η_k = ε − KL_k, ∂g/∂ξ_k = κ_k − H_k with the expected
responsibility entropy H_k = −Σ p_k log p̃_k (Eq. 10), ∂g/∂θ_1 = φ̂_1 − Σ p_1 φ_1(s_1) and, for
k ≥ 2, ∂g/∂θ_k = Σ p_{k−1} φ_k(s'_{k−1}) − Σ p_k φ_k(s_k). Episodic HiREPS (Eq. 11) is the case
K = 1 with V_2 = 0.

g is convex (a sum of perspectives of log-sum-exp of affine maps). It is solved jointly for all
steps with damped Newton (:func:`~torchreps.duals._newton.minimize_newton`) on an exactly
equivalent standardised problem (one common reward scale, per-step shifts, centred and scaled
features), with a closed-form Hessian. ξ ≥ 0 is an active set: a step's ξ_k is an unknown only
while its entropy bound is violated at ξ_k = 0, and leaves the set again if it returns to 0.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence

import torch

from ..warnings import ConvergenceWarning
from ._checks import check_epsilon, check_max_iter
from ._sequential_core import (
    _ETA_MIN,
    _solve,
    _standardise,
)
from ._sequential_option_marginal import held_problem, option_kl, solve_held
from .reps import KL_TOL
from .result import DualResult

__all__ = ["sequential_hireps_dual", "solve_sequential_hireps"]

ENTROPY_TOL = 1e-3  # H_k ≤ κ_k (1 + ENTROPY_TOL) (and = κ_k within it while ξ_k > 0)
_FEATURE_TOL = 1e-6  # feature mismatch in standardised units, for `converged`


# -- input handling ------------------------------------------------------------------------------
def _as_f64(x, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
    x = x.to(torch.float64)
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN/inf values; it must be finite")
    return x


def log_responsibilities(resp: torch.Tensor, name: str = "responsibilities") -> torch.Tensor:
    """log p̃ in float64 with −inf where p̃ = 0, after checking p̃ ≥ 0 and Σ_o p̃ = 1 per row."""
    resp = _as_f64(resp, name)
    if (resp < 0).any():
        raise ValueError(f"{name} must be non-negative")
    rows = resp.sum(-1)
    if not torch.allclose(rows, torch.ones_like(rows), rtol=0.0, atol=1e-6):
        worst = float((rows - 1).abs().max())
        raise ValueError(f"{name} must sum to 1 over options (last axis); off by up to {worst:.3g}")
    return torch.log(resp / rows[..., None])


def _kappa_vector(kappa, k: int) -> torch.Tensor:
    """κ as a `K` float64 vector; ``None`` → inf (no entropy bound)."""
    if kappa is None:
        return torch.full((k,), math.inf, dtype=torch.float64)
    kap = torch.as_tensor(kappa, dtype=torch.float64).reshape(-1)
    if kap.numel() == 1:
        kap = kap.expand(k).clone()
    if kap.shape != (k,):
        raise ValueError(f"kappa must be a scalar or have shape ({k},), got {tuple(kap.shape)}")
    if torch.isnan(kap).any() or (kap < 0).any():
        raise ValueError(f"kappa must be >= 0 (inf or None: no entropy bound), got {kap.tolist()}")
    return kap


# -- the dual in original units (reference implementation, differentiable) ----------------------
def sequential_hireps_dual(
    eta: torch.Tensor,
    xi: torch.Tensor,
    theta: torch.Tensor,
    rewards: torch.Tensor,
    features: torch.Tensor,
    final_rewards: torch.Tensor,
    responsibilities: torch.Tensor | None,
    epsilon: float,
    kappa: float | Sequence[float] | torch.Tensor | None,
    next_features: torch.Tensor | None = None,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
) -> torch.Tensor:
    """Joint time-indexed HiREPS dual g(η, ξ, θ) (Eq. 12–15), differentiable in all inputs.

    Args:
        eta: η_k > 0, `K`.
        xi: ξ_k ≥ 0, `K` (entries with κ_k = inf contribute no ξ_k κ_k term).
        theta: θ_k, `K x F`.
        rewards: r_k(i), `K x N`.
        features: φ_k(s_{k,i}), `K x N x F`.
        final_rewards: r_F(s_{K+1,i}), `N`.
        responsibilities: p̃_{k,io}, `K x N x O` (``None``: one option).
        epsilon: KL bound ε.
        kappa: entropy bounds κ_k (scalar, `K`, or ``None`` for none).
        next_features: φ_{k+1}(s'_{k,i}), `(K-1) x N x F`; ``None`` uses ``features[1:]`` (the
            step-(k+1) samples are the successors of the step-k samples of the same episodes).
        sample_weights: q_{k,i}, `N` or `K x N` (uniform if ``None``).
        ridge: ρ of ρ Σ_k ‖θ_k‖².

    Returns:
        Scalar g.
    """
    k_steps, n = rewards.shape
    if next_features is None:
        next_features = features[1:]
    if responsibilities is None:
        log_resp = rewards.new_zeros(k_steps, n, 1)
    else:
        log_resp = torch.log(responsibilities)
    mask = torch.isfinite(log_resp)
    l_safe = torch.where(mask, log_resp, torch.zeros_like(log_resp))
    if sample_weights is None:
        log_q = torch.full_like(rewards, -math.log(n))
    else:
        q = sample_weights.expand(k_steps, n)
        log_q = torch.log(q / q.sum(-1, keepdim=True))
    kap = _kappa_vector(kappa, k_steps).to(rewards)
    value = features @ theta[..., None]  # V_k(s_k), `K x N x 1`
    next_value = torch.cat([next_features @ theta[1:, :, None], final_rewards[None, :, None]])
    adv = rewards - value[..., 0] + next_value[..., 0]  # A_k (Eq. 15), `K x N`
    u = xi[:, None, None] * l_safe + adv[..., None]
    z = torch.where(mask, log_q[..., None] + l_safe + u / eta[:, None, None], -math.inf)
    lse = torch.logsumexp(z.reshape(k_steps, -1), 1)
    phi_hat_1 = torch.exp(log_q[0]) @ features[0]
    bounded = torch.isfinite(kap)
    xi_kappa = (xi[bounded] * kap[bounded]).sum()
    return (
        theta[0] @ phi_hat_1
        + (eta * epsilon).sum()
        + xi_kappa
        + (eta * lse).sum()
        + ridge * (theta**2).sum()
    )


def solve_sequential_hireps(
    rewards: torch.Tensor,
    features: torch.Tensor,
    final_rewards: torch.Tensor,
    responsibilities: torch.Tensor | None,
    epsilon: float,
    kappa: float | Sequence[float] | torch.Tensor | None = None,
    next_features: torch.Tensor | None = None,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
    max_iter: int = 100,
    option_epsilon: float | None = None,
    option_targets: torch.Tensor | None = None,
) -> DualResult:
    """Solve the joint time-indexed HiREPS dual (Eq. 12–15) for all K steps at once.

    Args:
        rewards: step rewards r_k(i), `K x N` (sample i of step k; any float dtype).
        features: φ_k(s_{k,i}), `K x N x F` (e.g. RBF features at the step's sample points).
        final_rewards: r_F(s_{K+1,i}) of the successors of the step-K samples, `N`.
        responsibilities: p̃_k(o | s_{k,i}, ω_{k,i}), `K x N x O` (rows sum to 1; zeros allowed,
            e.g. padding for steps with fewer options); ``None`` means one option per step.
        epsilon: KL bound ε > 0, the same for every step.
        kappa: bounds κ_k on the expected responsibility entropy (Eq. 10): a scalar, `K`, or
            ``None``/inf for none.
        next_features: φ_{k+1}(s'_{k,i}), the step-(k+1) features of the successor of sample i of
            step k, `(K-1) x N x F`. ``None`` uses ``features[1:]``, i.e. sample i of step k+1 is
            the successor of sample i of step k (rows are episodes).
        sample_weights: q_{k,i} ≥ 0, `N` (shared) or `K x N`; uniform if ``None``.
        ridge: ρ ≥ 0 of an optional penalty ρ Σ_k ‖θ_k‖².
        max_iter: Newton iteration limit (per active-set round).
        option_epsilon: ``None`` (default): the seed paper's problem, whose marginals over
            options p_k(o) follow the weights. 0: every step's marginal over options held at
            ``option_targets``, with one KL bound KL(p_k(·|o) ‖ q_k(·|o)) ≤ ε and one value
            function per option and step (see
            :mod:`~torchreps.duals._sequential_option_marginal`). Bounds ε_o > 0 are not
            implemented.
        option_targets: for ``option_epsilon=0``: the marginals c_k(o) to hold, `K x O`
            (non-negative, normalised per step over the options with samples); default
            q_k(o) = Σ_i q_ki p̃_kio.

    Returns:
        :class:`DualResult` with ``weights`` p_k(s, ω, o) (`K x N x O`, each step summing to 1,
        dtype of ``rewards``), and per step (`K` tensors) ``eta``, ``xi``, ``kl``, ``entropy``
        (−Σ p_k log p̃_k), ``feature_error`` (‖Σ p_{k−1} φ_k(s'_{k−1}) − Σ p_k φ_k(s_k)‖, and
        ‖φ̂_1 − Σ p_1 φ_1‖ for k = 1); ``theta`` (`K x F`, original units; V_k up to a constant);
        ``converged`` is true when every step has |KL_k − ε| ≤ 1e-3·ε (or KL_k < ε with η_k → 0),
        H_k ≤ κ_k (1 + 1e-3) and its feature constraint met; otherwise a
        :class:`~torchreps.ConvergenceWarning` is issued.

    Raises:
        ValueError: on non-finite inputs, ε ≤ 0, κ < 0, ρ < 0 or inconsistent shapes (the
            message names the argument).
    """
    out_dtype = (
        rewards.dtype
        if isinstance(rewards, torch.Tensor) and rewards.is_floating_point()
        else torch.float64
    )
    r64 = _as_f64(rewards, "rewards")
    if r64.ndim != 2 or r64.numel() == 0:
        raise ValueError(f"rewards must have shape (K, N) with K, N >= 1, got {tuple(r64.shape)}")
    k_steps, n = r64.shape
    phi = _as_f64(features, "features")
    if phi.ndim != 3 or phi.shape[:2] != (k_steps, n):
        raise ValueError(f"features must have shape ({k_steps}, {n}, F), got {tuple(phi.shape)}")
    final = _as_f64(final_rewards, "final_rewards").reshape(-1)
    if final.shape != (n,):
        raise ValueError(f"final_rewards must have shape ({n},), got {tuple(final.shape)}")
    if next_features is None:
        phi_next = phi[1:]
    else:
        phi_next = _as_f64(next_features, "next_features")
        if phi_next.shape != (k_steps - 1, n, phi.shape[2]):
            raise ValueError(
                f"next_features must have shape ({k_steps - 1}, {n}, {phi.shape[2]}), got "
                f"{tuple(phi_next.shape)}"
            )
    epsilon = check_epsilon(epsilon)
    max_iter = check_max_iter(max_iter)
    kap = _kappa_vector(kappa, k_steps)
    ridge = float(ridge)
    if not math.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be finite and >= 0, got {ridge}")
    if responsibilities is None:
        log_resp = r64.new_zeros(k_steps, n, 1)
    else:
        log_resp = log_responsibilities(responsibilities)
        if log_resp.ndim != 3 or log_resp.shape[:2] != (k_steps, n):
            raise ValueError(
                f"responsibilities must have shape ({k_steps}, {n}, O), got {tuple(log_resp.shape)}"
            )
    log_q = _log_sample_weights(sample_weights, k_steps, n)

    problem, scaling = _standardise(r64, phi, phi_next, final, log_q, log_resp, epsilon, kap, ridge)
    if option_epsilon is not None:
        option_epsilon = float(option_epsilon)
        if option_epsilon != 0.0:
            raise ValueError(
                f"option_epsilon must be 0 (the marginals held) or None, got {option_epsilon}"
            )
        if log_resp.shape[2] > 1:
            targets = _option_targets(option_targets, problem.log_w)
            return _held_result(
                held_problem(problem, targets),
                problem.log_w,
                scaling,
                phi,
                phi_next,
                log_q,
                max_iter,
                out_dtype,
            )
    eta, xi, theta, iterations, done = _solve(problem, max_iter)
    return _result(
        problem, scaling, eta, xi, theta, phi, phi_next, log_q, iterations, done, out_dtype
    )


def _option_targets(option_targets, log_w: torch.Tensor) -> torch.Tensor:
    """c_k(o), `K x O`: q_k(o) by default, else the given targets (checked)."""
    if option_targets is None:
        return torch.exp(torch.logsumexp(log_w, 1))
    c = _as_f64(option_targets, "option_targets")
    shape = (log_w.shape[0], log_w.shape[2])
    if c.shape != shape:
        raise ValueError(f"option_targets must have shape {shape}, got {tuple(c.shape)}")
    if (c < 0).any() or (c.sum(1) <= 0).any():
        raise ValueError("option_targets must be non-negative with a positive sum per step")
    return c


def _held_result(held, log_w, scaling, phi, phi_next, log_q, max_iter, out_dtype) -> DualResult:
    """Solve the held-marginal problem; weights, constraints and multipliers in original units.
    ``eta`` is the c-weighted mean of the per-option η_ko, ``theta`` that of the per-option
    value functions (V̄_k, the value the previous step sees)."""
    held, x, iterations, done = solve_held(held, max_iter)
    eta, xi, lam = held.unpack(x)
    log_p = held.log_weights(x)
    p = torch.exp(log_p)
    epsilon = held.epsilon
    log_q_o = torch.logsumexp(log_w, 1)  # `K x O`
    # the step's KL(p_k ‖ q_k p̃_k) = Σ_o c_ko KL_ko + KL(c_k ‖ q_k(o))
    kl = torch.where(p > 0, p * (log_p - torch.where(p > 0, log_w, 0.0)), 0.0).sum((1, 2))
    kl_o = option_kl(held, log_p)
    entropy = -(p * held.log_resp).sum((1, 2))
    reached = torch.cat(
        [(torch.exp(log_q[0]) @ phi[0])[None], torch.einsum("kn,knf->kf", p.sum(2)[:-1], phi_next)]
    )
    q_cond = torch.exp(held.log_q_cond) * (held.c > 0)[:, None, :]
    m = torch.cat(  # what each step reaches from p_kio = c_ko q_k(i|o)
        [reached[:1], torch.einsum("kno,ko,knf->kf", q_cond[:-1], held.c[:-1], phi_next)]
    )
    offset = torch.einsum("kno,knf->kof", q_cond, phi) - m[:, None, :]
    target = held.c[..., None] * (reached[:, None, :] + offset)
    gap = target - torch.einsum("kno,knf->kof", p, phi)
    feature_error = torch.linalg.vector_norm(gap.sum(1), dim=1)
    c = held.c.clamp_min(1e-300)[..., None]
    # λ-gradient of the standardised dual per option: the feature mismatch plus 2ρλ, over c_ko
    feat_grad = gap / scaling.sd[:, None, :] + 2.0 * held.ridge[:, None, :] * lam
    feat_grad = torch.where(scaling.keep[:, None, :], feat_grad / c, 0.0)
    feat_ok = bool((feat_grad[held.solved].abs() <= _FEATURE_TOL).all())
    kl_ok = ((kl_o - epsilon).abs() <= KL_TOL * epsilon) | (
        (kl_o <= epsilon * (1 + KL_TOL)) & (eta <= _ETA_MIN * (1 + 1e-9))
    )
    kap = held.kappa
    ent_ok = entropy <= kap * (1 + ENTROPY_TOL) + 1e-12
    converged = bool(kl_ok[held.solved].all() and ent_ok.all()) and feat_ok
    if not converged:
        warnings.warn(
            f"sequential HiREPS dual (option marginals held) did not converge: per-option KL = "
            f"{kl_o.tolist()} for epsilon = {epsilon:.6g}, entropy = {entropy.tolist()} for "
            f"kappa = {kap.tolist()}, feature error = {feature_error.tolist()} after "
            f"{iterations} iterations (done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    s = scaling.scale
    w = held.c * held.solved
    w = w / w.sum(1, keepdim=True).clamp_min(1e-300)
    mix = torch.einsum("ko,kof->kf", w, lam)
    p_o = p.sum(1)
    opt_kl = torch.where(p_o > 0, p_o * (torch.log(p_o.clamp_min(1e-300)) - log_q_o), 0.0).sum(1)
    return DualResult(
        weights=p.to(out_dtype),
        eta=(w * eta).sum(1) * s,
        theta=torch.where(scaling.keep, s * mix / scaling.sd, 0.0),
        kl=kl,
        feature_error=feature_error,
        iterations=iterations,
        converged=converged,
        dual_value=s * float(held.dual(x)) + float(scaling.shifts.sum()),
        xi=xi * s,
        entropy=entropy,
        option_kl=opt_kl,
    )


def _log_sample_weights(sample_weights, k_steps: int, n: int) -> torch.Tensor:
    if sample_weights is None:
        return torch.full((k_steps, n), -math.log(n), dtype=torch.float64)
    q = _as_f64(sample_weights, "sample_weights")
    if q.shape == (n,):
        q = q.expand(k_steps, n)
    if q.shape != (k_steps, n):
        raise ValueError(
            f"sample_weights must have shape ({n},) or ({k_steps}, {n}), got {tuple(q.shape)}"
        )
    if (q < 0).any() or (q.sum(1) <= 0).any():
        raise ValueError("sample_weights must be non-negative with a positive sum per step")
    return torch.log(q / q.sum(1, keepdim=True))


def _result(
    problem,
    scaling,
    eta,
    xi,
    theta,
    phi,
    phi_next,
    log_q,
    iterations,
    done,
    out_dtype,
    label: str = "sequential HiREPS",
) -> DualResult:
    """Weights, achieved constraints and multipliers in original units."""
    epsilon, k_steps = problem.epsilon, problem.steps
    full = dataclasses.replace(problem, free=torch.arange(k_steps))
    x = full.pack(eta, xi, theta)
    log_p = full.weights(x)
    p = torch.exp(log_p)
    log_ref = problem.log_w  # log(q p̃)
    support = p > 0
    kl = torch.where(support, p * (log_p - torch.where(support, log_ref, 0.0)), 0.0).sum((1, 2))
    entropy = -(p * problem.log_resp).sum((1, 2))
    p_state = p.sum(-1)  # `K x N`
    reached = torch.cat(
        [(torch.exp(log_q[0]) @ phi[0])[None], torch.einsum("kn,knf->kf", p_state[:-1], phi_next)]
    )
    gap = reached - torch.einsum("kn,knf->kf", p_state, phi)
    feature_error = torch.linalg.vector_norm(gap, dim=1)
    # θ-gradient of the standardised dual: the feature mismatch, plus 2ρθ with a ridge
    feat_grad = torch.where(scaling.keep, gap / scaling.sd + 2.0 * problem.ridge * theta, 0.0)
    feat_ok = (feat_grad.abs() <= _FEATURE_TOL).all(1)
    kl_ok = ((kl - epsilon).abs() <= KL_TOL * epsilon) | (
        (kl <= epsilon * (1 + KL_TOL)) & (eta <= _ETA_MIN * (1 + 1e-9))
    )
    kap = problem.kappa
    ent_ok = entropy <= kap * (1 + ENTROPY_TOL) + 1e-12
    ent_ok &= (xi == 0) | ((entropy - kap).abs() <= ENTROPY_TOL * kap + 1e-12)
    converged = bool((kl_ok & ent_ok & feat_ok).all())
    if not converged:
        warnings.warn(
            f"{label} dual did not converge: KL = {kl.tolist()} for epsilon = "
            f"{epsilon:.6g}, entropy = {entropy.tolist()} for kappa = {kap.tolist()}, feature "
            f"error = {feature_error.tolist()} after {iterations} iterations (done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    s = scaling.scale
    theta_orig = torch.where(scaling.keep, s * theta / scaling.sd, 0.0)
    bounded = dataclasses.replace(problem, free=torch.nonzero(torch.isfinite(kap))[:, 0])
    value = s * float(bounded.dual(bounded.pack(eta, xi, theta))) + float(scaling.shifts.sum())
    return DualResult(
        weights=p.to(out_dtype),
        eta=eta * s,
        theta=theta_orig,
        kl=kl,
        feature_error=feature_error,
        iterations=iterations,
        converged=converged,
        dual_value=value,
        xi=xi * s,
        entropy=entropy,
    )
