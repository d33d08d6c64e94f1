"""REPS and contextual REPS learners on analytic tasks with known optima."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

import torchreps
from torchreps.envs import make


def _regret(task, learner, n=2000) -> float:
    """Expected regret of the policy's mean action over fresh contexts."""
    s = task.sample_contexts(n, generator=torch.Generator().manual_seed(123))
    omega = learner.policy.mean(s)
    return float((task.optimum(s) - task.evaluate(s, omega)).mean())


@pytest.mark.parametrize("seed", range(5))
def test_contextual_reps_reaches_optimum_on_linear_quadratic(seed):
    task = make("linear-quadratic", context_dim=2, param_dim=3, seed=seed)
    learner = torchreps.ContextualREPS(2, 3, epsilon=0.5, features="linear")
    initial = _regret(task, learner)
    history = learner.optimize(task, 30, 40, generator=torch.Generator().manual_seed(seed))
    assert all(h["converged"] == 1.0 for h in history)
    assert all(abs(h["kl"] - 0.5) <= 1e-3 * 0.5 for h in history)
    # within 1% of the optimum, measured as regret relative to the initial policy's regret
    assert _regret(task, learner) <= 0.01 * initial


def _lq6_relative_regrets(seeds, iterations=120, samples=60, **options):
    """Contextual REPS (ε = 0.5, the learner's defaults updated by ``options``) on a 6-D ω,
    2-D context linear-quadratic task: regret of the mean policy after ``iterations`` updates,
    relative to the initial regret."""
    out = []
    for seed in seeds:
        task = make("linear-quadratic", context_dim=2, param_dim=6, seed=seed)
        learner = torchreps.ContextualREPS(2, 6, epsilon=0.5, **options)
        initial = _regret(task, learner)
        learner.optimize(task, iterations, samples, generator=torch.Generator().manual_seed(seed))
        out.append(_regret(task, learner) / initial)
    return out


def test_contextual_reps_with_default_settings_does_not_collapse_early_on_a_6d_lq():
    """120 updates of 60 samples, ε = 0.5, every other setting the default (the evolution-path
    step-size control): 10 of 10 seeds within 1 % of the initial regret (measured: seeds 0–19
    all ≤ 0.14 %; the seed paper's update, ``step_size_control="none"``, 7 of 10 on seeds 0–9
    and 5 of 10 on seeds 10–19)."""
    rel = _lq6_relative_regrets(range(10))
    assert all(r <= 0.01 for r in rel), rel


def test_seed_papers_update_collapses_early_on_a_6d_lq_in_some_seeds():
    """The failure the default guards against is real: with ``step_size_control="none"``
    seeds 2 and 6 of the test above stall above 1 % (3.6 % and 8.8 % measured)."""
    rel = _lq6_relative_regrets((2, 6), step_size_control="none")
    assert all(r > 0.01 for r in rel), rel


def test_entropy_loss_bound_prevents_the_early_collapse_on_a_6d_linear_quadratic():
    """The seed paper's update with the entropy loss per update bounded by γ = ε = 0.5 nats:
    within 1 % of the initial regret in every seed (measured: seeds 0–19 all ≤ 1e-9; without
    the bound 7 of 10 on seeds 0–9)."""
    rel = _lq6_relative_regrets(range(5), step_size_control="none", entropy_loss_bound=0.5)
    assert all(r <= 0.01 for r in rel), rel


@pytest.mark.slow
def test_contextual_reps_6d_linear_quadratic_more_seeds_and_history():
    rel = _lq6_relative_regrets(range(10, 30)) + _lq6_relative_regrets(range(5), history=3)
    assert all(r <= 0.01 for r in rel), rel
    guarded = _lq6_relative_regrets(
        range(10), covariance_estimate="guarded", step_size_control="none"
    )
    assert all(r <= 0.01 for r in guarded), guarded
    bounded = _lq6_relative_regrets(range(20), step_size_control="none", entropy_loss_bound=0.5)
    assert all(r <= 0.01 for r in bounded), bounded


