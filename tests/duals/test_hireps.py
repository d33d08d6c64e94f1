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
    res = minimize(
        g,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"ftol": 1e-15, "gtol": 1e-11, "maxiter": 20000},
    )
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
    res = solve_hireps(
        returns.float(), phi.float(), resp.float() / resp.float().sum(1, True), 0.5, 0.6
    )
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


# -- the bound on the marginal over options (option_epsilon) ------------------------------------
def _option_marginal(weights: torch.Tensor) -> torch.Tensor:
    return weights.to(F64).sum(0)


@pytest.mark.parametrize("option_epsilon", [0.0, 1e-3, 0.02])
@pytest.mark.parametrize("bounded", [True, False])
def test_option_bound_constraints_are_met_exactly(option_epsilon, bounded):
    """KL = ε (per option for ε_o = 0), H ≤ κ, KL(p(o) ‖ q(o)) ≤ ε_o, features matched; ε_o = 0
    keeps p(o) = q(o) and every option's context-feature average."""
    returns, phi, resp = _problem(300, 5, seed=11)
    kappa = 0.7 * float(responsibility_entropy(resp)) if bounded else None
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        res = solve_hireps(returns, phi, resp, 0.5, kappa, option_epsilon=option_epsilon)
    p = res.weights.to(F64)
    q = resp / resp.shape[0]  # q_i p̃_io with uniform q
    assert res.converged
    assert_close(p.sum(), torch.tensor(1.0, dtype=F64))
    if bounded:
        assert res.entropy <= kappa * (1 + 1e-3)
    assert res.option_kl <= option_epsilon * (1 + 1e-3) + 1e-9
    assert_close(p.sum(1) @ phi, q.sum(1) @ phi, atol=1e-6, rtol=0)  # context features
    if option_epsilon == 0.0:
        assert_close(_option_marginal(p), q.sum(0), atol=1e-9, rtol=0)
        assert_close(p.T @ phi, q.T @ phi, atol=1e-6, rtol=0)  # per option
        log_ratio = torch.where(p > 0, torch.log(p) - torch.log(q), 0.0)
        kl_o = (p * log_ratio).sum(0) / q.sum(0)
        assert_close(kl_o, torch.full_like(kl_o, 0.5), rtol=1e-3, atol=0)
    else:
        assert abs(res.kl - 0.5) <= KL_TOL * 0.5
        paper = solve_hireps(returns, phi, resp, 0.5, kappa)
        if paper.option_kl > option_epsilon:  # the bound is active: the marginal moves less
            assert res.option_kl == pytest.approx(option_epsilon, rel=1e-3)


def test_option_bound_is_void_for_one_option_and_loose_bounds():
    returns, phi, _ = _problem(120, 1, seed=12)
    one = torch.ones(120, 1, dtype=F64)
    ref = solve_creps(returns, phi, 0.4)
    for option_epsilon in (0.0, 0.1):
        res = solve_hireps(returns, phi, one, 0.4, None, option_epsilon=option_epsilon)
        assert_close(res.weights[:, 0], ref.weights, atol=1e-8, rtol=0)
    returns, phi, resp = _problem(200, 4, seed=13)
    paper = solve_hireps(returns, phi, resp, 0.5, None)
    loose = solve_hireps(returns, phi, resp, 0.5, None, option_epsilon=10 * paper.option_kl)
    assert_close(loose.weights, paper.weights, atol=1e-8, rtol=0)


def test_option_bound_dual_gradients_and_hessians():
    """The reference dual passes gradcheck in (η, ξ, θ, λ, ζ); the solvers' closed-form Hessians
    equal torch.func.hessian of their standardised duals."""
    from dataclasses import replace

    from torch.func import hessian

    from torchreps.duals._option_marginal import _Problem, per_option_problem

    returns, phi, resp = _problem(40, 3, seed=14, zeros=False)
    x = torch.tensor([0.8, 0.3, 0.5], dtype=F64, requires_grad=True)  # η, ξ, ζ
    theta = torch.randn(4, dtype=F64, generator=torch.Generator().manual_seed(1))
    lam = torch.randn(3, dtype=F64, generator=torch.Generator().manual_seed(2))
    theta.requires_grad_(True)
    lam.requires_grad_(True)
    for option_epsilon in (0.0, 0.05):

        def g(x, theta, lam, option_epsilon=option_epsilon):
            return hireps_dual(
                x[0],
                x[1],
                theta,
                returns,
                phi,
                resp,
                0.5,
                0.6,
                option_lambda=lam,
                zeta=x[2],
                option_epsilon=option_epsilon,
            )

        assert torch.autograd.gradcheck(g, (x, theta, lam))
    gen = torch.Generator().manual_seed(3)
    n, o, f = 50, 4, 2
    log_resp = torch.log_softmax(2 * torch.randn(n, o, generator=gen, dtype=F64), 1)
    log_w = log_resp - math.log(n)
    r, feats = torch.randn(n, generator=gen, dtype=F64), torch.randn(n, f, generator=gen, dtype=F64)
    ridge = torch.full((f,), 0.1, dtype=F64)
    shared = _Problem(
        r, feats, log_w, log_resp, torch.logsumexp(log_w, 0), ridge, 0.5, 1.0, 0.05, 1
    )
    per = per_option_problem(r, feats, log_w, log_resp, ridge, 0.5, 1.0)
    for problem in (
        replace(shared, with_xi=True, with_zeta=True),
        replace(shared, with_xi=True),
        replace(per, with_xi=True),
        per,
    ):
        size = problem.pack(*_zeros(problem)).shape[0]
        point = 0.5 + torch.rand(size, generator=gen, dtype=F64)
        assert_close(problem.hessian(point), hessian(problem.dual)(point), atol=1e-10, rtol=1e-8)


