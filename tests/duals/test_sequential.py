"""Time-indexed HiREPS dual (Eq. 12–15): constraints, references and numerics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.special import logsumexp
from torch.testing import assert_close

from torchreps.duals import (
    KL_TOL,
    responsibility_entropy,
    sequential_hireps_dual,
    solve_hireps,
    solve_sequential_hireps,
)
from torchreps.duals._sequential_core import _least_squares_start, _standardise

F64 = torch.float64


def _episodes(k_steps: int, n: int, n_options: int, seed: int):
    """Episodes of a noisy 1-D chain s_{k+1} = s_k + ω_k + noise; RBF-like features per step."""
    g = torch.Generator().manual_seed(seed)
    s = torch.zeros(k_steps + 1, n, dtype=F64)
    s[0] = torch.rand(n, generator=g, dtype=F64)
    omega = torch.randn(k_steps, n, generator=g, dtype=F64)
    for k in range(k_steps):
        s[k + 1] = s[k] + 0.5 * omega[k] + 0.1 * torch.randn(n, generator=g, dtype=F64)
    rewards = -0.1 * omega**2
    final = torch.exp(-((s[-1] - 1.5) ** 2))
    centres = torch.linspace(-1.5, 2.5, 4, dtype=F64)

    def phi(x):
        return torch.cat(
            [torch.ones(*x.shape, 1, dtype=F64), torch.exp(-((x[..., None] - centres) ** 2))], -1
        )

    features = phi(s[:k_steps])
    resp = torch.softmax(1.5 * torch.randn(k_steps, n, n_options, generator=g, dtype=F64), -1)
    if n_options > 1:
        resp[:, : n // 6, 1:] = 0.0
        resp[:, : n // 6, 0] = 1.0
    return rewards, features, final, resp, phi(s[1:])


def _entropies(resp):
    return torch.stack([responsibility_entropy(r) for r in resp])


def test_per_step_kl_entropy_and_state_constraints():
    rewards, features, final, resp, _ = _episodes(3, 600, 4, seed=0)
    kappa = 0.8 * _entropies(resp)
    res = solve_sequential_hireps(rewards, features, final, resp, 0.5, kappa)
    assert res.converged
    p = res.weights
    assert p.shape == (3, 600, 4)
    assert_close(p.sum((1, 2)), torch.ones(3, dtype=F64))
    assert ((res.kl - 0.5).abs() <= KL_TOL * 0.5).all()
    assert (res.entropy <= kappa * (1 + 1e-3)).all()
    assert (res.xi >= 0).all() and (res.xi > 0).any()
    # Eq. 14 from the weights alone: the step-k state distribution equals the one reached from k−1
    p_state = p.sum(2)
    assert_close(p_state[0] @ features[0], features[0].mean(0), atol=1e-8, rtol=0)
    for k in (1, 2):
        assert_close(p_state[k] @ features[k], p_state[k - 1] @ features[k], atol=1e-8, rtol=0)
    assert (p[resp == 0] == 0).all()


def test_one_step_equals_hireps():
    rewards, features, final, resp, _ = _episodes(1, 500, 3, seed=1)
    kappa = 0.7 * float(responsibility_entropy(resp[0]))
    seq = solve_sequential_hireps(rewards, features, final, resp, 0.5, kappa)
    ref = solve_hireps(rewards[0] + final, features[0], resp[0], 0.5, kappa)
    assert_close(seq.weights[0], ref.weights, atol=1e-10, rtol=1e-7)
    assert float(seq.eta[0]) == pytest.approx(ref.eta, rel=1e-7)
    assert float(seq.xi[0]) == pytest.approx(ref.xi, rel=1e-6)
    assert seq.dual_value == pytest.approx(ref.dual_value, rel=1e-9)


def _scipy_sequential(rewards, features, final, resp, epsilon, kappa):
    """Independent solution of the same joint dual: L-BFGS-B over (η_k, ξ_k, θ_k) with bounds."""
    r = rewards.numpy().copy()
    r[-1] += final.numpy()
    phi = features.numpy()
    lp = resp.numpy()
    k_steps, n, f = phi.shape
    scale = r.std()
    r = (r - r.max()) / scale
    mask = lp > 0
    logp = np.where(mask, np.log(np.where(mask, lp, 1.0)), 0.0)
    kap = kappa.numpy()

    def unpack(x):
        return x[:k_steps], x[k_steps : 2 * k_steps], x[2 * k_steps :].reshape(k_steps, f)

    def parts(x):
        eta, xi, theta = unpack(x)
        v = np.einsum("knf,kf->kn", phi, theta)
        adv = r - v
        adv[:-1] += np.einsum("knf,kf->kn", phi[1:], theta[1:])
        u = xi[:, None, None] * logp + adv[..., None]
        z = np.where(mask, -math.log(n) + logp + u / eta[:, None, None], -np.inf)
        return eta, xi, theta, u, z

    def g(x):
        eta, xi, theta, u, z = parts(x)
        lse = logsumexp(z.reshape(k_steps, -1), axis=1)
        p = np.exp(z - lse[:, None, None])
        val = theta[0] @ phi[0].mean(0) + (eta * epsilon + xi * kap + eta * lse).sum()
        d_eta = epsilon + lse - (p * u).sum((1, 2)) / eta
        d_xi = kap + (p * logp).sum((1, 2))
        ps = p.sum(2)
        d_theta = -np.einsum("kn,knf->kf", ps, phi)
        d_theta[0] += phi[0].mean(0)
        d_theta[1:] += np.einsum("kn,knf->kf", ps[:-1], phi[1:])
        return val, np.concatenate([d_eta, d_xi, d_theta.ravel()])

    x0 = np.concatenate([np.ones(k_steps), np.zeros(k_steps), np.zeros(k_steps * f)])
    bounds = [(1e-8, None)] * k_steps + [(0.0, None)] * k_steps + [(None, None)] * (k_steps * f)
    res = minimize(
        g,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"ftol": 1e-15, "gtol": 1e-11, "maxiter": 50000, "maxfun": 50000},
    )
    _, xi, _, _, z = parts(res.x)
    lse = logsumexp(z.reshape(k_steps, -1), axis=1)
    return np.exp(z - lse[:, None, None]), xi * scale, res.fun * scale


def test_agrees_with_independent_scipy_solution():
    rewards, features, final, resp, _ = _episodes(3, 120, 3, seed=2)
    kappa = 0.75 * _entropies(resp)
    res = solve_sequential_hireps(rewards, features, final, resp, 0.5, kappa)
    p_ref, xi_ref, value_ref = _scipy_sequential(rewards, features, final, resp, 0.5, kappa)
    total = rewards.clone()
    total[-1] += final
    offset = 3 * float(total.max())  # the reference shifts every step's rewards by the max
    assert res.dual_value - offset == pytest.approx(value_ref, rel=1e-6, abs=1e-9)
    assert_close(res.weights, torch.from_numpy(p_ref), atol=1e-5, rtol=1e-3)
    assert_close(res.xi, torch.from_numpy(xi_ref), atol=1e-4, rtol=1e-3)


def test_dual_value_matches_reference_dual_and_gradient_vanishes():
    rewards, features, final, resp, nxt = _episodes(3, 300, 2, seed=3)
    nxt = nxt[:-1]  # φ_{k+1}(s_{k+1}) for k = 1..K−1
    kappa = 0.8 * _entropies(resp)
    res = solve_sequential_hireps(rewards, features, final, resp, 0.4, kappa, next_features=nxt)
    eta = res.eta.clone().requires_grad_(True)
    xi = res.xi.clone().requires_grad_(True)
    theta = res.theta.clone().requires_grad_(True)
    g = sequential_hireps_dual(eta, xi, theta, rewards, features, final, resp, 0.4, kappa, nxt)
    assert float(g.detach()) == pytest.approx(res.dual_value, rel=1e-10)
    g.backward()
    assert float(eta.grad.abs().max()) <= 1e-6
    assert float(theta.grad.abs().max()) <= 1e-7
    active = res.xi > 0
    assert float(xi.grad[active].abs().max()) <= 1e-6


def test_next_features_default_is_features_of_the_next_step():
    rewards, features, final, resp, _ = _episodes(3, 200, 2, seed=4)
    a = solve_sequential_hireps(rewards, features, final, resp, 0.5, 0.5)
    b = solve_sequential_hireps(
        rewards, features, final, resp, 0.5, 0.5, next_features=features[1:]
    )
    torch.testing.assert_close(a.weights, b.weights)


def test_gradcheck_of_the_joint_dual():
    rewards, features, final, resp, nxt = _episodes(2, 20, 3, seed=5)
    nxt = nxt[:-1]
    g = torch.Generator().manual_seed(1)
    eta = (0.5 + torch.rand(2, generator=g, dtype=F64)).requires_grad_(True)
    xi = torch.rand(2, generator=g, dtype=F64).requires_grad_(True)
    theta = torch.randn(2, features.shape[2], generator=g, dtype=F64).requires_grad_(True)

    def fn(eta, xi, theta):
        return sequential_hireps_dual(
            eta, xi, theta, rewards, features, final, resp, 0.5, 0.6, next_features=nxt
        )

    assert torch.autograd.gradcheck(fn, (eta, xi, theta))


@pytest.mark.parametrize("free", [[], [1], [0, 1, 2]])
def test_closed_form_hessian_matches_autograd(free):
    rewards, features, final, resp, _ = _episodes(3, 50, 3, seed=6)
    log_q = torch.full((3, 50), -math.log(50), dtype=F64)
    log_resp = torch.log(resp)
    kappa = torch.full((3,), 0.5, dtype=F64)
    problem, _ = _standardise(
        rewards, features, features[1:], final, log_q, log_resp, 0.5, kappa, ridge=0.01
    )
    problem = dataclasses.replace(problem, free=torch.tensor(free, dtype=torch.long))
    eta, theta = _least_squares_start(problem)
    xi = torch.full((3,), 0.3, dtype=F64)
    x = problem.pack(eta, xi, theta + 0.1)
    exact = torch.func.hessian(problem.dual)(x)
    assert_close(problem.hessian(x, exact=True), exact, atol=1e-9, rtol=1e-7)
    # the Newton Hessian floors only the log η curvature term η ∂g/∂η at 0
    diff = (problem.hessian(x) - exact)[:3, :3]
    assert_close(diff - torch.diag(diff.diagonal()), torch.zeros(3, 3, dtype=F64))
    assert (diff.diagonal() >= -1e-12).all()


def test_padding_options_with_zeros_changes_nothing():
    rewards, features, final, resp, _ = _episodes(2, 300, 3, seed=7)
    padded = torch.cat([resp, torch.zeros(2, 300, 2, dtype=F64)], 2)
    a = solve_sequential_hireps(rewards, features, final, resp, 0.5, 0.6)
    b = solve_sequential_hireps(rewards, features, final, padded, 0.5, 0.6)
    assert_close(b.weights[..., :3], a.weights)
    assert (b.weights[..., 3:] == 0).all()


def test_per_step_reward_shifts_leave_weights_unchanged():
    rewards, features, final, resp, _ = _episodes(3, 300, 2, seed=8)
    a = solve_sequential_hireps(rewards, features, final, resp, 0.5, 0.5)
    shift = torch.tensor([1e5, -3.0, 7e3], dtype=F64)[:, None]
    b = solve_sequential_hireps(rewards + shift, features, final + 2.0, resp, 0.5, 0.5)
    torch.testing.assert_close(b.weights, a.weights, atol=1e-9, rtol=1e-6)


def test_no_entropy_bound_and_single_option():
    rewards, features, final, _, _ = _episodes(3, 300, 1, seed=9)
    res = solve_sequential_hireps(rewards, features, final, None, 0.5, None)
    assert res.converged and res.weights.shape == (3, 300, 1)
    assert (res.xi == 0).all() and (res.entropy == 0).all()


@pytest.mark.parametrize(
    "change, match",
    [
        ({"rewards": torch.zeros(3)}, "rewards"),
        ({"features": torch.zeros(2, 3, 2)}, "features"),
        ({"final_rewards": torch.zeros(3)}, "final_rewards"),
        ({"responsibilities": torch.ones(2, 4, 2)}, "responsibilities"),
        ({"epsilon": -1.0}, "epsilon"),
        ({"kappa": [0.1, 0.2, 0.3]}, "kappa"),
        ({"next_features": torch.zeros(2, 4, 2)}, "next_features"),
        ({"sample_weights": torch.ones(5)}, "sample_weights"),
    ],
)
def test_bad_input_names_the_argument(change, match):
    args = {
        "rewards": torch.zeros(2, 4),
        "features": torch.ones(2, 4, 2),
        "final_rewards": torch.arange(4.0),
        "responsibilities": None,
        "epsilon": 0.5,
        "kappa": 0.5,
    }
    args.update(change)
    with pytest.raises(ValueError, match=match):
        solve_sequential_hireps(**args)


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e200, 1e300])
def test_any_finite_reward_scale_gives_the_same_weights(scale):
    """Rewards and final rewards of 1e-300 … 1e300 (squares under- or overflow) give the
    weights of the unit-scale problem; features of 1e∓200 likewise."""
    rewards, features, final, resp, successors = _episodes(3, 300, 2, seed=4)
    next_features = successors[:-1]
    kappa = 0.8 * _entropies(resp)
    base = solve_sequential_hireps(rewards, features, final, resp, 0.5, kappa, next_features)
    res = solve_sequential_hireps(
        rewards * scale, features, final * scale, resp, 0.5, kappa, next_features
    )
    assert res.converged
    assert_close(res.weights, base.weights, atol=1e-12, rtol=1e-8)
    f_scale = 1e-200 if scale > 1 else 1e200
    rescaled = [
        torch.cat([f[..., :1], f[..., 1:] * f_scale], -1) for f in (features, next_features)
    ]
    res = solve_sequential_hireps(rewards, rescaled[0], final, resp, 0.5, kappa, rescaled[1])
    assert res.converged
    assert_close(res.weights, base.weights, atol=1e-12, rtol=1e-8)
