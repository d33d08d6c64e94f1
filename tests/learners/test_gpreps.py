"""GPREPS: contextual REPS on artificial samples of learned return models (Kupcsik et al. 2013)."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

import torchreps
from torchreps.envs import make
from torchreps.models import GPDirect, ReturnModel
from torchreps.training import train


def _regret(task, policy, n=2000) -> float:
    s = task.sample_contexts(n, generator=torch.Generator().manual_seed(123))
    return float((task.optimum(s) - task.evaluate(s, policy.mean(s))).mean())


def test_gp_direct_learns_from_few_real_episodes():
    """20 + 24 real episodes bring GPREPS (GP direct) within 1% of the optimum's regret, where
    model-free contextual REPS on the same number of episodes stays several times further
    (regret 0.06 against GPREPS's 0.01; 0.48 with the covariance normalisation 1 − Σ w̃² that
    lost entropy to sampling noise, see LinearGaussianPolicy's ``covariance_estimate``)."""
    task = make("linear-quadratic", context_dim=1, param_dim=2, seed=0)
    learner = torchreps.GPREPS(1, 2, GPDirect(), epsilon=1.0, seed=0)
    initial = _regret(task, learner.policy)
    history = learner.optimize(task, 25, 1, generator=torch.Generator().manual_seed(0))
    assert history[-1]["samples"] == 44
    assert all(h["converged"] == 1.0 for h in history)
    assert _regret(task, learner.policy) <= 0.01 * initial
    creps = torchreps.ContextualREPS(1, 2, epsilon=1.0, history=4)
    creps.optimize(task, 4, 11, generator=torch.Generator().manual_seed(0))  # 44 episodes
    assert _regret(task, learner.policy) < 0.25 * _regret(task, creps.policy)


class _ToyTask:
    """R = −(ω − s)², with ``rollout`` returning the 'dynamics' ω − s in its info."""

    context_dim, param_dim = 1, 2

    def sample_contexts(self, n, generator=None):
        return torch.rand(n, 1, generator=generator, dtype=torch.float64)

    def rollout(self, contexts, params):
        miss = params - contexts
        return {"return": -(miss**2).sum(1), "miss": miss}


class _MissModel(ReturnModel):
    """Learns nothing but checks it receives the rollout info; R̂ from the known miss."""

    needs_info = True

    def __init__(self):
        self.seen = 0

    def add(self, contexts, params, returns, info):
        assert_close(info["miss"], params - contexts)
        self.seen += len(returns)

    def fit(self):
        pass

    def expected_returns(self, contexts, params, generator):
        return -((params - contexts) ** 2).sum(1)

    def state_dict(self):
        return {"seen": self.seen}

    def load_state_dict(self, state):
        self.seen = state["seen"]


def test_models_that_need_the_rollout_info_get_it():
    model = _MissModel()
    learner = torchreps.GPREPS(1, 2, model, initial_samples=5)
    assert learner.needs_info
    learner.optimize(_ToyTask(), 3, 2, generator=torch.Generator().manual_seed(0))
    assert model.seen == 5 + 2 + 2
    with pytest.raises(ValueError, match="info"):
        learner.tell(torch.zeros(1, 1), torch.zeros(1, 2), torch.zeros(1))


def test_resume_continues_exactly(tmp_path):
    task = make("linear-quadratic", context_dim=1, param_dim=2, seed=1)

    def learner():
        return torchreps.GPREPS(1, 2, GPDirect(), initial_samples=8, artificial_samples=100)

    whole = learner()
    train(whole, task, 5, 1, seed=3)
    ckpt = tmp_path / "ckpt.pt"
    train(learner(), task, 3, 1, seed=3, checkpoint_path=ckpt)
    resumed = learner()
    history = train(resumed, task, 5, 1, seed=3, checkpoint_path=ckpt)
    assert len(history) == 2 and history[-1]["samples"] == 8 + 4
    assert_close(resumed.policy.a, whole.policy.a, rtol=0, atol=1e-10)
    assert_close(resumed.policy.cov, whole.policy.cov, rtol=0, atol=1e-10)


def test_a_full_initial_covariance_is_the_policys():
    g = torch.Generator().manual_seed(0)
    root = torch.randn(3, 3, generator=g, dtype=torch.float64)
    cov = root @ root.mT + 0.1 * torch.eye(3, dtype=torch.float64)
    for learner in (
        torchreps.GPREPS(1, 3, GPDirect(), init_cov=cov),
        torchreps.ContextualREPS(1, 3, init_cov=cov),
        torchreps.REPS(3, init_cov=cov),
    ):
        assert_close(learner.policy.cov, cov)
    with pytest.raises(ValueError, match="init_cov"):
        torchreps.GPREPS(1, 3, GPDirect(), init_cov=torch.eye(2, dtype=torch.float64))
    with pytest.raises(ValueError, match="init_cov"):
        torchreps.ContextualREPS(1, 3, init_cov=-cov)


def test_bad_input():
    with pytest.raises(TypeError, match="model"):
        torchreps.GPREPS(1, 2, object())
    with pytest.raises(ValueError, match="density"):
        torchreps.GPREPS(1, 2, GPDirect(), density="kde")
    with pytest.raises(ValueError, match="epsilon"):
        torchreps.GPREPS(1, 2, GPDirect(), epsilon=0.0)
    learner = torchreps.GPREPS(1, 2, GPDirect())
    with pytest.raises(ValueError, match="NaN"):
        learner.tell(torch.zeros(3, 1), torch.zeros(3, 2), torch.tensor([0.0, 1.0, float("inf")]))
    with pytest.raises(ValueError, match="contexts"):
        learner.tell(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3))


def test_rbf_value_features_weight_a_hard_corner_of_the_contexts_fairly():
    """Where every sample of a corner of the context box returns less (the hockey targets near
    b_y = 1 with a long d*), a value function linear in s cannot follow the drop: the corner's
    samples get a small share of the REPS weights, and the weighted ML fit leaves the policy
    there to the rest of the box. With V(s) on RBFs of the context (``--gpreps-value-features
    rbf`` of scripts/hockey_comparison.py) the corner keeps about its share of the samples."""
    from torchreps.duals import solve_creps
    from torchreps.features import RBFFeatures, make_features

    g = torch.Generator().manual_seed(0)
    s = torch.rand(500, 3, generator=g, dtype=torch.float64)
    # returns fall towards the corner s_1, s_2 → 1, by a random amount per sample
    depth = ((s[:, 1] - 0.6).clamp(min=0) / 0.4) * ((s[:, 2] - 0.3).clamp(min=0) / 0.7)
    severity = 0.5 + torch.rand(500, generator=g, dtype=torch.float64)
    returns = -0.01 * torch.rand(500, generator=g, dtype=torch.float64) - 0.3 * depth**2 * severity
    corner = (s[:, 1] > 0.8) & (s[:, 2] > 0.55)
    share = {}
    for name in ("linear", "quadratic", "rbf"):
        features = RBFFeatures(n_centers=50) if name == "rbf" else make_features(name)
        result = solve_creps(returns, features.fit(s)(s), 0.5)
        assert result.converged
        p = result.weights / result.weights.sum()
        share[name] = float(p[corner].sum() / corner.double().mean())  # 1: its share
    assert share["linear"] < 0.1 and share["quadratic"] < 0.1, share  # measured 0.006, 0.04
    assert 0.6 < share["rbf"] < 1.5, share  # measured 0.99
