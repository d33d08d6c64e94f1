"""Dual problems of the REPS family, solved in float64 by a damped Newton method.

Episodic and contextual REPS (:func:`solve_reps`, :func:`solve_creps`) take value, gradient and
Hessian in closed form from two passes over the samples; ``derivatives="autograd"`` takes value
and gradient from ``torch.autograd`` instead (the reference the closed forms are tested
against). The HiREPS and time-indexed HiREPS duals take value and gradient from
``torch.func`` autograd and a closed-form Hessian (checked against ``torch.func.hessian``).
"""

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
