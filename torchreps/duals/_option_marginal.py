"""HiREPS dual with a bound on the marginal over options (solver internals of
:func:`~torchreps.duals.solve_hireps` with ``option_epsilon``).

The seed paper's M-step (Eq. 8–11) lets the marginal p(o) = Σ_i p(s_i, ω_i, o) follow the return
of each option's samples: an option whose samples score lower while it explores (one on a narrow
optimum, or one that has not converged yet) loses prior mass every update and is pruned before
it has converged. The bound added here is

    KL(p(o) ‖ q(o)) ≤ ε_o,        q(o) = Σ_i q_i p̃(o | s_i, ω_i),

so the option prior moves by at most ε_o per update while the option policies move by up to ε
(KL(p ‖ q p̃) ≥ KL(p(o) ‖ q(o)), so ε_o ≥ ε is the paper's problem). ε_o = 0, the marginal held
fixed, is solved as its own problem (:class:`_PerOptionProblem`, below: one trust region and one
value function per option). For ε_o > 0, with marginal variables m_o, multipliers λ_o of
Σ_i p_io = m_o and ζ ≥ 0 of the bound, maximising the Lagrangian over p and m (m on the
simplex) gives the dual

    g = η ε + ξ κ + θᵀφ̂ + ζ ε_o + ζ log Σ_o q_o exp(λ_o / ζ)
        + η log Σ_i Σ_o q_i p̃_io^{1+ξ/η} exp((R_i − θᵀφ(s_i) − λ_o) / η)              (ε_o > 0)

and, as ζ → ∞, g = η ε + ξ κ + θᵀφ̂ + Σ_o q_o λ_o + η log Σ_io (…) (λ_o then the multiplier of
the equality p(o) = q(o) under one shared η; used to start the joint Newton once the bound is
found active). The weights are
p_io ∝ q_i p̃_io^{1+ξ/η} exp((R_i − V(s_i) − λ_o)/η): λ_o is a per-option baseline. The gradient is
the constraint violation: ∂g/∂λ_o = m_o − p_o (m_o = softmax(log q_o + λ/ζ); q_o for ε_o = 0),
∂g/∂ζ = ε_o − KL(m ‖ q_o), ∂g/∂η = ε − KL, ∂g/∂ξ = κ − H. g is convex (perspectives of
log-sum-exp of affine maps, plus a linear term) and invariant to λ → λ + c, so λ of the option
with the largest q_o is pinned at 0. ξ ≥ 0 and ζ ≥ 0 are active sets: each is an unknown only
while its bound is violated with it at 0. Damped Newton with derivatives from torch.func on the
standardised problem of :mod:`~torchreps.duals._sequential_core` (K = 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch.func import grad_and_value

from ._newton import minimize_newton

_KL_TOL = 1e-7  # what Newton iterates to (relative to ε, ε_o, κ), far inside the reported 1e-3
_FEATURE_TOL = 1e-10
_MULT_FLOOR = 1e-10  # ξ', ζ' below this with their bound slack: the bound is inactive
_ETA_MIN = 1e-6  # η' below this with KL < ε: the KL bound is inactive (greedy limit)


@dataclass(frozen=True)
class _Problem:
    r: torch.Tensor  # standardised returns, `N`
    phi: torch.Tensor  # standardised, centred features, `N x F`
    log_w: torch.Tensor  # log q_i + log p̃_io (−inf where p̃ = 0), `N x O`
    log_resp: torch.Tensor  # log p̃_io (0 where p̃ = 0), `N x O`
    log_q_o: torch.Tensor  # log q(o), `O`
    ridge: torch.Tensor  # ρ' per feature, `F`
    epsilon: float
    kappa: float  # inf: no entropy bound
    option_epsilon: float  # 0: equality p(o) = q(o)
    ref: int  # the option whose λ is pinned at 0
    with_xi: bool = False
    with_zeta: bool = False

    @property
    def n_options(self) -> int:
        return self.log_w.shape[1]

    @property
    def n_features(self) -> int:
        return self.phi.shape[1]

    @property
    def psi(self) -> torch.Tensor:
        """ψ(s_i) = 1, `N x 1`: λ_o is one scalar per option (an option-level baseline)."""
        return self.r.new_ones(self.r.shape[0], 1)

    @property
    def targets(self) -> torch.Tensor:
        """c_o = q(o) = Σ_i q_i p̃_io, `O x 1` (the right-hand side of the ε_o = 0 equality, the
        ζ → ∞ end used to start the joint Newton)."""
        return torch.exp(self.log_w).T @ self.psi

    def unpack(self, x: torch.Tensor):
        """x = [η, (ξ), (ζ), θ (F), λ (O − 1)] → η, ξ, ζ, θ, λ (`O`, λ_ref = 0)."""
        i = 1
        eta = x[0]
        xi = x[i] if self.with_xi else x.new_zeros(())
        i += int(self.with_xi)
        zeta = x[i] if self.with_zeta else x.new_zeros(())
        i += int(self.with_zeta)
        theta = x[i : i + self.n_features]
        width = self.psi.shape[1]
        if not self.bounds_lambda:  # the paper's problem: no λ
            return eta, xi, zeta, theta, x.new_zeros(self.n_options, width)
        rest = x[i + self.n_features :].reshape(-1, width)
        lam = torch.cat([rest[: self.ref], rest.new_zeros(1, width), rest[self.ref :]])
        return eta, xi, zeta, theta, lam

    def pack(self, eta, xi, zeta, theta, lam) -> torch.Tensor:
        parts = [torch.as_tensor(eta, dtype=self.r.dtype).reshape(1)]
        if self.with_xi:
            parts.append(torch.as_tensor(xi, dtype=self.r.dtype).reshape(1))
        if self.with_zeta:
            parts.append(torch.as_tensor(zeta, dtype=self.r.dtype).reshape(1))
        parts.append(theta)
        if self.bounds_lambda:
            lam = lam.reshape(self.n_options, -1)
            lam = lam - lam[self.ref]
            parts += [lam[: self.ref].reshape(-1), lam[self.ref + 1 :].reshape(-1)]
        return torch.cat(parts)

    def positive(self) -> list[int]:
        return list(range(1 + int(self.with_xi) + int(self.with_zeta)))

    def log_weights(self, x: torch.Tensor) -> torch.Tensor:
        """Unnormalised log p_io = log q_i p̃_io + (ξ log p̃_io + A_i − λ_oᵀψ(s_i))/η, `N x O`."""
        eta, xi, _, theta, lam = self.unpack(x)
        adv = self.r - self.phi @ theta
        return self.log_w + (xi * self.log_resp + adv[:, None] - self.psi @ lam.T) / eta

    def option_term(self, x: torch.Tensor) -> torch.Tensor:
        """ζ ε_o + ζ log Σ_o q_o exp(λ_o/ζ), or Σ_o λ_oᵀc_o for ε_o = 0; with neither bound
        active (the paper's problem) λ is absent and the term is 0."""
        _, _, zeta, _, lam = self.unpack(x)
        if self.option_epsilon == 0.0:
            return (self.targets * lam).sum()
        if not self.with_zeta:
            return x.new_zeros(())
        return zeta * self.option_epsilon + zeta * torch.logsumexp(
            self.log_q_o + lam[:, 0] / zeta, 0
        )

    def dual(self, x: torch.Tensor) -> torch.Tensor:
        eta, xi, _, theta, _ = self.unpack(x)
        value = eta * self.epsilon + eta * torch.logsumexp(self.log_weights(x).reshape(-1), 0)
        if self.with_xi:
            value = value + xi * self.kappa
        return value + self.option_term(x) + (self.ridge * theta**2).sum()

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """log p_io, normalised, `N x O`."""
        z = self.log_weights(x)
        return z - torch.logsumexp(z.reshape(-1), 0)

    def derivatives(self, x: torch.Tensor):
        """Value and gradient by reverse-mode autograd of :meth:`dual`, the Hessian (lazily) in
        closed form (:meth:`hessian`)."""
        grad, value = grad_and_value(self.dual)(x)
        return float(value), grad, lambda: self.hessian(x)

    def hessian(self, x: torch.Tensor) -> torch.Tensor:
        """Closed form: the perspective η LSE(log w + u/η), u_io = ξ l_io + A_i − λ_o affine in
        y = (ξ, θ, λ), has the Hessian (1/η) Cov_p(v) in (η, y), v_io = [−u_io/η, ∂u_io/∂y] =
        [−u/η, l_io, −φ(s_i), −e_o]; likewise ζ LSE(log q_o + λ/ζ) has (1/ζ) Cov_m([−λ/ζ, e_o]) in
        (ζ, λ); plus 2ρ' on θ. ``tests/duals`` checks it against torch.func.hessian."""
        eta, xi, zeta, theta, lam = self.unpack(x)
        n, o = self.log_w.shape
        f = self.n_features
        adv = self.r - self.phi @ theta
        psi = self.psi
        width = psi.shape[1]
        u = xi * self.log_resp + adv[:, None] - psi @ lam.T  # `N x O`
        p = torch.softmax(self.weights(x).reshape(-1), 0)
        cols = [(-u / eta).reshape(-1, 1)]
        if self.with_xi:
            cols.append(self.log_resp.reshape(-1, 1))
        k_zeta = len(cols) if self.with_zeta else None
        if self.with_zeta:
            cols.append(x.new_zeros(n * o, 1))
        cols.append((-self.phi[:, None, :]).expand(n, o, f).reshape(-1, f))
        if self.bounds_lambda:
            eye = torch.eye(o, dtype=x.dtype, device=x.device)
            others = torch.cat([eye[:, : self.ref], eye[:, self.ref + 1 :]], 1)
            block = -others[None, :, :, None] * psi[:, None, None, :]  # −δ_oo' ψ_i
            cols.append(block.reshape(n * o, (o - 1) * width))
        v = torch.cat(cols, 1)  # `NO x P`
        mean = p @ v
        hess = ((v.T * p) @ v - torch.outer(mean, mean)) / eta
        start = 1 + int(self.with_xi) + int(self.with_zeta)
        idx = torch.arange(start, start + f)
        hess[idx, idx] += 2.0 * self.ridge
        if self.with_zeta:
            m = torch.softmax(self.log_q_o + lam[:, 0] / zeta, 0)
            eye = torch.eye(o, dtype=x.dtype, device=x.device)
            others = torch.cat([eye[:, : self.ref], eye[:, self.ref + 1 :]], 1)  # no λ_ref
            w = torch.cat([(-lam[:, 0] / zeta)[:, None], others], 1)
            mw = m @ w
            block = ((w.T * m) @ w - torch.outer(mw, mw)) / zeta
            rows = torch.cat([torch.tensor([k_zeta]), torch.arange(start + f, start + f + o - 1)])
            hess[rows[:, None], rows[None, :]] += block
        return 0.5 * (hess + hess.T)

    @property
    def bounds_lambda(self) -> bool:
        """Whether λ is an unknown (the option-marginal constraint is part of the problem)."""
        return self.option_epsilon == 0.0 or self.with_zeta


def _start(problem: _Problem) -> tuple[float, torch.Tensor]:
    """θ' from weighted least squares of r on Φ' and η' from the residual spread (the small-ε
    limit, KL ≈ Var(R − V)/2η²)."""
    q = torch.exp(torch.logsumexp(problem.log_w, 1))  # q_i
    phi = problem.phi
    if problem.n_features:
        gram = (phi.T * q) @ phi + torch.diag(problem.ridge)
        theta = torch.linalg.pinv(gram, hermitian=True) @ ((phi.T * q) @ problem.r)
    else:
        theta = phi.new_zeros(0)
    adv = problem.r - phi @ theta
    spread = float(torch.sqrt(q @ (adv - q @ adv) ** 2))
    return max(spread / math.sqrt(2.0 * problem.epsilon), 1e-3), theta


def _gaps(problem: _Problem, x: torch.Tensor, grad: list[float]):
    """(η, ξ, ζ) and their constraint gaps, and max |gap| of the equality constraints."""
    k = 1 + int(problem.with_xi) + int(problem.with_zeta)
    eq = max(map(abs, grad[k:]), default=0.0)
    return grad[:k], eq


def _newton(problem: _Problem, x0: torch.Tensor, max_iter: int):
    def is_done(x: list[float], grad: list[float]) -> bool:
        ineq, eq = _gaps(problem, x, grad)
        if eq > _FEATURE_TOL:
            return False
        tols = [_KL_TOL * problem.epsilon]
        if problem.with_xi:
            tols.append(_KL_TOL * max(problem.kappa, 1e-12))
        if problem.with_zeta:
            tols.append(_KL_TOL * problem.option_epsilon)
        floors = [_ETA_MIN] + [_MULT_FLOOR] * (len(tols) - 1)
        return all(
            abs(g) <= t or (v <= f and g > 0)
            for v, g, t, f in zip(x, ineq, tols, floors, strict=False)
        )

    return minimize_newton(
        problem.dual,
        problem.derivatives,
        x0,
        problem.positive(),
        is_done,
        max_iter=max_iter,
        boundary_fraction=0.5,
        flat_tol=1e-13,
    )


def _zeta_start(problem: _Problem, eta, xi, theta, lam, max_iter: int):
    """A start for the joint Newton once the marginal bound is found active: the equality
    problem (ε_o = 0, the ζ → ∞ end) gives λ of the right direction, and ζ is then chosen so that
    m = softmax(log q_o + λ/ζ) has KL(m ‖ q_o) = ε_o (bisection in log ζ; KL falls as ζ grows).
    At λ = 0 the ζ-term is linear in ζ (its Hessian is singular there), which would stall Newton.
    """
    equality = replace(problem, option_epsilon=0.0, with_zeta=False)
    outcome = _newton(equality, equality.pack(eta, xi, 0.0, theta, lam), max_iter)
    eta, xi, _, theta, lam = equality.unpack(outcome.x)
    if float(lam.abs().max()) == 0.0:
        return eta, xi, theta, lam, 0.1 * eta, outcome.iterations

    def kl(log_zeta: float) -> float:
        m = torch.log_softmax(problem.log_q_o + lam[:, 0] / math.exp(log_zeta), 0)
        return float((torch.exp(m) * (m - problem.log_q_o)).sum())

    lo, hi = math.log(float(lam.abs().max())) - 20.0, math.log(float(lam.abs().max())) + 20.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if kl(mid) > problem.option_epsilon else (lo, mid)
    return eta, xi, theta, lam, math.exp(0.5 * (lo + hi)), outcome.iterations


def solve_option_marginal(problem: _Problem, max_iter: int = 100):
    """Newton with outer active sets for ξ ≥ 0 and ζ ≥ 0; returns (problem, x, iterations, done).

    Starts without ξ (and, for ε_o > 0, without the marginal bound: the paper's problem); a
    bound violated at the solution makes its multiplier an unknown (its optimum is then > 0, by
    convexity) and one driven back to its floor with the bound slack leaves again.
    """
    eta0, theta0 = _start(problem)
    problem = replace(problem, with_xi=False, with_zeta=False)
    lam = problem.r.new_zeros(problem.n_options, problem.psi.shape[1])
    x = problem.pack(eta0, 0.0, 0.0, theta0, lam)
    iterations, done = 0, False
    for _ in range(6):
        outcome = _newton(problem, x, max_iter)
        iterations += outcome.iterations
        x, done = outcome.x, outcome.done
        eta, xi, zeta, theta, lam = problem.unpack(x)
        p = torch.exp(problem.weights(x))
        entropy = float(-(p * problem.log_resp).sum())
        p_o = p.sum(0)
        option_kl = float((p_o * (torch.log(p_o.clamp_min(1e-300)) - problem.log_q_o)).sum())
        violated = math.isfinite(problem.kappa) and entropy > problem.kappa * (1 + 1e-7) + 1e-12
        add_xi = not problem.with_xi and violated
        add_zeta = (
            not problem.with_zeta
            and problem.option_epsilon > 0.0
            and option_kl > problem.option_epsilon * (1 + 1e-7)
        )
        drop_xi = problem.with_xi and float(xi) < _MULT_FLOOR and entropy < problem.kappa
        drop_zeta = (
            problem.with_zeta and float(zeta) < _MULT_FLOOR and option_kl < problem.option_epsilon
        )
        if not (add_xi or add_zeta or drop_xi or drop_zeta):
            break
        new = replace(
            problem,
            with_xi=(problem.with_xi or add_xi) and not drop_xi,
            with_zeta=(problem.with_zeta or add_zeta) and not drop_zeta,
        )
        xi = 0.1 * eta if add_xi else xi
        if add_zeta:
            eta, xi, theta, lam, zeta, its = _zeta_start(new, eta, xi, theta, lam, max_iter)
            iterations += its
        problem, x = new, new.pack(eta, xi, zeta, theta, lam)
        done = False
    return problem, x, iterations, done


# -- ε_o = 0: the marginal over options fixed, one trust region per option ------------------------
@dataclass(frozen=True)
class _PerOptionProblem:
    """p(s, o) = q(s, o) on feature averages and KL(p(·|o) ‖ q(·|o)) ≤ ε for every option.

    With q(i|o) = q_i p̃_io / q_o the dual is a q_o-weighted sum of contextual REPS duals, one per
    option, coupled only through ξ:

        g = ξ κ + Σ_o q_o [η_o ε + η_o log Σ_i q(i|o) exp((ξ log p̃_io + r_i − λ_oᵀφ'(s_i)) / η_o)]

    (features centred at their q(·|o) average, so the λ_oᵀφ̂_o term is absorbed; λ_o are the
    multipliers of the per-option context constraints, V_o(s) = λ_oᵀφ'(s) a per-option value
    function). p_io = q_o softmax_i(log q(i|o) + u_io/η_o), ∂g/∂η_o = q_o (ε − KL_o),
    ∂g/∂ξ = κ − H, ∂g/∂λ_o = q_o (E_{q(·|o)} φ' − E_{p(·|o)} φ'). With one option it is the
    contextual REPS dual (Eq. 5).
    """

    r: torch.Tensor  # `N`
    phi: torch.Tensor  # `O x N x F`, centred at each option's q(·|o) average
    log_q_cond: torch.Tensor  # log q(i|o), `N x O` (−inf where p̃ = 0)
    log_resp: torch.Tensor  # log p̃_io, 0 where p̃ = 0, `N x O`
    q_o: torch.Tensor  # `O`
    ridge: torch.Tensor  # `F`
    epsilon: float
    kappa: float
    with_xi: bool = False

    @property
    def n_options(self) -> int:
        return self.q_o.shape[0]

    @property
    def n_features(self) -> int:
        return self.phi.shape[2]

    def unpack(self, x: torch.Tensor):
        o, f = self.n_options, self.n_features
        eta = x[:o]
        xi = x[o] if self.with_xi else x.new_zeros(())
        lam = x[o + int(self.with_xi) :].reshape(o, f)
        return eta, xi, lam

    def pack(self, eta, xi, lam) -> torch.Tensor:
        parts = [eta]
        if self.with_xi:
            parts.append(torch.as_tensor(xi, dtype=eta.dtype).reshape(1))
        return torch.cat([*parts, lam.reshape(-1)])

    def positive(self) -> list[int]:
        return list(range(self.n_options + int(self.with_xi)))

    def exponent(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """u_io = ξ log p̃_io + r_i − λ_oᵀφ'_o(s_i) and z = log q(i|o) + u/η_o, both `N x O`."""
        eta, xi, lam = self.unpack(x)
        u = xi * self.log_resp + self.r[:, None] - torch.einsum("onf,of->no", self.phi, lam)
        return u, self.log_q_cond + u / eta

    def dual(self, x: torch.Tensor) -> torch.Tensor:
        eta, xi, lam = self.unpack(x)
        _, z = self.exponent(x)
        value = self.q_o @ (eta * (self.epsilon + torch.logsumexp(z, 0)))
        if self.with_xi:
            value = value + xi * self.kappa
        return value + (self.ridge * lam**2).sum()

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """log p_io = log q_o + log softmax_i(z_io), `N x O`."""
        _, z = self.exponent(x)
        return torch.log(self.q_o) + torch.log_softmax(z, 0)

    def derivatives(self, x: torch.Tensor):
        grad, value = grad_and_value(self.dual)(x)
        return float(value), grad, lambda: self.hessian(x)

    def hessian(self, x: torch.Tensor) -> torch.Tensor:
        """Closed form: option o's term q_o η_o LSE(log q(·|o) + u/η_o) has the Hessian
        (q_o/η_o) Cov_{p(·|o)}(v) with v_i = [−u_io/η_o, log p̃_io, −φ'_o(s_i)] in (η_o, ξ, λ_o);
        the blocks share the ξ entry. Checked against torch.func.hessian in ``tests/duals``."""
        eta, _, _ = self.unpack(x)
        o, f = self.n_options, self.n_features
        u, z = self.exponent(x)
        p = torch.softmax(z, 0)  # p(i|o), `N x O`
        parts = [(-u / eta)[..., None]]
        if self.with_xi:
            parts.append(self.log_resp[..., None])
        parts.append(-self.phi.permute(1, 0, 2))
        v = torch.cat(parts, 2)  # `N x O x (1 [+ 1] + F)`
        mean = torch.einsum("no,nok->ok", p, v)
        second = torch.einsum("no,nok,nol->okl", p, v, v)
        blocks = (second - mean[:, :, None] * mean[:, None, :]) * (self.q_o / eta)[:, None, None]
        k = int(self.with_xi)
        size = o + k + o * f
        hess = x.new_zeros(size, size)
        for j in range(o):
            idx = [j] + ([o] if k else []) + list(range(o + k + j * f, o + k + (j + 1) * f))
            idx = torch.tensor(idx)
            hess[idx[:, None], idx[None, :]] += blocks[j]
        lam_idx = torch.arange(o + k, size)
        hess[lam_idx, lam_idx] += 2.0 * self.ridge.repeat(o)
        return 0.5 * (hess + hess.T)


def per_option_problem(
    r, phi, log_w, log_resp, ridge, epsilon, kappa, target: torch.Tensor | None = None
) -> _PerOptionProblem:
    """Build the ε_o = 0 problem from the standardised data (log_w = log q_i p̃_io, `N x O`).

    ``target`` (`N x O`, default q_i p̃_io) is the joint over (s_i, o) whose option marginal and
    per-option feature averages p must keep; the KL reference of option o stays q(·|o)."""
    log_q_o = torch.logsumexp(log_w, 0)
    log_q_cond = log_w - log_q_o
    t = torch.exp(log_w) if target is None else target
    t_o = t.sum(0)
    phi_hat = (t / t_o).T @ phi  # `O x F`, the per-option feature averages to keep
    centred = phi[None] - phi_hat[:, None, :]
    return _PerOptionProblem(r, centred, log_q_cond, log_resp, t_o, ridge, epsilon, kappa)


def _per_option_newton(problem: _PerOptionProblem, x0: torch.Tensor, max_iter: int):
    o = problem.n_options

    def is_done(x: list[float], grad: list[float]) -> bool:
        q_o = problem.q_o.tolist()
        for j in range(o):  # ∂g/∂η_o = q_o (ε − KL_o)
            gap = grad[j] / q_o[j]
            if not (abs(gap) <= _KL_TOL * problem.epsilon or (x[j] <= _ETA_MIN and gap > 0)):
                return False
        k = o
        if problem.with_xi:
            gap = grad[o]
            tol = _KL_TOL * max(problem.kappa, 1e-12)
            if not (abs(gap) <= tol or (x[o] <= _MULT_FLOOR and gap > 0)):
                return False
            k += 1
        feats = grad[k:]
        f = problem.n_features
        return all(
            abs(feats[j * f + i]) <= _FEATURE_TOL * q_o[j] for j in range(o) for i in range(f)
        )

    return minimize_newton(
        problem.dual,
        problem.derivatives,
        x0,
        problem.positive(),
        is_done,
        max_iter=max_iter,
        boundary_fraction=0.5,
        flat_tol=1e-13,
    )


def solve_per_option(problem: _PerOptionProblem, max_iter: int = 100):
    """Newton from the least-squares start of every option, with an active set for ξ ≥ 0;
    returns (problem, x, iterations, done)."""
    o, f = problem.n_options, problem.n_features
    q_cond = torch.exp(problem.log_q_cond)
    lam = problem.r.new_zeros(o, f)
    eta = problem.r.new_empty(o)
    for j in range(o):  # per option: weighted least squares of r on φ'_o, η from the residual
        w, phi = q_cond[:, j], problem.phi[j]
        if f:
            gram = (phi.T * w) @ phi + torch.diag(problem.ridge)
            lam[j] = torch.linalg.pinv(gram, hermitian=True) @ ((phi.T * w) @ problem.r)
        adv = problem.r - phi @ lam[j]
        spread = float(torch.sqrt(w @ (adv - w @ adv) ** 2))
        eta[j] = max(spread / math.sqrt(2.0 * problem.epsilon), 1e-3)
    problem = replace(problem, with_xi=False)
    x = problem.pack(eta, 0.0, lam)
    iterations, done = 0, False
    for _ in range(4):
        outcome = _per_option_newton(problem, x, max_iter)
        iterations, x, done = iterations + outcome.iterations, outcome.x, outcome.done
        eta, xi, lam = problem.unpack(x)
        p = torch.exp(problem.weights(x))
        entropy = float(-(p * problem.log_resp).sum())
        violated = math.isfinite(problem.kappa) and entropy > problem.kappa * (1 + 1e-7) + 1e-12
        add = not problem.with_xi and violated
        drop = problem.with_xi and float(xi) < _MULT_FLOOR and entropy < problem.kappa
        if not (add or drop):
            break
        problem = replace(problem, with_xi=add)
        x = problem.pack(eta, 0.1 * float(eta.min()) if add else 0.0, lam)
        done = False
    return problem, x, iterations, done
