"""Policy-search learners in ask/tell form."""

from .base import Learner, SampleBuffer
from .cmaes import CMAES
from .crkr import CrKR
from .hireps import HiREPS
from .reps import REPS, ContextualREPS
from .sequential import SequentialHiREPS

__all__ = [
    "CMAES",
    "REPS",
    "ContextualREPS",
    "CrKR",
    "HiREPS",
    "Learner",
    "SampleBuffer",
    "SequentialHiREPS",
]
