"""The 7-DoF arm shared by all MuJoCo tasks: model file, limits and kinematics.

The model (``assets/arm.xml``) has the link offsets, joint axes and limits of the KUKA LBR
iiwa 14 R820 (SPEC §7): base at the world origin, z up, joint axes z, y, z, y, z, y, z, and a site
``tool`` on the media flange of link 7. Its 14 actuators take ``ctrl = [q_des (7), qd_des (7)]``
(position and velocity servo per joint on top of gravity compensation).

Tasks build their scene on a fresh spec of this file and never copy it::

    spec = arm_spec()
    stick = spec.site("tool").parent.add_body(name="stick", pos=[0, 0, 0.045])
    ...
    model = spec.compile()

The same file is loaded by :class:`Kinematics` (pytorch-kinematics), so forward kinematics and
simulation can never disagree about the geometry.
"""

from __future__ import annotations

import math
import pathlib

import mujoco
import torch

__all__ = [
    "HOME",
    "JOINT_NAMES",
    "MODEL_PATH",
    "N_DOFS",
    "POSITION_LIMITS",
    "TOOL_SITE",
    "VELOCITY_LIMITS",
    "arm_spec",
]

#: The MJCF file of the arm (the single source of its geometry).
MODEL_PATH: pathlib.Path = pathlib.Path(__file__).resolve().parent / "assets" / "arm.xml"

#: Number of arm joints; the arm's controls are ``ctrl[:2 * N_DOFS]``.
N_DOFS: int = 7

#: Joint names in the model, in ``qpos`` order.
JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, N_DOFS + 1))

#: Name of the tool mount site on link 7.
TOOL_SITE: str = "tool"

_DEG = math.pi / 180.0

#: Joint position limits ``|q_j| <= POSITION_LIMITS[j]`` in rad; shape `7` (float64).
POSITION_LIMITS: torch.Tensor = torch.tensor(
    [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0], dtype=torch.float64
) * _DEG

#: Joint velocity limits ``|qd_j| <= VELOCITY_LIMITS[j]`` in rad/s; shape `7` (float64).
VELOCITY_LIMITS: torch.Tensor = torch.tensor(
    [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0], dtype=torch.float64
) * _DEG

#: A rest configuration away from all joint limits (elbow bent, flange near upright); shape `7`.
HOME: torch.Tensor = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0], dtype=torch.float64)


def arm_spec() -> mujoco.MjSpec:
    """Return a fresh, uncompiled :class:`mujoco.MjSpec` of the arm.

    Each call parses :data:`MODEL_PATH` again, so callers may edit the spec freely (add a tool
    below the ``tool`` site's parent body ``link7``, add scene bodies to ``spec.worldbody``,
    change ``spec.option.timestep``) without affecting other tasks.

    Returns:
        The spec of the arm alone (nq = nv = 7, nu = 14).
    """
    return mujoco.MjSpec.from_file(str(MODEL_PATH))
