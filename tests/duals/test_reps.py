"""Contextual and episodic REPS duals against properties and an independent scipy solution."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.special import logsumexp
from torch.testing import assert_close

from torchreps import ConvergenceWarning
from torchreps.duals import KL_TOL, creps_dual, reps_dual, solve_creps, solve_reps
from torchreps.duals import reps as reps_module
from torchreps.duals._blocked import column_range_of, column_sums, weighted_gram
from torchreps.duals.reps import _Problem, _standardise


def _problem(n: int, n_features: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, 2, generator=g, dtype=torch.float64)
    phi = torch.cat([torch.ones(n, 1, dtype=torch.float64), s, s[:, :1] * s[:, 1:]], 1)
    phi = phi[:, :n_features]
    returns = -((s - 0.3) ** 2).sum(1) + 0.3 * torch.randn(n, generator=g, dtype=torch.float64)
    return returns, phi


def _scipy_creps(returns, features, epsilon, q=None):
    """Independent float64 solution of the same dual: SLSQP-free L-BFGS-B on (log η, θ)."""
    r = returns.numpy().astype(np.float64)
    phi = features.numpy().astype(np.float64)
    n = len(r)
    logq = np.full(n, -math.log(n)) if q is None else np.log(q.numpy() / q.numpy().sum())
    phi_hat = np.exp(logq) @ phi
    r_scale = r.std() or 1.0
    rn = (r - r.max()) / r_scale

    def g(x):
        eta, theta = math.exp(x[0]), x[1:]
        z = (rn - phi @ theta) / eta + logq
        lse = logsumexp(z)
        p = np.exp(z - lse)
        val = eta * epsilon + theta @ phi_hat + eta * lse
        d_eta = epsilon + lse - p @ (z - logq)
        grad = np.concatenate([[d_eta * eta], phi_hat - p @ phi])
        return val, grad

    x0 = np.zeros(1 + phi.shape[1])
    res = minimize(
        g, x0, jac=True, method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000}
    )
    eta, theta = math.exp(res.x[0]), res.x[1:]
    z = (rn - phi @ theta) / eta + logq
    p = np.exp(z - logsumexp(z))
    return eta * r_scale, p


@pytest.mark.parametrize("n", [2, 10, 1000, 100_000, 1_000_000])
def test_reps_kl_equals_epsilon_for_any_n(n):
    g = torch.Generator().manual_seed(n)
    returns = torch.randn(n, generator=g, dtype=torch.float64)
    epsilon = 0.5 if n > 2 else 0.1
    res = solve_reps(returns, epsilon)
    assert res.converged
    assert abs(res.kl - epsilon) <= KL_TOL * epsilon
    assert_close(res.weights.sum(), torch.tensor(1.0, dtype=torch.float64))


@pytest.mark.parametrize("n", [1000, 100_000, 1_000_000])
def test_creps_kl_and_feature_match_large_n(n):
    returns, phi = _problem(n, 4, seed=n)
    res = solve_creps(returns, phi, 0.5)
    assert res.converged
    assert abs(res.kl - 0.5) <= KL_TOL * 0.5
    assert_close(res.weights @ phi, phi.mean(0), atol=1e-8, rtol=0)


@pytest.mark.parametrize("scale", [1e-12, 1e-6, 1.0, 1e6, 1e12])
def test_kl_exact_and_weights_invariant_across_return_scales(scale):
    returns, phi = _problem(500, 4, seed=1)
    ref = solve_creps(returns, phi, 0.3)
    res = solve_creps(returns * scale, phi, 0.3)
    assert res.converged
    assert abs(res.kl - 0.3) <= KL_TOL * 0.3
    assert_close(res.weights, ref.weights, rtol=1e-6, atol=1e-12)
    assert res.eta == pytest.approx(ref.eta * scale, rel=1e-6)  # η scales with the returns
    assert_close(res.theta, ref.theta * scale, rtol=1e-5, atol=1e-9 * scale)


@pytest.mark.parametrize("offset", [-1e9, -1e3, 1e3, 1e9])
def test_shift_invariance(offset):
    returns, phi = _problem(500, 4, seed=2)
    ref = solve_creps(returns, phi, 0.3)
    res = solve_creps(returns + offset, phi, 0.3)
    assert res.converged and abs(res.kl - 0.3) <= KL_TOL * 0.3
    assert_close(res.weights, ref.weights, rtol=1e-5, atol=1e-10)


def test_equal_returns_give_uniform_weights_and_inactive_bound():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = solve_reps(torch.full((7,), 3.5), 0.1)
        _, phi = _problem(50, 3, seed=0)
        linear = phi @ torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
        res_lin = solve_creps(linear, phi, 0.1)  # returns explained exactly by V(s)
    for r in (res, res_lin):
        assert r.converged and r.kl == 0.0 and r.eta == 0.0
        assert_close(r.weights, torch.full_like(r.weights, 1.0 / len(r.weights)))


def test_greedy_limit_when_bound_exceeds_max_kl():
    res = solve_reps(torch.tensor([0.0, 1.0]), 10.0)  # max KL is log 2 < ε
    assert res.converged
    assert res.kl == pytest.approx(math.log(2))
    assert float(res.weights[1]) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(5))
def test_contextual_greedy_limit_is_the_best_feasible_mixture(seed):
    """ε above every feasible KL: p maximises E_p[R] subject to E_p[φ] = φ̂ alone (η = 0)."""
    g = torch.Generator().manual_seed(seed)
    n = 7
    s = torch.rand(n, generator=g, dtype=torch.float64)
    returns = torch.randn(n, generator=g, dtype=torch.float64)
    phi = torch.stack([torch.ones(n, dtype=torch.float64), s], 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = solve_creps(returns, phi, 10.0)
    assert res.converged and res.eta == 0.0 and res.kl <= 10.0
    assert_close(res.weights @ phi, phi.mean(0), atol=1e-9, rtol=0)
    # independent reference: with one non-constant feature the best feasible mixture is on at
    # most two samples on either side of the mean context; enumerate them all
    s_hat = float(s.mean())
    best = -math.inf
    for i in range(n):
        for j in range(n):
            if (s[i] - s_hat) * (s[j] - s_hat) <= 0 and s[i] != s[j]:
                w = float((s_hat - s[j]) / (s[i] - s[j]))  # weight of i, 1 − w of j
                best = max(best, w * float(returns[i]) + (1 - w) * float(returns[j]))
    assert float(res.weights @ returns) == pytest.approx(best, abs=1e-9)
    assert res.dual_value == pytest.approx(best, abs=1e-9)  # strong duality
    # θ is the LP multiplier: the support of p attains max_i R_i − V(s_i)
    slack = returns - phi @ res.theta
    assert_close(slack[res.weights > 1e-12], slack.max().expand(int((res.weights > 1e-12).sum())))


def test_near_the_greedy_limit_small_problems_converge():
    """ε close to the largest feasible KL (small N): Newton must not stall where p is one-hot."""
    failures = 0
    for seed in range(60):
        g = torch.Generator().manual_seed(seed)
        n = int(torch.randint(3, 30, (1,), generator=g))
        s = torch.rand(n, 2, generator=g, dtype=torch.float64)
        phi = torch.cat([torch.ones(n, 1, dtype=torch.float64), s], 1)
        returns = torch.randn(n, generator=g, dtype=torch.float64)
        for epsilon in (1.0, 2.0, 3.0):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                res = solve_creps(returns, phi, epsilon)
            failures += not res.converged
            if res.converged:
                assert res.kl <= epsilon * (1 + KL_TOL)
                assert_close(res.weights @ phi, phi.mean(0), atol=1e-6, rtol=0)
    assert failures <= 2  # of 180 (0 here; 18 with the usual fraction-to-boundary rule of 0.9)


def test_agrees_with_independent_scipy_solution():
    for n_features, eps, seed in [(1, 0.5, 0), (3, 0.2, 1), (4, 1.0, 2)]:
        returns, phi = _problem(400, n_features, seed)
        res = solve_creps(returns, phi, eps)
        eta_ref, p_ref = _scipy_creps(returns, phi, eps)
        assert res.eta == pytest.approx(eta_ref, rel=1e-6)
        assert_close(res.weights, torch.from_numpy(p_ref), rtol=1e-6, atol=1e-12)


def test_sample_weights_equal_duplicated_samples():
    returns, phi = _problem(60, 3, seed=3)
    counts = torch.randint(1, 4, (60,), generator=torch.Generator().manual_seed(0))
    res_w = solve_creps(returns, phi, 0.4, sample_weights=counts.double())
    res_dup = solve_creps(returns.repeat_interleave(counts), phi.repeat_interleave(counts, 0), 0.4)
    _, p_ref = _scipy_creps(returns, phi, 0.4, q=counts.double())
    per_sample = torch.zeros(60, dtype=torch.float64).index_add_(
        0, torch.arange(60).repeat_interleave(counts), res_dup.weights
    )
    torch.testing.assert_close(res_w.weights, per_sample, rtol=1e-6, atol=1e-12)
    torch.testing.assert_close(res_w.weights, torch.from_numpy(p_ref), rtol=1e-6, atol=1e-12)


def test_dual_gradients_pass_gradcheck_and_equal_constraint_violations():
    returns, phi = _problem(30, 3, seed=4)
    eta = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    theta = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64, requires_grad=True)
    r = returns.clone().requires_grad_()
    q = torch.rand(30, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) + 0.1
    assert torch.autograd.gradcheck(
        lambda e, t, rr: creps_dual(e, t, rr, phi, 0.3, q), (eta, theta, r)
    )
    assert torch.autograd.gradgradcheck(
        lambda e, t: creps_dual(e, t, returns, phi, 0.3), (eta, theta)
    )
    assert torch.autograd.gradcheck(lambda e: reps_dual(e, returns, 0.3), (eta,))
    # ∂g/∂η = ε − KL(p‖q) and ∂g/∂θ = φ̂ − Σ p φ at any point
    g = creps_dual(eta, theta, returns, phi, 0.3)
    d_eta, d_theta = torch.autograd.grad(g, (eta, theta))
    log_p = torch.log_softmax((returns - phi @ theta) / eta, 0).detach()
    p = log_p.exp()
    assert_close(d_eta, 0.3 - (p * (log_p + math.log(30))).sum())
    assert_close(d_theta, phi.mean(0) - p @ phi)


def test_closed_form_hessian_equals_autograd_hessian():
    returns, phi = _problem(80, 4, seed=5)
    log_q = torch.log_softmax(torch.randn(80, dtype=torch.float64), 0)
    problem, _ = _standardise(returns, phi, log_q, 0.5, 0.01, None)
    x = torch.tensor([0.8, 0.3, -0.4, 0.2], dtype=torch.float64)
    expected = torch.func.hessian(problem.dual)(x)
    torch.testing.assert_close(problem.hessian(x), expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("n_features", [0, 1, 4])  # none (episodic), a constant only, contextual
def test_fused_derivatives_equal_autograd_of_the_dual(weighted, n_features):
    returns, phi = _problem(300, max(n_features, 1), seed=11)
    phi = phi[:, :n_features]
    g = torch.Generator().manual_seed(12)
    log_q = (
        torch.log_softmax(torch.randn(300, generator=g, dtype=torch.float64), 0)
        if weighted
        else torch.full((300,), -math.log(300), dtype=torch.float64)
    )
    problem, _ = _standardise(returns, phi, log_q, 0.4, 0.01, None)
    assert problem.uniform == (not weighted)
    x = torch.cat([torch.tensor([0.6]), 0.3 * torch.randn(problem.n_free, generator=g)]).double()
    value, grad, hess = problem.derivatives(x)
    assert_close(value, problem.dual(x), rtol=1e-13, atol=1e-13)
    assert_close(grad, torch.func.grad(problem.dual)(x), rtol=1e-11, atol=1e-13)
    assert_close(hess, torch.func.hessian(problem.dual)(x), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n", [1_000, 100_000])
def test_autograd_and_fused_derivatives_reach_the_same_solution(n):
    returns, phi = _problem(n, 4, seed=13)
    fused = solve_creps(returns, phi, 0.3)
    reference = solve_creps(returns, phi, 0.3, derivatives="autograd")
    assert fused.converged and reference.converged
    assert abs(fused.eta - reference.eta) <= 1e-10 * reference.eta
    assert_close(fused.weights, reference.weights, rtol=1e-9, atol=1e-15)
    assert_close(fused.theta, reference.theta, rtol=1e-8, atol=1e-10)


def test_lazy_hessians_reach_the_exact_newton_solution(monkeypatch):
    """Chord steps (Hessians kept while the gradient contracts 100-fold, the warm start's
    Hessian for the first full step) end where Newton with a fresh Hessian at every step ends."""
    returns, phi = _problem(200_000, 4, seed=14)
    hessians = []
    derivatives = _Problem.lazy_derivatives

    def spy(self, x):
        value, grad, hessian = derivatives(self, x)
        hessians.append([self.data.shape[0], False])
        entry = hessians[-1]

        def counted():
            entry[1] = True
            return hessian()

        return value, grad, counted

    monkeypatch.setattr(_Problem, "lazy_derivatives", spy)
    lazy = solve_creps(returns, phi, 0.5)
    # some steps reused a Hessian, e.g. the first one on all samples (the warm start's)
    first_full = next(i for i, (rows, _) in enumerate(hessians) if rows == 200_000)
    assert not hessians[first_full][1] and not all(used for _, used in hessians)
    monkeypatch.setattr(reps_module, "_REUSE_RATIO", None)
    newton = reps_module.minimize_newton

    def fresh_start(*args, hessian0=None, **kwargs):
        return newton(*args, **kwargs)

    monkeypatch.setattr(reps_module, "minimize_newton", fresh_start)
    hessians.clear()
    exact = solve_creps(returns, phi, 0.5)
    # a fresh Hessian at every iterate but the last of each run (only checked for convergence)
    rows = [r for r, _ in hessians]
    ends = {i for i in range(len(rows)) if i + 1 == len(rows) or rows[i + 1] != rows[i]}
    assert all(used for i, (_, used) in enumerate(hessians) if i not in ends)
    assert lazy.converged and exact.converged
    assert abs(lazy.eta - exact.eta) <= 1e-9 * exact.eta
    assert_close(lazy.weights, exact.weights, rtol=1e-8, atol=1e-16)
    assert_close(lazy.theta, exact.theta, rtol=1e-8, atol=1e-10)


def test_feature_seen_only_outside_the_warm_start_subset():
    """A column that is zero on every strided warm-start row still gets its constraint met."""
    n = 100_000
    returns, phi = _problem(n, 3, seed=15)
    rare = torch.zeros(n, 1, dtype=torch.float64)
    rare[1:400:5] = 1.0  # rows 1, 6, 11, ...: never on the stride-5 subset 0, 5, 10, ...
    phi = torch.cat([phi, rare], 1)
    returns = returns + 0.5 * rare[:, 0]
    res = solve_creps(returns, phi, 0.5)
    assert res.converged and abs(res.kl - 0.5) <= KL_TOL * 0.5
    assert_close(res.weights @ phi, phi.mean(0), atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    "shape", [(5, 3), (8191, 2), (8192, 3), (100_003, 4), (100_003, 41), (20_000, 0)]
)
def test_blocked_column_reductions_equal_torch(shape):
    x = torch.randn(*shape, dtype=torch.float64, generator=torch.Generator().manual_seed(16))
    lo, hi = column_range_of(x)
    assert torch.equal(lo, x.amin(0)) and torch.equal(hi, x.amax(0))
    assert_close(column_sums(x), x.sum(0), rtol=1e-12, atol=1e-9)
    w = torch.rand(shape[0], dtype=torch.float64, generator=torch.Generator().manual_seed(17))
    assert_close(weighted_gram(x, w), (x.T * w) @ x, rtol=1e-12, atol=1e-9)
    if shape[1]:
        for row in (0, shape[0] - 1):  # in a block and in the remainder rows
            y = x.clone()
            y[row, -1] = float("nan")
            assert torch.isnan(column_range_of(y)[1][-1]) and torch.isnan(column_range_of(y)[0][-1])


def test_float32_inputs_give_float32_weights():
    returns, phi = _problem(100, 3, seed=6)
    res = solve_creps(returns.float(), phi.float(), 0.5)
    assert res.weights.dtype == torch.float32 and res.converged


def test_ridge_shrinks_theta():
    returns, phi = _problem(200, 4, seed=7)
    free = solve_creps(returns, phi, 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ridged = solve_creps(returns, phi, 0.5, ridge=10.0)
    assert ridged.converged and abs(ridged.kl - 0.5) <= KL_TOL * 0.5
    # the ridge trades feature matching for a smaller θ: φ̂ − Σ p φ = −2ρθ at the optimum
    assert_close(phi.mean(0) - ridged.weights @ phi, -20.0 * ridged.theta, atol=1e-8, rtol=1e-6)
    assert float(ridged.theta[1:].norm()) < float(free.theta[1:].norm())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"returns": torch.tensor([0.0, float("nan")])}, "returns"),
        ({"returns": torch.tensor([0.0, float("inf")])}, "returns"),
        ({"returns": torch.zeros(0)}, "returns"),
        ({"returns": torch.zeros(3, 1)}, "returns"),
        ({"epsilon": 0.0}, "epsilon"),
        ({"epsilon": -1.0}, "epsilon"),
        ({"epsilon": float("nan")}, "epsilon"),
        ({"features": torch.ones(4, 2)}, "features"),
        ({"features": torch.full((3, 2), float("nan"))}, "features"),
        ({"sample_weights": torch.tensor([1.0, -1.0, 1.0])}, "sample_weights"),
        ({"sample_weights": torch.ones(2)}, "sample_weights"),
        ({"ridge": -1.0}, "ridge"),
        ({"derivatives": "numeric"}, "derivatives"),
    ],
)
def test_bad_input_names_the_argument(kwargs, match):
    args = {"returns": torch.tensor([0.0, 1.0, 2.0]), "features": torch.ones(3, 2), "epsilon": 0.5}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve_creps(**args)


def test_nonconvergence_is_reported_not_silent():
    returns, phi = _problem(100, 4, seed=8)
    with pytest.warns(ConvergenceWarning):
        res = solve_creps(returns, phi, 0.5, max_iter=1)
    assert not res.converged


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(3, 300),
    log_scale=st.floats(-8, 8),
    epsilon=st.floats(0.01, 4.0),  # up to the greedy limit of small problems
    seed=st.integers(0, 10_000),
)
def test_property_kl_bound_and_normalisation(n, log_scale, epsilon, seed):
    g = torch.Generator().manual_seed(seed)
    returns = torch.randn(n, generator=g, dtype=torch.float64).exp() * 10.0**log_scale
    phi = torch.cat([torch.ones(n, 1), torch.rand(n, 2, generator=g)], 1).double()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        res = solve_creps(returns, phi, epsilon)
    assert_close(res.weights.sum(), torch.tensor(1.0, dtype=torch.float64))
    assert (res.weights >= 0).all()
    warned = any(issubclass(w.category, ConvergenceWarning) for w in caught)
    assert warned == (not res.converged)  # never a silent failure, never a spurious warning
    if res.converged:
        assert res.kl <= epsilon * (1 + KL_TOL)
        inactive = res.eta < 1e-8 * float(returns.std())
        assert abs(res.kl - epsilon) <= KL_TOL * epsilon or inactive
        assert_close(res.weights @ phi, phi.mean(0), atol=1e-6 * float(phi.std(0).max()), rtol=0)


@pytest.mark.parametrize("n", [500, 100_000])
def test_collinear_features_give_the_weights_of_the_independent_ones(n):
    """A duplicated column and a linear combination add no constraint: same weights and KL.
    (The Hessian is singular; its flat directions are regularised, the others solved.)"""
    returns, phi = _problem(n, 4, seed=21)
    redundant = torch.cat([phi, phi[:, 1:2], 2.0 * phi[:, 2:3] - 0.5 * phi[:, 3:4]], 1)
    independent = solve_creps(returns, phi, 0.4)
    res = solve_creps(returns, redundant, 0.4)
    assert res.converged and abs(res.kl - 0.4) <= 1e-7 * 0.4
    assert_close(res.weights, independent.weights, rtol=1e-7, atol=1e-14)
    assert_close(res.weights @ redundant, redundant.mean(0), rtol=0, atol=1e-9)


def test_ill_conditioned_features_are_solved_in_every_direction():
    """φ = [1, x, x + δy] (δ = 5e-7, Hessian condition number ~1e12) states the same constraints
    as [1, x, y]: the weights must agree, which needs the Newton step along the direction of
    curvature ~1e-12 too (a floor at 1e-12 of the largest eigenvalue leaves E_p[y] off by 1e-3)."""
    g = torch.Generator().manual_seed(23)
    n = 2000
    x, y = (torch.rand(n, generator=g, dtype=torch.float64) for _ in range(2))
    returns = torch.sin(3 * x) + y**2 + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    ones = torch.ones(n, dtype=torch.float64)
    res = solve_creps(returns, torch.stack([ones, x, x + 5e-7 * y], 1), 0.5)
    reference = solve_creps(returns, torch.stack([ones, x, y], 1), 0.5)
    assert res.converged and reference.converged
    assert abs(float(res.weights @ y - y.mean())) <= 1e-6
    assert_close(res.weights, reference.weights, rtol=1e-5, atol=1e-12)
    assert res.iterations <= 15


def test_numerically_collinear_features_stop_once_good_enough():
    """30 RBFs of bandwidth 3 on the unit cube are collinear to rounding: the dual keeps falling
    ever more slowly along a nearly flat direction. Newton stops once the constraints hold
    10x inside the tolerances and its steps no longer halve the gradient (not at max_iter)."""
    from torchreps.features import RBFFeatures

    g = torch.Generator().manual_seed(22)
    s = torch.rand(5000, 3, generator=g, dtype=torch.float64)
    noise = torch.randn(5000, generator=g, dtype=torch.float64)
    returns = -4.0 * ((s - 0.5) ** 2).sum(1) + 0.1 * noise
    phi = RBFFeatures(n_centers=30, seed=0, bandwidth=3.0).fit(s)(s)
    res = solve_creps(returns, phi, 0.5)
    assert res.converged and abs(res.kl - 0.5) <= 1e-4 * 0.5
    assert res.iterations <= 40
    assert_close(res.weights @ phi, phi.mean(0), rtol=0, atol=1e-7)


@pytest.mark.parametrize("n", [500, 100_000])
def test_constant_columns_anywhere_drop_out(n):
    """Constant columns (any value, any position, several runs of kept columns between them) add
    no constraint: the same weights and KL as without them, and θ = 0 there."""
    returns, phi = _problem(n, 4, seed=24)
    ones = torch.ones(n, 1, dtype=torch.float64)
    varying = phi[:, 1:]  # x, y, xy
    mixed = torch.cat([varying[:, :1], 3.0 * ones, varying[:, 1:], -7.5 * ones, ones], 1)
    reference = solve_creps(returns, varying, 0.4)
    res = solve_creps(returns, mixed, 0.4)
    assert res.converged and abs(res.kl - reference.kl) <= 1e-9
    assert_close(res.weights, reference.weights, rtol=1e-8, atol=1e-15)
    assert torch.equal(res.theta[[1, 4, 5]], torch.zeros(3, dtype=torch.float64))
    assert_close(res.theta[[0, 2, 3]], reference.theta, rtol=1e-7, atol=1e-9)


def _random_problems(count: int, seed: int):
    """Small random problems, many near the greedy limit (ε up to 4, N down to 2, polynomial
    features s, s², s³ that are nearly collinear, or Gaussian columns; return scales 1e-6…1e6
    with offsets up to 1e6; a third with random sample weights)."""
    rng = np.random.default_rng(seed)
    for trial in range(count):
        n, f = int(rng.choice([2, 5, 20, 100, 1000])), int(rng.integers(0, 7))
        eps = float(10 ** rng.uniform(-2, 0.6))
        g = torch.Generator().manual_seed(trial + 10_000 * seed)
        s = torch.rand(n, 3, generator=g, dtype=torch.float64)
        scale, offset = 10 ** rng.uniform(-6, 6), rng.uniform(-1e6, 1e6)
        noise = torch.randn(n, generator=g, dtype=torch.float64)
        returns = offset + scale * (torch.sin(5 * s[:, 0]) - (s[:, 1:] ** 2).sum(1) + 0.3 * noise)
        if trial % 2 == 0:
            columns = [s[:, j % 3] ** (1 + j // 3) for j in range(f)]
        else:
            columns = [torch.randn(n, generator=g, dtype=torch.float64) for _ in range(f)]
        phi = torch.stack([torch.ones(n, dtype=torch.float64), *columns][: max(f, 1)], 1)
        phi = phi if f else phi[:, :0]
        q = torch.rand(n, generator=g, dtype=torch.float64) if trial % 3 == 0 else None
        yield returns, phi, eps, q


def test_random_problems_near_the_greedy_limit_all_converge():
    """1,500 small problems: every one converges (the linear program of the greedy limit is
    tried as soon as η' < 1e-6 with KL < ε, and kept only if its KL is within the bound)."""
    failed = []
    for k, (returns, phi, eps, q) in enumerate(_random_problems(1500, seed=1)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = solve_creps(returns, phi, eps, sample_weights=q)
        qn = torch.full_like(returns, 1.0 / len(returns)) if q is None else q / q.sum()
        mismatch = float(((res.weights - qn) @ phi).abs().max()) if phi.shape[1] else 0.0
        if not res.converged or res.kl > eps * (1 + KL_TOL) or mismatch > 1e-6:
            failed.append((k, len(returns), phi.shape[1], eps, res.kl, mismatch))
    assert not failed


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e-100, 1e100, 1e200, 1e300])
def test_weights_are_invariant_to_the_returns_scale_over_float64s_range(scale):
    """An absolute threshold or a square of the returns would underflow or overflow here."""
    g = torch.Generator().manual_seed(0)
    returns = torch.randn(500, dtype=torch.float64, generator=g)
    contexts = torch.rand(500, 2, dtype=torch.float64, generator=g)
    phi = torch.cat([torch.ones(500, 1, dtype=torch.float64), contexts], 1)
    for solve, args in ((solve_reps, ()), (solve_creps, (phi,))):
        ref = solve(returns, *args, 0.5)
        res = solve(returns * scale, *args, 0.5)
        assert res.converged and abs(res.kl - 0.5) <= 1e-3 * 0.5
        torch.testing.assert_close(res.weights, ref.weights, rtol=1e-9, atol=1e-12)
        assert res.eta == pytest.approx(ref.eta * scale, rel=1e-9)