def _zeros(problem):
    from torchreps.duals._option_marginal import _PerOptionProblem

    o, f = problem.n_options, problem.n_features
    if isinstance(problem, _PerOptionProblem):
        return torch.zeros(o, dtype=F64), 0.0, torch.zeros(o, f, dtype=F64)
    return 1.0, 0.0, 0.0, torch.zeros(f, dtype=F64), torch.zeros(o, problem.psi.shape[1], dtype=F64)


def test_option_epsilon_must_be_non_negative():
    returns, phi, resp = _problem(30, 2, seed=15)
    with pytest.raises(ValueError, match="option_epsilon"):
        solve_hireps(returns, phi, resp, 0.5, None, option_epsilon=-0.1)


def test_fixed_option_marginal_keeps_given_targets():
    """option_targets t_io: p(o) = Σ_i t_io and every option's feature average is that of
    q_i t_io, with KL(p(·|o) ‖ q(·|o)) = ε per option."""
    returns, phi, resp = _problem(300, 4, seed=16, zeros=False)
    g = torch.Generator().manual_seed(17)
    targets = torch.softmax(torch.randn(300, 4, generator=g, dtype=F64), 1) / 300
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        res = solve_hireps(
            returns, phi, resp, 0.5, None, option_epsilon=0.0, option_targets=targets
        )
    p = res.weights.to(F64)
    t = targets
    assert_close(p.sum(0), t.sum(0), atol=1e-9, rtol=0)
    assert_close(p.T @ phi, t.T @ phi, atol=1e-6, rtol=0)
    q = resp / 300
    p_cond, q_cond = p / p.sum(0), q / q.sum(0)
    kl_o = (p_cond * (torch.log(p_cond) - torch.log(q_cond))).sum(0)
    assert_close(kl_o, torch.full_like(kl_o, 0.5), rtol=1e-3, atol=0)
    with pytest.raises(ValueError, match="option_targets"):
        solve_hireps(
            returns, phi, resp, 0.5, None, option_epsilon=0.0, option_targets=targets[:, :2]
        )


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e200, 1e300])
def test_any_finite_return_scale_gives_the_same_answer(scale):
    """The dual is scale-invariant; returns of 1e-300 … 1e300 (whose squares under- or
    overflow) give the weights of the unit-scale problem, η and ξ scaled with them."""
    returns, phi, resp = _problem(400, 3, seed=2)
    kappa = 0.8 * float(responsibility_entropy(resp))
    base = solve_hireps(returns, phi, resp, 0.5, kappa)
    res = solve_hireps(returns * scale, phi, resp, 0.5, kappa)
    assert res.converged and res.kl == pytest.approx(0.5, rel=1e-3)
    assert_close(res.weights, base.weights, atol=1e-12, rtol=1e-8)
    assert res.eta == pytest.approx(base.eta * scale, rel=1e-6)
    assert res.xi == pytest.approx(base.xi * scale, rel=1e-6)


@pytest.mark.parametrize("scale", [1e-200, 1e200])
def test_any_finite_feature_scale_gives_the_same_weights(scale):
    returns, phi, resp = _problem(400, 3, seed=3)
    kappa = 0.8 * float(responsibility_entropy(resp))
    base = solve_hireps(returns, phi, resp, 0.5, kappa)
    scaled = torch.cat([phi[:, :1], phi[:, 1:] * scale], 1)
    res = solve_hireps(returns, scaled, resp, 0.5, kappa)
    assert res.converged
    assert_close(res.weights, base.weights, atol=1e-12, rtol=1e-8)
