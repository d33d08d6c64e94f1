"""Time-indexed HiREPS dual with the marginals over options held (``option_epsilon=0``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.special import logsumexp
from torch.testing import assert_close

from torchreps.duals import KL_TOL, responsibility_entropy, solve_sequential_hireps
from torchreps.duals._sequential_core import _standardise
from torchreps.duals._sequential_option_marginal import held_problem, option_kl

from .test_sequential import _episodes

F64 = torch.float64


def _reached(p, features):
    """φ̂_1, then Σ p_{k−1} φ_k(s'_{k−1}) (s'_{k−1} = s_k, q uniform), `K x F`."""
    first = features[0].mean(0)[None]
    return torch.cat([first, torch.einsum("kn,knf->kf", p.sum(2)[:-1], features[1:])])


def _targets(p, features, resp):
    """Each option's feature averages to keep: c_ko (reached_k + δ_ko), δ_ko = E_{q_k(·|o)} φ_k
    − m_k, m_k what step k reaches from p_kio = c_ko q_k(i|o)."""
    c = p.sum(1)
    q_cond = resp / resp.sum(1, keepdim=True)
    offset = torch.einsum("kno,knf->kof", q_cond, features)
    m = _reached(c[:, None, :] * q_cond, features)
    return c[..., None] * (_reached(p, features)[:, None, :] + offset - m[:, None, :])


def test_marginals_per_option_kl_and_state_constraints_hold():
    rewards, features, final, resp, _ = _episodes(3, 400, 3, seed=0)
    kappa = 0.9 * torch.stack([responsibility_entropy(r) for r in resp])
    res = solve_sequential_hireps(rewards, features, final, resp, 0.5, kappa, option_epsilon=0)
    assert res.converged
    p = res.weights
    q_o = resp.mean(1)  # q_k(o) with uniform q
    assert_close(p.sum(1), q_o, atol=1e-12, rtol=0)
    # per option: KL(p_k(·|o) ‖ q_k(·|o)) = ε, so the step's KL is ε as well (marginals equal)
    q_cond = resp / resp.sum(1, keepdim=True)
    cond = p / p.sum(1, keepdim=True)
    kl_o = torch.where(cond > 0, cond * torch.log(cond / q_cond), 0.0).sum(1)
    assert ((kl_o - 0.5).abs() <= KL_TOL * 0.5).all()
    assert (res.kl <= 0.5 * (1 + KL_TOL)).all()
    assert (res.option_kl.abs() <= 1e-12).all()
    assert (res.entropy <= kappa * (1 + 1e-3)).all()
    # each option's states have the feature averages of the states reached (Eq. 14 per option)
    per_option = torch.einsum("kno,knf->kof", p, features)
    assert_close(per_option, _targets(p, features, resp), atol=1e-9, rtol=0)
    assert (p[resp == 0] == 0).all()


def test_given_targets_are_held():
    rewards, features, final, resp, _ = _episodes(2, 300, 2, seed=1)
    targets = torch.tensor([[0.3, 0.7], [0.6, 0.4]], dtype=F64)
    res = solve_sequential_hireps(
        rewards, features, final, resp, 0.5, None, option_epsilon=0, option_targets=targets
    )
    assert res.converged
    assert_close(res.weights.sum(1), targets, atol=1e-12, rtol=0)
    per_option = torch.einsum("kno,knf->kof", res.weights, features)
    assert_close(per_option, _targets(res.weights, features, resp), atol=1e-9, rtol=0)


def _scipy_held(rewards, features, final, resp, epsilon):
    """Independent solution of the held-marginal dual in original units (module docstring of
    ``_sequential_option_marginal``): L-BFGS-B over (η_ko, λ_ko), no entropy bound."""
    r = rewards.numpy().copy()
    r[-1] += final.numpy()
    phi = features.numpy()[..., 1:]  # without the constant column (its λ is unidentified)
    pt = resp.numpy()
    k_steps, _, o = pt.shape
    f = phi.shape[2]
    q_cond = pt / pt.sum(1, keepdims=True)
    c = pt.mean(1)
    phi_hat = phi[0].mean(0)
    offset = np.einsum("kno,knf->kof", q_cond, phi)  # δ_ko = E_{q_k(·|o)} φ_k − m_k
    offset[0] -= phi_hat
    offset[1:] -= np.einsum("kno,ko,knf->kf", q_cond[:-1], c[:-1], phi[1:])[:, None, :]
    scale = r.std()

    def unpack(x):
        return x[: k_steps * o].reshape(k_steps, o), x[k_steps * o :].reshape(k_steps, o, f)

    def exponent(x):
        eta, lam = unpack(x)
        u = r[..., None] / scale - np.einsum("knf,kof->kno", phi, lam)
        mix = np.einsum("ko,kof->kf", c[1:], lam[1:])
        u[:-1] += np.einsum("knf,kf->kn", phi[1:], mix)[..., None]
        with np.errstate(divide="ignore"):
            return eta, lam, u, np.log(q_cond) + u / eta[:, None, :]

    def g(x):
        eta, lam, u, z = exponent(x)
        lse = logsumexp(z, axis=1)
        val = (c * eta * (epsilon + lse)).sum() + np.einsum("o,of,f->", c[0], lam[0], phi_hat)
        val += (c[..., None] * lam * offset).sum()
        p = np.exp(z - lse[:, None, :])  # p(i|o)
        d_eta = c * (epsilon + lse - (p * u).sum(1) / eta)
        pp = c[:, None, :] * p
        reached = np.concatenate([phi_hat[None], np.einsum("kn,knf->kf", pp.sum(2)[:-1], phi[1:])])
        d_lam = c[..., None] * (reached[:, None, :] + offset) - np.einsum("kno,knf->kof", pp, phi)
        return val, np.concatenate([d_eta.ravel(), d_lam.ravel()])

    x0 = np.concatenate([np.ones(k_steps * o), np.zeros(k_steps * o * f)])
    bounds = [(1e-8, None)] * (k_steps * o) + [(None, None)] * (k_steps * o * f)
    opts = {"ftol": 1e-15, "gtol": 1e-11, "maxiter": 50000, "maxfun": 50000}
    res = minimize(g, x0, jac=True, method="L-BFGS-B", bounds=bounds, options=opts)
    _, _, _, z = exponent(res.x)
    p = c[:, None, :] * np.exp(z - logsumexp(z, axis=1)[:, None, :])
    return p, res.fun * scale


def test_agrees_with_independent_scipy_solution():
    rewards, features, final, resp, _ = _episodes(3, 150, 2, seed=2)
    res = solve_sequential_hireps(rewards, features, final, resp, 0.5, None, option_epsilon=0)
    assert res.converged
    p_ref, value_ref = _scipy_held(rewards, features, final, resp, 0.5)
    assert_close(res.weights, torch.from_numpy(p_ref), atol=1e-5, rtol=1e-3)
    assert res.dual_value == pytest.approx(value_ref, rel=1e-6, abs=1e-8)


def test_autograd_gradient_is_the_constraint_violation():
    rewards, features, final, resp, _ = _episodes(3, 60, 2, seed=3)
    log_q = torch.full((3, 60), -math.log(60), dtype=F64)
    kappa = torch.full((3,), 0.5, dtype=F64)
    problem, _ = _standardise(
        rewards, features, features[1:], final, log_q, torch.log(resp), 0.4, kappa, 0.0
    )
    held = held_problem(problem, resp.mean(1))
    held = dataclasses.replace(held, free=torch.tensor([0, 2]))
    g = torch.Generator().manual_seed(0)
    a, f = held.n_solved, held.n_features
    x = torch.cat(
        [
            0.5 + torch.rand(a + 2, generator=g, dtype=F64),
            0.3 * torch.randn(a * f, generator=g, dtype=F64),
        ]
    ).requires_grad_(True)
    assert torch.autograd.gradcheck(held.dual, (x,))
    (grad,) = torch.autograd.grad(held.dual(x), x)
    # the derivation: ∂g/∂log η_ko = η_ko c_ko (ε − KL_ko), ∂g/∂ξ_k = κ_k − H_k,
    # ∂g/∂λ_ko = c_ko (reached_k + δ_ko − E_{p_k(·|o)} φ_k)
    x = x.detach()
    log_p = held.log_weights(x)
    p = torch.exp(log_p)
    c = held.c[held.solved]
    kl = option_kl(held, log_p)[held.solved]
    eta = torch.exp(x[:a])  # x holds log η
    assert_close(grad[:a], eta * c * (0.4 - kl), atol=1e-12, rtol=1e-10)
    entropy = -(p * held.log_resp).sum((1, 2))
    assert_close(grad[a : a + 2], (kappa - entropy)[[0, 2]], atol=1e-12, rtol=1e-10)
    reached = torch.cat(
        [held.phi.new_zeros(1, f), torch.einsum("kn,knf->kf", p.sum(2)[:-1], held.phi_next)]
    )
    target = held.c[..., None] * (reached[:, None, :] + held.offset)
    lam_grad = target - torch.einsum("kno,knf->kof", p, held.phi)
    assert_close(grad[a + 2 :], lam_grad[held.solved].reshape(-1), atol=1e-12, rtol=1e-10)


def test_one_option_with_empty_padding_is_the_papers_dual():
    rewards, features, final, resp, _ = _episodes(3, 200, 1, seed=4)
    padded = torch.cat([resp, torch.zeros_like(resp)], 2)  # a second option with no samples
    held = solve_sequential_hireps(rewards, features, final, padded, 0.5, None, option_epsilon=0)
    paper = solve_sequential_hireps(rewards, features, final, resp, 0.5, None)
    assert held.converged and paper.converged
    assert_close(held.weights[..., 0], paper.weights[..., 0], atol=1e-10, rtol=1e-7)
    assert (held.weights[..., 1] == 0).all()
    assert_close(held.eta, paper.eta, atol=0, rtol=1e-6)
    assert held.dual_value == pytest.approx(paper.dual_value, rel=1e-9)


def test_option_epsilon_none_is_the_papers_problem_and_others_are_refused():
    rewards, features, final, resp, _ = _episodes(3, 100, 2, seed=5)
    a = solve_sequential_hireps(rewards, features, final, resp, 0.5, 0.5)
    b = solve_sequential_hireps(rewards, features, final, resp, 0.5, 0.5, option_epsilon=None)
    assert torch.equal(a.weights, b.weights)
    with pytest.raises(ValueError, match="option_epsilon"):
        solve_sequential_hireps(rewards, features, final, resp, 0.5, None, option_epsilon=0.1)
    with pytest.raises(ValueError, match="option_targets"):
        solve_sequential_hireps(
            rewards, features, final, resp, 0.5, None, option_epsilon=0, option_targets=[1, 0]
        )
