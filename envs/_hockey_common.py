"""Table, pucks and contact physics shared by the hockey tasks.

Geometry and units (SI: metres, seconds, kilograms). The table top is the plane ``z = 0`` of the
robot's base frame (the arm stands at the origin at the near end of the table, z up). Each puck
is a flat cylinder with three slide joints (x, y, z): it translates freely, rests on the table
under gravity and does not spin, which is what an air-hockey puck on a low-friction table does
for the purposes of these tasks. The drawn table spans x ∈ [−0.3, 3.2], y ∈ [−1.0, 1.6]; it
has no rails, and the plane it is drawn on is unbounded, so a puck that leaves it keeps sliding
(and is reported where it stops).

Contacts are explicit ``<pair>`` elements so that each pair has its own law:

* puck–table: Coulomb friction μ_p (elliptic cone), so a puck launched with speed v slides
  ``v² / (2 μ_p g)`` before it stops (tested);
* puck–puck and stick–puck: frictionless (condim 1) with a deliberate coefficient of
  restitution e. The normal contact is a linear spring-damper in MuJoCo's constraint space,
  given by a *direct* ``solref = (−k, −b)`` (stiffness, damping) and a constant impedance, so
  the response does not depend on the masses or the impact speed. k fixes the contact duration
  (k = (π / t_c)² for the undamped case, t_c = 20 ms); b is calibrated numerically (bisection
  on a two-puck model at the task's time step) so that the simulated e, averaged over the
  arrival phase of the impact within a time step, equals the configured one — the
  continuous-time formula is off because the contact releases as soon as the spring-damper
  force would pull, and single impacts scatter by about ±0.02–0.04 with the phase. Impacts use
  sphere proxies of the puck radius (one contact point, normal along the centre line), the
  table contact a small support sphere under each puck. Direct solref is stable at 1–2 ms
  steps; a soft time-constant solref with little damping gains energy on slide joints and is
  not used.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from .sim.arm import N_DOFS, VELOCITY_LIMITS, arm_spec
from .sim.physics import add_contact_pair, minimum_jerk_hit, restitution_solref, solve_ik

__all__ = [
    "GRAVITY",
    "MALLET_GEOM",
    "Puck",
    "add_contact_pair",
    "add_mallet",
    "add_puck",
    "add_table",
    "build_hockey_model",
    "closest_approach",
    "hit_demonstration",
    "hit_geom",
    "minimum_jerk_hit",
    "puck_qpos_slice",
    "rest_position",
    "restitution_solref",
    "slide_distance",
    "solve_ik",
    "support_geom",
]

GRAVITY = 9.81


@dataclass(frozen=True)
class Puck:
    """A puck: flat cylinder of ``radius`` and ``height`` (m), ``mass`` (kg), sliding friction
    coefficient ``friction`` against the table (dimensionless)."""

    name: str
    radius: float = 0.04
    height: float = 0.02
    mass: float = 0.1
    friction: float = 0.05
    rgba: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 1.0)


def add_table(
    spec: mujoco.MjSpec,
    x_range: tuple[float, float] = (-0.3, 3.2),
    y_range: tuple[float, float] = (-1.0, 1.6),
    thickness: float = 0.05,
) -> str:
    """Add the table top (plane ``z = 0``) and a visual slab under it; returns the plane's name."""
    cx, cy = 0.5 * (x_range[0] + x_range[1]), 0.5 * (y_range[0] + y_range[1])
    hx, hy = 0.5 * (x_range[1] - x_range[0]), 0.5 * (y_range[1] - y_range[0])
    wb = spec.worldbody
    wb.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[cx, cy, 0.0],
        size=[hx, hy, 0.1],
        rgba=[0.85, 0.88, 0.92, 1.0],
        contype=0,
        conaffinity=0,
    )
    wb.add_geom(
        name="table_slab",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[cx, cy, -0.5 * thickness - 1e-3],
        size=[hx, hy, 0.5 * thickness],
        rgba=[0.45, 0.3, 0.2, 1.0],
        contype=0,
        conaffinity=0,
    )
    return "table"


