"""CrKR: closed form against an independent float64 implementation, cost effects, learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist
from torch.testing import assert_close

import torchreps
from torchreps.envs import make
from torchreps.learners.crkr import returns_to_costs
from torchreps.policies import CrKRPolicy
from torchreps.training import train


def _reference(s, omega, costs, query, lam, h, prior):
    """CrKR mean and variance with numpy: explicit inverse of K + λC, Gaussian kernel."""
    k = lambda a, b: np.exp(-0.5 * cdist(a, b, "sqeuclidean") / h**2)  # noqa: E731
    inv = np.linalg.inv(k(s, s) + lam * np.diag(costs))
    kq = k(query, s)
    mean = prior + kq @ inv @ (omega - prior)
    var = 1.0 + lam - np.einsum("ij,jk,ik->i", kq, inv, kq)
    return mean, var


@pytest.mark.parametrize("bandwidth", [None, 0.3])
def test_mean_and_variance_match_the_closed_form(bandwidth):
    g = torch.Generator().manual_seed(0)
    s = torch.rand(60, 2, generator=g, dtype=torch.float64)
    omega = torch.randn(60, 3, generator=g, dtype=torch.float64)
    costs = 1.0 + 9.0 * torch.rand(60, generator=g, dtype=torch.float64)
    prior = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    pol = CrKRPolicy(2, 3, prior_mean=prior, bandwidth=bandwidth, lam=0.3).fit(s, omega, costs)
    off = np.sort(cdist(s, s)[~np.eye(60, dtype=bool)])
    h = bandwidth or float(off[(off.size - 1) // 2])  # the lower median, as torch.median
    assert pol.bandwidth == pytest.approx(h, rel=1e-12)
    query = torch.rand(25, 2, generator=g, dtype=torch.float64) * 2 - 0.5
    mean, var = _reference(
        s.numpy(), omega.numpy(), costs.numpy(), query.numpy(), 0.3, h, prior.numpy()
    )
    assert_close(pol.mean(query), torch.from_numpy(mean), rtol=0, atol=1e-10)
    assert_close(pol.variance(query), torch.from_numpy(var), rtol=0, atol=1e-10)
    assert (pol.variance(query) >= 0.3).all()
    far = torch.full((1, 2), 50.0, dtype=torch.float64)  # no data nearby: the prior
    assert_close(pol.mean(far), prior[None], rtol=0, atol=1e-12)
    assert_close(pol.variance(far), torch.tensor([1.3], dtype=torch.float64))


def test_small_lambda_with_equal_costs_interpolates_the_samples():
    s = torch.linspace(0, 1, 8, dtype=torch.float64)[:, None]
    omega = torch.sin(6 * s).repeat(1, 2)
    pol = CrKRPolicy(1, 2, bandwidth=0.1, lam=1e-9).fit(s, omega, torch.ones(8))
    assert_close(pol.mean(s), omega, rtol=0, atol=1e-6)
    assert (pol.variance(s) < 1e-6).all()


def test_costly_samples_pull_less_and_leave_more_variance():
    s = torch.zeros(2, 1, dtype=torch.float64)  # two samples at the same context
    omega = torch.tensor([[1.0, 1.0], [-1.0, -1.0]], dtype=torch.float64)
    equal = CrKRPolicy(1, 2, bandwidth=1.0).fit(s, omega, torch.ones(2))
    skewed = CrKRPolicy(1, 2, bandwidth=1.0).fit(s, omega, torch.tensor([1.0, 100.0]))
    assert_close(equal.mean(s[:1]), torch.zeros(1, 2, dtype=torch.float64), atol=1e-12, rtol=0)
    assert (skewed.mean(s[:1]) > 0.6).all()  # = 49.5 / 75.5 by hand
    assert_close(skewed.mean(s[:1])[0, 0], torch.tensor(49.5 / 75.5, dtype=torch.float64))
    one = [
        CrKRPolicy(1, 2, bandwidth=1.0).fit(s[:1], omega[:1], torch.tensor([c]))
        for c in (1.0, 10.0, 100.0)
    ]
    variances = [float(p.variance(s[:1])) for p in one]
    assert variances[0] < variances[1] < variances[2] < 1.5


def test_log_prob_entropy_and_kl_match_torch_distributions():
    g = torch.Generator().manual_seed(1)
    s = torch.rand(30, 2, generator=g, dtype=torch.float64)
    omega = torch.randn(30, 3, generator=g, dtype=torch.float64)
    scale = torch.tensor([0.1, 1.0, 2.0], dtype=torch.float64)
    a = CrKRPolicy(2, 3, scale=scale).fit(s, omega, torch.ones(30))
    b = CrKRPolicy(2, 3, scale=scale, lam=1.0).fit(s[:10], omega[:10], torch.ones(10))
    q = torch.rand(7, 2, generator=g, dtype=torch.float64)
    x = a.sample(q, generator=g)

    def dist(p):
        std = p.variance(q).sqrt()[:, None] * scale
        return torch.distributions.Independent(torch.distributions.Normal(p.mean(q), std), 1)

    assert_close(a.log_prob(q, x), dist(a).log_prob(x))
    assert_close(a.entropy(q), dist(a).entropy().mean())
    assert_close(a.kl(b, q), torch.distributions.kl_divergence(dist(a), dist(b)).mean())


def test_full_scale_factor_matches_a_multivariate_normal():
    """A lower-triangular scale S: π(ω | s) = N(mean(s), variance(s) S Sᵀ)."""
    g = torch.Generator().manual_seed(2)
    s = torch.rand(30, 2, generator=g, dtype=torch.float64)
    omega = torch.randn(30, 3, generator=g, dtype=torch.float64)
    factors = [torch.randn(3, 3, generator=g, dtype=torch.float64).tril() for _ in range(2)]
    factors = [f - torch.diag(f.diagonal()) + torch.diag(f.diagonal().abs() + 0.5) for f in factors]
    a = CrKRPolicy(2, 3, scale=factors[0]).fit(s, omega, torch.ones(30))
    b = CrKRPolicy(2, 3, scale=factors[1], lam=1.0).fit(s[:10], omega[:10], torch.ones(10))
    q = torch.rand(7, 2, generator=g, dtype=torch.float64)
    x = a.sample(q, generator=g)

    def dist(p, factor):
        tril = p.variance(q).sqrt()[:, None, None] * factor
        return torch.distributions.MultivariateNormal(p.mean(q), scale_tril=tril)

    assert_close(a.log_prob(q, x), dist(a, factors[0]).log_prob(x))
    assert_close(a.entropy(q), dist(a, factors[0]).entropy().mean())
    expected = torch.distributions.kl_divergence(dist(a, factors[0]), dist(b, factors[1]))
    assert_close(a.kl(b, q), expected.mean())
    many = a.sample(q[:1].expand(20000, 2), generator=g)
    cov = torch.cov(many.mT)
    assert_close(cov, a.variance(q[:1]) * factors[0] @ factors[0].mT, rtol=0.05, atol=0.02)
    learner = torchreps.CrKR(2, 3, init_cov=factors[0] @ factors[0].mT)
    assert_close(learner.policy.scale_tril, factors[0])
    with pytest.raises(ValueError, match="lower-triangular"):
        CrKRPolicy(2, 3, scale=factors[0].mT)
    with pytest.raises(ValueError, match="init_cov"):
        torchreps.CrKR(2, 3, init_cov=-torch.eye(3, dtype=torch.float64))


def test_costs_come_from_ranks():
    r = torch.tensor([-3.0, 0.5, 2.0, 1.0, 0.5], dtype=torch.float64)
    c = returns_to_costs(r, 4.0)
    better = torch.tensor([4.0, 2.0, 0.0, 1.0, 2.0], dtype=torch.float64)  # ties share a rank
    assert_close(c, torch.exp(4.0 * better / 4))
    assert_close(returns_to_costs(torch.exp(r) * 1e6 - 7.0, 4.0), c)  # any increasing map
    outlier = r.clone()
    outlier[0] = -1e9  # a penalised episode changes nobody else's cost
    assert_close(returns_to_costs(outlier, 4.0), c)
    assert torch.equal(returns_to_costs(torch.full((3,), 2.0), 4.0), torch.ones(3))


@pytest.mark.parametrize("seed", range(3))
def test_learns_a_linear_quadratic_task(seed):
    task = make("linear-quadratic", context_dim=2, param_dim=3, seed=seed)
    learner = torchreps.CrKR(2, 3)
    s = task.sample_contexts(2000, generator=torch.Generator().manual_seed(123))

    def regret():
        return float((task.optimum(s) - task.evaluate(s, learner.policy.mean(s))).mean())

    initial = regret()
    history = learner.optimize(task, 30, 40, generator=torch.Generator().manual_seed(seed))
    assert regret() <= 0.1 * initial
    assert history[-1]["entropy"] < history[0]["entropy"]


def test_resume_continues_exactly(tmp_path):
    task = make("linear-quadratic", context_dim=2, param_dim=3)
    whole = torchreps.CrKR(2, 3, history=3)
    train(whole, task, 6, 10, seed=1)
    ckpt = tmp_path / "ckpt.pt"
    train(torchreps.CrKR(2, 3, history=3), task, 4, 10, seed=1, checkpoint_path=ckpt)
    resumed = torchreps.CrKR(2, 3, history=3)
    assert len(train(resumed, task, 6, 10, seed=1, checkpoint_path=ckpt)) == 2
    q = task.sample_contexts(5, generator=torch.Generator().manual_seed(0))
    assert_close(resumed.policy.mean(q), whole.policy.mean(q), rtol=0, atol=1e-12)
    assert_close(resumed.policy.variance(q), whole.policy.variance(q), rtol=0, atol=1e-12)


def test_bad_input():
    with pytest.raises(ValueError, match="kernel"):
        CrKRPolicy(1, 1, kernel="rbf")
    with pytest.raises(ValueError, match="lam"):
        CrKRPolicy(1, 1, lam=0.0)
    with pytest.raises(ValueError, match="beta"):
        torchreps.CrKR(1, 1, beta=-1.0)
    pol = CrKRPolicy(1, 2)
    with pytest.raises(ValueError, match="costs must be > 0"):
        pol.fit(torch.zeros(2, 1), torch.zeros(2, 2), torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match="contexts"):
        pol.fit(torch.zeros(2, 3), torch.zeros(2, 2), torch.ones(2))
    learner = torchreps.CrKR(1, 2)
    with pytest.raises(ValueError, match="NaN"):
        learner.tell(torch.zeros(2, 1), torch.zeros(2, 2), torch.tensor([0.0, float("nan")]))
    with pytest.raises(ValueError, match="n >= 1"):
        learner.tell(torch.zeros(0, 1), torch.zeros(0, 2), torch.zeros(0))
    with pytest.raises(ValueError, match="contexts"):
        learner.ask(torch.zeros(3, 2))
