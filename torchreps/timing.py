"""Wall time of the phases of an update (features, dual, fit, model refit, sampling).

The learners mark their phases with :func:`phase`; nothing is measured unless a
:class:`PhaseTimer` is active, so an unobserved update pays one global lookup per phase. A
benchmark (``scripts/bench/bench_learners.py``) or a user who wonders where an update's time
goes wraps the call::

    with PhaseTimer() as timer:
        learner.tell(contexts, params, returns)
    timer.seconds  # {"features": ..., "dual": ..., "fit": ...}

Nested phases are charged to both (``dual`` inside ``sampling`` counts in each), phases that
recur (the E- and M-steps of HiREPS) are summed.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import AbstractContextManager, nullcontext

__all__ = ["PhaseTimer", "phase"]

_ACTIVE: list[PhaseTimer] = []  # the timers that are recording (innermost last)
_IDLE = nullcontext()


class _Phase(AbstractContextManager):
    __slots__ = ("name", "start")

    def __init__(self, name: str) -> None:
        self.name = name

    def __enter__(self) -> _Phase:
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        elapsed = time.perf_counter() - self.start
        for timer in _ACTIVE:
            timer.seconds[self.name] += elapsed


def phase(name: str) -> AbstractContextManager:
    """A context manager that charges its wall time to ``name`` in every active
    :class:`PhaseTimer` (a shared no-op when none is active)."""
    return _Phase(name) if _ACTIVE else _IDLE


class PhaseTimer(AbstractContextManager):
    """Collects the wall time of the :func:`phase` blocks run while it is active.

    Attributes:
        seconds: phase name → seconds (summed over repeats of a phase).
        total: wall time of the whole ``with`` block.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.total = 0.0

    def __enter__(self) -> PhaseTimer:
        _ACTIVE.append(self)
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.total += time.perf_counter() - self._start
        _ACTIVE.remove(self)
