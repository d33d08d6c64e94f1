"""torchreps: information-theoretic policy search for robot motor skills."""

from .warnings import ConvergenceWarning, NumericalWarning

__all__ = ["ConvergenceWarning", "NumericalWarning"]
__version__ = "0.1.0"
