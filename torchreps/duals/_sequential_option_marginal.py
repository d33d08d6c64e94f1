"""Time-indexed HiREPS dual with the marginal over options of every step held (solver internals
of :func:`~torchreps.duals.solve_sequential_hireps` with ``option_epsilon=0``).

The seed paper's M-step (Eq. 12–15) lets each step's marginal p_k(o) = Σ_i p_k(s_i, ω_i, o)
follow the return of the option's samples, so an option whose samples score lower while it
explores is pruned before it has converged (the time-indexed form of what
:mod:`~torchreps.duals._option_marginal` bounds for HiREPS). Here every step keeps its marginal
at given targets c_k(o) (e.g. the gating's prior), gets one trust region per option and one
value function per option:

    max Σ_k Σ_io p_kio r_k(i) + Σ_io p_Kio r_F(s'_Ki)
    s.t. Σ_i p_kio = c_ko,
         KL(p_k(·|o) ‖ q_k(·|o)) ≤ ε,            q_k(i|o) = q_ki p̃_kio / Σ_j q_kj p̃_kjo,
         Σ_i p_kio φ_k(s_ki) = c_ko (Σ_jo' p_{k−1,jo'} φ_k(s'_{k−1,j}) + δ_ko)   (φ̂_1 for k = 1),
         −Σ_io p_kio log p̃_kio ≤ κ_k                                                   (Eq. 10),

with δ_ko = E_{q_k(·|o)} φ_k − m_k, m_1 = φ̂_1 and m_k = Σ_o c_{k−1,o} E_{q_{k−1}(·|o)}
φ_k(s'_{k−1}) (what step k reaches from p_{k−1,io} = c_{k−1,o} q_{k−1}(i|o)). The state
constraint of Eq. 14 is kept per option: each option's states at step k have the feature averages
of the states reached from step k − 1, shifted by the offset δ_ko its own samples have:
p_k(s, o) = μ_k(s) c_k(o) on the features up to that offset, the joint of a gating
π_k(o | s) = c_k(o) that does not depend on the context (equal gating Gaussians, left as they
are). The offset makes p_kio = c_ko q_k(i|o) feasible, as p = q is in the paper's problem;
without it the sampling noise of each option's feature averages (N/O samples, F features) and
of c_k against q_k(o) would have to be removed from the KL budget, which with few samples per
option does not suffice (the dual diverges). With
multipliers η_ko of the KL bounds, λ_ko of the state constraints (V_ko(s) = λ_koᵀφ_k(s), one
value function per option) and ξ_k of the entropy bounds, maximising the Lagrangian per (k, o)
over p_k(·, o) on the simplex of mass c_ko gives the dual

    g = Σ_k ξ_k κ_k + Σ_ko c_ko [η_ko ε + η_ko log Σ_i q_k(i|o) exp(u_kio / η_ko) + λ_koᵀδ_ko]
        + Σ_o c_1o λ_1oᵀφ̂_1,
    u_kio = ξ_k log p̃_kio + r_k(i) + V̄_{k+1}(s'_ki) − V_ko(s_ki),
    V̄_{k+1}(s) = Σ_o c_{k+1,o} V_{k+1,o}(s),     V̄_{K+1} := r_F,

the advantage of Eq. 15 with the next step's c-weighted mixture of option values, and the
weights p_kio = c_ko softmax_i(log q_k(i|o) + u_kio/η_ko). The gradient is the constraint
violation: ∂g/∂η_ko = c_ko (ε − KL_ko), ∂g/∂ξ_k = κ_k − H_k, ∂g/∂λ_ko = c_ko (reached_k + δ_ko
− E_{p_k(·|o)} φ_k). g is convex (perspectives of log-sum-exp of affine maps). With c_k(o) = q_k(o)
the step's KL(p_k ‖ q_k p̃_k) = Σ_o c_ko KL_ko ≤ ε, so the step stays inside the paper's bound;
with one option per step it is the paper's dual (Eq. 15). The features are centred at their
step-k average φ̂_k (both sides of every constraint have mass c_ko, so centring changes nothing),
which removes the φ̂_1 term.

An option with no more effective samples 1/Σ_i q_k(i|o)² than V_ko has coefficients plus one
cannot be reweighted meaningfully: it keeps p_k(·|o) = q_k(·|o) (its term is then the η → ∞
limit, c_ko E_{q_k(·|o)} u_kio, without λ_ko), as :func:`~torchreps.duals.solve_hireps` does.
Solved on the standardised problem of :mod:`~torchreps.duals._sequential_core` by its projected
damped Newton loop in [log η, ξ, λ] (|Δ log η| ≤ 1 per step, η ≥ η_min: directly in η, Newton
stalled in the flat η → 0 region), value and gradient from torch.func, the Hessian from
torch.func.hessian (a few hundred unknowns at most), with an active set for ξ ≥ 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch.func import grad_and_value, hessian

from ._sequential_core import _ETA_MIN, _minimize

_KL_TOL = 1e-7  # what Newton iterates to (relative to ε, κ), far inside the reported 1e-3
_FEATURE_TOL = 1e-10
_MULT_FLOOR = 1e-10  # ξ' below this with its bound slack: the bound is inactive


@dataclass(frozen=True)
class _HeldProblem:
    """The standardised held-marginal problem; see the module docstring."""

    r: torch.Tensor  # standardised rewards, r_F folded into step K, `K x N`
    phi: torch.Tensor  # standardised, centred φ_k(s_k), `K x N x F`
    phi_next: torch.Tensor  # standardised φ_{k+1}(s'_k), `(K-1) x N x F`
    log_q_cond: torch.Tensor  # log q_k(i|o), `K x N x O` (−inf where p̃ = 0; 0 for c_ko = 0)
    log_resp: torch.Tensor  # log p̃_kio, 0 where p̃ = 0, `K x N x O`
    c: torch.Tensor  # the held marginals c_ko, `K x O` (0: no such option)
    offset: torch.Tensor  # δ_ko = E_{q_k(·|o)} φ'_k − m'_k, `K x O x F`
    solved: torch.Tensor  # (k, o) whose p_k(·|o) is solved for, `K x O` bool
    kappa: torch.Tensor  # κ_k, `K` (inf: no bound)
    ridge: torch.Tensor  # ρ' per step and feature, `K x F`
    epsilon: float
    free: torch.Tensor  # steps whose ξ_k is an unknown, `m`

    @property
    def steps(self) -> int:
        return self.r.shape[0]

    @property
    def n_features(self) -> int:
        return self.phi.shape[2]

    @property
    def n_solved(self) -> int:
        return int(self.solved.sum())

    def unpack(self, x: torch.Tensor):
        """x = [log η (A), ξ_free (m), λ (A·F)] → η `K x O` (1 off the solved set), ξ `K`, λ
        `K x O x F` (0 off the solved set); A = the solved (k, o)."""
        a, m, f = self.n_solved, self.free.shape[0], self.n_features
        idx = torch.nonzero(self.solved, as_tuple=True)
        eta = x.new_ones(self.solved.shape).index_put(idx, torch.exp(x[:a]))
        xi = x.new_zeros(self.steps).index_put((self.free,), x[a : a + m])
        lam = x.new_zeros((*self.solved.shape, f)).index_put(idx, x[a + m :].reshape(a, f))
        return eta, xi, lam

    def pack(self, eta, xi, lam) -> torch.Tensor:
        return torch.cat([torch.log(eta[self.solved]), xi[self.free], lam[self.solved].reshape(-1)])

    def exponent(self, x: torch.Tensor):
        """u_kio (module docstring) and z = log q_k(i|o) + u/η_ko, both `K x N x O`."""
        return self._exponent(*self.unpack(x))

    def _exponent(self, eta: torch.Tensor, xi: torch.Tensor, lam: torch.Tensor):
        value = torch.einsum("knf,kof->kno", self.phi, lam)  # V_ko(s_ki)
        adv = self.r[..., None] - value
        if self.steps > 1:  # + V̄_{k+1}(s'_ki) = Σ_o c_{k+1,o} V_{k+1,o}(s'_ki)
            mix = torch.einsum("ko,kof->kf", self.c[1:], lam[1:])
            nxt = torch.einsum("knf,kf->kn", self.phi_next, mix)
            adv = adv + torch.cat([nxt, nxt.new_zeros(1, nxt.shape[1])])[..., None]
        u = xi[:, None, None] * self.log_resp + adv
        return u, self.log_q_cond + u / eta[:, None, :]

    def dual(self, x: torch.Tensor) -> torch.Tensor:
        eta, xi, lam = self.unpack(x)
        u, z = self._exponent(eta, xi, lam)
        lse = torch.logsumexp(z, 1)  # `K x O`
        solved = self.c * eta * (self.epsilon + lse)
        # options kept at q_k(·|o): the η → ∞ limit c_ko E_{q_k(·|o)} u_kio
        q = torch.exp(self.log_q_cond)
        kept = self.c * torch.where(q > 0, q * u, 0.0).sum(1)
        terms = torch.where(self.solved, solved, torch.where(self.c > 0, kept, 0.0))
        return (
            terms.sum()
            + (self.c[..., None] * lam * self.offset).sum()
            + (xi[self.free] * self.kappa[self.free]).sum()
            + (self.ridge[:, None, :] * lam**2).sum()
        )

    def log_weights(self, x: torch.Tensor) -> torch.Tensor:
        """log p_kio = log c_ko + log softmax_i z_kio (log q_k(i|o) for kept options), `K x N x O`
        (−inf for c_ko = 0)."""
        _, z = self.exponent(x)
        cond = torch.where(self.solved[:, None, :], torch.log_softmax(z, 1), self.log_q_cond)
        return torch.where(self.c[:, None, :] > 0, torch.log(self.c)[:, None, :] + cond, -math.inf)

    def hessian(self, x: torch.Tensor) -> torch.Tensor:
        """By torch.func (forward over reverse); in log η it is PSD only near the optimum, so
        the log η block's diagonal term η ∂g/∂η is floored at 0, as in the paper's problem."""
        h = hessian(self.dual)(x)
        h = 0.5 * (h + h.T)
        a = self.n_solved
        grad = grad_and_value(self.dual)(x)[0][:a]  # ∂g/∂log η = η ∂g/∂η
        h[range(a), range(a)] -= grad.clamp_max(0.0)
        return h


def held_problem(problem, c: torch.Tensor) -> _HeldProblem:
    """The held-marginal problem from the standardised sequential problem (``problem`` of
    :func:`~torchreps.duals._sequential_core._standardise`) and targets c `K x O` (each step
    summing to 1 over the options with samples)."""
    log_q_o = torch.logsumexp(problem.log_w, 1)  # `K x O`
    has = torch.isfinite(log_q_o) & (c > 0)
    c = torch.where(has, c, 0.0)
    c = c / c.sum(1, keepdim=True)
    log_q_cond = torch.where(has[:, None, :], problem.log_w - log_q_o[:, None, :], 0.0)
    ess = 1.0 / torch.exp(torch.logsumexp(2.0 * log_q_cond, 1))
    n_keep = (problem.phi.abs().amax(1) > 0).sum(1)  # V_ko's coefficients per step, `K`
    q_cond = torch.exp(log_q_cond) * has[:, None, :]
    offset = torch.einsum("kno,knf->kof", q_cond, problem.phi)
    if len(c) > 1:  # − m'_k (m'_1 = 0: φ' is centred at φ̂_1)
        reached = torch.einsum("kno,ko,knf->kf", q_cond[:-1], c[:-1], problem.phi_next)
        offset[1:] -= reached[:, None, :]
    solved = has & (ess > n_keep[:, None] + 1.5)
    return _HeldProblem(
        problem.r,
        problem.phi,
        problem.phi_next,
        log_q_cond,
        problem.log_resp,
        c,
        offset,
        solved,
        problem.kappa,
        problem.ridge,
        problem.epsilon,
        torch.zeros(0, dtype=torch.long),
    )


def _start(problem: _HeldProblem) -> tuple[torch.Tensor, torch.Tensor]:
    """λ_ko by backward weighted least squares of r'_k + V̄'_{k+1}(s'_k) on φ'_k under q_k(·|o)
    (the small-ε limit), η_ko from the spread of the residual (KL ≈ Var(A) / 2η²)."""
    k_steps, o, f = *problem.c.shape, problem.n_features
    q = torch.exp(problem.log_q_cond) * (problem.c > 0)[:, None, :]
    lam = problem.r.new_zeros(k_steps, o, f)
    eta = problem.r.new_ones(k_steps, o)
    for k in reversed(range(k_steps)):
        target = problem.r[k].clone()
        if k < k_steps - 1:
            target = target + problem.phi_next[k] @ (problem.c[k + 1] @ lam[k + 1])
        phi, w = problem.phi[k], q[k].T  # `N x F`, `O x N`: all options in one batched solve
        wphi = w[:, :, None] * phi  # `O x N x F`
        gram = wphi.transpose(1, 2) @ phi + torch.diag(problem.ridge[k])
        fit = torch.linalg.pinv(gram, hermitian=True) @ (wphi.transpose(1, 2) @ target)[..., None]
        solved = problem.solved[k]
        lam[k] = torch.where(solved[:, None], fit[..., 0], 0.0)
        adv = target - lam[k] @ phi.T  # `O x N`
        spread = torch.sqrt((w * (adv - (w * adv).sum(1, keepdim=True)) ** 2).sum(1))
        eta[k] = torch.where(
            solved, (spread / math.sqrt(2.0 * problem.epsilon)).clamp_min(1e-3), 1.0
        )
    return eta, lam


def option_kl(problem: _HeldProblem, log_p: torch.Tensor) -> torch.Tensor:
    """KL(p_k(·|o) ‖ q_k(·|o)) per (k, o), `K x O` (0 for c_ko = 0)."""
    log_cond = log_p - torch.log(problem.c.clamp_min(1e-300))[:, None, :]
    p = torch.exp(log_cond)
    terms = torch.where(p > 0, p * (log_cond - problem.log_q_cond), 0.0)
    return torch.where(problem.c > 0, terms.sum(1), 0.0)


@dataclass(frozen=True)
class _NewtonView:
    """What the core's projected Newton loop (:func:`~torchreps.duals._sequential_core._minimize`)
    reads: ``steps`` log η entries at the front of x, then the free ξ, then the rest."""

    steps: int
    free: torch.Tensor
    dual: object
    hessian: object


def _newton(problem: _HeldProblem, x0: torch.Tensor, max_iter: int):
    a, m = problem.n_solved, problem.free.shape[0]
    c = problem.c[problem.solved]
    kap = problem.kappa[problem.free].clamp_min(1e-12)
    f = problem.n_features

    def is_done(x: torch.Tensor, grad: torch.Tensor) -> bool:
        eta = torch.exp(x[:a])
        kl_gap = grad[:a] / (eta * c)  # ∂g/∂log η_ko = η_ko c_ko (ε − KL_ko)
        at_min = eta <= _ETA_MIN * (1 + 1e-9)
        if not bool(((kl_gap.abs() <= _KL_TOL * problem.epsilon) | (at_min & (kl_gap > 0))).all()):
            return False
        ent_gap, xi = grad[a : a + m], x[a : a + m]
        if not bool(
            ((ent_gap.abs() <= _KL_TOL * kap) | ((xi < _MULT_FLOOR) & (ent_gap > 0))).all()
        ):
            return False
        feats = grad[a + m :].reshape(a, f)
        return bool((feats.abs() <= _FEATURE_TOL * c[:, None]).all())

    view = _NewtonView(a, problem.free, problem.dual, problem.hessian)
    return _minimize(view, x0, is_done, max_iter)


def solve_held(problem: _HeldProblem, max_iter: int = 100):
    """Newton from the least-squares start with an outer active set for ξ ≥ 0 (a step's ξ_k is
    an unknown only while its entropy bound is violated at ξ_k = 0); returns (problem, x,
    iterations, done). Up to 3 × ``max_iter`` Newton iterations per round: where early steps'
    KL bounds are inactive (η_ko at η_min, as for the paper's problem) Newton approaches that
    corner slowly (160 iterations measured on ``SequentialPush`` with 3 options, 80 samples)."""
    eta, lam = _start(problem)
    xi = eta.new_zeros(problem.steps)
    bounded = torch.isfinite(problem.kappa)
    free = torch.zeros(problem.steps, dtype=torch.bool)
    iterations, done = 0, False
    for _ in range(problem.steps + 2):
        problem = replace(problem, free=torch.nonzero(free)[:, 0])
        outcome = _newton(problem, problem.pack(eta, xi, lam), 3 * max_iter)
        iterations, done = iterations + outcome.iterations, outcome.done
        eta, xi, lam = problem.unpack(outcome.x)
        p = torch.exp(problem.log_weights(outcome.x))
        entropy = -(p * problem.log_resp).sum((1, 2))
        slack = free & (xi < _MULT_FLOOR) & (entropy < problem.kappa)
        xi = torch.where(slack, 0.0, xi)
        violated = ~free & bounded & (entropy > problem.kappa * (1 + 1e-7) + 1e-12)
        free = (free & ~slack) | violated
        if not (violated.any() or slack.any()):
            break
        xi = torch.where(violated, 0.1 * eta.amin(1), xi)
        done = False
    problem = replace(problem, free=torch.nonzero(free)[:, 0])
    return problem, problem.pack(eta, xi, lam), iterations, done
