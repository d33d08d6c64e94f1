"""CMA-ES learner: pycma's algorithm behind the ask/tell interface of the other learners."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.testing import assert_close

import torchreps
from torchreps.envs import make
from torchreps.training import train


def _bowl(params: torch.Tensor) -> torch.Tensor:
    target = torch.arange(1.0, params.shape[1] + 1, dtype=torch.float64)
    return -((params - target) ** 2).sum(1)


def test_solves_a_quadratic_bowl():
    task = make("linear-quadratic", context_dim=0, param_dim=4)
    es = torchreps.CMAES(4, popsize=12)
    start = float(-task.evaluate(task.sample_contexts(1), es.policy.mean(1)))
    history = es.optimize(task, 40, 12, generator=torch.Generator().manual_seed(0))
    regret = float(-task.evaluate(task.sample_contexts(1), es.policy.mean(1)))
    assert regret <= 1e-3 * start
    assert history[-1]["sigma"] < history[0]["sigma"]
    assert all(h["policy_kl"] >= 0 for h in history)


def test_is_pycma_in_scaled_coordinates():
    """Same draws, same objective: the learner's candidates equal a hand-driven pycma run's."""
    import cma

    mean = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    std = torch.tensor([0.1, 1.0, 3.0], dtype=torch.float64)
    learner = torchreps.CMAES(3, init_mean=mean, init_std=std, popsize=7)
    draws = []

    def randn(*shape):  # replays the learner's standard normal draws
        return draws.pop(0)

    es = cma.CMAEvolutionStrategy(
        np.zeros(3),
        1.0,
        {
            "popsize": 7,
            "randn": randn,
            "seed": math.nan,
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        },
    )
    for it in range(6):
        g = torch.Generator().manual_seed(it)
        params = learner.ask(7, generator=g)
        draws.append(
            torch.randn(
                7, 3, generator=torch.Generator().manual_seed(it), dtype=torch.float64
            ).numpy()
        )
        z = np.asarray(es.ask())
        torch.testing.assert_close(params, mean + std * torch.from_numpy(z), rtol=0, atol=1e-12)
        returns = _bowl(params)
        learner.tell(None, params, returns)
        es.tell(list(z), list(-returns.numpy()))
    torch.testing.assert_close(
        learner.policy.mean(1)[0], mean + std * torch.from_numpy(es.mean), atol=1e-12, rtol=0
    )


def test_policy_mirrors_the_search_distribution():
    """Mean and covariance of a large population match :attr:`policy` after an update."""
    n = 20_000
    learner = torchreps.CMAES(3, init_std=torch.tensor([0.5, 1.0, 2.0]), popsize=n)
    g = torch.Generator().manual_seed(0)
    params = learner.ask(n, generator=g)
    learner.tell(None, params, _bowl(params))
    x = learner.ask(n, generator=g)
    cov = learner.policy.cov
    assert not torch.allclose(cov, torch.diag(cov.diagonal()), atol=1e-3)  # C adapted
    std_err = (cov.diagonal() / n).sqrt()
    assert ((x.mean(0) - learner.policy.mean(1)[0]).abs() <= 5 * std_err).all()
    assert_close(torch.cov(x.T), cov, rtol=0.05, atol=0.05 * float(cov.diagonal().min()))


def test_draws_come_from_the_torch_generator():
    a, b = torchreps.CMAES(3, popsize=5), torchreps.CMAES(3, popsize=5)
    np.random.seed(1)  # noqa: NPY002 (pycma's default source, which must not matter)
    xa = a.ask(5, generator=torch.Generator().manual_seed(2))
    np.random.seed(99)  # noqa: NPY002
    xb = b.ask(5, generator=torch.Generator().manual_seed(2))
    assert torch.equal(xa, xb)
    other = torchreps.CMAES(3, popsize=5).ask(5, generator=torch.Generator().manual_seed(3))
    assert not torch.equal(xa, other)


def test_resume_continues_exactly(tmp_path):
    task = make("linear-quadratic", context_dim=0, param_dim=3)
    whole = torchreps.CMAES(3, popsize=8)
    train(whole, task, 8, 8, seed=1)
    ckpt = tmp_path / "ckpt.pt"
    train(torchreps.CMAES(3, popsize=8), task, 5, 8, seed=1, checkpoint_path=ckpt)
    resumed = torchreps.CMAES(3, popsize=8)
    history = train(resumed, task, 8, 8, seed=1, checkpoint_path=ckpt)
    assert len(history) == 3
    assert_close(resumed.policy.cov, whole.policy.cov, rtol=0, atol=1e-14)
    assert_close(resumed.policy.a, whole.policy.a, rtol=0, atol=1e-14)


def test_samples_stay_within_bounds():
    low, high = torch.tensor([-0.1, -0.2, 0.0]), torch.tensor([0.1, 0.2, 0.05])
    es = torchreps.CMAES(
        3, init_mean=torch.tensor([0.0, 0.0, 0.01]), init_std=1.0, popsize=50, bounds=(low, high)
    )
    for it in range(3):
        x = es.ask(50, generator=torch.Generator().manual_seed(it))
        assert ((x >= low) & (x <= high)).all()
        es.tell(None, x, _bowl(x))


def test_bad_input():
    with pytest.raises(ValueError, match="param_dim"):
        torchreps.CMAES(1)
    with pytest.raises(ValueError, match="init_std"):
        torchreps.CMAES(3, init_std=0.0)
    with pytest.raises(ValueError, match="init_mean"):
        torchreps.CMAES(3, init_mean=torch.full((3,), 2.0), bounds=(-torch.ones(3), torch.ones(3)))
    es = torchreps.CMAES(3, popsize=6)
    with pytest.raises(RuntimeError, match="ask"):
        es.tell(None, torch.zeros(6, 3), torch.zeros(6))
    with pytest.raises(ValueError, match="popsize = 6"):
        es.ask(5)
    x = es.ask(6)
    with pytest.raises(ValueError, match="returns"):
        es.tell(None, x, torch.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        es.tell(None, x, torch.tensor([0.0, 1, 2, 3, 4, float("nan")]))
    with pytest.raises(ValueError, match="params"):
        es.tell(None, x[:, :2], torch.zeros(6))
    with pytest.raises(ValueError, match="at least 3"):
        torchreps.CMAES(3).ask(2)
