"""The phase timers behind scripts/bench/bench_learners.py (no timed assertions)."""

from __future__ import annotations

import torch

import torchreps
from torchreps.timing import PhaseTimer, phase


def test_phases_are_recorded_only_inside_an_active_timer():
    with phase("outside"):
        pass
    with PhaseTimer() as outer:
        with phase("a"):
            pass
        with PhaseTimer() as inner, phase("b"):
            pass
        with phase("a"):
            pass
    assert set(outer.seconds) == {"a", "b"}  # every active timer is charged
    assert set(inner.seconds) == {"b"}
    assert all(v >= 0.0 for v in outer.seconds.values())
    assert outer.total >= sum(outer.seconds.values())
    with phase("after"):
        pass
    assert "after" not in outer.seconds


def test_a_reps_update_reports_its_phases():
    g = torch.Generator().manual_seed(0)
    learner = torchreps.ContextualREPS(2, 3, features="linear")
    s = torch.rand(40, 2, generator=g, dtype=torch.float64)
    w = learner.ask(s, generator=g)
    with PhaseTimer() as timer:
        learner.tell(s, w, -(w**2).sum(1))
    assert {"features", "dual", "fit", "diagnostics"} <= set(timer.seconds)
