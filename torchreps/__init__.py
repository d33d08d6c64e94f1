"""torchreps: information-theoretic policy search for robot motor skills."""

from .learners import CMAES, REPS, ContextualREPS, HiREPS, Learner, SequentialHiREPS
from .warnings import ConvergenceWarning, NumericalWarning

__all__ = ["REPS", "ContextualREPS", "ConvergenceWarning", "Learner", "NumericalWarning"]
__all__ += ["CMAES", "HiREPS", "SequentialHiREPS"]
__version__ = "0.1.0"
