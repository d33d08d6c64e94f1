"""torchreps: information-theoretic policy search for robot motor skills."""

from .learners import CMAES, REPS, ContextualREPS, CrKR, HiREPS, Learner, SequentialHiREPS
from .warnings import ConvergenceWarning, NumericalWarning

__all__ = ["REPS", "ContextualREPS", "ConvergenceWarning", "Learner", "NumericalWarning"]
__all__ += ["CMAES", "CrKR", "HiREPS", "SequentialHiREPS"]
__version__ = "0.1.0"
