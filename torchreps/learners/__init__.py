"""Policy-search learners in ask/tell form, and the name → learner registry :func:`make`."""

from __future__ import annotations

import warnings
from typing import Any

from .base import Learner, SampleBuffer
from .cmaes import CMAES
from .crkr import CrKR
from .gpreps import GPREPS
from .hireps import HiREPS
from .registry import make, register, registered
from .reps import REPS, ContextualREPS
from .sequential import SequentialHiREPS

__all__ = [
    "CMAES",
    "GPREPS",
    "REPS",
    "ContextualREPS",
    "CrKR",
    "HiREPS",
    "Learner",
    "SampleBuffer",
    "SequentialHiREPS",
    "make",
    "register",
    "registered",
]

_MOVED = {"GPDirect": "torchreps.models", "ReturnModel": "torchreps.models"}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        warnings.warn(
            f"torchreps.learners.{name} moved to {_MOVED[name]}.{name}; the old path goes away "
            "in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        from .. import models

        return getattr(models, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
