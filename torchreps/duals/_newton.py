"""Damped Newton minimisation of small convex duals with exact autograd derivatives.

The REPS family of duals has few unknowns (1 + F, or K(2 + F) for the sequential dual) but
many samples, so one exact Hessian per iteration is cheap next to the many gradient evaluations a
quasi-Newton method would need. Gradient and Hessian come from ``torch.func`` (forward-over-reverse,
vectorised over the 1 + F tangents, so the Hessian costs one batched pass over the samples).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.func import grad_and_value, jacfwd

__all__ = ["NewtonOutcome", "minimize_newton"]


@dataclass(frozen=True)
class NewtonOutcome:
    x: torch.Tensor
    value: torch.Tensor
    grad: torch.Tensor
    iterations: int
    done: bool
    hessian: torch.Tensor | None = None  # the last Hessian computed (for a warm start)


def _value_grad_hessian(
    fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    def grad_with_aux(z: torch.Tensor):
        g, v = grad_and_value(fn)(z)
        return g, (g, v)

    hess, (grad, value) = jacfwd(grad_with_aux, has_aux=True)(x)
    return value, grad, hess


def _newton_direction(hess: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """Solve H d = −g for a symmetric positive semi-definite H.

    Eigenvalues below 1e-12 of the largest are raised to that floor (a Levenberg-type
    regularisation that only acts on directions in which the dual is flat, e.g. collinear
    features), so the direction is always defined and a descent direction. A well-conditioned H
    (Cholesky pivots within 1e-10 of each other, so no eigenvalue is near the floor) is solved
    by its Cholesky factor, several times cheaper than the eigendecomposition.
    """
    if hess.shape[0] == 1:  # one unknown: the same floor without a decomposition
        h = hess[0]
        return -grad / torch.maximum(h, (h.abs() * 1e-12).clamp_min(1e-150))
    hess = 0.5 * (hess + hess.T)
    factor, info = torch.linalg.cholesky_ex(hess)
    if int(info) == 0:
        pivots = factor.diagonal() ** 2
        if float(pivots.min()) > 1e-10 * float(pivots.max()):
            return -torch.cholesky_solve(grad[:, None], factor)[:, 0]
    evals, evecs = torch.linalg.eigh(hess)
    floor = (evals.abs().max() * 1e-12).clamp_min(1e-150)  # keeps d finite
    evals = evals.clamp_min(floor)
    return -(evecs @ ((evecs.T @ grad) / evals))


def minimize_newton(
    fn: Callable[[torch.Tensor], torch.Tensor],
    x0: torch.Tensor,
    positive: torch.Tensor,
    is_done: Callable[[torch.Tensor, torch.Tensor], bool],
    max_iter: int = 100,
    boundary_fraction: float = 0.9,
    armijo: float = 1e-4,
    hessian: Callable[[torch.Tensor], torch.Tensor] | None = None,
    flat_tol: float = 0.0,
    derivatives: Callable[[torch.Tensor], tuple[torch.Tensor, ...]] | None = None,
    reuse_ratio: float | None = None,
    hessian0: torch.Tensor | None = None,
) -> NewtonOutcome:
    """Minimise a convex ``fn`` with damped Newton steps and a backtracking line search.

    Args:
        fn: scalar objective of a float64 vector `P`.
        x0: starting point `P` (strictly inside the positive orthant for ``positive`` entries).
        positive: boolean mask `P` of entries that must stay > 0; a step may shrink such an entry
            by at most ``boundary_fraction`` of its current value (fraction-to-boundary rule).
        is_done: ``is_done(x, grad)`` decides convergence from the current point and gradient
            (for the REPS duals the gradient *is* the constraint violation).
        max_iter: iteration limit.
        boundary_fraction: fraction-to-boundary factor in (0, 1).
        armijo: sufficient-decrease constant of the line search.
        hessian: optional closed-form Hessian ``hessian(x) -> P x P`` for duals whose structure
            gives one that is cheaper than forward-over-reverse autograd (it must agree with
            ``torch.func.hessian(fn)``; the tests check this). The gradient is always autograd's.
        flat_tol: when the predicted decrease −gᵀd of a step is at most ``flat_tol·(1 + |f|)``,
            i.e. below the resolution of f in float64 (e.g. 1e-13), the Armijo test would only
            compare rounding noise; the (boundary-limited) Newton step is then taken as it is,
            which keeps the quadratic convergence of the gradient near the optimum. The default
            0 never applies (the line search is always used).
        derivatives: optional ``derivatives(x) -> (value, grad, hessian)`` computing all three in
            one pass over the samples (sharing intermediate tensors); replaces the separate
            gradient and ``hessian`` evaluations. The first trial point of every line search is
            evaluated with it, so an accepted full step costs one pass.
        reuse_ratio: lazy Hessians (the chord or Shamanskii variant of Newton's method). The
            third output of ``derivatives`` may then be a callable that computes the Hessian on
            demand; after a full step that shrank max |grad| by at least this factor the
            previous Hessian is kept for the next step instead (near the optimum it changes by
            the step size only, so the contraction stays fast), and it is recomputed as soon as a
            step contracts less. ``None`` computes it at every iterate.
        hessian0: a Hessian for the first step instead of the one at ``x0`` (e.g. that of a
            subsampled problem solved for the warm start): a chord step, after which the rule of
            ``reuse_ratio`` decides.

    Returns:
        The last iterate, its value and gradient, the iteration count and whether ``is_done``
        accepted it.
    """
    def value_grad(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = z.detach().requires_grad_(True)
        with torch.enable_grad():
            value = fn(z)
            (grad,) = torch.autograd.grad(value, z)
        return value.detach(), grad

    def full(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        if derivatives is not None:
            return derivatives(z)
        return (*value_grad(z), None)  # the Hessian is computed when a step needs it

    x = x0.detach().clone()
    value, grad, hess = full(x)
    if hessian0 is not None:
        hess = hessian0
    last = None  # the last Hessian used
    for it in range(max_iter):
        if is_done(x, grad):
            return NewtonOutcome(x, value, grad, it, True, last)
        if hess is None:
            hess = _value_grad_hessian(fn, x)[2] if hessian is None else hessian(x)
        elif callable(hess):
            hess = hess()
        last = hess
        d = _newton_direction(hess, grad)
        alpha = 1.0
        shrinking = positive & (d < 0)
        if shrinking.any():
            alpha = min(1.0, boundary_fraction * float((-x[shrinking] / d[shrinking]).min()))
        slope = float(grad @ d)
        if slope >= 0:  # the floored Hessian can only produce this at machine precision
            return NewtonOutcome(x, value, grad, it, is_done(x, grad), last)
        candidate = x + alpha * d
        cand = full(candidate)
        finite = math.isfinite(float(cand[0])) and math.isfinite(float(cand[1].sum()))
        if finite and (
            -slope <= flat_tol * (1.0 + abs(float(value)))
            or cand[0] <= value + armijo * alpha * slope
        ):
            previous, previous_hess = grad, hess
            x, (value, grad, hess) = candidate, cand
            contraction = float(grad.abs().max()) / max(float(previous.abs().max()), 1e-300)
            if reuse_ratio is not None and callable(hess) and contraction <= reuse_ratio:
                hess = previous_hess  # the chord step: the last Hessian is still accurate
            continue
        accepted = False
        for _ in range(60):
            alpha *= 0.5
            candidate = x + alpha * d
            with torch.no_grad():
                cand_value = fn(candidate)
            if torch.isfinite(cand_value) and cand_value <= value + armijo * alpha * slope:
                accepted = True
                break
        if not accepted:
            # No decrease representable in float64: we are at the optimum to machine precision.
            return NewtonOutcome(x, value, grad, it, is_done(x, grad), last)
        x = candidate
        value, grad, hess = full(x)
    return NewtonOutcome(x, value, grad, max_iter, is_done(x, grad), last)
