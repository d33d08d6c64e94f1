"""Policy-search learners in ask/tell form."""

from .base import Learner, SampleBuffer
from .hireps import HiREPS
from .reps import REPS, ContextualREPS
from .sequential import SequentialHiREPS

__all__ = ["REPS", "ContextualREPS", "HiREPS", "Learner", "SampleBuffer", "SequentialHiREPS"]
