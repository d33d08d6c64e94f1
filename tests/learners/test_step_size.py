"""The evolution-path step-size control of REPS: its null distribution and its fixed point."""

from __future__ import annotations

import math

import pytest
import torch
from torch.testing import assert_close

import torchreps
from torchreps.learners.step_size import chi_mean, cumulate_path, whitened_mean_step
from torchreps.policies import LinearGaussianPolicy


def test_chi_mean_matches_the_exact_mean_norm_of_a_standard_normal():
    for d in range(1, 40):
        exact = math.sqrt(2.0) * math.exp(math.lgamma((d + 1) / 2) - math.lgamma(d / 2))
        assert abs(chi_mean(d) / exact - 1.0) <= 1e-3


def test_factor_is_one_exactly_when_the_path_has_its_expected_length():
    d, ess = 6, 30.0
    c = (ess + 2.0) / (d + ess + 5.0)
    direction = torch.tensor([3.0, -1.0, 0.5, 2.0, 0.0, 1.0], dtype=torch.float64)
    direction = direction / direction.norm()
    for old in (torch.zeros(d, dtype=torch.float64), 0.7 * direction):
        # z such that (1 − c) p + sqrt(c (2 − c)) z = χ_d · direction
        z = (chi_mean(d) * direction - (1.0 - c) * old) / math.sqrt(c * (2.0 - c))
        path, factor, ratio = cumulate_path(old, z, ess)
        assert_close(path.norm().item(), chi_mean(d))
        assert_close(ratio, 1.0)
        assert_close(factor, 1.0)
        # longer than expected widens, shorter narrows; the step of log σ is capped at 1
        assert cumulate_path(old, 1.5 * z, ess)[1] > 1.0
        assert cumulate_path(old, 0.5 * z, ess)[1] < 1.0
        assert_close(cumulate_path(old, 1e6 * z, ess)[1], math.exp(2.0))


def test_whitened_mean_step_is_standard_normal_for_weights_blind_to_the_noise():
    """ω_i = a + A s_i + e_i, e_i ~ N(0, Σ), weights that depend on the contexts only: z is
    N(0, I) whatever Σ, A and the weights (mean 0, covariance I over 4,000 updates)."""
    g = torch.Generator().manual_seed(1)
    d, n, trials = 3, 40, 4000
    chol = torch.tensor([[2.0, 0.0, 0.0], [0.5, 0.3, 0.0], [-1.0, 0.2, 1.5]], dtype=torch.float64)
    A = torch.randn(d, 2, generator=g, dtype=torch.float64)
    zs = []
    for _ in range(trials):
        s = torch.rand(n, 2, generator=g, dtype=torch.float64)
        mean = 1.0 + s @ A.T
        omega = mean + torch.randn(n, d, generator=g, dtype=torch.float64) @ chol.T
        weights = torch.exp(3.0 * s[:, 0] - 2.0 * s[:, 1] ** 2)
        zs.append(whitened_mean_step(mean, chol @ chol.T, omega, weights)[0])
    z = torch.stack(zs)
    assert z.mean(0).abs().max() <= 4.0 / math.sqrt(trials)
    assert_close(torch.cov(z.T), torch.eye(d, dtype=torch.float64), atol=0.1, rtol=0.0)


def test_whitened_mean_step_from_the_weighted_mean_of_means_is_the_same():
    """Passing Σ w̃_i μ(s_i) (LinearGaussianPolicy.average_mean: μ at the weighted feature
    average) gives the z of the per-sample means, with context features and without a
    context."""
    g = torch.Generator().manual_seed(3)
    for policy, contexts in (
        (LinearGaussianPolicy(2, 3, context_features=lambda s: torch.cat([s, s**2], -1)), 2),
        (LinearGaussianPolicy(0, 3), 0),
    ):
        with torch.no_grad():
            policy.a.copy_(torch.randn(3, generator=g, dtype=torch.float64))
            policy.A.copy_(torch.randn(policy.A.shape, generator=g, dtype=torch.float64))
        s = torch.rand(50, contexts, generator=g, dtype=torch.float64)
        omega = torch.randn(50, 3, generator=g, dtype=torch.float64)
        weights = torch.rand(50, generator=g, dtype=torch.float64)
        cov = torch.eye(3, dtype=torch.float64) * 0.3
        z_each, ess_each = whitened_mean_step(policy.mean(s), cov, omega, weights)
        average = policy.average_mean(s, weights)
        z_avg, ess_avg = whitened_mean_step(average, cov, omega, weights)
        assert_close(z_avg, z_each, rtol=0.0, atol=1e-12)
        assert ess_avg == ess_each


def test_path_widens_a_search_whose_mean_travels_and_leaves_a_converged_one():
    """Episodic REPS on a linear slope (the mean travels: the covariance grows) and on a
    bowl started at its optimum with the exploration's noise only (ratio near 1)."""
    slope = torchreps.REPS(4, step_size_control="path")
    g = torch.Generator().manual_seed(2)
    for _ in range(10):
        omega = slope.ask(50, g)
        info = slope.tell(None, omega, omega.sum(1))
    assert info["path_ratio"] > 1.5 and float(slope.policy.cov.diagonal().min()) > 1.0
    flat = torchreps.REPS(4, step_size_control="path")
    ratios = []
    for _ in range(40):
        omega = flat.ask(50, g)
        ratios.append(flat.tell(None, omega, torch.randn(50, generator=g))["path_ratio"])
    assert 0.8 <= sum(ratios) / len(ratios) <= 1.2


def test_step_size_control_validates_its_argument():
    for bad in ("cma", None, 1):
        with pytest.raises(ValueError, match="step_size_control"):
            torchreps.ContextualREPS(2, 3, step_size_control=bad)
        with pytest.raises(ValueError, match="step_size_control"):
            torchreps.REPS(3, step_size_control=bad)
    policy = torchreps.ContextualREPS(2, 3).policy
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="factor"):
            policy.scale_covariance_(bad)
