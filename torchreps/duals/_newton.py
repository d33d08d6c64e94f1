"""Damped Newton minimisation of small convex duals with closed-form or autograd derivatives.

The REPS family of duals has few unknowns (1 + F, or K(2 + F) for the sequential dual) but
many samples, so one exact Hessian now and then is cheap next to the many gradient evaluations a
quasi-Newton method would need. The caller supplies value, gradient and (lazily) the Hessian of
each iterate; the bookkeeping of a step (convergence test, step length, line search) is done on
Python floats, so that an iteration on a small problem costs a handful of tensor operations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

__all__ = ["NewtonOutcome", "minimize_newton"]

# Eigenvalues of the Hessian below this fraction of the largest are raised to it: above the
# rounding noise of a float64 Hessian (eigenvalues of ~1e-15 relative, of either sign), so that
# genuinely small curvature (ill-conditioned but independent features, condition numbers up to
# ~1e12, e.g. RBFs of close centres) still gets its full Newton step and only numerically flat
# directions (collinear features) are regularised.
_EIGEN_FLOOR = 1e-13
_PATIENCE = 3  # slow steps tolerated once `good_enough` holds


@dataclass(frozen=True)
class NewtonOutcome:
    x: torch.Tensor
    value: torch.Tensor | float
    grad: torch.Tensor
    iterations: int
    done: bool
    hessian: torch.Tensor | None = None  # the last Hessian used (for a warm start)


def _newton_direction(hess: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """Solve H d = −g for a symmetric positive semi-definite H (Cholesky reads its lower half).

    Eigenvalues below 1e-13 of the largest are raised to that floor (a Levenberg-type
    regularisation that only acts on directions in which the dual is flat, e.g. collinear
    features), so the direction is always defined and a descent direction. A well-conditioned H
    (Cholesky pivots within 1e-10 of each other, so no eigenvalue is near the floor) is solved
    by its Cholesky factor, several times cheaper than the eigendecomposition.
    """
    if hess.shape[0] == 1:  # one unknown: the same floor without a decomposition
        h = float(hess[0, 0])
        return grad / -max(h, abs(h) * _EIGEN_FLOOR, 1e-150)
    factor, info = torch.linalg.cholesky_ex(hess)
    if int(info) == 0:
        lo, hi = torch.aminmax(factor.diagonal())
        if float(lo) ** 2 > 1e-10 * float(hi) ** 2:
            return torch.cholesky_solve(grad[:, None], factor)[:, 0].neg_()
    evals, evecs = torch.linalg.eigh(0.5 * (hess + hess.T))
    floor = (evals.abs().max() * _EIGEN_FLOOR).clamp_min(1e-150)  # keeps d finite
    evals = evals.clamp_min(floor)
    return -(evecs @ ((evecs.T @ grad) / evals))


def minimize_newton(
    fn: Callable[[torch.Tensor], torch.Tensor],
    derivatives: Callable[[torch.Tensor], tuple],
    x0: torch.Tensor,
    positive: list[int],
    is_done: Callable[[list[float], list[float]], bool],
    max_iter: int = 100,
    boundary_fraction: float = 0.9,
    armijo: float = 1e-4,
    flat_tol: float = 0.0,
    reuse_ratio: float | None = None,
    hessian0: torch.Tensor | None = None,
    good_enough: Callable[[list[float], list[float]], bool] | None = None,
) -> NewtonOutcome:
    """Minimise a convex ``fn`` with damped Newton steps and a backtracking line search.

    Args:
        fn: scalar objective of a float64 vector `P` (for the backtracking line search).
        derivatives: ``derivatives(x) -> (value, grad, hessian)`` at ``x``: value (a float or a
            scalar tensor), gradient `P` and Hessian `P x P`, or a callable that computes the
            Hessian on demand (see ``reuse_ratio``). The first trial point of every line search
            is evaluated with it, so an accepted full step costs one call.
        x0: starting point `P` (strictly inside the positive orthant for ``positive`` entries).
        positive: indices of the entries that must stay > 0; a step may shrink such an entry by
            at most ``boundary_fraction`` of its current value (fraction-to-boundary rule).
        is_done: ``is_done(x, grad)`` on Python lists decides convergence from the current point
            and gradient (for the REPS duals the gradient *is* the constraint violation).
        max_iter: iteration limit.
        boundary_fraction: fraction-to-boundary factor in (0, 1).
        armijo: sufficient-decrease constant of the line search.
        flat_tol: when the predicted decrease −gᵀd of a step is at most ``flat_tol·(1 + |f|)``,
            i.e. below the resolution of f in float64 (e.g. 1e-13), the Armijo test would only
            compare rounding noise; the (boundary-limited) Newton step is then taken as it is,
            which keeps the quadratic convergence of the gradient near the optimum. The default
            0 never applies (the line search is always used).
        reuse_ratio: lazy Hessians (the chord or Shamanskii variant of Newton's method): after a
            full step that shrank max |grad| by at least this factor the previous Hessian is
            kept for the next step (near the optimum it changes by the step size only, so the
            contraction stays fast) instead of calling the lazy one, and a fresh one is computed
            as soon as a step contracts less. ``None`` computes it at every iterate.
        hessian0: a Hessian for the first step instead of the one at ``x0`` (e.g. that of a
            subsampled problem solved for the warm start): a chord step, after which the rule of
            ``reuse_ratio`` decides.
        good_enough: ``good_enough(x, grad)``, a looser test than ``is_done``: while it holds,
            three consecutive steps with fresh Hessians that each shrink max |grad| by less than
            half end the minimisation as done. Newton only converges that slowly where rounding
            blurs the curvature (numerically collinear features, whose dual falls ever more
            slowly along a nearly flat direction), and further steps would buy little.

    Returns:
        The last iterate, its value and gradient, the iteration count, whether ``is_done``
        accepted it, and the last Hessian used.
    """
    x = x0.detach().clone()
    value, grad, hess = derivatives(x)
    value, g = float(value), grad.tolist()
    if hessian0 is not None:
        hess = hessian0
    last = None  # the last Hessian used
    slow = 0  # consecutive slow steps (with fresh Hessians) while `good_enough` holds

    def outcome(it: int, done: bool | None = None) -> NewtonOutcome:
        done = is_done(x.tolist(), g) if done is None else done
        return NewtonOutcome(x, value, grad, it, done, last)

    for it in range(max_iter):
        x_list = x.tolist()
        if is_done(x_list, g):
            return outcome(it, True)
        fresh = callable(hess)  # a Hessian at x, not one kept from an earlier iterate
        if fresh:
            hess = hess()
        last = hess
        d = _newton_direction(hess, grad)
        step = d.tolist()
        slope = math.fsum(gi * di for gi, di in zip(g, step, strict=True))
        if not slope < 0:  # the floored Hessian can only produce this at machine precision
            return outcome(it)
        alpha = 1.0
        for i in positive:
            if step[i] < 0:
                alpha = min(alpha, boundary_fraction * x_list[i] / -step[i])
        candidate = torch.add(x, d, alpha=alpha)
        cand_value, cand_grad, cand_hess = derivatives(candidate)
        cand_value, cand_g = float(cand_value), cand_grad.tolist()
        finite = math.isfinite(cand_value) and all(map(math.isfinite, cand_g))
        if finite and (
            -slope <= flat_tol * (1.0 + abs(value)) or cand_value <= value + armijo * alpha * slope
        ):
            contraction = max(map(abs, cand_g)) / max(max(map(abs, g)), 1e-300)
            x, value, grad, g = candidate, cand_value, cand_grad, cand_g
            if good_enough is not None and fresh:
                slow = slow + 1 if contraction > 0.5 and good_enough(x.tolist(), g) else 0
                if slow >= _PATIENCE:
                    return outcome(it + 1, True)
            keep = reuse_ratio is not None and callable(cand_hess) and contraction <= reuse_ratio
            hess = hess if keep else cand_hess  # keep: the chord step, the last H still holds
            continue
        accepted = False
        for _ in range(60):
            alpha *= 0.5
            candidate = torch.add(x, d, alpha=alpha)
            with torch.no_grad():
                cand_value = float(fn(candidate))
            if math.isfinite(cand_value) and cand_value <= value + armijo * alpha * slope:
                accepted = True
                break
        if not accepted:
            # No decrease representable in float64: we are at the optimum to machine precision.
            return outcome(it)
        x = candidate
        value, grad, hess = derivatives(x)
        value, g = float(value), grad.tolist()
    return outcome(max_iter)
