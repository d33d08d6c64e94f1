"""Policy-search learners in ask/tell form."""

from .base import Learner, SampleBuffer
from .cmaes import CMAES
from .crkr import CrKR
from .gpreps import GPREPS, GPDirect, ReturnModel
from .hireps import HiREPS
from .reps import REPS, ContextualREPS
from .sequential import SequentialHiREPS

__all__ = [
    "CMAES",
    "GPREPS",
    "REPS",
    "ContextualREPS",
    "CrKR",
    "GPDirect",
    "HiREPS",
    "Learner",
    "ReturnModel",
    "SampleBuffer",
    "SequentialHiREPS",
]
