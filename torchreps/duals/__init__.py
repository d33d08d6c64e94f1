"""Dual problems of the REPS family, solved with damped Newton on exact autograd derivatives."""

from .hireps import hireps_dual, responsibility_entropy, solve_hireps
from .reps import KL_TOL, creps_dual, reps_dual, solve_creps, solve_reps
from .result import DualResult
from .sequential import sequential_hireps_dual, solve_sequential_hireps

__all__ = ["KL_TOL", "DualResult", "creps_dual", "reps_dual", "solve_creps", "solve_reps"]
__all__ += [
    "hireps_dual",
    "responsibility_entropy",
    "sequential_hireps_dual",
    "solve_hireps",
    "solve_sequential_hireps",
]
