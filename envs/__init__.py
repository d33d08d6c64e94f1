"""Tasks of torchreps: analytic objectives and MuJoCo robot tasks (``torchreps.envs``).

Build a task by name with :func:`make`; :func:`registered` lists the names.
"""

from .analytic import ContextualRosenbrock, LinearQuadratic
from .base import ContextualTask, SequentialTask
from .registry import make, register, registered

register("linear-quadratic", LinearQuadratic)
register("rosenbrock", ContextualRosenbrock)

__all__ = [
    "ContextualRosenbrock",
    "ContextualTask",
    "LinearQuadratic",
    "SequentialTask",
    "make",
    "register",
    "registered",
]
