"""torchreps: information-theoretic policy search for robot motor skills."""

from .learners import REPS, ContextualREPS, Learner
from .warnings import ConvergenceWarning, NumericalWarning

__all__ = ["REPS", "ContextualREPS", "ConvergenceWarning", "Learner", "NumericalWarning"]
__version__ = "0.1.0"
