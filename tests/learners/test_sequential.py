"""Time-indexed HiREPS on the sequential push toy against its DP optimum and episodic REPS."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch
from torch.testing import assert_close

from torchreps import ContextualREPS, SequentialHiREPS
from torchreps.envs import OpenLoopTask, SequentialPush
from torchreps.learners.sequential import tilted_marginal
from torchreps.warnings import ConvergenceWarning

F64 = torch.float64
TASK = SequentialPush()  # 3 pushes, zones at 1 (pays 1) and 3 (pays 3), noisy transitions
# one budget for both learners: 30 updates of 50 episodes, the last 2 iterations reused as q
ITERATIONS, EPISODES, HISTORY, EPSILON = 30, 50, 2, 0.5


def _sequential(seed: int, **settings) -> SequentialHiREPS:
    return SequentialHiREPS(
        1,
        1,
        TASK.horizon,
        num_options=3,
        epsilon=EPSILON,
        history=HISTORY,
        init_spread=0.5,
        rbf_centers=10,
        seed=seed,
        **settings,
    )


def _greedy_return(learner: SequentialHiREPS) -> float:
    """Mean total reward of the learned policies executed greedily (no exploration)."""
    ep = learner.run_episodes(TASK, 4000, torch.Generator().manual_seed(123), explore=False)
    return float(ep["returns"].mean())


def _episodic_return(seed: int) -> float:
    """Episodic contextual REPS (one 3-D vector for all pushes, chosen at s_1), same budget."""
    task = OpenLoopTask(TASK)
    learner = ContextualREPS(1, TASK.horizon, epsilon=EPSILON, history=HISTORY, init_std=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        learner.optimize(task, ITERATIONS, EPISODES, generator=torch.Generator().manual_seed(seed))
    s = task.sample_contexts(4000, torch.Generator().manual_seed(123))
    return float(task.evaluate(s, learner.policy.mean(s)).mean())


def test_optimal_value_is_an_upper_bound_of_simple_strategies():
    opt = TASK.optimal_value()
    assert 2.0 < opt < 3.0  # the far zone pays 3, minus the noise of the last push
    task = OpenLoopTask(TASK)
    s = task.sample_contexts(20000, torch.Generator().manual_seed(0))
    omega = torch.full((20000, 3), float(torch.atanh(torch.tensor(1.0 / TASK.max_push))), dtype=F64)
    assert float(task.evaluate(s, omega).mean()) < opt  # three unit pushes, open loop
    no_noise = SequentialPush(noise_std=0.0, start_spread=0.0)
    assert no_noise.optimal_value() == pytest.approx(3.0, abs=2e-3)


def test_run_episodes_shapes_and_tell_info():
    learner = _sequential(seed=0)
    ep = learner.run_episodes(TASK, 20, torch.Generator().manual_seed(0))
    assert ep["contexts"].shape == (3, 20, 1) and ep["params"].shape == (3, 20, 1)
    assert ep["rewards"].shape == (3, 20) and ep["final_rewards"].shape == (20,)
    assert torch.equal(ep["next_contexts"][:-1], ep["contexts"][1:])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        info = learner.tell(
            ep["contexts"], ep["params"], ep["rewards"], ep["next_contexts"], ep["final_rewards"]
        )
    assert info["kl"] <= EPSILON * (1 + 1e-3)
    for key in ("eta", "xi", "responsibility_entropy", "active_options", "mean_return"):
        assert key in info
    assert info["mean_return"] == pytest.approx(float(ep["returns"].mean()))


def test_state_dict_round_trip():
    a = _sequential(seed=1)
    a.optimize(TASK, 2, 30, generator=torch.Generator().manual_seed(1))
    b = _sequential(seed=2)
    b.load_state_dict(a.state_dict())
    s = torch.zeros(5, 1, dtype=F64)
    for k in range(3):
        assert torch.equal(a.act(s, k), b.act(s, k))


def test_bad_arguments():
    with pytest.raises(ValueError, match="horizon"):
        SequentialHiREPS(1, 1, 0)
    learner = _sequential(seed=0)
    with pytest.raises(ValueError, match="step"):
        learner.ask(torch.zeros(2, 1, dtype=F64), 3)
    with pytest.raises(ValueError, match="final_rewards"):
        learner.tell(
            torch.zeros(3, 4, 1),
            torch.zeros(3, 4, 1),
            torch.zeros(3, 4),
            torch.zeros(3, 4, 1),
            torch.zeros(5),
        )


def _sequential_return(seed: int) -> float:
    learner = _sequential(seed)
    learner.optimize(TASK, ITERATIONS, EPISODES, generator=torch.Generator().manual_seed(seed))
    return _greedy_return(learner)


def test_time_indexed_hireps_reaches_90_percent_and_beats_episodic():
    """Default-suite version (one seed) of the slow test below."""
    opt = TASK.optimal_value()
    seq, epi = _sequential_return(0), _episodic_return(0)
    assert seq >= 0.9 * opt, (seq, opt)
    assert epi < seq - 0.1 * opt, (epi, seq)


@pytest.mark.slow
def test_time_indexed_hireps_reaches_90_percent_on_every_seed():
    opt = TASK.optimal_value()
    seq = [_sequential_return(seed) for seed in range(1, 5)]
    epi = [_episodic_return(seed) for seed in range(1, 5)]
    assert min(seq) >= 0.9 * opt, (seq, opt)
    assert sum(epi) / 4 < sum(seq) / 4 - 0.1 * opt, (epi, seq)


def test_option_epsilon_zero_holds_every_steps_option_prior_and_gating():
    learner = SequentialHiREPS(
        1, 1, TASK.horizon, num_options=3, history=2, rbf_centers=5, seed=0, option_epsilon=0.0
    )
    assert learner.fit_gating is False
    before = [copy.deepcopy(p.gating.state_dict()) for p in learner.policy]
    means = [
        torch.stack([o.mean(torch.zeros(1, 1, dtype=F64))[0] for o in p.options])
        for p in learner.policy
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        learner.optimize(TASK, 3, 40, generator=torch.Generator().manual_seed(0))
    for k, pol in enumerate(learner.policy):
        assert pol.num_options == 3  # none pruned
        for name, value in pol.gating.state_dict().items():
            assert torch.equal(value, before[k][name])
        moved = torch.stack([o.mean(torch.zeros(1, 1, dtype=F64))[0] for o in pol.options])
        assert not torch.equal(moved, means[k])  # the options learn


def test_option_epsilon_none_is_the_papers_update():
    a = _sequential(seed=3)
    b = _sequential(seed=3, option_epsilon=None)
    assert b.fit_gating is True
    for learner in (a, b):
        learner.optimize(TASK, 2, 30, generator=torch.Generator().manual_seed(3))
    assert a.state_dict().keys() == b.state_dict().keys()
    for key, state in a.policy.state_dict().items():
        for name, value in state.items():
            assert torch.equal(value, b.policy.state_dict()[key][name]), (key, name)
    with pytest.raises(ValueError, match="option_epsilon"):
        SequentialHiREPS(1, 1, 3, option_epsilon=-0.1)


def test_tilted_marginal_moves_at_most_the_bound_towards_the_target():
    prior = torch.tensor([[0.5, 0.5], [0.2, 0.8], [0.3, 0.7]], dtype=F64)
    target = torch.tensor([[0.9, 0.1], [0.21, 0.79], [1.0, 0.0]], dtype=F64)
    c = tilted_marginal(prior, target, 0.02)
    kl = (c * torch.log(c / prior)).sum(1)
    assert_close(kl[[0, 2]], torch.full((2,), 0.02, dtype=F64), atol=1e-9, rtol=0)
    assert_close(c[1], target[1], atol=1e-12, rtol=0)  # within the bound: the target itself
    assert (c[:, 0] > prior[:, 0])[[0, 2]].all()  # towards the target


def test_positive_option_epsilon_moves_each_steps_prior_by_at_most_the_bound():
    learner = SequentialHiREPS(
        1, 1, TASK.horizon, num_options=2, history=2, rbf_centers=5, seed=1, option_epsilon=0.05
    )
    g = torch.Generator().manual_seed(1)
    moved = False
    for _ in range(2):
        priors = [p.gating.prior.clone() for p in learner.policy]
        learner.step(TASK, 40, g)
        for k, pol in enumerate(learner.policy):
            assert pol.num_options == 2
            kl = float((pol.gating.prior * torch.log(pol.gating.prior / priors[k])).sum())
            assert kl <= 0.05 * (1 + 1e-6)
            moved |= kl > 1e-6
    assert moved
