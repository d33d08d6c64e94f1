"""Moved names keep working for one release, with a DeprecationWarning naming the new path."""

from __future__ import annotations

import importlib
import sys

import pytest


@pytest.mark.parametrize(
    ("old", "new", "name"),
    [
        ("torchreps.envs.arm", "torchreps.envs.sim.arm", "Kinematics"),
        ("torchreps.envs.execution", "torchreps.envs.sim.execution", "Executor"),
        ("torchreps.envs.render", "torchreps.envs.sim.render", "render"),
        ("torchreps.envs.gym", "torchreps.envs.wrappers", "GymWrapper"),
    ],
)
def test_moved_modules_warn_and_alias(old, new, name):
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
        module = importlib.import_module(old)
    assert getattr(module, name) is getattr(importlib.import_module(new), name)


@pytest.mark.parametrize(
    ("module", "name", "new"),
    [
        ("torchreps.learners", "GPDirect", "torchreps.models"),
        ("torchreps.learners", "ReturnModel", "torchreps.models"),
        ("torchreps.learners.gpreps", "GPDirect", "torchreps.models"),
        ("torchreps.envs.sequential_toy", "OpenLoopTask", "torchreps.envs.wrappers"),
    ],
)
def test_moved_names_warn_and_alias(module, name, new):
    with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
        value = getattr(importlib.import_module(module), name)
    assert value is getattr(importlib.import_module(new), name)


def test_sequential_optimize_old_keyword_warns():
    import torch

    import torchreps
    from torchreps.envs import make

    task = make("sequential-toy")
    learner = torchreps.SequentialHiREPS(1, 1, horizon=task.horizon, num_options=2)
    with pytest.warns(DeprecationWarning, match="samples_per_iteration"):
        history = learner.optimize(
            task, 1, episodes_per_iteration=20, generator=torch.Generator().manual_seed(0)
        )
    assert len(history) == 1 and history[0]["samples"] == 20
