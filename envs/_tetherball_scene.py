"""Scene of the tetherball task: arm + paddle, pole, ball on a string (see :mod:`.tetherball`).

Metres, kilograms, robot base frame (z up, floor z = 0).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from .sim import physics as ph
from .sim.arm import arm_spec

__all__ = [
    "BALL_MASS",
    "BALL_RADIUS",
    "HANDLE_LENGTH",
    "PADDLE_HALF_THICKNESS",
    "PADDLE_RADIUS",
    "POLE_HEIGHT",
    "POLE_RADIUS",
    "POLE_XY",
    "STRING_LENGTH",
    "ball_rest",
    "build_tetherball_model",
    "tether_quat",
]

#: Pole position on the floor (m).
POLE_XY = (1.0, 0.0)
POLE_HEIGHT = 1.6
POLE_RADIUS = 0.025
STRING_LENGTH = 1.0
BALL_RADIUS = 0.08
BALL_MASS = 0.3
PADDLE_RADIUS = 0.1
PADDLE_HALF_THICKNESS = 0.01
HANDLE_LENGTH = 0.15


def build_tetherball_model(
    paddle_restitution: float = 0.7, pole_restitution: float = 0.5, timestep: float = 0.002
) -> mujoco.MjModel:
    """Compile arm + paddle + pole + tethered ball (ball joint ``tether`` after the arm's 7)."""
    spec = arm_spec()
    spec.option.timestep = timestep
    tool = spec.site("tool")
    paddle = tool.parent.add_body(name="paddle", pos=list(tool.pos), gravcomp=1.0)
    paddle.add_geom(
        name="handle",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, 0, 0, 0, HANDLE_LENGTH],
        size=[0.012, 0, 0],
        mass=0.1,
        rgba=[0.2, 0.2, 0.2, 1],
        contype=0,
        conaffinity=0,
    )
    centre = [0.0, 0.0, HANDLE_LENGTH + PADDLE_RADIUS]
    # Cylinder axis (its z) along the flange's y axis: the paddle's face normal. In the
    # mirror-symmetric poses (joints 1, 3, 5, 7 at zero) the flange's y axis is the world's ±y.
    face = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
    paddle.add_geom(
        name="paddle",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=centre,
        quat=face,
        size=[PADDLE_RADIUS, PADDLE_HALF_THICKNESS, 0],
        mass=0.2,
        rgba=[0.1, 0.5, 0.1, 1],
        contype=0,
        conaffinity=0,
    )
    paddle.add_site(name="paddle_center", pos=centre, quat=face, size=[0.01, 0, 0])

    wb = spec.worldbody
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.1],
        rgba=[0.8, 0.8, 0.8, 1],
        contype=0,
        conaffinity=0,
    )
    wb.add_geom(
        name="pole",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[*POLE_XY, 0.5 * POLE_HEIGHT],
        size=[POLE_RADIUS, 0.5 * POLE_HEIGHT, 0],
        rgba=[0.6, 0.6, 0.6, 1],
        contype=0,
        conaffinity=0,
    )
    tether = wb.add_body(name="tether", pos=[*POLE_XY, POLE_HEIGHT])
    tether.add_joint(name="tether", type=mujoco.mjtJoint.mjJNT_BALL, damping=1e-3)
    tether.add_geom(
        name="string",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, 0, 0, 0, -(STRING_LENGTH - BALL_RADIUS)],
        size=[0.004, 0, 0],
        mass=1e-4,
        rgba=[0.9, 0.9, 0.8, 1],
        contype=0,
        conaffinity=0,
    )
    tether.add_geom(
        name="ball",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        pos=[0, 0, -STRING_LENGTH],
        size=[BALL_RADIUS, 0, 0],
        mass=BALL_MASS,
        rgba=[0.95, 0.8, 0.1, 1],
        contype=0,
        conaffinity=0,
    )
    tether.add_site(name="ball", pos=[0, 0, -STRING_LENGTH], size=[0.01, 0, 0])
    ph.add_contact_pair(
        spec, "paddle", "ball", solref=ph.restitution_solref(paddle_restitution, 0.02, timestep)
    )
    ph.add_contact_pair(
        spec, "pole", "ball", solref=ph.restitution_solref(pole_restitution, 0.02, timestep)
    )
    # The rest of the robot is solid for the ball and the pole as well (frictionless, default
    # soft contact): a forearm that sweeps into the ball pushes it, and nothing passes the pole.
    for link in ("link4_geom", "link5_geom", "link6_geom", "link7_geom", "handle"):
        ph.add_contact_pair(spec, link, "ball")
        ph.add_contact_pair(spec, link, "pole")
    ph.add_contact_pair(spec, "paddle", "pole")
    spec.add_sensor(
        name="ball_pos",
        type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ball",
    )
    spec.add_sensor(
        name="ball_vel",
        type=mujoco.mjtSensor.mjSENS_FRAMELINVEL,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ball",
    )
    return spec.compile()


def ball_rest() -> np.ndarray:
    """Ball centre at rest, leaning against the pole on the robot's side (m)."""
    tilt = math.asin((POLE_RADIUS + BALL_RADIUS) / STRING_LENGTH)
    return np.array(
        [
            POLE_XY[0] - STRING_LENGTH * math.sin(tilt),
            POLE_XY[1],
            POLE_HEIGHT - STRING_LENGTH * math.cos(tilt),
        ]
    )


def tether_quat() -> np.ndarray:
    """Ball-joint orientation of the resting ball (rotation about y by the string's tilt)."""
    tilt = math.asin((POLE_RADIUS + BALL_RADIUS) / STRING_LENGTH)
    return np.array([math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0])
