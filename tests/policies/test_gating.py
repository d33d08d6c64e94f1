"""Gaussian gating π(o | s) ∝ π(o) N(s | μ_o, Σ_o) against scipy and closed-form weighted ML."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal
from torch.testing import assert_close

from torchreps.policies import GaussianGating

F64 = torch.float64


def _gating(seed: int = 0, context_dim: int = 2, num_options: int = 3) -> GaussianGating:
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(num_options, context_dim, generator=g, dtype=F64)
    a = torch.randn(num_options, context_dim, context_dim, generator=g, dtype=F64)
    covs = a @ a.mT + 0.5 * torch.eye(context_dim, dtype=F64)
    prior = torch.rand(num_options, generator=g, dtype=F64) + 0.1
    return GaussianGating(context_dim, num_options, prior=prior, means=means, covs=covs)


def test_log_probs_match_scipy():
    gating = _gating()
    s = torch.randn(50, 2, generator=torch.Generator().manual_seed(1), dtype=F64)
    prior = gating.prior.numpy()
    dens = np.stack(
        [
            prior[o] * multivariate_normal(gating.means[o].numpy(), gating.covs[o].numpy()).pdf(s)
            for o in range(3)
        ],
        1,
    )
    expected = torch.from_numpy(dens / dens.sum(1, keepdims=True))
    assert_close(gating.probs(s), expected, rtol=1e-10, atol=1e-12)
    assert_close(gating.probs(s).sum(-1), torch.ones(50, dtype=F64))


def test_far_contexts_stay_finite_in_log_space():
    gating = _gating()
    s = torch.full((4, 2), 1e4, dtype=F64)  # every density underflows to 0 outside log space
    lp = gating.log_probs(s)
    assert torch.isfinite(lp).all()
    assert_close(torch.logsumexp(lp, -1), torch.zeros(4, dtype=F64))


def test_weighted_ml_matches_closed_form():
    g = torch.Generator().manual_seed(2)
    s = torch.randn(200, 2, generator=g, dtype=F64)
    w = torch.rand(200, 3, generator=g, dtype=F64)
    gating = GaussianGating(2, 3, min_eigenvalue=1e-12).fit(s, w)
    wn = (w / w.sum(0)).numpy()
    for o in range(3):
        mean = wn[:, o] @ s.numpy()
        diff = s.numpy() - mean
        cov = (wn[:, o, None] * diff).T @ diff
        assert_close(gating.means[o], torch.from_numpy(mean))
        assert_close(gating.covs[o], torch.from_numpy(cov))
    assert_close(gating.prior, w.sum(0) / w.sum())


def test_option_without_weight_keeps_its_gaussian_and_gets_zero_prior():
    gating = _gating()
    means, covs = gating.means.clone(), gating.covs.clone()
    s = torch.randn(30, 2, generator=torch.Generator().manual_seed(3), dtype=F64)
    w = torch.rand(30, 3, generator=torch.Generator().manual_seed(4), dtype=F64)
    w[:, 1] = 0.0
    gating.fit(s, w)
    assert float(gating.prior[1]) == 0.0
    assert_close(gating.means[1], means[1])
    assert_close(gating.covs[1], covs[1])
    assert (gating.probs(s)[:, 1] == 0).all()


def test_context_free_gating_is_the_prior():
    gating = GaussianGating(0, 4, prior=torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert_close(
        gating.probs(torch.zeros(5, 0, dtype=F64)),
        (torch.arange(1.0, 5.0) / 10).to(F64).expand(5, 4),
    )
    gating.fit(torch.zeros(3, 0, dtype=F64), torch.tensor([[1.0, 0, 0, 0]] * 3, dtype=F64))
    assert_close(gating.prior, torch.tensor([1.0, 0, 0, 0], dtype=F64))


def test_sample_frequencies_follow_the_gating():
    gating = _gating()
    s = torch.zeros(20000, 2, dtype=F64)
    options = gating.sample(s, generator=torch.Generator().manual_seed(5))
    freq = torch.bincount(options, minlength=3).to(F64) / 20000
    assert_close(freq, gating.probs(s[:1])[0], atol=0.015, rtol=0)  # ≈ 4.5 binomial std


def test_select_and_state_dict_round_trip_with_other_size():
    gating = _gating(num_options=4)
    sub = gating.select(torch.tensor([0, 2]))
    assert sub.num_options == 2
    assert_close(sub.prior, gating.prior[[0, 2]] / gating.prior[[0, 2]].sum())
    fresh = GaussianGating(2, 7)
    fresh.load_state_dict(sub.state_dict())
    s = torch.randn(10, 2, generator=torch.Generator().manual_seed(6), dtype=F64)
    assert_close(fresh.log_probs(s), sub.log_probs(s))


def test_dtype_move():
    gating = _gating().to(torch.float32)
    assert gating.log_probs(torch.zeros(3, 2)).dtype == torch.float32


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_options": 0}, "num_options"),
        ({"context_dim": -1}, "context_dim"),
        ({"prior": torch.tensor([1.0, -1.0])}, "prior"),
        ({"means": torch.zeros(3, 2)}, "means"),
        ({"init_std": 0.0}, "init_std"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = {"context_dim": 2, "num_options": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        GaussianGating(**args)


def test_bad_fit_weights():
    gating = _gating()
    with pytest.raises(ValueError, match="weights"):
        gating.fit(torch.zeros(5, 2, dtype=F64), torch.ones(5, 2, dtype=F64))
    with pytest.raises(ValueError, match="weights"):
        gating.fit(torch.zeros(5, 2, dtype=F64), -torch.ones(5, 3, dtype=F64))
