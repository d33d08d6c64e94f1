"""Policy-search learners in ask/tell form."""

from .base import Learner, SampleBuffer
from .reps import REPS, ContextualREPS

__all__ = ["REPS", "ContextualREPS", "Learner", "SampleBuffer"]
