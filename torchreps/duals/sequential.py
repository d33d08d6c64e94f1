"""Time-indexed (sequential) HiREPS dual (SPEC §1; Eq. 12–15 of the seed paper).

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
from dataclasses import dataclass

import torch
from torch.func import grad_and_value

from ..warnings import ConvergenceWarning
from ._checks import check_epsilon
from ._newton import NewtonOutcome, _newton_direction
from .reps import KL_TOL
from .result import DualResult

__all__ = ["sequential_hireps_dual", "solve_sequential_hireps"]

ENTROPY_TOL = 1e-3  # H_k ≤ κ_k (1 + ENTROPY_TOL) (and = κ_k within it while ξ_k > 0)
_FEATURE_TOL = 1e-6  # feature mismatch in standardised units, for `converged`
_NEWTON_KL_TOL = 1e-7
_NEWTON_ENTROPY_TOL = 1e-7
_NEWTON_FEATURE_TOL = 1e-10
# η_k/s is kept ≥ _ETA_MIN; held there with KL_k < ε, the KL bound of step k is inactive (the
# weights are then the η_min-tempered solution, i.e. of the primal with −η_min KL_k added).
_ETA_MIN = 1e-5
_FLAT_TOL = 1e-12  # predicted decrease below this (relative): full Newton step, no line search
_XI_FLOOR = 1e-10  # ξ_k/s below this with H_k < κ_k: ξ_k = 0, the entropy bound is inactive
# Step limits: the quadratic model of the perspective η LSE(u/η) undershoots the optimal η badly
# from a far start, and recovering from a tiny η is slow.
_BOUNDARY_FRACTION = 0.5  # for ξ
_LOG_ETA_STEP = 1.0  # largest change of log η_k in one Newton step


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
            (eta * self.epsilon).sum() + xi_kappa + (eta * lse).sum()
            + (self.ridge * theta**2).sum()
        )  # fmt: skip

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
            second = torch.cat([
                torch.cat([top[:2], cross_u])[None],
                torch.cat([top[1:2], top[3:], cross_l])[None],
                torch.cat([cross_u[:, None], cross_l[:, None], (psi.T * P[k]) @ psi], 1),
            ])  # fmt: skip
            local = (second - torch.outer(mean, mean)) / e
            idx = torch.cat([
                torch.tensor([k, k_steps + k]),
                2 * k_steps + k * f + torch.arange(psi.shape[1]),
            ]).to(x.device)  # fmt: skip
            hess[idx[:, None], idx[None, :]] += local
        hess = hess[:size, :size]
        scale = torch.cat([eta, eta.new_ones(size - k_steps)])  # ∂η/∂log η = η
        hess = hess * scale[:, None] * scale[None, :]
        lse = torch.logsumexp(z.reshape(k_steps, -1), 1)
        curvature = eta * (self.epsilon + lse - U.sum(1) / eta)  # η ∂g/∂η = ∂g/∂log η
        hess[:k_steps, :k_steps] += torch.diag(curvature if exact else curvature.clamp_min(0.0))
        hess[2 * k_steps :, 2 * k_steps :] += torch.diag(2.0 * self.ridge.reshape(-1))
        keep = torch.cat([
            torch.arange(k_steps), k_steps + self.free.cpu(),
            2 * k_steps + torch.arange(k_steps * f),
        ]).to(x.device)  # fmt: skip
        return hess[keep][:, keep]


@dataclass(frozen=True)
class _Scaling:
    scale: float  # s
    shifts: torch.Tensor  # c_k, `K`
    sd: torch.Tensor  # column spreads, `K x F`
    keep: torch.Tensor  # non-constant columns, `K x F`


def _standardise(
    rewards: torch.Tensor, features: torch.Tensor, next_features: torch.Tensor,
    final_rewards: torch.Tensor, log_q: torch.Tensor, log_resp: torch.Tensor,
    epsilon: float, kappa: torch.Tensor, ridge: float,
) -> tuple[_Problem, _Scaling]:  # fmt: skip
    """Build the standardised problem (all inputs float64 and validated)."""
    k_steps = rewards.shape[0]
    q = torch.exp(log_q)  # `K x N`
    total = rewards.clone()
    total[-1] = total[-1] + final_rewards  # V_{K+1} = r_F enters A_K
    top = total.amax(1, keepdim=True)
    r = total - top
    mean = (q * r).sum(1, keepdim=True)
    r = r - mean
    shifts = (top + mean)[:, 0]  # c_k: A_k = s A'_k + c_k + (constants that cancel over k)
    var = (q * r**2).sum(1)
    scale = float(torch.sqrt(var.mean()))
    if scale == 0.0 or not math.isfinite(scale):
        scale = 1.0
    r = r / scale

    ref = torch.einsum("kn,knf->kf", q, features)  # φ̂_k, the centring points
    pooled = features
    if k_steps > 1:  # spreads and constant columns over the step-k samples and successors
        pooled = torch.cat([features, torch.cat([features[:1], next_features])], 1)
    col_range = pooled.amax(1) - pooled.amin(1)
    keep = col_range > 1e-12 * pooled.abs().amax(1)
    sd = torch.sqrt(((features - ref[:, None]) ** 2 * q[..., None]).sum(1))
    sd = torch.where(keep & (sd > 0), sd, torch.ones_like(sd))
    phi = torch.where(keep[:, None], (features - ref[:, None]) / sd[:, None], 0.0)
    phi_next = torch.where(
        keep[1:, None], (next_features - ref[1:, None]) / sd[1:, None], 0.0
    )
    ridge_std = ridge * scale / sd**2
    mask = torch.isfinite(log_resp) & torch.isfinite(log_q)[..., None]
    log_w = torch.where(mask, log_q[..., None] + log_resp, -math.inf)
    log_resp_safe = torch.where(mask, log_resp, 0.0)
    problem = _Problem(
        r, phi, phi_next, log_w, log_resp_safe, kappa, ridge_std, epsilon,
        torch.zeros(0, dtype=torch.long),
    )  # fmt: skip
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
    out_dtype = rewards.dtype if isinstance(rewards, torch.Tensor) and rewards.is_floating_point() \
        else torch.float64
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
                f"responsibilities must have shape ({k_steps}, {n}, O), got "
                f"{tuple(log_resp.shape)}"
            )
    log_q = _log_sample_weights(sample_weights, k_steps, n)

    problem, scaling = _standardise(r64, phi, phi_next, final, log_q, log_resp, epsilon, kap, ridge)
    eta, theta = _least_squares_start(problem)
    xi = torch.zeros_like(eta)
    eta, xi, theta, iterations, done = _solve_active_set(problem, eta, xi, theta, max_iter)
    return _result(problem, scaling, eta, xi, theta, phi, phi_next, log_q, iterations, done,
                   out_dtype)  # fmt: skip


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
    problem, scaling, eta, xi, theta, phi, phi_next, log_q, iterations, done, out_dtype,
    label: str = "sequential HiREPS",
) -> DualResult:  # fmt: skip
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
    reached = torch.cat([(torch.exp(log_q[0]) @ phi[0])[None], torch.einsum(
        "kn,knf->kf", p_state[:-1], phi_next)])  # fmt: skip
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