def test_returns_spanning_float64s_whole_range_give_the_scaled_answer():
    wide = solve_reps(torch.tensor([-1e308, 0.0, 1e308], dtype=torch.float64), 0.5)
    unit = solve_reps(torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64), 0.5)
    torch.testing.assert_close(wide.weights, unit.weights, rtol=1e-9, atol=1e-12)


def test_lists_and_returns_that_require_grad_are_accepted():
    g = torch.Generator().manual_seed(1)
    returns = torch.randn(50, dtype=torch.float64, generator=g)
    phi = torch.rand(50, 2, dtype=torch.float64, generator=g)
    ref = solve_creps(returns, phi, 0.5)
    for r, f in ((returns.tolist(), phi.tolist()), (returns.requires_grad_(), phi)):
        res = solve_creps(r, f, 0.5)
        torch.testing.assert_close(res.weights, ref.weights)
        assert not res.weights.requires_grad


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e-160, 1e160, 1e300])
def test_feature_columns_of_any_scale_give_the_same_weights(scale):
    g = torch.Generator().manual_seed(2)
    returns = torch.randn(800, dtype=torch.float64, generator=g)
    ones = torch.ones(800, 1, dtype=torch.float64)
    contexts = torch.rand(800, 2, dtype=torch.float64, generator=g)
    ref = solve_creps(returns, torch.cat([ones, contexts], 1), 0.5)
    res = solve_creps(returns, torch.cat([ones, scale * contexts], 1), 0.5)
    assert res.converged
    torch.testing.assert_close(res.weights, ref.weights, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(res.theta[1:] * scale, ref.theta[1:], rtol=1e-7, atol=0)


@pytest.mark.parametrize("n", [2, 7, 1000, 100_000])
@pytest.mark.parametrize("epsilon", [0.01, 0.5, 3.0, 20.0])
@pytest.mark.parametrize("log_scale", [-200.0, 0.0, 150.0])
def test_episodic_fast_path_equals_the_general_solver(n, epsilon, log_scale):
    """Episodic REPS (no feature, or one constant column, uniform q) takes a scalar Newton path;
    unit sample weights send the same problem down the general path: same answer."""
    g = torch.Generator().manual_seed(n)
    returns = 10.0**log_scale * (3.0 + torch.randn(n, generator=g, dtype=torch.float64) ** 3)
    fast = solve_reps(returns, epsilon)
    constant = solve_creps(returns, torch.full((n, 1), 2.0, dtype=torch.float64), epsilon)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the general path may warn where the fast one does too
        general = solve_reps(returns, epsilon, sample_weights=torch.ones(n, dtype=torch.float64))
    assert fast.converged == general.converged
    for res in (fast, constant):
        torch.testing.assert_close(res.weights, general.weights, rtol=1e-6, atol=1e-12 / n)
        assert abs(res.kl - general.kl) <= 1e-6 * epsilon
        assert math.isclose(res.eta, general.eta, rel_tol=1e-5, abs_tol=1e-300)
        assert math.isclose(res.dual_value, general.dual_value, rel_tol=1e-9)
    assert constant.theta.shape == (1,)
    kl = float((fast.weights * torch.log(fast.weights * n)).nan_to_num().sum())
    assert abs(kl - fast.kl) <= 1e-9 + 1e-9 * epsilon
