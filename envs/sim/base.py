"""The contract between a MuJoCo task and the simulation layer's tools.

The simulation layer (:mod:`torchreps.envs.sim`) knows no task; what it needs of one (to render
its episodes, for example) is this small interface, which every MuJoCo task implements.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import mujoco
import torch

__all__ = ["MujocoTask"]


class MujocoTask(ABC):
    """The contract of a task simulated in MuJoCo (dm_control's split: the simulation layer,
    :mod:`torchreps.envs.sim`, runs the physics; the task defines contexts, episodes and reward).

    Mixed into a :class:`~torchreps.envs.ContextualTask` or
    :class:`~torchreps.envs.SequentialTask`; what :func:`~torchreps.envs.sim.render.render`
    relies on.

    Attributes:
        model: the compiled ``mujoco.MjModel`` of the scene (arm, tool, objects).
        camera: free camera ``(lookat, distance, azimuth, elevation)`` for rendering.
    """

    model: mujoco.MjModel
    camera: tuple[tuple[float, float, float], float, float, float] = (
        (0.5, 0.0, 0.5),
        3.0,
        135.0,
        -25.0,
    )

    @abstractmethod
    def episode_qpos(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Joint positions of the whole scene over the episodes, `n x T x nq`."""
