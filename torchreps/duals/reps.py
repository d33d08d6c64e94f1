"""Duals of episodic and contextual REPS (SPEC §1; Eq. 2–5 of the seed paper).

Contextual REPS maximises Σ p(s, ω) R_sω subject to KL(p || q) ≤ ε and to the context marginal
of p matching the observed one on feature averages, Σ p φ(s) = φ̂. Its Lagrangian dual is

    g(η, θ) = η ε + θᵀφ̂ + η log Σ_i q_i exp((R_i − θᵀφ(s_i)) / η),     η > 0,

whose gradient is exactly the constraint violation: ∂g/∂η = ε − KL(p || q) and
∂g/∂θ = φ̂ − Σ_i p_i φ(s_i), with p_i ∝ q_i exp((R_i − θᵀφ(s_i)) / η). Episodic REPS is the
special case without features.

The solver works on an exactly equivalent, well-scaled problem: returns are shifted and divided by
their spread s (g scales with s, η and θ with s, and g is invariant to shifts of R), and features
are centred and scaled column-wise (a constant added to V = θᵀφ leaves g unchanged). It then runs
damped Newton (:func:`~torchreps.duals._newton.minimize_newton`) to a KL gap of 1e-7·ε.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch

from ..warnings import ConvergenceWarning
from ._checks import check_epsilon, check_features, check_returns, log_sample_weights
from ._newton import minimize_newton
from .result import DualResult

__all__ = ["creps_dual", "reps_dual", "solve_creps", "solve_reps"]

KL_TOL = 1e-3  # |KL − ε| ≤ KL_TOL·ε for a solve to count as converged (SPEC §1)
_NEWTON_KL_TOL = 1e-7  # what Newton iterates to, far inside KL_TOL
_FEATURE_TOL = 1e-6  # feature mismatch (in standardised feature units) for convergence
_NEWTON_FEATURE_TOL = 1e-10
_ETA_FLOOR = 1e-9  # η/s below this with KL < ε: the bound is inactive at the greedy limit


def creps_dual(
    eta: torch.Tensor,
    theta: torch.Tensor,
    returns: torch.Tensor,
    features: torch.Tensor,
    epsilon: float,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
) -> torch.Tensor:
    """Contextual REPS dual g(η, θ) (Eq. 5 of the seed paper), differentiable in all inputs.

    Args:
        eta: temperature η > 0 (scalar tensor).
        theta: value-function parameters θ, `F`.
        returns: R_i, `N`.
        features: φ(s_i), `N x F`.
        epsilon: KL bound ε.
        sample_weights: q_i, `N` (normalised inside; uniform when ``None``).
        ridge: ρ of the optional penalty ρ‖θ‖².

    Returns:
        Scalar g(η, θ) in the dtype of the inputs.
    """
    if sample_weights is None:
        log_q = torch.full_like(returns, -math.log(returns.shape[0]))
    else:
        log_q = torch.log(sample_weights / sample_weights.sum())
    phi_hat = torch.exp(log_q) @ features
    adv = (returns - features @ theta) / eta + log_q
    return eta * epsilon + theta @ phi_hat + eta * torch.logsumexp(adv, 0) + ridge * theta @ theta


def reps_dual(
    eta: torch.Tensor,
    returns: torch.Tensor,
    epsilon: float,
    sample_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Episodic REPS dual g(η) = η ε + η log Σ_i q_i exp(R_i / η)."""
    features = returns.new_zeros(returns.shape[0], 0)
    return creps_dual(eta, returns.new_zeros(0), returns, features, epsilon, sample_weights)


