"""Analytic tasks and the task registry."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

from torchreps import envs


@pytest.mark.parametrize("name", ["linear-quadratic", "rosenbrock"])
def test_known_optimum(name):
    task = envs.make(name)
    s = task.sample_contexts(50, generator=torch.Generator().manual_seed(0))
    best = task.optimal_params(s)
    assert_close(task.evaluate(s, best), task.optimum(s))
    worse = best + 0.1 * torch.randn(
        best.shape, generator=torch.Generator().manual_seed(1), dtype=best.dtype
    )
    assert (task.evaluate(s, worse) < task.optimum(s)).all()


def test_contexts_are_deterministic_per_generator():
    task = envs.make("linear-quadratic")
    a = task.sample_contexts(5, generator=torch.Generator().manual_seed(3))
    b = task.sample_contexts(5, generator=torch.Generator().manual_seed(3))
    assert_close(a, b)
    assert (a >= task.low).all() and (a <= task.high).all()


def test_unknown_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="linear-quadratic"):
        envs.make("no-such-task")


def test_unknown_setting_lists_the_valid_ones():
    with pytest.raises(TypeError, match=r"no setting 'contxt_dim'; valid settings: .*context_dim"):
        envs.make("linear-quadratic", contxt_dim=2)


def test_shape_errors():
    task = envs.make("linear-quadratic")
    with pytest.raises(ValueError, match="params"):
        task.evaluate(torch.zeros(3, 2), torch.zeros(3, 4))
    with pytest.raises(ValueError, match="batch size"):
        task.evaluate(torch.zeros(3, 2), torch.zeros(2, 3))
