"""The 7-DoF arm shared by all MuJoCo tasks: model file, limits and kinematics.

The model (``assets/arm.xml``) has the link offsets, joint axes and limits of the KUKA LBR
iiwa 14 R820 (as in the seed paper's simulations): base at the world origin, z up, joint axes z,
y, z, y, z, y, z, and a site
``tool`` on the media flange of link 7. Its 14 actuators take ``ctrl = [q_des (7), qd_des (7)]``
(position and velocity servo per joint on top of gravity compensation).

Tasks build their scene on a fresh spec of this file and never copy it::

    spec = arm_spec()
    stick = spec.site("tool").parent.add_body(name="stick", pos=[0, 0, 0.045], gravcomp=1)
    ...
    model = spec.compile()

Give tool bodies ``gravcomp=1`` too, or the servos carry their weight. The joint torques are
bounded like the real robot's (``actuatorfrcrange`` 320, 320, 176, 176, 110, 40, 40 N m); a
heavy tool may need a larger bound on the wrist joints (``spec.joint("joint6")``).

The same file is loaded by :class:`Kinematics` (pytorch-kinematics), so forward kinematics and
simulation can never disagree about the geometry.
"""

from __future__ import annotations

import math
import pathlib

import mujoco
import torch
from torch import Tensor

from ._pk_compat import build_serial_chain

__all__ = [
    "HOME",
    "JOINT_NAMES",
    "MODEL_PATH",
    "N_DOFS",
    "POSITION_LIMITS",
    "TOOL_SITE",
    "VELOCITY_LIMITS",
    "Kinematics",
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
POSITION_LIMITS: torch.Tensor = (
    torch.tensor([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0], dtype=torch.float64) * _DEG
)

#: Joint velocity limits ``|qd_j| <= VELOCITY_LIMITS[j]`` in rad/s; shape `7` (float64).
VELOCITY_LIMITS: torch.Tensor = (
    torch.tensor([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0], dtype=torch.float64) * _DEG
)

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


class Kinematics:
    """Forward kinematics and Jacobians of the tool site, via pytorch-kinematics.

    Built from :data:`MODEL_PATH` itself (the file MuJoCo simulates), so it always agrees with
    ``mj_kinematics`` / ``mj_jacSite``. Poses are in the arm's base frame (= world frame of the
    model file, base at the origin, z up).

    Args:
        dtype: floating dtype of the chain and the outputs (default float64).
        device: device of the chain and the outputs (default CPU).
        site: name of the end frame (a site or body of the arm; default ``"tool"``).
    """

    def __init__(
        self,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        site: str = TOOL_SITE,
    ):
        if not dtype.is_floating_point:
            raise ValueError(f"dtype: expected a floating dtype, got {dtype}")
        self.dtype = dtype
        self.device = torch.device("cpu" if device is None else device)
        self.site = site
        #: The ``pytorch_kinematics.SerialChain`` from the world body to ``site``.
        self.chain = build_serial_chain(MODEL_PATH, site, dtype=dtype, device=self.device)
        names = tuple(self.chain.get_joint_parameter_names())
        if names != JOINT_NAMES:  # internal invariant of the model file
            raise RuntimeError(f"unexpected joint order {names} in {MODEL_PATH}")

    def _flat(self, q: Tensor, name: str = "q") -> tuple[Tensor, tuple[int, ...]]:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 0 or q.shape[-1] != N_DOFS:
            raise ValueError(f"{name}: expected shape (*, {N_DOFS}), got {tuple(q.shape)}")
        return q.reshape(-1, N_DOFS), q.shape[:-1]

    def forward(self, q: Tensor) -> Tensor:
        """Homogeneous transform of the tool site in the base frame.

        Args:
            q: joint angles `* x 7` (e.g. `B x T x 7` trajectories).

        Returns:
            `* x 4 x 4` transforms ``[[R, p], [0, 1]]``; differentiable w.r.t. ``q``.
        """
        flat, batch = self._flat(q)
        mat = self.chain.forward_kinematics(flat).get_matrix()
        return mat.reshape(*batch, 4, 4)

    __call__ = forward

    def position(self, q: Tensor) -> Tensor:
        """Tool site position in the base frame, `* x 3`."""
        return self.forward(q)[..., :3, 3]

    def jacobian(self, q: Tensor) -> Tensor:
        """Geometric Jacobian of the tool site in the base frame.

        Args:
            q: joint angles `* x 7`.

        Returns:
            `* x 6 x 7`: rows 0..2 map joint velocities to the linear velocity of the site origin
            (MuJoCo's ``jacp`` of ``mj_jacSite``), rows 3..5 to the angular velocity (``jacr``).
        """
        flat, batch = self._flat(q)
        jac = self.chain.jacobian(flat)
        return jac.reshape(*batch, 6, N_DOFS)
