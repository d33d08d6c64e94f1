"""HiREPS dual (Eq. 7–11) against properties, contextual REPS and an independent scipy solution."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.special import logsumexp
from torch.testing import assert_close

from torchreps import ConvergenceWarning
from torchreps.duals import KL_TOL, hireps_dual, responsibility_entropy, solve_creps, solve_hireps

F64 = torch.float64


def _problem(n: int, n_options: int, seed: int, zeros: bool = True):
    """Returns with two context features and responsibilities with some exact zeros."""
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, 2, generator=g, dtype=F64)
    phi = torch.cat([torch.ones(n, 1, dtype=F64), s, s[:, :1] * s[:, 1:]], 1)
    returns = -((s - 0.3) ** 2).sum(1) + 0.3 * torch.randn(n, generator=g, dtype=F64)
    logits = 2.0 * torch.randn(n, n_options, generator=g, dtype=F64)
    resp = torch.softmax(logits, 1)
    if zeros and n_options > 1:
        resp[: n // 5, 1:] = 0.0  # hard assignments: log 0 must be handled exactly
        resp[: n // 5, 0] = 1.0
        resp[n // 5 : n // 3, 0] = 0.0
        resp = resp / resp.sum(1, keepdim=True)
    return returns, phi, resp


def _scipy_hireps(returns, features, resp, epsilon, kappa):
    """Independent float64 solution of the same dual: L-BFGS-B on (η, ξ, θ) with bounds."""
    r = returns.numpy()
    phi = features.numpy()
    p_tilde = resp.numpy()
    n = len(r)
    scale = r.std() or 1.0
    rn = (r - r.max()) / scale
    mask = p_tilde > 0
    logp = np.where(mask, np.log(np.where(mask, p_tilde, 1.0)), 0.0)
    phi_hat = phi.mean(0)
    logq = -math.log(n)

    def z_of(x):
        eta, xi, theta = x[0], x[1], x[2:]
        adv = rn - phi @ theta
        return np.where(mask, logq + (1 + xi / eta) * logp + adv[:, None] / eta, -np.inf)

    def g(x):
        eta, xi, theta = x[0], x[1], x[2:]
        z = z_of(x)
        lse = logsumexp(z)
        p = np.exp(z - lse)
        adv = rn - phi @ theta
        val = eta * epsilon + xi * kappa + theta @ phi_hat + eta * lse
        d_eta = epsilon + lse - (p * (xi * logp + adv[:, None])).sum() / eta
        d_xi = kappa + (p * logp).sum()
        d_theta = phi_hat - p.sum(1) @ phi
        return val, np.concatenate([[d_eta, d_xi], d_theta])

    x0 = np.concatenate([[1.0, 0.0], np.zeros(phi.shape[1])])
    bounds = [(1e-8, None), (0.0, None)] + [(None, None)] * phi.shape[1]
    res = minimize(g, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"ftol": 1e-15, "gtol": 1e-11, "maxiter": 20000})  # fmt: skip
    z = z_of(res.x)
    return np.exp(z - logsumexp(z)), res.x[1] * scale, res.fun * scale + r.max()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_option_equals_contextual_reps(seed):
    returns, phi, _ = _problem(400, 1, seed)
    resp = torch.ones(400, 1, dtype=F64)
    for kappa in (None, 0.0, 0.3):
        res = solve_hireps(returns, phi, resp, 0.5, kappa)
        ref = solve_creps(returns, phi, 0.5)
        assert res.weights.shape == (400, 1)
        assert_close(res.weights[:, 0], ref.weights, atol=1e-8, rtol=1e-8)
        assert res.eta == pytest.approx(ref.eta, rel=1e-8)
        assert_close(res.theta[1:], ref.theta[1:], atol=1e-8, rtol=1e-8)
        assert res.kl == pytest.approx(ref.kl, abs=1e-8)
        assert res.dual_value == pytest.approx(ref.dual_value, rel=1e-8)
        assert res.xi == 0.0 and res.entropy == 0.0


@pytest.mark.parametrize("fraction", [0.9, 0.6])
def test_active_entropy_bound_constraints(fraction):
    returns, phi, resp = _problem(2000, 6, seed=3)
    kappa = fraction * float(responsibility_entropy(resp))
    res = solve_hireps(returns, phi, resp, 0.7, kappa)
    assert res.converged
    assert res.weights.shape == (2000, 6)
    assert_close(res.weights.sum(), torch.tensor(1.0, dtype=F64))
    assert abs(res.kl - 0.7) <= KL_TOL * 0.7
    assert res.xi > 0
    assert res.entropy == pytest.approx(kappa, rel=1e-3)
    # the achieved quantities recomputed from the weights alone
    p = res.weights
    support = p > 0
    kl = (p[support] * torch.log(p[support] / (resp[support] / 2000))).sum()
    assert float(kl) == pytest.approx(res.kl, rel=1e-9)
    ent = -(p[support] * torch.log(resp[support])).sum()
    assert float(ent) == pytest.approx(kappa, rel=1e-3)
    assert_close(p.sum(1) @ phi, phi.mean(0), atol=1e-8, rtol=0)
    assert (p[resp == 0] == 0).all()


def test_inactive_bound_gives_reps_weights_times_responsibilities():
    returns, phi, resp = _problem(1000, 4, seed=4)
    ref = solve_creps(returns, phi, 0.5)
    for kappa in (None, math.inf, 10.0):
        res = solve_hireps(returns, phi, resp, 0.5, kappa)
        assert res.xi == 0.0
        assert_close(res.weights, ref.weights[:, None] * resp, atol=1e-10, rtol=1e-7)
        assert res.entropy == pytest.approx(float(responsibility_entropy(resp, ref.weights)))


@pytest.mark.parametrize("seed", [5, 6])
def test_agrees_with_independent_scipy_solution(seed):
    returns, phi, resp = _problem(300, 3, seed)
    kappa = 0.7 * float(responsibility_entropy(resp))
    res = solve_hireps(returns, phi, resp, 0.5, kappa)
    p_ref, xi_ref, value_ref = _scipy_hireps(returns, phi, resp, 0.5, kappa)
    assert res.dual_value == pytest.approx(value_ref, rel=1e-6)
    assert_close(res.weights, torch.from_numpy(p_ref), atol=1e-5, rtol=1e-3)
    assert res.xi == pytest.approx(xi_ref, rel=1e-3)


def test_shift_and_scale_of_returns():
    returns, phi, resp = _problem(500, 4, seed=7)
    kappa = 0.8 * float(responsibility_entropy(resp))
    base = solve_hireps(returns, phi, resp, 0.5, kappa)
    shifted = solve_hireps(returns + 1e6, phi, resp, 0.5, kappa)
    scaled = solve_hireps(returns * 1e-9, phi, resp, 0.5, kappa)
    assert_close(shifted.weights, base.weights, atol=1e-9, rtol=1e-6)
    assert_close(scaled.weights, base.weights, atol=1e-10, rtol=1e-7)
    assert scaled.eta == pytest.approx(base.eta * 1e-9, rel=1e-6)
    assert scaled.xi == pytest.approx(base.xi * 1e-9, rel=1e-6)


def test_dual_value_and_gradient_are_the_constraint_violations():
    returns, phi, resp = _problem(200, 3, seed=8)
    kappa = 0.6
    res = solve_hireps(returns, phi, resp, 0.5, kappa)
    x = torch.tensor([res.eta, res.xi], dtype=F64, requires_grad=True)
    theta = res.theta.clone().requires_grad_(True)
    g = hireps_dual(x[0], x[1], theta, returns, phi, resp, 0.5, kappa)
    assert float(g.detach()) == pytest.approx(res.dual_value, rel=1e-10)
    g.backward()
    assert abs(float(x.grad[0])) <= 1e-6  # ε − KL
    assert abs(float(x.grad[1])) <= 1e-6 or res.xi == 0  # κ − H
    assert float(theta.grad.abs().max()) <= 1e-7


def test_dual_gradcheck_with_zero_responsibilities():
    returns, phi, resp = _problem(40, 3, seed=9)
    eta = torch.tensor(0.3, dtype=F64, requires_grad=True)
    xi = torch.tensor(0.2, dtype=F64, requires_grad=True)
    theta = torch.randn(phi.shape[1], dtype=F64, generator=torch.Generator().manual_seed(0))
    theta.requires_grad_(True)

    def fn(eta, xi, theta):
        return hireps_dual(eta, xi, theta, returns, phi, resp, 0.5, 0.6)

    assert torch.isfinite(fn(eta, xi, theta))
    assert torch.autograd.gradcheck(fn, (eta, xi, theta))
    assert torch.autograd.gradgradcheck(fn, (eta, xi, theta))


def test_float32_inputs_give_float32_weights():
    returns, phi, resp = _problem(300, 3, seed=10)
    res = solve_hireps(returns.float(), phi.float(), resp.float() / resp.float().sum(1, True),
                       0.5, 0.6)  # fmt: skip
    assert res.weights.dtype == torch.float32
    assert res.converged


def test_infeasible_entropy_bound_warns():
    returns, phi, resp = _problem(300, 4, seed=11, zeros=False)
    with pytest.warns(ConvergenceWarning):
        res = solve_hireps(returns, phi, resp, 0.05, 1e-3, max_iter=30)
    assert not res.converged


def test_no_warning_when_converged():
    returns, phi, resp = _problem(300, 4, seed=12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert solve_hireps(returns, phi, resp, 0.5, 0.5).converged


@pytest.mark.parametrize(
    "change, match",
    [
        ({"returns": torch.tensor([1.0, math.nan, 0.0])}, "returns"),
        ({"epsilon": 0.0}, "epsilon"),
        ({"kappa": -1.0}, "kappa"),
        ({"responsibilities": torch.ones(3, 2)}, "responsibilities"),
        ({"responsibilities": torch.ones(4, 1)}, "responsibilities"),
        ({"responsibilities": torch.tensor([[1.5, -0.5]] * 3)}, "responsibilities"),
        ({"features": torch.ones(2, 1)}, "features"),
        ({"ridge": -1.0}, "ridge"),
    ],
)
def test_bad_input_names_the_argument(change, match):
    args = {
        "returns": torch.tensor([1.0, 2.0, 0.0]),
        "features": torch.ones(3, 1),
        "responsibilities": torch.full((3, 2), 0.5),
        "epsilon": 0.5,
        "kappa": 0.5,
        "ridge": 0.0,
    }
    args.update(change)
    with pytest.raises(ValueError, match=match):
        solve_hireps(**args)
