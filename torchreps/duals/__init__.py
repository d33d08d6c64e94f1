"""Dual problems of the REPS family, solved with damped Newton on exact autograd derivatives."""

from .reps import KL_TOL, creps_dual, reps_dual, solve_creps, solve_reps
from .result import DualResult

__all__ = ["KL_TOL", "DualResult", "creps_dual", "reps_dual", "solve_creps", "solve_reps"]