@dataclass(frozen=True)
class _Problem:
    """An exactly equivalent, well-scaled contextual REPS problem, without copying the features.

    Returns are shifted and divided by their spread s; θ is expressed in units of the column
    spreads (θ_j = s θ'_j / sd_j) and V is centred by the constant φ̂ᵀθ (which leaves g unchanged).
    Constant feature columns are left out of the unknowns: their multiplier is arbitrary.
    """

    r: torch.Tensor  # standardised returns, `N`
    phi: torch.Tensor  # original features (float64), `N x F`
    log_q: torch.Tensor  # log sample weights, `N`
    phi_ref: torch.Tensor  # centring point φ̂ of the full problem, `F`
    phi_hat: torch.Tensor  # Σ q φ of this (sub)problem, `F`
    keep: torch.Tensor  # non-constant columns, `F`
    sd: torch.Tensor  # column spreads of the kept columns, `F'`
    ridge: torch.Tensor  # ridge in standardised units, `F'`
    epsilon: float
    embedding: torch.Tensor  # θ' → θ_e, `F x F'` (rows of constant columns are zero)

    def embed(self, theta: torch.Tensor) -> torch.Tensor:
        """θ' (`F'`, standardised) → θ_e (`F`) with θ_e · s = θ in original units."""
        return self.embedding @ theta

    def advantage(self, theta: torch.Tensor) -> torch.Tensor:
        """a_i = r_i − V'(s_i), V' centred at φ̂, `N`."""
        theta_e = self.embed(theta)
        return self.r - (self.phi @ theta_e - self.phi_ref @ theta_e)

    def dual(self, x: torch.Tensor) -> torch.Tensor:
        eta, theta = x[0], x[1:]
        theta_e = self.embed(theta)
        adv = self.advantage(theta) / eta + self.log_q
        return (
            eta * self.epsilon
            + theta_e @ (self.phi_hat - self.phi_ref)
            + eta * torch.logsumexp(adv, 0)
            + (self.ridge * theta**2).sum()
        )

    def derivatives(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Value and autograd gradient of g at ``x`` and its Hessian, in one pass."""
        x = x.detach().requires_grad_(True)
        with torch.enable_grad():
            eta, theta = x[0], x[1:]
            theta_e = self.embed(theta)
            a = self.advantage(theta)
            z = a / eta + self.log_q
            lse = torch.logsumexp(z, 0)
            value = (
                eta * self.epsilon
                + theta_e @ (self.phi_hat - self.phi_ref)
                + eta * lse
                + (self.ridge * theta**2).sum()
            )
            (grad,) = torch.autograd.grad(value, x)
        with torch.no_grad():
            p = torch.exp(z - lse)
            hess = self.hessian(x.detach(), a.detach(), p)
        return value.detach(), grad, hess

    def hessian(
        self, x: torch.Tensor, a: torch.Tensor | None = None, p: torch.Tensor | None = None
    ) -> torch.Tensor:
        """η·Cov_p(∂z/∂x), z_i = a_i/η + log q_i, ∂z_i/∂x = [−a_i/η², −φ'_i/η].

        This is the Hessian of the perspective η·LSE(z) of log-sum-exp (a weighted Gram matrix,
        one BLAS-3 pass over the samples); ``tests/duals`` checks it against torch.func.hessian.
        The advantages ``a`` and weights ``p`` at ``x`` may be passed in when already computed.
        """
        eta, theta = x[0], x[1:]
        if a is None or p is None:
            a = self.advantage(theta)
            p = torch.softmax(a / eta + self.log_q, 0)
        pa = p * a
        var_a = pa @ a - pa.sum() ** 2
        if self.sd.numel() == 0:  # episodic REPS, or only constant features: η is the unknown
            return (var_a / eta**3).reshape(1, 1)
        phi = self.phi
        gram = (phi.T * p) @ phi  # Σ p φ φᵀ, `F x F`
        m = p @ phi
        cross = pa @ phi - m * pa.sum()  # Cov_p(a, φ)
        cov_phi = (gram - torch.outer(m, m))[self.keep][:, self.keep] / torch.outer(
            self.sd, self.sd
        )
        cross = cross[self.keep] / self.sd
        top = torch.cat([(var_a / eta**3)[None], cross / eta**2])
        hess = torch.cat([top[None], torch.cat([(cross / eta**2)[:, None], cov_phi / eta], 1)])
        return hess + torch.diag(torch.cat([self.ridge.new_zeros(1), 2.0 * self.ridge]))

    def subsample(self, index: slice) -> _Problem:
        log_q = self.log_q[index]
        log_q = log_q - torch.logsumexp(log_q, 0)
        phi = self.phi[index]
        return _Problem(
            self.r[index], phi, log_q, self.phi_ref, torch.exp(log_q) @ phi,
            self.keep, self.sd, self.ridge, self.epsilon, self.embedding,
        )  # fmt: skip


def _standardise(
    returns: torch.Tensor, features: torch.Tensor, log_q: torch.Tensor, epsilon: float,
    ridge: float, stats_index: slice | None,
) -> tuple[_Problem, float]:  # fmt: skip
    """Build the standardised problem; returns it and the return scale s.

    The spreads used for scaling only condition the problem, so for large N they are estimated on
    ``stats_index``; the centring point φ̂ and the constant-column test use all samples.
    """
    q = torch.exp(log_q)
    phi_hat = q @ features
    col_range = features.amax(0) - features.amin(0)
    keep = col_range > 1e-12 * features.abs().amax(0)  # constant columns leave g unchanged
    sub = slice(None) if stats_index is None else stats_index
    q_sub = q[sub] / q[sub].sum()
    phi_sub = features[sub]
    sd = torch.sqrt(q_sub @ (phi_sub - q_sub @ phi_sub) ** 2)[keep].clamp_min(1e-300)
    r = returns - returns.max()
    r_mean = q @ r
    scale = float(torch.sqrt(q @ (r - r_mean) ** 2))
    if scale == 0.0 or not math.isfinite(scale):
        scale = 1.0
    r = (r - r_mean) / scale
    # ρ‖θ‖² in original units is ρ s Σ_j (θ'_j / sd_j)² in the standardised problem.
    ridge_std = ridge * scale / sd**2
    embedding = features.new_zeros(features.shape[1], int(keep.sum()))
    embedding[keep] = torch.diag(1.0 / sd)
    problem = _Problem(
        r, features, log_q, phi_hat, phi_hat, keep, sd, ridge_std, epsilon, embedding
    )
    return problem, scale


def _least_squares_start(problem: _Problem) -> tuple[torch.Tensor, float]:
    """θ from weighted least squares of r on φ' (the small-ε limit of the dual) and the spread of
    the residual (KL ≈ Var(R − V) / 2η² for small ε)."""
    q = torch.exp(problem.log_q)
    n_free = int(problem.keep.sum())
    if n_free > 0:
        phi = (problem.phi[:, problem.keep] - problem.phi_hat[problem.keep]) / problem.sd
        wphi = phi * q[:, None]
        gram = wphi.T @ phi + torch.diag(problem.ridge)
        # least squares on the (possibly rank-deficient, e.g. collinear) Gram matrix
        theta0 = torch.linalg.pinv(gram, hermitian=True) @ (wphi.T @ problem.r)
    else:
        theta0 = problem.r.new_zeros(0)
    residual = problem.advantage(theta0)
    spread = float(torch.sqrt(q @ (residual - q @ residual) ** 2))
    return theta0, spread


def _newton(problem: _Problem, x0: torch.Tensor, max_iter: int):
    epsilon = problem.epsilon

    def is_done(x: torch.Tensor, grad: torch.Tensor) -> bool:
        kl_gap = float(grad[0])  # ∂g/∂η = ε − KL
        if grad.shape[0] > 1 and float(grad[1:].abs().max()) > _NEWTON_FEATURE_TOL:
            return False
        return abs(kl_gap) <= _NEWTON_KL_TOL * epsilon or (
            float(x[0]) < _ETA_FLOOR and kl_gap > 0
        )

    positive = torch.zeros_like(x0, dtype=torch.bool)
    positive[0] = True
    return minimize_newton(
        problem.dual, x0, positive, is_done, max_iter=max_iter, derivatives=problem.derivatives,
        flat_tol=1e-13,  # below this predicted decrease g's rounding hides it: take full steps
    )  # fmt: skip


_SUBSAMPLE = 20_000  # warm-start size for large N


def solve_creps(
    returns: torch.Tensor,
    features: torch.Tensor,
    epsilon: float,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
    max_iter: int = 100,
) -> DualResult:
    """Solve the contextual REPS dual (Eq. 5) for η and θ and return the new sample weights.

    For N > 80,000 the Newton iteration on all samples starts from the exact solution of the same
    dual on an evenly strided subset of about 20,000 samples, which leaves one or two full-size
    Newton steps (quadratic convergence from a point a few per cent off). The answer is the full
    problem's.

    Args:
        returns: R_i, `N` (any float dtype; float64 inside).
        features: context features φ(s_i), `N x F` (see :mod:`torchreps.features`).
        epsilon: KL bound ε > 0.
        sample_weights: q_i ≥ 0, `N`; uniform when ``None``.
        ridge: ρ ≥ 0 of an optional penalty ρ‖θ‖² for ill-conditioned features.
        max_iter: Newton iteration limit.

    Returns:
        :class:`DualResult` with ``weights`` p_i (`N`, in the dtype of ``returns``), ``eta``,
        ``theta`` (`F`, float64, original units), the achieved ``kl`` and ``feature_error``, and
        ``converged``. A solve that misses |KL − ε| ≤ 1e-3·ε warns with
        :class:`~torchreps.ConvergenceWarning`. With the bound inactive (all returns equal, or
        explained exactly by V(s)) the weights equal q, KL = 0, η = 0 and ``converged`` is true.

    Raises:
        ValueError: on NaN/inf returns or features, ε ≤ 0, mismatched shapes or N = 0.
    """
    out_dtype = returns.dtype if returns.is_floating_point() else torch.float64
    r64 = check_returns(returns)
    epsilon = check_epsilon(epsilon)
    phi64 = check_features(features, r64.shape[0]).to(r64.device)
    ridge = float(ridge)
    if not math.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be finite and >= 0, got {ridge}")
    n = r64.shape[0]
    log_q = log_sample_weights(sample_weights, n, r64.device)
    index = None
    if n > 4 * _SUBSAMPLE:
        # every (n // 20,000)-th sample: deterministic, free (a view), and it covers the whole
        # buffer evenly when samples are ordered by iteration
        index = slice(None, None, n // _SUBSAMPLE)
    problem, scale = _standardise(r64, phi64, log_q, epsilon, ridge, index)

    start = problem if index is None else problem.subsample(index)
    theta0, spread = _least_squares_start(start)
    iterations = 0
    if index is None and spread <= 1e-12 and ridge == 0.0:
        # Returns equal, or explained exactly by V(s): every distribution with the right context
        # marginal has the same expected return, so p = q (KL = 0) and the bound is inactive.
        x = torch.cat([r64.new_zeros(1), theta0])
        done = True
    else:
        x = torch.cat([r64.new_tensor([max(spread / math.sqrt(2.0 * epsilon), 1e-6)]), theta0])
        if index is not None:
            warm = _newton(start, x, max_iter)
            x, iterations = warm.x, warm.iterations
            x[0] = x[0].clamp_min(1e-6)
        outcome = _newton(problem, x, max_iter)
        x, done = outcome.x, outcome.done
        iterations += outcome.iterations
    return _result(problem, scale, x, r64, phi64, ridge, iterations, done, out_dtype)


def _result(problem, scale, x, r64, phi64, ridge, iterations, done, out_dtype) -> DualResult:
    epsilon = problem.epsilon
    eta_std, theta_std = float(x[0]), x[1:]
    q = torch.exp(problem.log_q)
    if eta_std == 0.0:
        p, kl = q.clone(), 0.0
    else:
        log_p = torch.log_softmax(problem.advantage(theta_std) / eta_std + problem.log_q, 0)
        p = torch.exp(log_p)
        # Σ p (log p − log q) with 0·log 0 = 0 where p underflows
        kl = float(torch.where(p > 0, p * (log_p - problem.log_q), 0.0).sum())
    theta = scale * problem.embed(theta_std)
    feat_err = float(torch.linalg.vector_norm(problem.phi_hat - p @ phi64))
    # optimality of θ in standardised units: (φ̂ − Σ p φ + 2ρθ)_j / sd_j (= feature error if ρ = 0)
    theta_residual = problem.phi_hat - p @ phi64 + 2.0 * ridge * theta
    feat_err_std = (
        float((theta_residual[problem.keep] / problem.sd).abs().max())
        if bool(problem.keep.any())
        else 0.0
    )
    inactive = kl <= epsilon * (1 + KL_TOL) and eta_std < _ETA_FLOOR * 10
    converged = (abs(kl - epsilon) <= KL_TOL * epsilon or inactive) and (
        feat_err_std <= _FEATURE_TOL
    )
    if not converged:
        warnings.warn(
            f"REPS dual did not converge: KL = {kl:.6g} for epsilon = {epsilon:.6g}, feature "
            f"error = {feat_err:.3g} after {iterations} iterations (done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    eta = eta_std * scale
    v = phi64 @ theta
    if eta > 0:
        lse = float(torch.logsumexp((r64 - v) / eta + problem.log_q, 0))
        dual_value = eta * epsilon + float(theta @ problem.phi_hat) + eta * lse
    else:  # η → 0 limit of the dual: max over the support of q
        dual_value = float(theta @ problem.phi_hat) + float((r64 - v)[q > 0].max())
    dual_value += ridge * float(theta @ theta)
    return DualResult(
        weights=p.to(out_dtype),
        eta=eta,
        theta=theta,
        kl=kl,
        feature_error=feat_err,
        iterations=iterations,
        converged=converged,
        dual_value=dual_value,
    )


def solve_reps(
    returns: torch.Tensor,
    epsilon: float,
    sample_weights: torch.Tensor | None = None,
    max_iter: int = 100,
) -> DualResult:
    """Solve the episodic REPS dual g(η) = η ε + η log Σ_i q_i exp(R_i / η).

    Same contract as :func:`solve_creps` without features; ``theta`` is empty.
    """
    r = returns if isinstance(returns, torch.Tensor) else torch.as_tensor(returns)
    features = torch.zeros(r.shape[0] if r.ndim == 1 else 0, 0, dtype=torch.float64)
    if r.ndim != 1:
        check_returns(r)  # raises the shape error
    return solve_creps(r, features.to(r.device), epsilon, sample_weights, max_iter=max_iter)
