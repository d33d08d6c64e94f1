"""Birth of options where the HiREPS target is poorly explained (greedy mixture learning on the
weights of Eq. 11 of the seed paper)."""

from __future__ import annotations

import torch

from torchreps.policies import GaussianGating, HierarchicalPolicy, LinearGaussianPolicy
from torchreps.policies.option_birth import birth_options

F64 = torch.float64
LEFT, RIGHT = torch.tensor([-2.0, 0.5], dtype=F64), torch.tensor([2.0, 0.0], dtype=F64)


def _policy(means, std=0.5):
    options = [LinearGaussianPolicy(1, 2, mean=m.clone(), init_std=std, dtype=F64) for m in means]
    return HierarchicalPolicy(1, 2, gating=GaussianGating(1, len(options)), options=options)


def _two_clusters(seed: int):
    """The sampling policy (an option on each cluster), its samples and target weights p_io
    peaked at each cluster's centre, half the mass on each."""
    g = torch.Generator().manual_seed(seed)
    sampler = _policy([LEFT, RIGHT])
    s = 2 * torch.rand(200, 1, generator=g, dtype=F64) - 1
    omega, o = sampler.sample(s, g)
    centre = torch.where((o == 0)[:, None], LEFT, RIGHT)
    p = torch.exp(-((omega - centre) ** 2).sum(1) / 0.1)
    weights = torch.stack([p * (o == 0), p * (o == 1)], 1)
    weights = weights / weights.sum(0) / 2
    return sampler, s, omega, weights


def test_a_free_slot_is_filled_on_the_cluster_the_mixture_lost():
    """The new mixture kept only the right option (the left one merged away): one option is born,
    on the left cluster's weighted samples, a copy of the option that drew them."""
    for seed in range(3):
        sampler, s, omega, weights = _two_clusters(seed)
        policy = _policy([RIGHT])
        born = birth_options(policy, sampler, s, omega, weights, max_options=2)
        assert born == 1 and policy.num_options == 2
        new = policy.options[1]
        assert float((new.a - LEFT).norm()) < 0.1, new.a
        torch.testing.assert_close(new.cov, sampler.options[0].cov)
        torch.testing.assert_close(policy.gating.prior.sum(), torch.tensor(1.0, dtype=F64))


def test_no_birth_where_the_mixture_explains_the_target_or_no_slot_is_free():
    sampler, s, omega, weights = _two_clusters(0)
    right_only = weights * torch.tensor([0.0, 1.0], dtype=F64)
    policy = _policy([RIGHT])
    assert birth_options(policy, sampler, s, omega, right_only, max_options=2) == 0
    assert policy.num_options == 1
    full = _policy([LEFT, RIGHT])
    assert birth_options(full, sampler, s, omega, weights, max_options=2) == 0
    assert full.num_options == 2


def test_a_born_option_takes_one_share_of_a_held_marginal():
    """With the marginal over options held (ε_o = 0) the born option gets the mean prior of the
    options before renormalising: 1/2 of the mass with one option there."""
    sampler, s, omega, weights = _two_clusters(1)
    policy = _policy([RIGHT])
    birth_options(policy, sampler, s, omega, weights, max_options=2, share_per_solution=True)
    torch.testing.assert_close(policy.gating.prior, torch.tensor([0.5, 0.5], dtype=F64))
