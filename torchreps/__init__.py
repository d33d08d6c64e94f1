"""torchreps: information-theoretic policy search for robot motor skills."""

from __future__ import annotations

from typing import Any

from .learners import (
    CMAES,
    GPREPS,
    REPS,
    ContextualREPS,
    CrKR,
    HiREPS,
    Learner,
    SequentialHiREPS,
)
from .training import load_policy
from .warnings import ConvergenceWarning, NumericalWarning

__all__ = ["REPS", "ContextualREPS", "ConvergenceWarning", "Learner", "NumericalWarning"]
__all__ += ["CMAES", "GPREPS", "CrKR", "GPDirect", "HiREPS", "SequentialHiREPS", "load_policy"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    # The GP-direct return model lives in torchreps.models; importing it loads gpytorch, so it is
    # re-exported here on first access only.
    if name == "GPDirect":
        from .models import GPDirect

        return GPDirect
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
