"""Tasks of torchreps: analytic objectives and MuJoCo robot tasks (``torchreps.envs``).

Build a task by name with :func:`make`; :func:`registered` lists the names.
"""

from .analytic import ContextualRosenbrock, LinearQuadratic
from .base import ContextualTask, MujocoTask, SequentialTask
from .hockey import HockeyTargetShooting
from .multimodal import Bimodal
from .registry import make, register, registered
from .sequential_hockey import SequentialHockey
from .sequential_toy import SequentialPush
from .tetherball import Tetherball
from .wrappers import GymWrapper, OpenLoopTask

register("linear-quadratic", LinearQuadratic)
register("rosenbrock", ContextualRosenbrock)
register("hockey", HockeyTargetShooting)
register("sequential-hockey", SequentialHockey)
register("tetherball", Tetherball)
register("bimodal", Bimodal)
register("sequential-toy", SequentialPush)

__all__ = [
    "Bimodal",
    "ContextualRosenbrock",
    "ContextualTask",
    "GymWrapper",
    "HockeyTargetShooting",
    "LinearQuadratic",
    "MujocoTask",
    "OpenLoopTask",
    "SequentialHockey",
    "SequentialPush",
    "SequentialTask",
    "Tetherball",
    "make",
    "register",
    "registered",
]