def add_puck(spec: mujoco.MjSpec, puck: Puck, xy: tuple[float, float]) -> str:
    """Add ``puck`` resting on the table at ``xy`` with slide joints ``{name}_x/_y/_z``.

    The joints' zero is the initial position, so qpos of the puck is its displacement; use
    :func:`puck_qpos_slice` and the body's initial position to get world coordinates. Returns the
    geom's name (the puck's name).
    """
    body = spec.worldbody.add_body(name=puck.name, pos=[xy[0], xy[1], 0.5 * puck.height])
    for axis, suffix in zip(np.eye(3), "xyz", strict=True):
        body.add_joint(name=f"{puck.name}_{suffix}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    body.add_geom(
        name=puck.name,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[puck.radius, 0.5 * puck.height, 0.0],
        mass=puck.mass,
        rgba=list(puck.rgba),
        contype=0,
        conaffinity=0,
    )
    # Impact proxy: a massless sphere of the puck's radius at its centre. Against other pucks
    # and the mallet it gives one contact point with the normal along the centre line (the
    # side-on contact of two discs); cylinder–cylinder collisions produce a varying number of
    # contact points, which would change the effective stiffness and damping of the impact.
    body.add_geom(
        name=hit_geom(puck.name),
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[puck.radius, 0.0, 0.0],
        mass=0.0,
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
        contype=0,
        conaffinity=0,
    )
    # Support proxy: a small massless sphere at the centre of the bottom face carries the
    # puck–table contact, one contact point with a vertical normal. (A cylinder on a plane
    # gets 3–4 contact points that appear and vanish as the puck settles, which makes it
    # chatter on the table.) The puck cannot tip (slide joints only), so one support is enough.
    body.add_geom(
        name=support_geom(puck.name),
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        pos=[0.0, 0.0, -0.5 * puck.height + _SUPPORT_RADIUS],
        size=[_SUPPORT_RADIUS, 0.0, 0.0],
        mass=0.0,
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
        contype=0,
        conaffinity=0,
    )
    return puck.name


_SUPPORT_RADIUS = 0.005


def hit_geom(name: str) -> str:
    """Name of the impact proxy geom of puck ``name``."""
    return f"{name}_hit"


def support_geom(name: str) -> str:
    """Name of the table-contact proxy geom of puck ``name``."""
    return f"{name}_support"


MALLET_GEOM = "mallet"


def add_mallet(
    spec: mujoco.MjSpec,
    length: float = 0.25,
    radius: float = 0.035,
    height: float = 0.03,
    mass: float = 0.3,
) -> str:
    """Mount the hockey stick on the arm's ``tool`` site and return the striking geom's name.

    The stick is a shaft of ``length`` (m) along the flange's z axis ending in a cylindrical
    mallet head (``radius``, ``height``), like an air-hockey mallet: rotationally symmetric
    about the flange axis, so only the flange's position and pointing direction matter. The
    site ``mallet_center`` marks the head's centre. Only explicit contact pairs touch it.
    """
    tool = spec.site("tool")
    link7 = tool.parent
    body = link7.add_body(name="stick", pos=list(tool.pos), gravcomp=1.0)
    body.add_geom(
        name="stick_shaft",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.0, 0.0, 0.0, 0.0, 0.0, length],
        size=[0.012, 0.0, 0.0],
        mass=0.5 * mass,
        rgba=[0.2, 0.2, 0.2, 1.0],
        contype=0,
        conaffinity=0,
    )
    body.add_geom(
        name=MALLET_GEOM,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[0.0, 0.0, length + 0.5 * height],
        size=[radius, 0.5 * height, 0.0],
        mass=0.5 * mass,
        rgba=[0.8, 0.1, 0.1, 1.0],
        contype=0,
        conaffinity=0,
    )
    body.add_site(name="mallet_center", pos=[0.0, 0.0, length + 0.5 * height], size=[0.01, 0, 0])
    return MALLET_GEOM


def puck_qpos_slice(model: mujoco.MjModel, name: str) -> slice:
    """qpos indices of the puck's (x, y, z) slide joints (contiguous)."""
    adr = model.jnt_qposadr[model.joint(f"{name}_x").id]
    return slice(int(adr), int(adr) + 3)


def slide_distance(speed: np.ndarray | float, friction: float) -> np.ndarray | float:
    """Distance v² / (2 μ g) a puck launched with ``speed`` slides before it stops."""
    return np.square(speed) / (2.0 * friction * GRAVITY)


def rest_position(pos: torch.Tensor, vel: torch.Tensor, friction: float) -> torch.Tensor:
    """Where a freely sliding puck comes to rest: ``x + v̂ |v|² / (2 μ g)`` (Coulomb friction).

    Args:
        pos, vel: planar positions and velocities `* x 2` (m, m/s).
        friction: sliding friction coefficient μ.

    Returns:
        Rest positions `* x 2`.
    """
    return pos + vel * vel.norm(dim=-1, keepdim=True) / (2.0 * friction * GRAVITY)


