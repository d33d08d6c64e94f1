"""LinearGaussianPolicy against torch.distributions and closed-form weighted ML."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch.distributions import MultivariateNormal, kl_divergence
from torch.testing import assert_close

from torchreps.policies import LinearGaussianPolicy


def _random_policy(context_dim=2, param_dim=3, seed=0) -> LinearGaussianPolicy:
    g = torch.Generator().manual_seed(seed)
    pol = LinearGaussianPolicy(context_dim, param_dim)
    L = torch.randn(param_dim, param_dim, generator=g, dtype=torch.float64)
    pol.a.copy_(torch.randn(param_dim, generator=g, dtype=torch.float64))
    pol.A.copy_(torch.randn(param_dim, context_dim, generator=g, dtype=torch.float64))
    cov = L @ L.T + 0.1 * torch.eye(param_dim, dtype=torch.float64)
    pol.cov.copy_(cov)
    pol.scale_tril.copy_(torch.linalg.cholesky(cov))
    return pol


def test_log_prob_entropy_kl_match_torch_distributions():
    pol, other = _random_policy(seed=0), _random_policy(seed=1)
    s = torch.rand(20, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    w = pol.sample(s, generator=torch.Generator().manual_seed(3))
    ref = MultivariateNormal(pol.mean(s), pol.cov)
    assert_close(pol.log_prob(s, w), ref.log_prob(w))
    assert_close(pol.entropy(), ref.entropy()[0])
    ref_other = MultivariateNormal(other.mean(s), other.cov)
    assert_close(pol.kl(other, s), kl_divergence(ref, ref_other).mean())
    assert_close(pol.kl(pol, s), torch.tensor(0.0, dtype=torch.float64), atol=1e-12, rtol=0)


def test_samples_have_the_policy_moments():
    pol = _random_policy(context_dim=0, param_dim=3, seed=4)
    w = pol.sample(200_000, generator=torch.Generator().manual_seed(5))
    assert_close(w.mean(0), pol.a, atol=0.02, rtol=0)
    assert_close(torch.cov(w.T), pol.cov, atol=0.05, rtol=0.02)


def test_batched_leading_dimensions():
    pol = _random_policy()
    s = torch.rand(4, 5, 2, dtype=torch.float64)
    w = pol.sample(s)
    assert w.shape == (4, 5, 3) and pol.log_prob(s, w).shape == (4, 5)


def test_weighted_fit_equals_closed_form_weighted_least_squares():
    g = torch.Generator().manual_seed(6)
    n = 500
    s = torch.rand(n, 2, generator=g, dtype=torch.float64)
    omega = s @ torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.0, 1.0]], dtype=torch.float64) + 0.1
    omega = omega + 0.2 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    w = torch.rand(n, generator=g, dtype=torch.float64)
    pol = LinearGaussianPolicy(2, 3, ridge=0.0, covariance_estimate="reliability")
    pol.fit(s, omega, w)
    lev = LinearGaussianPolicy(2, 3, ridge=0.0, covariance_estimate="leverage").fit(s, omega, w)
    # numpy reference: weighted least squares and the two weighted covariance normalisations
    X = np.hstack([np.ones((n, 1)), s.numpy()])
    W = np.diag(w.numpy() / w.numpy().sum())
    beta = np.linalg.solve(X.T @ W @ X, X.T @ W @ omega.numpy())
    resid = omega.numpy() - X @ beta
    wn = w.numpy() / w.numpy().sum()
    cov = (resid.T * wn) @ resid / (1.0 - (wn**2).sum())
    hat = X @ np.linalg.solve(X.T @ W @ X, X.T @ W)  # the weighted hat matrix
    cov_lev = (resid.T * wn) @ resid / (1.0 - wn @ np.diag(hat))
    for fitted in (pol, lev):
        assert_close(fitted.a, torch.from_numpy(beta[0]))
        assert_close(fitted.A, torch.from_numpy(beta[1:].T))
    assert_close(pol.cov, torch.from_numpy(cov))
    assert_close(lev.cov, torch.from_numpy(cov_lev))


def test_uniform_weights_give_the_unbiased_sample_covariance():
    g = torch.Generator().manual_seed(7)
    omega = torch.randn(40, 2, generator=g, dtype=torch.float64)
    for estimate in ("reliability", "leverage"):  # both are 1 − 1/n for a plain mean
        pol = LinearGaussianPolicy(0, 2, covariance_estimate=estimate)
        pol.fit(40, omega, torch.ones(40))
        assert_close(pol.a, omega.mean(0))
        assert_close(pol.cov, torch.cov(omega.T))


def _monte_carlo_fits(estimate: str, reps: int = 3000, seed: int = 10):
    """Fit N(a + A s, Σ) to ``reps`` data sets ω_i = a* + A* s_i + e_i, e_i ~ N(0, Σ*), with the
    contexts and (REPS-like, very unequal) weights held fixed, the previous covariance Σ_old = Σ*;
    returns Σ*, the fitted covariances and the weights."""
    g = torch.Generator().manual_seed(seed)
    n, d_s, d = 60, 2, 6
    s = 2 * torch.rand(n, d_s, generator=g, dtype=torch.float64) - 1
    w = torch.exp(1.5 * torch.randn(n, generator=g, dtype=torch.float64))  # ESS ≈ 10 of 60
    L = torch.randn(d, d, generator=g, dtype=torch.float64) / d**0.5
    L = L + torch.eye(d, dtype=torch.float64)
    cov_true = L @ L.T
    mean = s @ torch.randn(d_s, d, generator=g, dtype=torch.float64) + 1.0
    covs = []
    for _ in range(reps):
        omega = mean + torch.randn(n, d, generator=g, dtype=torch.float64) @ L.T
        pol = LinearGaussianPolicy(d_s, d, cov=cov_true, covariance_estimate=estimate)
        covs.append(pol.fit(s, omega, w).cov)
    return cov_true, torch.stack(covs), w


def test_leverage_corrected_covariance_is_unbiased_under_weighted_sampling():
    """E[Σ̂] = Σ for fixed weights (Monte Carlo, 3000 data sets); the 1 − Σ w̃² normalisation,
    which ignores the d_s coefficients per output of the regressed mean, is biased low."""
    cov_true, covs, _ = _monte_carlo_fits("leverage")
    mean_cov = covs.mean(0)
    se = covs.std(0) / covs.shape[0] ** 0.5
    assert float(((mean_cov - cov_true).abs() / se).max()) < 4.5  # within MC error, every entry
    assert_close(torch.diagonal(mean_cov), torch.diagonal(cov_true), rtol=0.03, atol=0)
    _, covs_rel, _ = _monte_carlo_fits("reliability")
    ratio = torch.diagonal(covs_rel.mean(0)) / torch.diagonal(cov_true)
    assert float(ratio.max()) < 0.9  # about 20 % too small here


def test_guarded_covariance_loses_no_entropy_to_sampling_noise():
    """With weights that carry no information about ω and Σ_old = Σ, the guarded estimate keeps
    E[log det Σ̂] = log det Σ_old to second order: here within a fifth of the loss the unguarded,
    leverage-corrected (unbiased) estimate suffers, and not below it."""
    cov_true, covs, _ = _monte_carlo_fits("guarded", reps=1500)
    logdet_true = float(torch.logdet(cov_true))
    change = torch.logdet(covs) - logdet_true  # 2 × entropy change per update
    se = float(change.std()) / change.shape[0] ** 0.5
    _, covs_lev, _ = _monte_carlo_fits("leverage", reps=1500)
    loss_lev = float((torch.logdet(covs_lev) - logdet_true).mean())
    assert loss_lev < -1.0  # the unbiased covariance still loses > 0.5 nats per update
    assert abs(float(change.mean())) < 0.2 * abs(loss_lev) + 3 * se
    assert float(change.mean()) > -3 * se


def test_ridge_acts_on_A_only():
    g = torch.Generator().manual_seed(8)
    s = torch.rand(100, 1, generator=g, dtype=torch.float64)
    omega = 3.0 * s + 2.0
    pol = LinearGaussianPolicy(1, 1, ridge=1e6).fit(s, omega, torch.ones(100))
    assert abs(float(pol.A)) < 1e-3
    assert_close(pol.a, omega.mean(0), atol=1e-3, rtol=0)  # a is not shrunk towards zero


def test_eigenvalue_floor_keeps_cholesky_defined():
    s = torch.rand(10, 2, dtype=torch.float64)
    omega = torch.zeros(10, 3, dtype=torch.float64)  # no spread at all
    pol = LinearGaussianPolicy(2, 3, min_eigenvalue=1e-6, covariance_estimate="leverage")
    pol.fit(s, omega, torch.rand(10))
    assert torch.linalg.eigvalsh(pol.cov).min() >= 1e-6 * (1 - 1e-9)
    assert torch.isfinite(pol.log_prob(s, omega)).all()


def test_state_dict_round_trip_and_dtype_move():
    pol = _random_policy(seed=9)
    clone = LinearGaussianPolicy(2, 3)
    clone.load_state_dict(pol.state_dict())
    s = torch.rand(5, 2, dtype=torch.float64)
    assert_close(clone.mean(s), pol.mean(s))
    assert_close(clone.cov, pol.cov)
    pol32 = pol.to(torch.float32)
    assert pol32.a.dtype == torch.float32 and pol32.sample(s).dtype == torch.float32


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda p: p.mean(torch.zeros(3, 5)), "contexts"),
        (lambda p: p.fit(torch.zeros(3, 2), torch.zeros(3, 4), torch.ones(3)), "params"),
        (lambda p: p.fit(torch.zeros(3, 2), torch.zeros(3, 3), torch.ones(2)), "weights"),
        (lambda p: p.fit(torch.zeros(3, 2), torch.zeros(3, 3), -torch.ones(3)), "weights"),
        (
            lambda p: p.fit(torch.zeros(3, 2), torch.full((3, 3), float("nan")), torch.ones(3)),
            "finite",
        ),
        (lambda p: p.fit(torch.zeros(0, 2), torch.zeros(0, 3), torch.ones(0)), "params"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call(LinearGaussianPolicy(2, 3))


def test_entropy_loss_bound_scales_the_fit_to_lose_exactly_gamma():
    """A fit that would lose more than γ nats is scaled to lose exactly γ (same shape, same
    mean); a fit within the bound, or without one, is the plain weighted ML fit."""
    g = torch.Generator().manual_seed(3)
    s = torch.rand(40, 2, generator=g, dtype=torch.float64)
    omega = 0.05 * torch.randn(40, 3, generator=g, dtype=torch.float64)  # far below Σ_old = I
    w = torch.rand(40, generator=g, dtype=torch.float64)
    free = LinearGaussianPolicy(2, 3).fit(s, omega, w)
    bounded = LinearGaussianPolicy(2, 3, entropy_loss_bound=0.7).fit(s, omega, w)
    start = LinearGaussianPolicy(2, 3).entropy()
    assert float(start - free.entropy()) > 0.7
    assert_close(start - bounded.entropy(), torch.tensor(0.7, dtype=torch.float64))
    ratio = bounded.cov / free.cov
    assert_close(ratio, torch.full_like(ratio, float(ratio[0, 0])))
    assert_close(bounded.a, free.a)
    assert_close(bounded.A, free.A)
    loose = LinearGaussianPolicy(2, 3, entropy_loss_bound=1e3).fit(s, omega, w)
    assert_close(loose.cov, free.cov)


def test_constructor_validation():
    with pytest.raises(ValueError, match="entropy_loss_bound"):
        LinearGaussianPolicy(1, 2, entropy_loss_bound=-0.1)
    with pytest.raises(ValueError, match="param_dim"):
        LinearGaussianPolicy(1, 0)
    with pytest.raises(ValueError, match="covariance_estimate"):
        LinearGaussianPolicy(1, 2, covariance_estimate="ml")
    with pytest.raises(ValueError, match="mean"):
        LinearGaussianPolicy(1, 2, mean=torch.zeros(3))


def test_context_features_fit_a_quadratic_mean():
    """With ψ = CenteredQuadratic the weighted ML fit recovers a mean a + A ψ(s) exactly
    (noise-free samples), for batched contexts too, and round-trips through state_dict."""
    from torchreps.features import CenteredQuadratic

    g = torch.Generator().manual_seed(4)
    psi = CenteredQuadratic(torch.tensor([2.0, 0.75, 0.5]), torch.tensor([0.5, 0.25, 0.5]))
    s = torch.rand(200, 3, generator=g, dtype=torch.float64) + torch.tensor([1.5, 0.5, 0.0])
    z = (s - psi.center) / psi.scale
    assert_close(
        psi(s)[:, 3:], torch.stack([z[:, i] * z[:, j] for i in range(3) for j in range(i, 3)], -1)
    )
    a = torch.randn(2, generator=g, dtype=torch.float64)
    A = torch.randn(2, 9, generator=g, dtype=torch.float64)
    omega = a + psi(s) @ A.mT
    policy = LinearGaussianPolicy(3, 2, context_features=psi, ridge=0.0)
    assert policy.A.shape == (2, 9)
    policy.fit(s, omega, torch.rand(200, generator=g, dtype=torch.float64))
    assert_close(policy.a, a)
    assert_close(policy.A, A)
    assert_close(policy.mean(s.view(10, 20, 3)), omega.view(10, 20, 2))
    copy = LinearGaussianPolicy(3, 2, context_features=psi)
    copy.load_state_dict(policy.state_dict())
    assert_close(copy.mean(s), policy.mean(s))
    with pytest.raises(TypeError, match="context_features"):
        LinearGaussianPolicy(3, 2, context_features="quadratic")


def _weighted_kl(p: LinearGaussianPolicy, q: LinearGaussianPolicy, s, w) -> float:
    """Σ_i w̃_i KL(p(·|s_i) ‖ q(·|s_i)) by torch.distributions."""
    kl = kl_divergence(MultivariateNormal(p.mean(s), p.cov), MultivariateNormal(q.mean(s), q.cov))
    return float((w / w.sum()) @ kl)


def _projection_problem(seed=20):
    g = torch.Generator().manual_seed(seed)
    old, fit = _random_policy(seed=seed), _random_policy(seed=seed + 1)
    s = 2 * torch.rand(50, 2, generator=g, dtype=torch.float64) - 1
    w = torch.exp(torch.randn(50, generator=g, dtype=torch.float64))
    return old, fit, s, w


def test_trust_region_projection_meets_epsilon_with_the_geometric_mixture():
    """The projected policy has E_s KL(π* ‖ π_old) = ε (p-weighted contexts) and is the
    geometric mixture π_f^t π_old^(1−t) at every context: log π* − t log π_f − (1 − t) log π_old
    does not depend on ω."""
    old, fit, s, w = _projection_problem()
    proj = copy.deepcopy(fit)
    t, kl_fit = proj.project_onto_trust_region_(old, s, 0.5, weights=w)
    assert kl_fit == pytest.approx(_weighted_kl(fit, old, s, w), rel=1e-9)
    assert kl_fit > 0.5 and 0.0 < t < 1.0
    assert _weighted_kl(proj, old, s, w) == pytest.approx(0.5, rel=1e-8)
    omega = proj.sample(s.expand(7, 50, 2), generator=torch.Generator().manual_seed(0))
    gap = proj.log_prob(s, omega) - t * fit.log_prob(s, omega) - (1 - t) * old.log_prob(s, omega)
    assert float(gap.std(0).max()) < 1e-8 * float(gap.abs().max())  # constant in ω per context


def test_trust_region_projection_is_the_closest_policy_inside_the_trust_region():
    """No linear-Gaussian policy near π* with E_s KL(· ‖ π_old) ≤ ε is closer to the fit in
    E_s KL(· ‖ π_f): random perturbations, pulled back inside along the geometric path."""
    old, fit, s, w = _projection_problem(seed=30)
    proj = copy.deepcopy(fit)
    proj.project_onto_trust_region_(old, s, 0.5, weights=w)
    best = _weighted_kl(proj, fit, s, w)
    g = torch.Generator().manual_seed(1)
    worse = 0
    for _ in range(100):
        cand = copy.deepcopy(proj)
        cand.a.add_(0.05 * torch.randn(3, generator=g, dtype=torch.float64))
        cand.A.add_(0.05 * torch.randn(3, 2, generator=g, dtype=torch.float64))
        B = 0.05 * torch.randn(3, 3, generator=g, dtype=torch.float64)
        E = torch.linalg.matrix_exp(B + B.T)
        cov = E @ proj.cov @ E.T
        cand.cov.copy_(cov)
        cand.scale_tril.copy_(torch.linalg.cholesky(cov))
        cand.project_onto_trust_region_(old, s, 0.5, weights=w)  # feasible
        assert _weighted_kl(cand, old, s, w) <= 0.5 * (1 + 1e-8)
        worse += _weighted_kl(cand, fit, s, w) >= best - 1e-10
    assert worse == 100


def test_trust_region_projection_leaves_a_fit_inside_unchanged_and_validates():
    old, _, s, w = _projection_problem()
    fit = copy.deepcopy(old)
    fit.a.add_(0.01)
    t, kl_fit = copy.deepcopy(fit).project_onto_trust_region_(old, s, 0.5, weights=w)
    moved = copy.deepcopy(fit)
    moved.project_onto_trust_region_(old, s, 0.5)
    assert t == 1.0 and kl_fit < 0.5
    assert_close(moved.a, fit.a, rtol=0, atol=0)
    assert_close(moved.cov, fit.cov, rtol=0, atol=0)
    with pytest.raises(ValueError, match="epsilon"):
        fit.project_onto_trust_region_(old, s, 0.0)
    with pytest.raises(ValueError, match="weights"):
        fit.project_onto_trust_region_(old, s, 0.5, weights=w[:3])
