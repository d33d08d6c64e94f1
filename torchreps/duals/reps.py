"""Duals of episodic and contextual REPS (Eq. 2–5 of the seed paper).

Contextual REPS maximises Σ p(s, ω) R_sω subject to KL(p || q) ≤ ε and to the context marginal
of p matching the observed one on feature averages, Σ p φ(s) = φ̂. Its Lagrangian dual is

    g(η, θ) = η ε + θᵀφ̂ + η log Σ_i q_i exp((R_i − θᵀφ(s_i)) / η),     η > 0,

whose gradient is exactly the constraint violation: ∂g/∂η = ε − KL(p || q) and
∂g/∂θ = φ̂ − Σ_i p_i φ(s_i), with p_i ∝ q_i exp((R_i − θᵀφ(s_i)) / η). Episodic REPS is the
special case without features.

The solver works on an exactly equivalent, well-scaled problem (:class:`_Problem`): returns are
shifted by their mean and divided by their spread s (g shifts with R, and η, θ and g − E_q[R]
scale with s), feature columns are centred at φ̂ and divided by their spreads, constant columns
are dropped. It then runs damped Newton (:func:`~torchreps.duals._newton.minimize_newton`) to a KL
gap of 1e-7·ε, with value and gradient of each iterate from two passes over one standardised
data matrix and, where the last one is not kept, the Hessian from a third
(``derivatives="autograd"`` takes the gradient from torch.autograd instead, the reference the
closed forms are tested against).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import torch

from ..warnings import ConvergenceWarning
from ._blocked import column_range_of, column_sums, weighted_gram
from ._checks import (
    check_epsilon,
    check_features,
    check_max_iter,
    check_returns,
    log_sample_weights,
)
from ._newton import minimize_newton
from .result import DualResult

__all__ = ["creps_dual", "reps_dual", "solve_creps", "solve_reps"]

KL_TOL = 1e-3  # |KL − ε| ≤ KL_TOL·ε for a solve to count as converged
_NEWTON_KL_TOL = 1e-7  # what Newton iterates to, far inside KL_TOL
_FEATURE_TOL = 1e-6  # feature mismatch (in standardised feature units) for convergence
_NEWTON_FEATURE_TOL = 1e-10
# where rounding blurs the curvature (numerically collinear features) Newton may stop once these
# hold, 10 times inside the tolerances of `converged`, and its steps no longer halve the gradient
_GOOD_KL_TOL = 1e-4
_GOOD_FEATURE_TOL = 1e-7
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
    """An exactly equivalent, well-scaled contextual REPS problem on one data matrix.

    With r = (R − c)/s (c = E_q[R], s the spread of R) and the kept (non-constant) feature columns
    centred at φ̂ and scaled by their spreads, Φ' = (φ − φ̂)/sd, the dual of the original problem
    is g(η, θ) = s·g'(η', θ') + c with η = s η', θ_j = s θ'_j / sd_j and

        g'(η', θ') = η' ε + η' log Σ_i q_i exp((r_i − Φ'_i θ') / η') + Σ_j ρ'_j θ'_j²

    (centring V at φ̂ absorbs the θᵀφ̂ term exactly; constant columns drop out, their multiplier is
    arbitrary). ``data`` holds [r, Φ'] as one `N x (1 + F')` matrix, so that every iteration is
    one product for the advantages a = [r, Φ'] c (c = [1, −θ']) and one for the moments.
    """

    data: torch.Tensor  # [r, Φ'], `N x (1 + F')`
    log_q: torch.Tensor  # log q_i, `N`
    uniform: bool  # q uniform: log q_i = −log N is added to log-sum-exp, not to every sample
    epsilon: float
    ridge: torch.Tensor  # ρ' in standardised units, `F'`
    autograd: bool = False  # gradient by torch.autograd of :meth:`dual` (the reference path)

    @property
    def n_free(self) -> int:
        return self.data.shape[1] - 1

    @cached_property
    def _log_q0(self) -> float:
        return float(self.log_q[0])  # the constant log q_i of a uniform problem

    @cached_property
    def _ridged(self) -> bool:
        return bool((self.ridge != 0).any())

    def _coefficients(self, theta: torch.Tensor) -> torch.Tensor:
        return torch.cat([theta.new_ones(1), -theta])

    def advantage(self, theta: torch.Tensor) -> torch.Tensor:
        """a_i = r_i − Φ'_i θ', `N` (r itself, a view, without features)."""
        if self.n_free == 0:
            return self.data[:, 0]
        return self.data @ self._coefficients(theta)

    def dual(self, x: torch.Tensor) -> torch.Tensor:
        """g'(x) with x = (η', θ'); differentiable (the reference for :meth:`derivatives`)."""
        eta, theta = x[0], x[1:]
        z = self.advantage(theta) / eta + self.log_q
        return eta * self.epsilon + eta * torch.logsumexp(z, 0) + (self.ridge * theta**2).sum()

    def derivatives(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Value, gradient and Hessian of g' at ``x`` from two products with ``data``.

        With p = softmax(a/η + log q) and m = E_p[[r, Φ']]:
        ∂g'/∂η = ε + LSE − E_p[a]/η (= ε − KL(p‖q)), ∂g'/∂θ' = −E_p[Φ'] + 2ρ'θ' (the feature
        mismatch), and the Hessian is that of the perspective η·LSE(z): η·Jᵀ Cov_p([r, Φ']) J +
        diag(0, 2ρ') with J = [c/η², [0; I]/η] (c = [1, −θ']), i.e. Sᵀ Cov_p S / η with S the
        identity whose first column is c/η. ``tests/duals`` checks all three against autograd
        of :meth:`dual`.
        """
        value, grad, hessian = self.lazy_derivatives(x)
        hessian = hessian if isinstance(hessian, torch.Tensor) else hessian()
        return torch.as_tensor(value, dtype=x.dtype, device=x.device), grad, hessian

    def lazy_derivatives(self, x: torch.Tensor):
        """:meth:`derivatives` with the value as a float and the Hessian as a callable that
        computes it on demand (the weighted Gram matrix is the costliest part of an iteration,
        and a chord step skips it). Scalars are Python floats: on a small problem each tensor
        operation costs microseconds whatever its size."""
        if self.autograd:
            return self._autograd_derivatives(x)
        if self.n_free == 0:
            return self._episodic_derivatives(x)
        eta = float(x[0])
        c = torch.addcmul(self._unit, self._signs, x)  # [1, −θ']
        z = torch.mv(self.data, c * (1.0 / eta))  # a/η
        if not self.uniform:
            z += self.log_q
        z_max = float(z.max())
        e = z.sub_(z_max).exp_()  # unnormalised weights, in place
        total = float(e.sum())
        lse = z_max + math.log(total) + (self._log_q0 if self.uniform else 0.0)
        m = torch.mv(self.data.T, e).div_(total)  # E_p[[r, Φ']]
        value = eta * (self.epsilon + lse)
        grad = m.neg()
        grad[0] = self.epsilon + lse - float(m @ c) / eta
        if self._ridged:
            theta = x[1:]
            value += float((self.ridge * theta**2).sum())
            grad[1:] += 2.0 * self.ridge * theta
        return value, grad, lambda: self._hessian(eta, c, e, total, m)

    def _hessian(self, eta: float, c, e, total: float, m) -> torch.Tensor:
        """Sᵀ Cov_p([r, Φ']) S / η + diag(0, 2ρ') from the unnormalised weights ``e``."""
        cov = torch.addr(weighted_gram(self.data, e), m, m, beta=1.0 / total, alpha=-1.0)
        s = self._eye.clone()
        s[:, 0] = c / eta
        hess = torch.linalg.multi_dot([s.T, cov, s]).div_(eta)
        if self._ridged:
            hess.diagonal()[1:] += 2.0 * self.ridge
        return hess

    @cached_property
    def _unit(self) -> torch.Tensor:
        unit = self.data.new_zeros(self.n_free + 1)
        unit[0] = 1.0
        return unit

    @cached_property
    def _signs(self) -> torch.Tensor:
        return -1.0 + self._unit  # [0, −1, ..., −1]

    @cached_property
    def _eye(self) -> torch.Tensor:
        return torch.eye(self.n_free + 1, dtype=self.data.dtype, device=self.data.device)

    def _episodic_derivatives(self, x: torch.Tensor):
        """One unknown: ∂g'/∂η = ε + LSE − E_p[r]/η and ∂²g'/∂η² = Var_p(r)/η³.

        The moments are taken of r − max r, which p concentrates near zero as η → 0 (no
        cancellation in the variance where it matters)."""
        eta = float(x[0])
        if self.uniform:  # max_i r_i/η is known: shift and scale in one pass
            z_max = self.r_max / eta
            e = torch.mul(self._r_shifted[1], 1.0 / eta).exp_()
        else:
            z = torch.mul(self._r_shifted[1], 1.0 / eta).add_(self.log_q)
            shift = float(z.max())
            z_max = self.r_max / eta + shift
            e = z.sub_(shift).exp_()
        total, first, second = torch.mv(self._r_shifted, e).tolist()
        lse = z_max + math.log(total) + (self._log_q0 if self.uniform else 0.0)
        mean = first / total  # E_p[r − max r]
        variance = max(second / total - mean**2, 0.0)
        value = eta * (self.epsilon + lse)
        grad = x.new_tensor([self.epsilon + lse - (self.r_max + mean) / eta])
        return value, grad, x.new_tensor([[variance / eta**3]])

    @cached_property
    def r_max(self) -> float:
        return float(self.data[:, 0].max())

    @cached_property
    def _r_shifted(self) -> torch.Tensor:
        """[1, r − max r, (r − max r)²] as a `3 x N` matrix (the moments of one product)."""
        moments = self.data.new_empty(3, self.data.shape[0])
        moments[0] = 1.0
        torch.sub(self.data[:, 0], self.r_max, out=moments[1])
        torch.mul(moments[1], moments[1], out=moments[2])
        return moments

    def _autograd_derivatives(self, x: torch.Tensor):
        """Value and gradient by reverse-mode autograd of :meth:`dual`; the closed-form Hessian."""
        z = x.detach().requires_grad_(True)
        with torch.enable_grad():
            value = self.dual(z)
            (grad,) = torch.autograd.grad(value, z)
        hess = replace(self, autograd=False).derivatives(x)[2]
        return float(value.detach()), grad, hess

    def hessian(self, x: torch.Tensor) -> torch.Tensor:
        """The exact Hessian of g' at ``x`` (see :meth:`derivatives`)."""
        return replace(self, autograd=False).derivatives(x)[2]

    def subsample(self, index: slice) -> _Problem:
        """The dual of the rows ``index`` alone (q renormalised and Φ' re-centred there; the
        scaling of the full problem is kept, so its solution is a warm start for it)."""
        log_q = self.log_q[index]
        log_q = log_q - torch.logsumexp(log_q, 0)
        data = self.data[index].contiguous()
        data -= torch.exp(log_q) @ data  # centred on the subset: its own context constraint
        return _Problem(data, log_q, self.uniform, self.epsilon, self.ridge, autograd=self.autograd)


@dataclass(frozen=True)
class _Units:
    """How the standardised problem maps back: R = s r + c, kept columns and their spreads."""

    scale: float
    shift: float
    keep: torch.Tensor  # `F` bool
    sd: torch.Tensor  # `F'`

    def theta(self, theta_std: torch.Tensor) -> torch.Tensor:
        theta = theta_std.new_zeros(self.keep.shape[0])
        theta[self.keep] = self.scale * theta_std / self.sd
        return theta


def _standardise(
    returns: torch.Tensor,
    features: torch.Tensor,
    log_q: torch.Tensor,
    epsilon: float,
    ridge: float,
    stats_index: slice | None,
) -> tuple[_Problem, _Units]:
    """Build the standardised problem and its units.

    A column is constant, and dropped, when its range is at most 1e-12 of its largest magnitude.
    The spreads used for scaling only condition the problem, so for large N they, and the test
    for constant columns, are computed on the rows ``stats_index``; a column that is constant
    there is tested again on all samples. The centring point φ̂ uses all samples. Per-column
    decisions are made on Python floats (F is small; N is not).
    """
    uniform = bool((log_q == log_q[0]).all())
    # An exact power-of-two prescale (no rounding) brings the returns into (−1, 1), so that no
    # later difference, square or sum of them can overflow or underflow, whatever their
    # magnitude (1e-300 … 1e308); the scale and offset below are then divided by it.
    returns, exponent = _prescaled(returns)
    r_max = float(returns.max())
    r = returns - r_max  # equal returns become exactly 0, whatever their offset
    sub = features if stats_index is None else features[stats_index]
    lo, hi = column_range_of(sub)
    lo, hi = lo.tolist(), hi.tolist()
    keep = [_varies(a, b) for a, b in zip(lo, hi, strict=True)]
    if stats_index is not None and not all(keep):
        doubt = [j for j, kept in enumerate(keep) if not kept]  # usually the constant feature
        lo_all, hi_all = column_range_of(features[:, doubt])
        for j, a, b in zip(doubt, lo_all.tolist(), hi_all.tolist(), strict=True):
            lo[j], hi[j], keep[j] = a, b, _varies(a, b)
    kept = [j for j, k in enumerate(keep) if k]
    # Moments of all columns (the constant ones are simply not used): slices, no gathers.
    q = None if uniform else torch.exp(log_q)
    if uniform:
        phi_hat = column_sums(features) / features.shape[0]
        r_mean = r.mean()
    else:
        phi_hat = q @ features
        r_mean = q @ r
    q_sub = q if uniform or stats_index is None else q[stats_index] / q[stats_index].sum()
    # deviations in units of a power of two near each column's magnitude (exact), so that their
    # squares neither underflow (features ~1e-200) nor overflow (~1e200)
    exponents = [math.frexp(max(abs(a), abs(b)))[1] for a, b in zip(lo, hi, strict=True)]
    unit = sub.new_tensor([math.ldexp(1.0, e) for e in exponents])
    deviation = (sub - (sub.mean(0) if uniform else q_sub @ sub)).div_(unit)
    var = (deviation.pow_(2).mean(0) if uniform else q_sub @ deviation.pow_(2)).tolist()
    spreads = [math.ldexp(math.sqrt(v), e) for v, e in zip(var, exponents, strict=True)]
    r_deviation = r - r_mean
    r_var = float(r_deviation.pow(2).mean() if uniform else q @ r_deviation.pow(2))
    # a column constant on the subset only gets its range as its spread
    sd_all = [1.0] * len(keep)
    for j in kept:
        spread, width = spreads[j], hi[j] - lo[j]
        sd_all[j] = spread if spread > 1e-6 * width else width
    sd_all = returns.new_tensor(sd_all)
    scale = math.sqrt(r_var)
    if scale == 0.0 or not math.isfinite(scale):
        scale = 1.0
    data = returns.new_empty(returns.shape[0], 1 + len(kept))
    torch.div(r_deviation, scale, out=data[:, 0])
    shift, inverse_sd = -phi_hat / sd_all, 1.0 / sd_all
    for begin, end, out in _runs(keep):  # (φ − φ̂)/sd in one pass, without gathering columns
        torch.addcmul(
            shift[begin:end],
            features[:, begin:end],
            inverse_sd[begin:end],
            out=data[:, 1 + out : 1 + out + end - begin],
        )
    sd = sd_all if len(kept) == len(keep) else sd_all[kept]
    offset = math.ldexp(r_max + float(r_mean), exponent)  # R = scale·r + offset
    scale = math.ldexp(scale, exponent)
    # ρ‖θ‖² in original units is ρ s Σ_j (θ'_j / sd_j)² = s·Σ_j ρ'_j θ'_j² with ρ' = ρ s / sd².
    problem = _Problem(data, log_q, uniform, epsilon, ridge * scale / sd / sd)  # sd² may underflow
    keep = torch.tensor(keep, dtype=torch.bool, device=returns.device)
    return problem, _Units(scale, offset, keep, sd)


def _prescaled(returns: torch.Tensor) -> tuple[torch.Tensor, int]:
    """``returns · 2^−e`` with every |·| < 1 (exact: only the exponents change), and e."""
    _, exponent = torch.frexp(returns.abs().max())
    e = int(exponent)
    if e == 0:
        return returns, 0
    half = -e // 2  # two factors, each within float64's range even for subnormal inputs
    return returns * 2.0**half * 2.0 ** (-e - half), e


def _varies(lo: float, hi: float) -> bool:
    """Whether a column's range exceeds 1e-12 of its largest magnitude (else it is constant)."""
    return hi - lo > 1e-12 * max(abs(hi), abs(lo))


def _runs(keep: list[bool]) -> list[tuple[int, int, int]]:
    """The runs of consecutive kept columns as (begin, end, position among the kept columns)."""
    runs, position = [], 0
    begin = None
    for j, kept in enumerate([*keep, False]):
        if kept and begin is None:
            begin = j
        elif not kept and begin is not None:
            runs.append((begin, j, position))
            position += j - begin
            begin = None
    return runs


def _least_squares_start(problem: _Problem) -> tuple[torch.Tensor, float]:
    """θ' from weighted least squares of r on Φ' (the small-ε limit of the dual) and the spread of
    the residual (KL ≈ Var(R − V) / 2η² for small ε)."""
    q = torch.exp(problem.log_q)
    gram = weighted_gram(problem.data, q)  # r and Φ' are centred under q
    if problem.n_free > 0:
        normal = gram[1:, 1:] + torch.diag(problem.ridge)
        factor, info = torch.linalg.cholesky_ex(normal)
        pivots = factor.diagonal() ** 2
        if int(info) == 0 and float(pivots.min()) > 1e-10 * float(pivots.max()):
            theta0 = torch.cholesky_solve(gram[1:, :1], factor)[:, 0]
        else:  # rank-deficient (e.g. collinear features): minimum-norm least squares
            theta0 = torch.linalg.pinv(normal, hermitian=True) @ gram[1:, 0]
    else:
        theta0 = gram.new_zeros(0)
    residual = problem.advantage(theta0)  # explicitly: the Gram form cancels near zero
    spread = float(torch.sqrt(q @ (residual - q @ residual) ** 2))
    return theta0, spread


_REUSE_RATIO = 1e-2  # keep the Hessian after a step that shrank the gradient 100-fold


def _newton(
    problem: _Problem, x0: torch.Tensor, max_iter: int, hessian0=None, eta_floor=_ETA_FLOOR
):
    epsilon = problem.epsilon
    # the greedy limit (η → 0 with KL < ε) is left to `_greedy_limit` from `eta_floor` on; an
    # episodic problem has no linear program: its bound is simply inactive below `_ETA_FLOOR`
    floor = eta_floor if problem.n_free > 0 else _ETA_FLOOR

    def within(grad: list[float], kl_tol: float, feature_tol: float) -> bool:
        """|∂g/∂η| = |ε − KL| ≤ kl_tol·ε and every feature mismatch ≤ feature_tol."""
        features_met = len(grad) == 1 or max(map(abs, grad[1:])) <= feature_tol
        return features_met and abs(grad[0]) <= kl_tol * epsilon

    def is_done(x: list[float], grad: list[float]) -> bool:
        if x[0] < floor and grad[0] > 0:
            return True
        return within(grad, _NEWTON_KL_TOL, _NEWTON_FEATURE_TOL)

    def good_enough(x: list[float], grad: list[float]) -> bool:
        return within(grad, _GOOD_KL_TOL, _GOOD_FEATURE_TOL)

    return minimize_newton(
        problem.dual,
        problem.lazy_derivatives,
        x0,
        [0],
        is_done,
        max_iter=max_iter,
        reuse_ratio=_REUSE_RATIO,
        # a step may at most halve η: near the greedy limit (ε close to the largest feasible KL)
        # bigger cuts land where p is nearly one-hot and the dual is flat, and Newton stalls
        boundary_fraction=0.5,
        flat_tol=1e-13,  # below this predicted decrease g's rounding hides it: take full steps
        hessian0=hessian0,
        good_enough=good_enough,
    )


_SUBSAMPLE = 20_000  # warm-start size for large N
_GREEDY_TRY_ETA = 1e-6  # below this η' (with KL < ε) the greedy limit's linear program is tried


def _near_greedy_limit(problem: _Problem, x, outcome, ridge: float, eta_floor: float) -> bool:
    """η' below ``eta_floor`` with the KL below ε and the features still unmatched."""
    if problem.n_free == 0 or ridge != 0.0 or float(x[0]) >= eta_floor:
        return False
    return float(outcome.grad[1:].abs().max()) > _NEWTON_FEATURE_TOL and float(outcome.grad[0]) > 0


def _kl(problem: _Problem, p: torch.Tensor, log_p: torch.Tensor | None = None) -> float:
    """KL(p ‖ q) = Σ p (log p − log q), with 0·log 0 = 0 where p underflows or q vanishes."""
    log_ratio = (torch.log(p) if log_p is None else log_p) - problem.log_q
    return float(torch.where(p > 0, p * log_ratio, 0.0).sum())


def solve_creps(
    returns: torch.Tensor,
    features: torch.Tensor,
    epsilon: float,
    sample_weights: torch.Tensor | None = None,
    ridge: float = 0.0,
    max_iter: int = 100,
    derivatives: str = "fused",
) -> DualResult:
    """Solve the contextual REPS dual (Eq. 5) for η and θ and return the new sample weights.

    Damped Newton with a line search on the standardised dual; each iteration costs one product
    of the `N x (1 + F)` standardised data with a vector and one vector-matrix product, plus a
    weighted Gram matrix for the Hessian unless the last one is kept (after a step that shrank
    the gradient 100-fold: a chord step). For N > 80,000 it starts from the exact solution of
    the same dual on an evenly strided subset of about 20,000 samples, and the subset's last
    Hessian serves the first step on all samples. The answer is always the full problem's.

    Args:
        returns: R_i, `N` (any float dtype; float64 inside).
        features: context features φ(s_i), `N x F` (see :mod:`torchreps.features`).
        epsilon: KL bound ε > 0.
        sample_weights: q_i ≥ 0, `N`; uniform when ``None``.
        ridge: ρ ≥ 0 of an optional penalty ρ‖θ‖² for ill-conditioned features.
        max_iter: Newton iteration limit.
        derivatives: ``"fused"`` (value, gradient and Hessian in closed form from the same two
            passes over the samples) or ``"autograd"`` (value and gradient by reverse-mode
            autograd of the dual, closed-form Hessian): the reference path, slower by a few
            passes per iteration; both reach the same solution (tested to 1e-10).

    Returns:
        :class:`DualResult` with ``weights`` p_i (`N`, in the dtype of ``returns``), ``eta``,
        ``theta`` (`F`, float64, original units), the achieved ``kl`` and ``feature_error``, and
        ``converged``. A solve that misses |KL − ε| ≤ 1e-3·ε warns with
        :class:`~torchreps.ConvergenceWarning`. With the bound inactive (all returns equal, or
        explained exactly by V(s)) the weights equal q, KL = 0, η = 0 and ``converged`` is true.

    Inputs may be tensors of any float dtype or nested lists; they are detached (the weights are
    not differentiated with respect to the returns). The solution is invariant to the returns'
    scale and offset over float64's whole range (an exact power-of-two prescale first).

    Raises:
        ValueError: on NaN/inf returns or features, ε ≤ 0, mismatched shapes, N = 0 or an
            unknown ``derivatives``.
    """
    if derivatives not in ("fused", "autograd"):
        raise ValueError(f"derivatives must be 'fused' or 'autograd', got {derivatives!r}")
    if not isinstance(returns, torch.Tensor):
        returns = torch.as_tensor(returns, dtype=torch.float64)
    out_dtype = returns.dtype if returns.is_floating_point() else torch.float64
    r64 = check_returns(returns)
    epsilon = check_epsilon(epsilon)
    max_iter = check_max_iter(max_iter)
    phi64 = check_features(features, r64.shape[0]).to(r64.device)
    ridge = float(ridge)
    if not math.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be finite and >= 0, got {ridge}")
    n = r64.shape[0]
    if sample_weights is None and derivatives == "fused" and _no_feature_varies(phi64):
        return _solve_episodic(r64, phi64.shape[1], epsilon, max_iter, out_dtype)
    log_q = log_sample_weights(sample_weights, n, r64.device)
    # every (n // 20,000)-th sample: deterministic, free (a view), and it covers the whole buffer
    # evenly when samples are ordered by iteration
    every = slice(None, None, n // _SUBSAMPLE)
    index = every if n > 4 * _SUBSAMPLE else None  # the warm start's subset
    stats = every if n >= 2 * _SUBSAMPLE else None  # ... and that of the column statistics
    problem, units = _standardise(r64, phi64, log_q, epsilon, ridge, stats)
    problem = replace(problem, autograd=derivatives == "autograd")

    start = problem if index is None else problem.subsample(index)
    theta0, spread = _least_squares_start(start)
    iterations, outcome = 0, None
    if index is None and spread <= 1e-12 and ridge == 0.0:
        # Returns equal, or explained exactly by V(s): every distribution with the right context
        # marginal has the same expected return, so p = q (KL = 0) and the bound is inactive.
        x = torch.cat([r64.new_zeros(1), theta0])
    else:
        x = torch.cat([r64.new_tensor([max(spread / math.sqrt(2.0 * epsilon), 1e-6)]), theta0])
        if index is not None:
            warm = _newton(start, x, max_iter)
            x, iterations = warm.x, warm.iterations
            x[0] = x[0].clamp_min(1e-6)
        # the first step after a warm start is a chord step with the subset's last Hessian
        hessian0 = None if index is None else warm.hessian
        # Newton stops early at a small η whose KL is still below ε (the greedy limit is near;
        # closer to it the dual is numerically hard): the linear program decides
        outcome = _newton(problem, x, max_iter, hessian0=hessian0, eta_floor=_GREEDY_TRY_ETA)
        x, iterations = outcome.x, iterations + outcome.iterations
    solution = None
    if outcome is None:  # the bound is inactive (ρ = 0): p = q, g is its η → 0 limit
        p = torch.exp(problem.log_q)
        theta = units.theta(x[1:])
        dual_value = float((r64 - phi64 @ theta)[p > 0].max()) + float(theta @ (p @ phi64))
        solution = _Solution(p, 0.0, theta, torch.zeros_like(x[1:]), dual_value)
    elif _near_greedy_limit(problem, x, outcome, ridge, _GREEDY_TRY_ETA):
        solution = _greedy_limit(problem, units)  # None if the linear program fails
        if solution is not None and _kl(problem, solution.p) > epsilon * (1 + KL_TOL):
            solution = None  # a vertex beyond the bound: the bound is active at a small η
        if solution is None:  # Newton goes on, to the tight floor
            outcome = _newton(problem, x, max_iter, eta_floor=_ETA_FLOOR)
            x, iterations = outcome.x, iterations + outcome.iterations
            if _near_greedy_limit(problem, x, outcome, ridge, _ETA_FLOOR):
                solution = _greedy_limit(problem, units)
    if solution is None:
        solution = _newton_solution(problem, units, x, outcome)
    return _result(problem, units, solution, outcome, iterations, out_dtype)


def _no_feature_varies(features: torch.Tensor) -> bool:
    """No features, or one constant column (episodic REPS as contextual REPS sees it); wider
    matrices go the general way without a pass spent on this test."""
    if features.shape[1] == 0:
        return True
    if features.shape[1] > 1:
        return False
    lo, hi = torch.aminmax(features[:, 0])
    return not _varies(float(lo), float(hi))


def _solve_episodic(
    r64: torch.Tensor, n_columns: int, epsilon: float, max_iter: int, out_dtype: torch.dtype
) -> DualResult:
    """The episodic dual (uniform q, no feature that varies) by scalar Newton in Python floats.

    With u = (R − max R)/s ≤ 0 (s the spread of R) and η = s η', g(η) = s·h(η') + max R with
    h(η') = η' ε + η' LSE, LSE = log mean_i exp(u_i/η'); h' = ε + LSE − E_p[u]/η' = ε − KL and
    h" = Var_p(u)/η'³ come from the three moments Σ_i e_i [1, u_i, u_i²] of e = exp(u/η'), so
    an iterate costs one exponential and one `3 x N` product, and no other tensor operation.
    The steps are those of :func:`_newton` (at most halving η', Armijo backtracking, full steps
    below the resolution of h), stopped at |ε − KL| ≤ 1e-7·ε or at η' < 1e-9 with KL < ε (the
    bound inactive). For N > 80,000 Newton first solves the dual of an evenly strided subset of
    about 20,000 samples. The answer is that of the general path (``tests/duals`` checks both).
    """
    lo, hi = (float(v) for v in torch.aminmax(r64))
    exponent = math.frexp(max(-lo, hi))[1]
    if -1000 < exponent < 1000:  # one exact multiplication by a power of two brings |R| < 1
        returns = r64 * math.ldexp(1.0, -exponent) if exponent else r64
    else:  # (subnormal or huge returns: two factors, each within float64's range)
        returns, exponent = _prescaled(r64)
    n = returns.shape[0]
    r_max = math.ldexp(hi, -exponent)  # exact
    theta = r64.new_zeros(n_columns)
    scale = math.sqrt(float(torch.var_mean(returns, correction=0)[0]))  # R's spread, in one pass
    if not scale > 0.0 or not math.isfinite(scale):  # all returns equal: the bound is inactive
        weights = r64.new_full((n,), 1.0 / n).to(out_dtype)
        dual = math.ldexp(r_max, exponent)
        return DualResult(weights, 0.0, theta, 0.0, 0.0, 0, True, dual_value=dual)
    moments = returns.new_empty(3, n)  # [1, u, u²] with u = (R − max R)/s ≤ 0
    moments[0] = 1.0
    torch.sub(returns, r_max, out=moments[1]).div_(scale)
    torch.mul(moments[1], moments[1], out=moments[2])
    buffers = [returns.new_empty(n), returns.new_empty(n)]  # e at the iterate, e at a trial

    def at(m: torch.Tensor, shift: float, eta: float):
        """h, h', h", e and Σe at η' from the moments ``m`` of u − ``shift``."""
        out = buffers[1][: m.shape[1]]
        e = torch.mul(m[1], 1.0 / eta, out=out).exp_()
        total, first, second = torch.mv(m, e).tolist()
        lse = shift / eta + math.log(total / m.shape[1])
        mean = first / total  # E_p[u] − shift
        variance = max(second / total - mean * mean, 0.0)
        grad = epsilon + lse - (shift + mean) / eta
        # η'³ as a product: it overflows to inf (h" → 0) where ** would raise (ε ≈ 1e-300)
        return eta * (epsilon + lse), grad, variance / (eta * eta * eta), e, total

    stages = []
    if n > 4 * _SUBSAMPLE:  # the warm start: every (n // 20,000)-th sample
        sub = moments[1, :: n // _SUBSAMPLE]
        top = float(sub.max())
        sub = sub - top
        stages.append((torch.stack([torch.ones_like(sub), sub, sub.square()]), top))
    stages.append((moments, 0.0))
    eta, iterations, done = max(1.0 / math.sqrt(2.0 * epsilon), 1e-6), 0, False
    for m, shift in stages:
        eta = max(eta, 1e-6)
        value, grad, hess, e, total = at(m, shift, eta)
        buffers.reverse()
        done = False
        for _ in range(max_iter):
            if abs(grad) <= _NEWTON_KL_TOL * epsilon or (eta < _ETA_FLOOR and grad > 0):
                done = True
                break
            d = -grad / max(hess, 1e-150)
            slope = grad * d
            if not slope < 0:
                break
            alpha = min(1.0, 0.5 * eta / -d) if d < 0 else 1.0  # a step at most halves η'
            flat = -slope <= 1e-13 * (1.0 + abs(value))  # below the resolution of h
            for _ in range(61):
                trial = at(m, shift, eta + alpha * d)
                finite = math.isfinite(trial[0]) and math.isfinite(trial[1])
                if finite and (flat or trial[0] <= value + 1e-4 * alpha * slope):
                    break
                alpha *= 0.5
            else:  # no decrease representable in float64: the optimum to machine precision
                break
            eta += alpha * d
            value, grad, hess, e, total = trial
            buffers.reverse()  # the trial's e is the iterate's now
            iterations += 1
    kl = epsilon - grad
    inactive = kl <= epsilon * (1 + KL_TOL) and eta < _ETA_FLOOR * 10
    converged = abs(kl - epsilon) <= KL_TOL * epsilon or inactive
    if not converged:
        warnings.warn(
            f"REPS dual did not converge: KL = {kl:.6g} for epsilon = {epsilon:.6g}, feature "
            f"error = 0 after {iterations} iterations (done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    return DualResult(
        weights=e.div_(total).to(out_dtype),
        eta=math.ldexp(eta * scale, exponent),
        theta=theta,
        kl=kl,
        feature_error=0.0,
        iterations=iterations,
        converged=converged,
        dual_value=math.ldexp(scale * value + r_max, exponent),
    )


@dataclass(frozen=True)
class _Solution:
    p: torch.Tensor  # weights, `N`
    eta: float  # η in original units
    theta: torch.Tensor  # θ in original units, `F`
    mean_features: torch.Tensor  # E_p[Φ'] = (E_p[φ] − φ̂)/sd, `F'`
    dual_value: float
    log_p: torch.Tensor | None = None  # log p_i where known (more accurate than log of p)


def _newton_solution(problem: _Problem, units: _Units, x: torch.Tensor, outcome) -> _Solution:
    """The weights at Newton's last iterate ``x`` (η' > 0)."""
    eta_std, theta_std = float(x[0]), x[1:]
    z = problem.advantage(theta_std) * (1.0 / eta_std)
    if not problem.uniform:  # (a constant log q would not change the softmax)
        z += problem.log_q
    log_p = torch.log_softmax(z, 0)
    # Newton's last gradient in θ' is the optimality residual −E_p[Φ'] + 2ρ'θ' of the feature
    # constraints, in units of the column spreads
    mean_features = 2.0 * problem.ridge * theta_std - outcome.grad[1:]
    dual_value = units.scale * float(outcome.value) + units.shift  # g = s·g' + c
    return _Solution(
        torch.exp(log_p),
        eta_std * units.scale,
        units.theta(theta_std),
        mean_features,
        dual_value,
        log_p,
    )


def _greedy_limit(problem: _Problem, units: _Units) -> _Solution | None:
    """The η → 0 limit of the dual, reached when ε exceeds the KL of every return-maximising
    distribution that meets the feature constraints (small N, large ε).

    The dual then becomes the linear program max Σ p_i r_i s.t. Σ p_i Φ'_i = 0, Σ p_i = 1,
    p ≥ 0 on the support of q, whose smoothed version Newton cannot finish (its Hessian blows up
    as η → 0). It is solved exactly by HiGHS; θ' are the multipliers of the feature constraints
    (V' = Φ'θ' then attains max_i r_i − V'_i on the support of p). Returns ``None`` when the
    program fails.
    """
    from scipy.optimize import linprog  # only here: importing scipy.optimize takes a while

    support = torch.isfinite(problem.log_q)
    data = problem.data[support].detach().cpu().numpy()
    n_free = problem.n_free
    rows = np.vstack([data[:, 1:].T, np.ones(data.shape[0])])
    rhs = np.zeros(n_free + 1)
    rhs[-1] = 1.0
    lp = linprog(-data[:, 0], A_eq=rows, b_eq=rhs, bounds=(0.0, None), method="highs")
    if lp.status != 0:
        return None
    p = torch.zeros_like(problem.log_q)
    p[support] = torch.as_tensor(lp.x, dtype=p.dtype).to(p.device).clamp_min(0.0)
    p /= p.sum()
    theta_std = -torch.as_tensor(lp.eqlin.marginals[:n_free], dtype=p.dtype).to(p.device)
    mean_features = p @ problem.data[:, 1:]
    return _Solution(
        p, 0.0, units.theta(theta_std), mean_features, units.scale * -lp.fun + units.shift
    )


def _result(problem, units, solution: _Solution, outcome, iterations, out_dtype) -> DualResult:
    """KL, feature error and convergence of a solution; warns when it has not converged."""
    epsilon = problem.epsilon
    p = solution.p
    if solution.log_p is not None and problem.uniform:  # log q_i = −log N: Σ p log p + log N
        kl = float(p @ solution.log_p) - problem._log_q0
    else:
        kl = _kl(problem, p, solution.log_p)
    feat_err = float(torch.linalg.vector_norm(units.sd * solution.mean_features))
    # optimality of θ in standardised units: E_p[Φ'] − 2ρ'θ' (the feature error if ρ = 0)
    theta_std = solution.theta[units.keep] * units.sd / units.scale
    residual = solution.mean_features - 2.0 * problem.ridge * theta_std
    feat_err_max = float(residual.abs().max()) if problem.n_free else 0.0
    inactive = kl <= epsilon * (1 + KL_TOL) and solution.eta < _ETA_FLOOR * 10 * units.scale
    converged = (abs(kl - epsilon) <= KL_TOL * epsilon or inactive) and (
        feat_err_max <= _FEATURE_TOL
    )
    if not converged:
        done = outcome is not None and outcome.done
        warnings.warn(
            f"REPS dual did not converge: KL = {kl:.6g} for epsilon = {epsilon:.6g}, feature "
            f"error = {feat_err:.3g} after {iterations} iterations (done={done})",
            ConvergenceWarning,
            stacklevel=3,
        )
    return DualResult(
        weights=p.to(out_dtype),
        eta=solution.eta,
        theta=solution.theta,
        kl=kl,
        feature_error=feat_err,
        iterations=iterations,
        converged=converged,
        dual_value=solution.dual_value,
    )


def solve_reps(
    returns: torch.Tensor,
    epsilon: float,
    sample_weights: torch.Tensor | None = None,
    max_iter: int = 100,
    derivatives: str = "fused",
) -> DualResult:
    """Solve the episodic REPS dual g(η) = η ε + η log Σ_i q_i exp(R_i / η).

    Same contract as :func:`solve_creps` without features; ``theta`` is empty.
    """
    r = returns
    if not isinstance(r, torch.Tensor):
        r = torch.as_tensor(r, dtype=torch.float64)
    features = torch.zeros(r.shape[0] if r.ndim == 1 else 0, 0, dtype=torch.float64)
    if r.ndim != 1:
        check_returns(r)  # raises the shape error
    return solve_creps(
        r,
        features.to(r.device),
        epsilon,
        sample_weights,
        max_iter=max_iter,
        derivatives=derivatives,
    )
