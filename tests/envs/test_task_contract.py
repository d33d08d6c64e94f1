"""One battery over every registered task (dm_control-style): determinism, shapes, bounds, errors.

MuJoCo tasks are built once per module and evaluated on small batches; the analytic tasks run
the same checks.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torchreps.envs import ContextualTask, SequentialTask, make, registered

NAMES = registered()


@pytest.fixture(scope="module", params=NAMES)
def named_task(request):
    return request.param, make(request.param)


def _contexts(task, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    if isinstance(task, SequentialTask):
        return task.reset(n, g)
    return task.sample_contexts(n, g)


def _run(task, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
    if isinstance(task, SequentialTask):
        task.reset_to(contexts) if hasattr(task, "reset_to") else task.reset(contexts.shape[0])
        rewards, _ = task.step(params)
        return rewards
    return task.evaluate(contexts, params)


def _params(task, n: int, seed: int) -> torch.Tensor:
    """Parameters near the task's initial ω (inside its bounds)."""
    g = torch.Generator().manual_seed(seed)
    w0 = task.initial_params().to(torch.float64)
    params = w0 + 0.01 * torch.randn(n, task.param_dim, generator=g, dtype=torch.float64)
    bounds = task.param_bounds
    if bounds is not None:
        params = torch.maximum(torch.minimum(params, bounds[1]), bounds[0])
    return params


def test_is_a_task_with_dimensions(named_task):
    _, task = named_task
    assert isinstance(task, (ContextualTask, SequentialTask))
    assert isinstance(task.context_dim, int) and task.context_dim >= 0
    assert isinstance(task.param_dim, int) and task.param_dim >= 1
    if isinstance(task, SequentialTask):
        assert isinstance(task.horizon, int) and task.horizon >= 1


def test_initial_params_within_bounds(named_task):
    _, task = named_task
    w0 = task.initial_params()
    assert w0.shape == (task.param_dim,)
    assert torch.isfinite(w0).all()
    bounds = task.param_bounds
    if bounds is not None:
        lo, hi = bounds
        assert lo.shape == hi.shape == (task.param_dim,)
        assert (lo < hi).all()
        assert ((w0 >= lo) & (w0 <= hi)).all()


def test_exploration_std_is_positive(named_task):
    _, task = named_task
    std = task.exploration_std()
    assert std.shape == (task.param_dim,)
    assert (std > 0).all() and torch.isfinite(std).all()


def test_contexts_shape_and_determinism(named_task):
    _, task = named_task
    if isinstance(task, SequentialTask):
        first, again = _contexts(task, 5, 7), _contexts(task, 5, 7)
    else:
        first, again = task.sample_contexts(5, torch.Generator().manual_seed(7)), None
        again = task.sample_contexts(5, torch.Generator().manual_seed(7))
    assert first.shape == (5, task.context_dim)
    torch.testing.assert_close(first, again)
    assert torch.isfinite(first).all()
    if hasattr(task, "context_low"):  # the MuJoCo tasks document their context box
        low = torch.tensor(task.context_low, dtype=first.dtype)
        high = torch.tensor(task.context_high, dtype=first.dtype)
        assert ((first >= low) & (first <= high)).all()


def test_evaluate_shapes_and_determinism(named_task):
    _, task = named_task
    contexts = _contexts(task, 3, 1)
    params = _params(task, 3, 2)
    first = _run(task, contexts, params)
    second = _run(task, contexts.clone(), params.clone())
    assert first.shape == (3,)
    assert first.dtype == torch.float64
    assert torch.isfinite(first).all()
    torch.testing.assert_close(first, second, rtol=0, atol=0)


def test_does_not_mutate_inputs(named_task):
    _, task = named_task
    contexts = _contexts(task, 2, 3)
    params = _params(task, 2, 4)
    c0, p0 = contexts.clone(), params.clone()
    _run(task, contexts, params)
    torch.testing.assert_close(contexts, c0, rtol=0, atol=0)
    torch.testing.assert_close(params, p0, rtol=0, atol=0)


def test_out_of_bounds_params_give_finite_returns(named_task):
    _, task = named_task
    bounds = task.param_bounds
    if bounds is None:
        pytest.skip("unbounded task")
    lo, hi = bounds
    contexts = _contexts(task, 2, 5)
    params = torch.stack([lo - 1.0, hi + 1.0])
    returns = _run(task, contexts, params)
    assert returns.shape == (2,)
    assert torch.isfinite(returns).all()
    assert (returns < _run(task, contexts, _params(task, 2, 6)).max()).all()


def test_non_finite_params_give_finite_returns(named_task):
    _, task = named_task
    if task.param_bounds is None:
        pytest.skip("unbounded task: no penalty for non-finite parameters is defined")
    contexts = _contexts(task, task.param_dim, 10)
    params = _params(task, task.param_dim, 11)
    params[torch.arange(task.param_dim), torch.arange(task.param_dim)] = float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        returns = _run(task, contexts, params)
    assert torch.isfinite(returns).all()


def test_bad_input_raises(named_task):
    _, task = named_task
    contexts = _contexts(task, 2, 8)
    with pytest.raises(ValueError):
        _run(task, contexts, torch.zeros(2, task.param_dim + 1, dtype=torch.float64))
    if isinstance(task, ContextualTask):
        with pytest.raises(ValueError):
            task.evaluate(contexts[:1], _params(task, 2, 9))
        with pytest.raises(ValueError, match="n must be"):
            task.sample_contexts(-1)


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        make("no-such-task")
    for name in NAMES:
        assert name in str(err.value)
    for name in ("hockey", "sequential-hockey", "tetherball"):
        assert name in NAMES


@pytest.mark.parametrize("name", NAMES)
def test_gym_wrapper_runs_one_episode(name):
    from torchreps.envs.wrappers import GymWrapper

    env = GymWrapper(make(name), seed=3)
    obs, info = env.reset()
    assert info == {}
    assert obs.shape == env.observation_space.shape
    assert env.action_space.shape == (env.task.param_dim,)
    steps, done = 0, False
    while not done:
        obs, reward, done, truncated, _ = env.step(env.initial_action())
        assert np.isfinite(reward) and not truncated
        steps += 1
    assert steps == getattr(env.task, "horizon", 1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.initial_action())
    with pytest.raises(ValueError, match="action"):
        env.reset()
        env.step(np.zeros(env.task.param_dim + 1))


def test_render_image_strip(tmp_path):
    from torchreps.envs.sim.render import render

    task = make("tetherball")
    try:
        frames = render(
            task,
            torch.zeros(1, 0),
            task.initial_params()[None],
            tmp_path / "strip.png",
            n_frames=3,
            width=64,
            height=48,
        )
    except Exception as err:  # no OpenGL context on this machine (set MUJOCO_GL=egl)
        pytest.skip(f"offscreen rendering unavailable: {err}")
    assert frames.shape == (1, 3, 48, 64, 3)
    assert (tmp_path / "strip.png").stat().st_size > 0
    assert frames.std() > 0  # not a blank image
