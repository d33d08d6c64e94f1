"""Split and merge moves of the options (split-and-merge EM on the HiREPS weights)."""

from __future__ import annotations

import math

import pytest
import torch

from torchreps.policies import GaussianGating, HierarchicalPolicy, LinearGaussianPolicy
from torchreps.policies.split_merge import split_and_merge, two_gaussian_gain

F64 = torch.float64


@pytest.mark.parametrize("seed", range(5))
def test_two_gaussian_test_tells_two_clusters_from_one(seed):
    g = torch.Generator().manual_seed(seed)
    w = torch.rand(200, generator=g, dtype=F64)
    one = torch.randn(200, generator=g, dtype=F64)
    gain, penalty, _ = two_gaussian_gain(one, w)
    assert gain < penalty
    two = one + 3.0 * torch.where(torch.arange(200) % 2 == 0, 1.0, -1.0).to(F64)
    gain, penalty, (alpha, m, v) = two_gaussian_gain(two, w)
    assert gain > penalty
    torch.testing.assert_close(
        m.sort().values, torch.tensor([-3.0, 3.0], dtype=F64), atol=0.4, rtol=0
    )
    assert float(alpha.min()) > 0.35 and float(v.max()) < 1.6


def test_a_degenerate_component_is_no_split():
    z = torch.cat([torch.zeros(1, dtype=F64), torch.linspace(5, 6, 30, dtype=F64)])
    w = torch.ones(31, dtype=F64)
    gain, _, comps = two_gaussian_gain(z, w)
    assert comps is None and gain == -math.inf


def _policy(means, prior=None):
    options = [LinearGaussianPolicy(0, 2, mean=torch.tensor(m, dtype=F64)) for m in means]
    gating = GaussianGating(0, len(means), prior=None if prior is None else torch.tensor(prior))
    return HierarchicalPolicy(0, 2, gating=gating, options=options)


def _clusters(g, centres, n=100, std=0.3):
    return torch.cat(
        [
            torch.tensor(c, dtype=F64) + std * torch.randn(n, 2, generator=g, dtype=F64)
            for c in centres
        ]
    )


def test_an_option_whose_weights_straddle_two_clusters_is_split_into_them():
    g = torch.Generator().manual_seed(0)
    omega = _clusters(g, [(-3.0, 0.0), (3.0, 0.0), (10.0, 10.0)])
    p = torch.zeros(300, 2, dtype=F64)
    p[:200, 0], p[200:, 1] = 0.5 / 200, 0.5 / 100
    policy = _policy([(0.0, 0.0), (10.0, 10.0)])
    policy.fit(300, omega, p)  # option 0 lands between the two clusters
    assert float(policy.options[0].a.norm()) < 0.2
    capped = _policy([(0.0, 0.0), (10.0, 10.0)])
    capped.fit(300, omega, p)
    assert split_and_merge(capped, 300, omega, p, max_options=2) == (0, 0)
    assert capped.num_options == 2
    assert split_and_merge(policy, 300, omega, p, max_options=3) == (0, 1)
    means = policy.option_means(1)[0]
    torch.testing.assert_close(means[0], torch.tensor([10.0, 10.0], dtype=F64), atol=0.1, rtol=0)
    children = means[1:][means[1:, 0].argsort()]
    target = torch.tensor([[-3.0, 0.0], [3.0, 0.0]], dtype=F64)
    torch.testing.assert_close(children, target, atol=0.2, rtol=0)
    torch.testing.assert_close(policy.gating.prior.sum(), torch.tensor(1.0, dtype=F64))
    torch.testing.assert_close(
        policy.gating.prior[1:].sum(), torch.tensor(0.5, dtype=F64), atol=1e-9, rtol=0
    )
    for child in policy.options[1:]:  # the spread along the split axis is that of one cluster
        assert float(child.cov[0, 0]) < 0.2


@pytest.mark.parametrize("share_per_solution", [False, True])
def test_two_options_on_one_cluster_are_merged(share_per_solution):
    g = torch.Generator().manual_seed(1)
    omega = _clusters(g, [(0.0, 0.0), (8.0, 0.0)])
    p = torch.zeros(200, 3, dtype=F64)
    p[:100, 0], p[:100, 1], p[100:, 2] = 0.25 / 100, 0.25 / 100, 0.5 / 100
    policy = _policy([(0.1, 0.0), (-0.1, 0.0), (8.0, 0.0)], prior=[0.25, 0.25, 0.5])
    policy.fit(200, omega, p)
    merges, splits = split_and_merge(
        policy, 200, omega, p, max_options=3, share_per_solution=share_per_solution
    )
    assert (merges, splits) == (1, 0) and policy.num_options == 2
    means = policy.option_means(1)[0]
    torch.testing.assert_close(means[1], torch.zeros(2, dtype=F64), atol=0.1, rtol=0)
    # the merged option: the sum of the two priors (EM), or one share of the held marginal
    expected = [0.5, 0.5] if not share_per_solution else [2 / 3, 1 / 3]
    torch.testing.assert_close(policy.gating.prior, torch.tensor(expected, dtype=F64))


@pytest.mark.parametrize("seed", [0, 3])
def test_a_split_into_a_near_zero_variance_child_gives_a_valid_covariance(seed):
    """A child variance v_k ≪ v makes the scaled covariance numerically indefinite (for these
    seeds' directions u, Cholesky fails); the split floors its eigenvalues instead of raising."""
    from torchreps.policies.split_merge import _split

    g = torch.Generator().manual_seed(seed)
    policy = HierarchicalPolicy.random(1, 4, 2, generator=g)
    u = torch.randn(4, generator=g, dtype=F64)
    u = u / u.norm()
    comps = (
        torch.tensor([0.5, 0.5], dtype=F64),
        torch.tensor([-1.0, 1.0], dtype=F64),
        torch.tensor([1e-40, 1.0], dtype=F64),
    )
    _split(policy, 0, u, comps, torch.tensor(1.0, dtype=F64))
    assert policy.num_options == 3
    for option in policy.options:
        assert int(torch.linalg.cholesky_ex(option.cov).info) == 0
        assert float(torch.linalg.eigvalsh(option.cov).min()) > 0
        torch.testing.assert_close(option.scale_tril @ option.scale_tril.mT, option.cov)
