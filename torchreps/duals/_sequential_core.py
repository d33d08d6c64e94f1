"""Solver internals of the time-indexed HiREPS dual (:mod:`torchreps.duals.sequential`).

The exactly equivalent standardised problem, its closed-form Hessian, the backward least-squares
start, a projected damped Newton method on [log η, ξ, θ], and the active set for ξ ≥ 0. The
public functions, input checks and the result object live in :mod:`~torchreps.duals.sequential`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch.func import grad_and_value

from ._newton import NewtonOutcome, _newton_direction

_NEWTON_KL_TOL = 1e-7
_NEWTON_ENTROPY_TOL = 1e-7
_NEWTON_FEATURE_TOL = 1e-10
# η_k/s is kept ≥ _ETA_MIN; held there with KL_k < ε, the KL bound of step k is inactive (the
# weights are then the η_min-tempered solution, i.e. of the primal with −η_min KL_k added).
_ETA_MIN = 1e-5
_FLAT_TOL = 1e-12  # predicted decrease below this (relative): full Newton step, no line search
_XI_FLOOR = 1e-10  # ξ_k/s below this with H_k < κ_k: ξ_k = 0, the entropy bound is inactive
# ξ_k/s above this: the entropy bound cannot be met (the dual falls without bound as ξ_k grows:
# no p with the step's feature averages has H_k ≤ κ_k), so Newton stops and reports it
_XI_DIVERGED = 1e8
# Step limits: the quadratic model of the perspective η LSE(u/η) undershoots the optimal η badly
# from a far start, and recovering from a tiny η is slow.
_BOUNDARY_FRACTION = 0.5  # for ξ
_LOG_ETA_STEP = 1.0  # largest change of log η_k in one Newton step


# -- the standardised problem ----------------------------------------------------------------------
@dataclass(frozen=True)
class _Problem:
    """An exactly equivalent, well-scaled sequential HiREPS problem (K steps, batched).

    Rewards are shifted per step (c_k) and divided by one common scale s; features of step k are
    centred at φ̂_k = Σ q_k φ_k(s_k) (a constant in V_k cancels between A_k and A_{k−1}) and divided
    by column spreads, so θ_k,j = s θ'_k,j / sd_k,j. Constant columns are zeroed (θ = 0 there).
    """

    r: torch.Tensor  # standardised rewards, r_F folded into step K, `K x N`
    phi: torch.Tensor  # standardised φ_k(s_k), `K x N x F`
    phi_next: torch.Tensor  # standardised φ_{k+1}(s'_k), `(K-1) x N x F`
    log_w: torch.Tensor  # log q_k + log p̃_k (−inf where either is 0), `K x N x O`
    log_resp: torch.Tensor  # log p̃_k with 0 where p̃ = 0, `K x N x O`
    kappa: torch.Tensor  # κ_k, `K` (inf: no bound)
    ridge: torch.Tensor  # ρ in standardised units, `K x F`
    epsilon: float
    free: torch.Tensor  # indices of the steps whose ξ_k is an unknown, `m`

    @property
    def steps(self) -> int:
        return self.r.shape[0]

    @property
    def n_features(self) -> int:
        return self.phi.shape[2]

    def unpack(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x = [log η (K), ξ_free (m), θ (K·F)] → η `K`, ξ `K` (0 off the free set), θ `K x F`."""
        k, m = self.steps, self.free.shape[0]
        eta = torch.exp(x[:k])
        xi = x.new_zeros(k).index_put((self.free,), x[k : k + m])
        theta = x[k + m :].reshape(k, self.n_features)
        return eta, xi, theta

    def pack(self, eta: torch.Tensor, xi: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        return torch.cat([torch.log(eta), xi[self.free], theta.reshape(-1)])

    def advantage(self, theta: torch.Tensor) -> torch.Tensor:
        """A'_k(i) = r'_k + V'_{k+1}(s'_k) − V'_k(s_k), `K x N`."""
        adv = self.r - (self.phi @ theta[:, :, None])[..., 0]
        if self.steps > 1:
            nxt = (self.phi_next @ theta[1:, :, None])[..., 0]
            adv = adv + torch.cat([nxt, adv.new_zeros(1, adv.shape[1])])
        return adv

    def exponent(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """u_kio = ξ_k log p̃_kio + A'_k(i) and z = log q + log p̃ + u/η_k, both `K x N x O`."""
        eta, xi, theta = self.unpack(x)
        u = xi[:, None, None] * self.log_resp + self.advantage(theta)[..., None]
        return u, self.log_w + u / eta[:, None, None]

    def dual(self, x: torch.Tensor) -> torch.Tensor:
        eta, xi, theta = self.unpack(x)
        _, z = self.exponent(x)
        lse = torch.logsumexp(z.reshape(self.steps, -1), 1)
        xi_kappa = (xi[self.free] * self.kappa[self.free]).sum()  # free steps have finite κ
        return (
            (eta * self.epsilon).sum()
            + xi_kappa
            + (eta * lse).sum()
            + (self.ridge * theta**2).sum()
        )

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """log p_k(s, ω, o), normalised per step (Eq. 15), `K x N x O`."""
        _, z = self.exponent(x)
        return torch.log_softmax(z.reshape(self.steps, -1), 1).reshape(z.shape)

    def hessian(self, x: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """Closed form: step k's term η_k LSE(w + u/η_k), u affine in (ξ_k, θ_k, θ_{k+1}), has the
        Hessian (1/η_k) Cov_{p_k}(v) with v_io = [−u_io/η_k, log p̃_io, −φ_k(s_i), φ_{k+1}(s'_i)]
        in (η_k, ξ_k, θ_k, θ_{k+1}). In the unknown log η_k it becomes D H D + diag(η_k ∂g/∂η_k)
        (D = diag(η) on the log η entries), which is indefinite while KL_k > ε; unless ``exact``,
        the last term is floored at 0 (a Gauss–Newton-type modification that vanishes at the
        optimum, where ∂g/∂η_k = 0, so the convergence stays quadratic).

        The moments reduce over options first, so the cost is one pass over `K x N x O` plus
        `K x N x F²` for the feature block. ``tests/duals`` checks it against torch.func.hessian.
        """
        k_steps, f = self.steps, self.n_features
        eta, _, _ = self.unpack(x)
        u, z = self.exponent(x)
        p = torch.softmax(z.reshape(k_steps, -1), 1).reshape(z.shape)
        l = self.log_resp
        pu, pl = p * u, p * l
        P, U, L = p.sum(-1), pu.sum(-1), pl.sum(-1)  # `K x N`
        UU, UL, LL = (pu * u).sum((1, 2)), (pu * l).sum((1, 2)), (pl * l).sum((1, 2))  # `K`
        size = k_steps * (2 + f)
        hess = x.new_zeros(size + f, size + f)  # one dummy θ_{K+1} block, dropped below
        for k in range(k_steps):
            psi = -self.phi[k]
            if k < k_steps - 1:
                psi = torch.cat([psi, self.phi_next[k]], 1)  # ∂u/∂(θ_k, θ_{k+1}), `N x F'`
            e = eta[k]
            mean = torch.cat([(-U[k].sum() / e)[None], L[k].sum()[None], P[k] @ psi])
            top = torch.stack([UU[k] / e**2, -UL[k] / e, UL[k].new_zeros(()), LL[k]])
            cross_u, cross_l = -(U[k] @ psi) / e, L[k] @ psi
            second = torch.cat(
                [
                    torch.cat([top[:2], cross_u])[None],
                    torch.cat([top[1:2], top[3:], cross_l])[None],
                    torch.cat([cross_u[:, None], cross_l[:, None], (psi.T * P[k]) @ psi], 1),
                ]
            )
            local = (second - torch.outer(mean, mean)) / e
            idx = torch.cat(
                [
                    torch.tensor([k, k_steps + k]),
                    2 * k_steps + k * f + torch.arange(psi.shape[1]),
                ]
            ).to(x.device)
            hess[idx[:, None], idx[None, :]] += local
        hess = hess[:size, :size]
        scale = torch.cat([eta, eta.new_ones(size - k_steps)])  # ∂η/∂log η = η
        hess = hess * scale[:, None] * scale[None, :]
        lse = torch.logsumexp(z.reshape(k_steps, -1), 1)
        curvature = eta * (self.epsilon + lse - U.sum(1) / eta)  # η ∂g/∂η = ∂g/∂log η
        hess[:k_steps, :k_steps] += torch.diag(curvature if exact else curvature.clamp_min(0.0))
        hess[2 * k_steps :, 2 * k_steps :] += torch.diag(2.0 * self.ridge.reshape(-1))
        keep = torch.cat(
            [
                torch.arange(k_steps),
                k_steps + self.free.cpu(),
                2 * k_steps + torch.arange(k_steps * f),
            ]
        ).to(x.device)
        return hess[keep][:, keep]


@dataclass(frozen=True)
class _Scaling:
    scale: float  # s
    shifts: torch.Tensor  # c_k, `K`
    sd: torch.Tensor  # column spreads, `K x F`
    keep: torch.Tensor  # non-constant columns, `K x F`


def _standardise(
    rewards: torch.Tensor,
    features: torch.Tensor,
    next_features: torch.Tensor,
    final_rewards: torch.Tensor,
    log_q: torch.Tensor,
    log_resp: torch.Tensor,
    epsilon: float,
    kappa: torch.Tensor,
    ridge: float,
) -> tuple[_Problem, _Scaling]:
    """Build the standardised problem (all inputs float64 and validated)."""
    k_steps = rewards.shape[0]
    q = torch.exp(log_q)  # `K x N`
    # An exact power-of-two prescale (only exponents change) brings every reward into (−1, 1), so
    # that the sum below and the squares of deviations neither overflow nor underflow, whatever
    # the rewards' magnitude (1e-300 … 1e308); the scale and shifts are multiplied back by it.
    magnitude = torch.cat([rewards.reshape(-1), final_rewards.reshape(-1)]).abs().max()
    exponent = int(torch.frexp(magnitude)[1])
    half = -exponent // 2  # two factors, each within float64's range
    unit = 2.0**half * 2.0 ** (-exponent - half)
    total = rewards * unit
    total[-1] = total[-1] + final_rewards * unit  # V_{K+1} = r_F enters A_K
    top = total.amax(1, keepdim=True)
    r = total - top
    mean = (q * r).sum(1, keepdim=True)
    r = r - mean
    shifts = torch.ldexp(top + mean, r.new_tensor(exponent))[:, 0]
    # c_k: A_k = s A'_k + c_k + (constants that cancel over k)
    var = (q * r**2).sum(1)
    scale = float(torch.sqrt(var.mean()))
    if scale == 0.0 or not math.isfinite(scale):
        scale = 1.0
    r = r / scale
    scale = math.ldexp(scale, exponent)

    ref = torch.einsum("kn,knf->kf", q, features)  # φ̂_k, the centring points
    pooled = features
    if k_steps > 1:  # spreads and constant columns over the step-k samples and successors
        pooled = torch.cat([features, torch.cat([features[:1], next_features])], 1)
    col_range = pooled.amax(1) - pooled.amin(1)
    magnitude = pooled.abs().amax(1)
    keep = col_range > 1e-12 * magnitude
    # deviations in units of a power of two near each column's magnitude (exact), so that their
    # squares neither underflow (features ~1e-200) nor overflow (~1e200)
    f_unit = torch.ldexp(torch.ones_like(magnitude), torch.frexp(magnitude)[1])
    deviation = (features - ref[:, None]) / f_unit[:, None]
    sd_unit = torch.sqrt((deviation**2 * q[..., None]).sum(1))
    sd_unit = torch.where(keep & (sd_unit > 0), sd_unit, torch.ones_like(sd_unit))
    sd = torch.where(keep, sd_unit * f_unit, torch.ones_like(sd_unit))
    phi = torch.where(keep[:, None], deviation / sd_unit[:, None], 0.0)
    next_deviation = (next_features - ref[1:, None]) / f_unit[1:, None]
    phi_next = torch.where(keep[1:, None], next_deviation / sd_unit[1:, None], 0.0)
    ridge_std = ridge * scale / sd / sd  # sd² may underflow
    mask = torch.isfinite(log_resp) & torch.isfinite(log_q)[..., None]
    log_w = torch.where(mask, log_q[..., None] + log_resp, -math.inf)
    log_resp_safe = torch.where(mask, log_resp, 0.0)
    problem = _Problem(
        r,
        phi,
        phi_next,
        log_w,
        log_resp_safe,
        kappa,
        ridge_std,
        epsilon,
        torch.zeros(0, dtype=torch.long),
    )
    return problem, _Scaling(scale, shifts, sd, keep)


def _least_squares_start(problem: _Problem) -> tuple[torch.Tensor, torch.Tensor]:
    """θ_k by backward weighted least squares of r'_k + V'_{k+1}(s'_k) on φ'_k (the small-ε limit)
    and η_k from the spread of the residual advantage (KL ≈ Var(A) / 2η² for small ε)."""
    k_steps, f = problem.steps, problem.n_features
    q = torch.exp(torch.logsumexp(problem.log_w, 2))  # q_k,i (Σ_o p̃ = 1), `K x N`
    theta = problem.r.new_zeros(k_steps, f)
    for k in reversed(range(k_steps)):
        target = problem.r[k].clone()
        if k < k_steps - 1:
            target = target + problem.phi_next[k] @ theta[k + 1]
        wphi = problem.phi[k] * q[k, :, None]
        gram = wphi.T @ problem.phi[k] + torch.diag(problem.ridge[k])
        theta[k] = torch.linalg.pinv(gram, hermitian=True) @ (wphi.T @ target)
    adv = problem.advantage(theta)
    spread = torch.sqrt((q * (adv - (q * adv).sum(1, keepdim=True)) ** 2).sum(1))
    eta = (spread / math.sqrt(2.0 * problem.epsilon)).clamp_min(1e-6)
    return eta, theta


def _step_gaps(problem: _Problem, x: torch.Tensor, grad: torch.Tensor):
    """Per-step KL gaps ε − KL_k, entropy gaps κ_k − H_k (free steps) and feature gaps."""
    k, m = problem.steps, problem.free.shape[0]
    kl_gap = grad[:k] / torch.exp(x[:k])  # ∂g/∂log η = η (ε − KL)
    return kl_gap, grad[k : k + m], grad[k + m :].reshape(k, problem.n_features)


def _newton(problem: _Problem, x0: torch.Tensor, max_iter: int):
    eps = problem.epsilon
    kap = problem.kappa[problem.free]
    ent_tol = _NEWTON_ENTROPY_TOL * kap.clamp_min(1e-12)

    def is_done(x: torch.Tensor, grad: torch.Tensor) -> bool:
        kl_gap, ent_gap, feat_gap = _step_gaps(problem, x, grad)
        eta, xi, _ = problem.unpack(x)
        if feat_gap.numel() and float(feat_gap.abs().max()) > _NEWTON_FEATURE_TOL:
            return False
        at_min = eta <= _ETA_MIN * (1 + 1e-9)
        kl_ok = (kl_gap.abs() <= _NEWTON_KL_TOL * eps) | (at_min & (kl_gap > 0))
        xi_free = xi[problem.free]
        ent_ok = (ent_gap.abs() <= ent_tol) | ((xi_free < _XI_FLOOR) & (ent_gap > 0))
        return bool(kl_ok.all()) and bool(ent_ok.all())

    return _minimize(problem, x0, is_done, max_iter)


def _minimize(problem: _Problem, x0: torch.Tensor, is_done, max_iter: int) -> NewtonOutcome:
    """Projected damped Newton on x = [log η, ξ_free, θ] with the closed-form (PSD) Hessian.

    As :func:`~torchreps.duals._newton.minimize_newton` (eigenvalue-floored direction, Armijo
    backtracking, full steps once the predicted decrease is below float64 resolution), plus:
    |Δ log η_k| ≤ 1 per step and ξ_k may shrink by at most half (both keep the iterates out of the
    flat η → 0 region of the perspective η LSE(u/η), from which Newton returns only slowly), and
    the bound η_k ≥ η_min (:data:`_ETA_MIN`, in units of the return spread): an η_k on the bound
    whose gradient pushes it further down (KL_k < ε, the bound of step k is inactive) is held
    there and the Newton system is solved for the other unknowns (projected Newton).
    """
    k, m = problem.steps, problem.free.shape[0]
    lower = math.log(_ETA_MIN)
    x = x0.clone()
    x[:k] = x[:k].clamp_min(lower)
    grad, value = grad_and_value(problem.dual)(x)
    for it in range(max_iter):
        if is_done(x, grad):
            return NewtonOutcome(x, value, grad, it, True)
        held = torch.zeros_like(x, dtype=torch.bool)
        held[:k] = (x[:k] <= lower + 1e-12) & (grad[:k] > 0)
        move = ~held
        d = torch.zeros_like(x)
        d[move] = _newton_direction(problem.hessian(x)[move][:, move], grad[move])
        alpha = min(1.0, _LOG_ETA_STEP / max(float(d[:k].abs().max()), 1e-300))
        xi, d_xi = x[k : k + m], d[k : k + m]
        shrink = d_xi < 0
        if shrink.any():
            alpha = min(alpha, _BOUNDARY_FRACTION * float((-xi[shrink] / d_xi[shrink]).min()))
        if float(grad @ d) >= 0:
            break
        accepted = False
        for _ in range(60):
            cand = x + alpha * d
            cand[:k] = cand[:k].clamp_min(lower)  # projection onto η ≥ η_min
            step = cand - x
            slope = float(grad @ step)
            flat = -slope <= _FLAT_TOL * (1.0 + abs(float(value)))
            cand_grad, cand_value = grad_and_value(problem.dual)(cand)
            finite = bool(torch.isfinite(cand_value)) and bool(torch.isfinite(cand_grad).all())
            if finite and (flat or float(cand_value) <= float(value) + 1e-4 * slope):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            break  # no decrease representable in float64
        x, value, grad = cand, cand_value, cand_grad
        if m and float(x[k : k + m].max()) > _XI_DIVERGED:
            break  # an infeasible entropy bound: not done, said by the caller's warning
    else:
        it = max_iter
    return NewtonOutcome(x, value, grad, it, is_done(x, grad))


def _solve_active_set(
    problem: _Problem, eta: torch.Tensor, xi: torch.Tensor, theta: torch.Tensor, max_iter: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int, bool]:
    """Newton on (η, ξ_free, θ) with an outer active set for ξ ≥ 0.

    A step enters the free set when its entropy bound is violated with ξ_k = 0 (then its optimal
    ξ_k is > 0, by convexity), and leaves it when Newton drives ξ_k to 0 with the bound slack.
    """
    k_steps = problem.steps
    bounded = torch.isfinite(problem.kappa)
    free = (xi > 0) & bounded
    iterations, done = 0, False
    for _ in range(k_steps + 2):
        problem = dataclasses.replace(problem, free=torch.nonzero(free)[:, 0])
        outcome = _newton(problem, problem.pack(eta, xi, theta), max_iter)
        iterations += outcome.iterations
        eta, xi, theta = problem.unpack(outcome.x)
        done = outcome.done
        log_p = problem.weights(outcome.x)
        entropy = -(torch.exp(log_p) * problem.log_resp).sum((1, 2))
        slack = free & (xi < _XI_FLOOR) & (entropy < problem.kappa)
        xi = torch.where(slack, 0.0, xi)
        free &= ~slack
        tol = _NEWTON_ENTROPY_TOL * problem.kappa.clamp_min(1e-12)
        violated = ~free & bounded & (entropy > problem.kappa + tol)
        if not violated.any():
            break
        free |= violated
        xi = torch.where(violated, 0.1 * eta, xi)
        done = False
    return eta, xi, theta, iterations, done


def _solve(
    problem: _Problem, max_iter: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int, bool]:
    """Solve from the backward least-squares start; if that fails, from the flat start η' = 1,
    θ = 0 (with near-inactive KL bounds of early steps the least-squares start can leave Newton
    in the flat η → 0 region), keeping the converged (or else the lower) of the two."""
    eta, theta = _least_squares_start(problem)
    xi = torch.zeros_like(eta)
    first = _solve_active_set(problem, eta, xi, theta, max_iter)
    if first[4]:
        return first
    second = _solve_active_set(problem, torch.ones_like(eta), xi, torch.zeros_like(theta), max_iter)
    iterations = first[3] + second[3]
    if not second[4]:
        bounded = torch.nonzero(torch.isfinite(problem.kappa))[:, 0]
        full = dataclasses.replace(problem, free=bounded)
        values = [float(full.dual(full.pack(*out[:3]))) for out in (first, second)]
        best = first if values[0] <= values[1] else second
        return (*best[:3], iterations, False)
    return (*second[:3], iterations, True)
