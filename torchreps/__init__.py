"""torchreps: information-theoretic policy search for robot motor skills."""

from .learners import (
    CMAES,
    GPREPS,
    REPS,
    ContextualREPS,
    CrKR,
    GPDirect,
    HiREPS,
    Learner,
    SequentialHiREPS,
)
from .warnings import ConvergenceWarning, NumericalWarning

__all__ = ["REPS", "ContextualREPS", "ConvergenceWarning", "Learner", "NumericalWarning"]
__all__ += ["CMAES", "GPREPS", "CrKR", "GPDirect", "HiREPS", "SequentialHiREPS"]
__version__ = "0.1.0"