def test_trust_region_projection_reduces_to_the_seed_papers_update_with_many_samples():
    """With 20,000 samples the weighted ML fit lies inside the dual's trust region (the
    Pythagorean identity of the docstring), so the projected update is the seed paper's; with
    60 samples in 6-D the fit overshoots it and is pulled back onto it."""
    task = make("linear-quadratic", context_dim=2, param_dim=3, seed=0)
    plain = torchreps.ContextualREPS(2, 3)
    projected = torchreps.ContextualREPS(2, 3, project_onto_trust_region=True)
    plain.step(task, 20_000, torch.Generator().manual_seed(0))
    info = projected.step(task, 20_000, torch.Generator().manual_seed(0))
    assert info["projection_t"] == 1.0 and info["fit_kl"] < 0.5
    for name in ("a", "A", "cov"):
        assert_close(getattr(projected.policy, name), getattr(plain.policy, name))
    task6 = make("linear-quadratic", context_dim=2, param_dim=6, seed=0)
    small = torchreps.ContextualREPS(2, 6, project_onto_trust_region=True)
    history = small.optimize(task6, 10, 60, generator=torch.Generator().manual_seed(0))
    over = [h for h in history if h["fit_kl"] > 0.5]
    assert len(over) >= 5 and all(h["projection_t"] < 1.0 for h in over)
    # the episodic learner (no context features) takes the same path
    bowl = make("linear-quadratic", context_dim=0, param_dim=6)
    reps = torchreps.REPS(6, project_onto_trust_region=True)
    h = reps.optimize(bowl, 3, 30, generator=torch.Generator().manual_seed(0))
    assert all(x["fit_kl"] > 0.5 and x["policy_kl"] <= 0.5 * (1 + 1e-6) for x in h)


def test_episodic_reps_solves_a_context_free_bowl_and_is_blind_to_contexts():
    g = torch.Generator().manual_seed(0)
    bowl = make("linear-quadratic", context_dim=0, param_dim=4)
    reps = torchreps.REPS(4, epsilon=0.5, history=2)
    initial = _regret(bowl, reps)
    reps.optimize(bowl, 30, 40, generator=g)
    assert _regret(bowl, reps) <= 0.01 * initial
    # on a contextual task one Gaussian cannot follow the context: contextual REPS does better
    task = make("linear-quadratic", context_dim=2, param_dim=3, seed=1)
    blind, creps = torchreps.REPS(3), torchreps.ContextualREPS(2, 3)
    blind.optimize(task, 30, 40, generator=torch.Generator().manual_seed(1))
    creps.optimize(task, 30, 40, generator=torch.Generator().manual_seed(1))
    s = task.sample_contexts(500, generator=torch.Generator().manual_seed(2))
    blind_regret = float(-task.evaluate(s, blind.ask(s, torch.Generator().manual_seed(3))).mean())
    creps_regret = float(-task.evaluate(s, creps.policy.mean(s)).mean())
    assert creps_regret < 0.1 * blind_regret


def test_rosenbrock_improves_with_history():
    task = make("rosenbrock", context_dim=1, param_dim=2)
    learner = torchreps.ContextualREPS(1, 2, epsilon=0.5, history=3, init_std=0.5)
    initial = _regret(task, learner)
    learner.optimize(task, 40, 30, generator=torch.Generator().manual_seed(0))
    assert len(learner.buffer) == 90
    assert _regret(task, learner) < 0.05 * initial


def test_tell_validates_input():
    learner = torchreps.ContextualREPS(2, 3)
    s = torch.zeros(4, 2, dtype=torch.float64)
    w = learner.ask(s)
    with pytest.raises(ValueError, match="returns"):
        learner.tell(s, w, torch.tensor([0.0, 1.0, float("nan"), 2.0]))
    with pytest.raises(ValueError, match="returns"):
        learner.tell(s, w, torch.zeros(3))
    with pytest.raises(ValueError, match="empty"):
        learner.tell(s[:0], w[:0], torch.zeros(0))
    with pytest.raises(ValueError, match="contexts"):
        learner.tell(torch.zeros(4, 1), w, torch.zeros(4))
    with pytest.raises(ValueError, match="epsilon"):
        torchreps.ContextualREPS(2, 3, epsilon=0.0)


def test_state_dict_resume_reproduces_the_uninterrupted_run():
    task = make("linear-quadratic")

    def run(learner, iterations, g):
        learner.optimize(task, iterations, 20, generator=g)

    full = torchreps.ContextualREPS(2, 3, history=2)
    run(full, 6, torch.Generator().manual_seed(0))
    first = torchreps.ContextualREPS(2, 3, history=2)
    g = torch.Generator().manual_seed(0)
    run(first, 3, g)
    resumed = torchreps.ContextualREPS(2, 3, history=2)
    resumed.load_state_dict(first.state_dict())
    run(resumed, 3, g)
    assert_close(resumed.policy.a, full.policy.a)
    assert_close(resumed.policy.cov, full.policy.cov)
    assert resumed.iteration == 6
