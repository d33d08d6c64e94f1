"""Hierarchical policy (Eq. 7, 9): mixture density, responsibilities, weighted ML, pruning."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal
from torch.testing import assert_close

from torchreps.policies import GaussianGating, HierarchicalPolicy, LinearGaussianPolicy

F64 = torch.float64


def _policy(seed: int = 0, num_options: int = 3) -> HierarchicalPolicy:
    g = torch.Generator().manual_seed(seed)
    options = []
    for _ in range(num_options):
        pol = LinearGaussianPolicy(
            1, 2, mean=3 * torch.randn(2, generator=g, dtype=F64), init_std=0.5
        )
        pol.A.copy_(torch.randn(2, 1, generator=g, dtype=F64))
        options.append(pol)
    gating = GaussianGating(
        1,
        num_options,
        prior=torch.rand(num_options, generator=g) + 0.2,
        means=torch.randn(num_options, 1, generator=g, dtype=F64),
    )
    return HierarchicalPolicy(1, 2, gating=gating, options=options)


def test_log_prob_matches_scipy_mixture():
    pol = _policy()
    g = torch.Generator().manual_seed(1)
    s = torch.randn(40, 1, generator=g, dtype=F64)
    omega = 3 * torch.randn(40, 2, generator=g, dtype=F64)
    gate = pol.gating.probs(s).numpy()
    dens = np.zeros(40)
    for o, opt in enumerate(pol.options):
        mu = opt.mean(s).numpy()
        for i in range(40):
            dens[i] += gate[i, o] * multivariate_normal(mu[i], opt.cov.numpy()).pdf(omega[i])
    assert_close(pol.log_prob(s, omega), torch.from_numpy(np.log(dens)), rtol=1e-10, atol=1e-10)


def test_responsibilities_in_log_space():
    pol = _policy()
    s = torch.zeros(3, 1, dtype=F64)
    omega = torch.tensor([[1e3, -1e3], [0.0, 0.0], [50.0, 50.0]], dtype=F64)  # densities underflow
    log_resp = pol.log_responsibilities(s, omega)
    assert torch.isfinite(log_resp).all()
    assert_close(pol.responsibilities(s, omega).sum(-1), torch.ones(3, dtype=F64))
    joint = pol.log_joint(s, omega)
    assert_close(log_resp, joint - torch.logsumexp(joint, -1, keepdim=True))


def test_sample_returns_options_and_option_conditional_params():
    pol = _policy()
    s = torch.full((30000, 1), 0.3, dtype=F64)
    omega, options = pol.sample(s, generator=torch.Generator().manual_seed(2))
    assert omega.shape == (30000, 2) and options.shape == (30000,)
    freq = torch.bincount(options, minlength=3).to(F64) / 30000
    assert_close(freq, pol.gating.probs(s[:1])[0], atol=0.012, rtol=0)
    for o, opt in enumerate(pol.options):
        rows = omega[options == o]
        # mean within ~5 standard errors of the option's mean (std 0.5)
        assert_close(rows.mean(0), opt.mean(s[:1])[0], atol=2.5 / rows.shape[0] ** 0.5, rtol=0)


def test_fit_equals_separate_option_fits_and_gating_fit():
    pol = _policy()
    g = torch.Generator().manual_seed(3)
    s = torch.rand(300, 1, generator=g, dtype=F64)
    omega = torch.randn(300, 2, generator=g, dtype=F64)
    w = torch.rand(300, 3, generator=g, dtype=F64)
    # each option is refitted from its own previous covariance (the guarded estimate's prior)
    refs = [copy.deepcopy(pol.options[o]).fit(s, omega, w[:, o]) for o in range(3)]
    gate = GaussianGating(1, 3, min_eigenvalue=pol.gating.min_eigenvalue).fit(s, w)
    pol.fit(s, omega, w)
    assert pol.num_options == 3
    for opt, ref in zip(pol.options, refs, strict=True):
        assert_close(opt.a, ref.a)
        assert_close(opt.A, ref.A)
        assert_close(opt.cov, ref.cov)
    assert_close(pol.gating.log_prior, gate.log_prior)
    assert_close(pol.gating.means, gate.means)


def test_fit_removes_options_under_the_prior_threshold():
    pol = _policy(num_options=4)
    g = torch.Generator().manual_seed(4)
    s = torch.rand(100, 1, generator=g, dtype=F64)
    omega = torch.randn(100, 2, generator=g, dtype=F64)
    w = torch.rand(100, 4, generator=g, dtype=F64)
    w[:, 1] *= 1e-6  # prior ≈ 4e-7 < 1e-4
    w[:, 3] = 0.0
    kept_a = pol.options[2].a.clone()
    pol.fit(s, omega, w)
    assert pol.num_options == 2
    assert pol.gating.num_options == 2
    assert_close(pol.gating.prior.sum(), torch.tensor(1.0, dtype=F64))
    assert not torch.equal(pol.options[1].a, kept_a)  # option 2 was refitted and kept
    assert pol.prune(threshold=0.99).numel() == 1  # the most probable option always stays


def test_option_with_all_weight_on_one_sample_keeps_its_parameters():
    pol = _policy()
    s = torch.rand(10, 1, generator=torch.Generator().manual_seed(5), dtype=F64)
    omega = torch.randn(10, 2, generator=torch.Generator().manual_seed(6), dtype=F64)
    w = torch.rand(10, 3, dtype=F64, generator=torch.Generator().manual_seed(7))
    w[:, 0] = 0.0
    w[4, 0] = 1.0
    cov = pol.options[0].cov.clone()
    pol.fit(s, omega, w)
    assert_close(pol.options[0].cov, cov)


def test_random_initialisation_spreads_many_options():
    pol = HierarchicalPolicy.random(
        1,
        2,
        20,
        mean=torch.tensor([1.0, -1.0]),
        spread=3.0,
        init_std=0.5,
        generator=torch.Generator().manual_seed(8),
    )
    assert pol.num_options == 20
    means = pol.option_means(torch.zeros(1, 1, dtype=F64))[0]
    assert float(means.std(0).min()) > 1.5
    assert_close(pol.gating.prior, torch.full((20,), 0.05, dtype=F64))


def test_mode_params_are_the_most_probable_options_mean():
    pol = _policy()
    s = torch.randn(8, 1, generator=torch.Generator().manual_seed(9), dtype=F64)
    best = pol.gating.log_probs(s).argmax(-1)
    expected = torch.stack([pol.options[int(b)].mean(s[i : i + 1])[0] for i, b in enumerate(best)])
    assert_close(pol.mode_params(s), expected)


def test_state_dict_round_trip_after_pruning():
    pol = _policy(num_options=4)
    pol.gating.log_prior.copy_(torch.log(torch.tensor([0.5, 1e-6, 0.5 - 1e-6, 0.0], dtype=F64)))
    pol.prune()
    assert pol.num_options == 2
    fresh = HierarchicalPolicy(1, 2, num_options=5)
    fresh.load_state_dict(pol.state_dict())
    s = torch.randn(6, 1, generator=torch.Generator().manual_seed(10), dtype=F64)
    omega = torch.randn(6, 2, generator=torch.Generator().manual_seed(11), dtype=F64)
    assert_close(fresh.log_prob(s, omega), pol.log_prob(s, omega))


def test_monte_carlo_kl_and_entropy():
    pol = _policy()
    s = torch.randn(50, 1, generator=torch.Generator().manual_seed(12), dtype=F64)
    g = torch.Generator().manual_seed(13)
    assert float(pol.kl(pol, s, generator=g)) == 0.0
    other = _policy(seed=1)
    assert float(pol.kl(other, s, num_samples=64, generator=g)) > 0
    single = HierarchicalPolicy(1, 2, num_options=1, init_std=0.5)
    ent = float(single.entropy(s, num_samples=400, generator=g))
    assert ent == pytest.approx(float(single.options[0].entropy()), abs=0.03)


def test_context_free_policy_and_dtype_move():
    pol = HierarchicalPolicy.random(0, 3, 4, generator=torch.Generator().manual_seed(14))
    omega, options = pol.sample(5, generator=torch.Generator().manual_seed(15))
    assert omega.shape == (5, 3) and options.shape == (5,)
    pol32 = pol.to(torch.float32)
    assert pol32.log_prob(5, omega.float()).dtype == torch.float32


def test_bad_arguments():
    with pytest.raises(ValueError, match="gating"):
        HierarchicalPolicy(1, 2, gating=GaussianGating(1, 2), options=[LinearGaussianPolicy(1, 2)])
    with pytest.raises(ValueError, match="prune_threshold"):
        HierarchicalPolicy(1, 2, prune_threshold=1.5)
    pol = _policy()
    with pytest.raises(ValueError, match="weights"):
        pol.fit(torch.zeros(4, 1, dtype=F64), torch.zeros(4, 2, dtype=F64), torch.ones(4, 2))