def closest_approach(start: torch.Tensor, end: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """Distance of ``point`` from the straight segment ``start → end`` (all `* x 2`); `*`."""
    seg = end - start
    length_sq = (seg * seg).sum(-1).clamp(min=1e-300)
    s = (((point - start) * seg).sum(-1) / length_sq).clamp(0.0, 1.0)
    return (start + s[..., None] * seg - point).norm(dim=-1)


#: Height of the mallet head's centre above the table when it strikes (m): its bottom face
#: clears the table by 3 mm and it covers the lower 17 mm of a 20 mm puck.
MALLET_HEIGHT = 0.018


def build_hockey_model(
    pucks: list[Puck],
    restitution: float = 0.8,
    stick_restitution: float = 0.8,
    contact_time: float = 0.02,
    timestep: float = 0.002,
) -> mujoco.MjModel:
    """Compile arm + stick + table + ``pucks`` (in qpos order after the arm's 7 joints).

    Every puck body sits at the world origin, so its (x, y) slide coordinates are its world
    position on the table. Contacts: each puck–table (Coulomb, its own μ), each puck–puck and
    mallet–puck (frictionless, restitution ``restitution`` / ``stick_restitution``),
    mallet–table and arm links/stick shaft–table/pucks (frictionless, default soft contact), so
    no part of the robot passes through the table or a puck.
    """
    spec = arm_spec()
    spec.option.timestep = timestep
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    table = add_table(spec)
    mallet = add_mallet(spec)
    for name, kind in (
        ("mallet_pos", mujoco.mjtSensor.mjSENS_FRAMEPOS),
        ("mallet_linvel", mujoco.mjtSensor.mjSENS_FRAMELINVEL),
    ):  # the mallet head's centre in the world frame, for the executed stroke
        spec.add_sensor(
            name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="mallet_center"
        )
    for puck in pucks:
        add_puck(spec, puck, (0.0, 0.0))
        add_contact_pair(spec, table, support_geom(puck.name), friction=puck.friction)
        add_contact_pair(
            spec,
            mallet,
            hit_geom(puck.name),
            solref=restitution_solref(stick_restitution, contact_time, timestep),
        )
    for i, first in enumerate(pucks):
        for second in pucks[i + 1 :]:
            add_contact_pair(
                spec,
                hit_geom(first.name),
                hit_geom(second.name),
                solref=restitution_solref(restitution, contact_time, timestep),
            )
    add_contact_pair(spec, mallet, table)
    # The rest of the arm and the stick's shaft are solid too: they rest on / push the table
    # and the pucks like any body would (frictionless, MuJoCo's default soft contact).
    for link in _ARM_CONTACT_GEOMS:
        add_contact_pair(spec, link, table)
        for puck in pucks:
            add_contact_pair(spec, link, hit_geom(puck.name))
    return spec.compile()


#: Arm geoms that can reach the table or a puck (the base and link 1 stand above the origin).
_ARM_CONTACT_GEOMS = (
    "link3_geom",
    "link4_geom",
    "link5_geom",
    "link6_geom",
    "link7_geom",
    "stick_shaft",
)


# IK seed: elbow up, flange pointing down, arm turned towards +y.
_IK_SEED = np.array([1.6, 0.3, 0.0, 1.6, 0.0, 1.2, 0.0])


@dataclass(frozen=True)
class HitDemo:
    """A demonstrated hit: rest pose, contact pose and velocity, movement time, trajectory."""

    q_rest: np.ndarray
    q_hit: np.ndarray
    qd_hit: np.ndarray
    movement_time: float
    positions: np.ndarray


def hit_demonstration(
    model: mujoco.MjModel,
    puck_xy: tuple[float, float],
    direction: np.ndarray,
    speed: float,
    puck_radius: float = 0.04,
    backswing: float = 0.2,
    dt: float = 0.002,
) -> HitDemo:
    """A swing that meets the puck at ``puck_xy`` moving along ``direction`` at ``speed`` m/s.

    Contact pose q_hit: mallet centre at ``puck_xy − (r_puck + r_mallet) n̂`` (n̂ = ``direction``),
    stick vertical (IK). Contact velocity q̇_hit: the joint velocity of least limit-weighted norm
    that moves the mallet centre at ``speed · n̂`` (position only; the stick may tilt). The swing
    accelerates from rest over ``T = 2 · backswing / speed`` with the minimum-jerk velocity
    profile ``q̇(t) = q̇_hit (3 s² − 2 s³)``, ``s = t / T``, so it starts at rest in
    ``q_rest = q_hit − q̇_hit T / 2`` (≈ ``backswing`` m behind the contact point) and never
    moves faster than at contact.
    """
    n_hat = np.asarray(direction, dtype=np.float64)
    n_hat = n_hat / np.linalg.norm(n_hat)
    mallet_r = float(model.geom(MALLET_GEOM).size[0])
    contact = np.array(puck_xy) - (puck_radius + mallet_r) * n_hat
    q_hit = solve_ik(
        model,
        "mallet_center",
        np.array([*contact, MALLET_HEIGHT]),
        np.array([0, 0, -1.0]),
        _IK_SEED,
    )
    data = _data_at(model, q_hit)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, model.site("mallet_center").id)
    w = np.diag(VELOCITY_LIMITS.numpy())
    target_vel = speed * np.array([*n_hat, 0.0])
    qd_hit = w @ np.linalg.lstsq(jacp[:, :N_DOFS] @ w, target_vel, rcond=None)[0]
    movement_time = 2.0 * backswing / speed
    q_rest = q_hit - 0.5 * movement_time * qd_hit
    positions = minimum_jerk_hit(q_rest, q_hit, qd_hit, movement_time, dt)
    return HitDemo(q_rest, q_hit, qd_hit, movement_time, positions)


def _data_at(model: mujoco.MjModel, q: np.ndarray) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:N_DOFS] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return data
