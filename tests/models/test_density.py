"""Tests of the context densities against closed-form ML estimates and SciPy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import stats
from torch.testing import assert_close

from torchreps.models import GaussianContextDensity, UniformBoxContextDensity
from torchreps.warnings import NumericalWarning


@pytest.fixture
def contexts():
    g = torch.Generator().manual_seed(0)
    mix = torch.tensor([[1.0, 0.0, 0.0], [0.6, 0.8, 0.0], [0.1, -0.3, 0.4]], dtype=torch.float64)
    return torch.randn(500, 3, generator=g, dtype=torch.float64) @ mix.mT + torch.tensor(
        [2.0, 0.75, 0.5], dtype=torch.float64
    )


def test_gaussian_ml_fit_and_log_prob_match_scipy(contexts):
    density = GaussianContextDensity().fit(contexts)
    S = contexts.numpy()
    mean, cov = S.mean(0), np.cov(S.T, bias=True)  # ML: 1/N normalisation
    assert_close(density.loc, torch.from_numpy(mean))
    assert_close(density.covariance_matrix, torch.from_numpy(cov))
    query = contexts[:7] + 0.3
    reference = stats.multivariate_normal(mean, cov).logpdf(query.numpy())
    assert_close(density.log_prob(query), torch.from_numpy(reference))
    assert density.log_prob(query[0]).shape == ()


def test_gaussian_samples_have_fitted_moments(contexts):
    density = GaussianContextDensity().fit(contexts)
    draws = density.sample(40000, generator=torch.Generator().manual_seed(1))
    assert draws.shape == (40000, 3)
    cov = density.covariance_matrix
    se = (cov.diagonal() / 40000).sqrt()
    assert bool(((draws.mean(0) - density.loc).abs() < 5 * se).all())
    assert_close(torch.cov(draws.T), cov, rtol=0.05, atol=0.01)


def test_gaussian_degenerate_contexts_are_floored_with_warning():
    S = torch.tensor([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]], dtype=torch.float64)  # y constant
    with pytest.warns(NumericalWarning, match="min_variance"):
        density = GaussianContextDensity(min_variance=1e-6).fit(S)
    assert bool(torch.isfinite(density.log_prob(S)).all())
    eigenvalues = torch.linalg.eigvalsh(density.covariance_matrix)
    assert float(eigenvalues.min()) == pytest.approx(1e-6, rel=1e-6)


def test_box_ml_fit_samples_and_log_prob(contexts):
    density = UniformBoxContextDensity().fit(contexts)
    assert_close(density.low, contexts.min(0).values)
    assert_close(density.high, contexts.max(0).values)
    draws = density.sample(1000, generator=torch.Generator().manual_seed(2))
    assert bool(((draws >= density.low) & (draws <= density.high)).all())
    volume = float((density.high - density.low).prod())
    inside = density.log_prob(contexts[:5])
    assert_close(inside, torch.full((5,), -math.log(volume), dtype=torch.float64))
    outside = density.log_prob(density.high + 1.0)
    assert outside.item() == -math.inf


def test_box_margin_widens_and_zero_width_warns():
    S = torch.tensor([[0.0, 3.0], [1.0, 3.0], [0.5, 3.0]], dtype=torch.float64)
    with pytest.warns(NumericalWarning, match="min_width"):
        density = UniformBoxContextDensity(margin=0.5, min_width=1e-3).fit(S)
    assert_close(density.low, torch.tensor([-0.5, 3.0 - 5e-4], dtype=torch.float64))
    assert_close(density.high, torch.tensor([1.5, 3.0 + 5e-4], dtype=torch.float64))


@pytest.mark.parametrize("cls", [GaussianContextDensity, UniformBoxContextDensity])
def test_errors_and_moves(cls, contexts):
    with pytest.raises(ValueError, match="S contains"):
        cls().fit(torch.tensor([[0.0, float("nan")]]))
    with pytest.raises(ValueError, match="S has 0"):
        cls().fit(torch.zeros(0, 2))
    with pytest.raises(RuntimeError, match="not fitted"):
        cls().sample(3)
    density = cls().fit(contexts)
    with pytest.raises(ValueError, match="n must be"):
        density.sample(-1)
    with pytest.raises(ValueError, match=r"S must have shape \(\.\.\., 3\)"):
        density.log_prob(torch.zeros(2, 2))
    moved = density.to(torch.float32)
    assert moved.sample(4, generator=torch.Generator().manual_seed(0)).dtype == torch.float32
    restored = cls(dtype=torch.float32)
    restored.load_state_dict(moved.state_dict())
    assert_close(restored.log_prob(contexts[:3].float()), moved.log_prob(contexts[:3].float()))
