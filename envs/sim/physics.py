"""Contact laws, inverse kinematics and demonstrations shared by the MuJoCo tasks.

* :func:`add_contact_pair` — explicit contact pairs: Coulomb friction or frictionless, and
  spring-damper impacts with a direct ``solref = (−k, −b)`` and constant impedance;
* :func:`restitution_solref` — the (k, b) of a deliberate coefficient of restitution,
  calibrated on a two-body impact at the task's time step (see :mod:`._hockey_common`);
* :func:`solve_ik` — damped least-squares IK of a site (position and pointing direction);
* :func:`minimum_jerk_hit` — the demonstration of a hit (rest → contact state).
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np

__all__ = ["add_contact_pair", "minimum_jerk_hit", "restitution_solref", "solve_ik"]

# Impedance of the spring-damper contacts: constant (no dependence on penetration), close to 1.
_SOLIMP_HARD = (0.99, 0.99, 0.001, 0.5, 2.0)


def add_contact_pair(
    spec: mujoco.MjSpec,
    geom1: str,
    geom2: str,
    *,
    friction: float | None = None,
    solref: tuple[float, float] | None = None,
) -> None:
    """Add an explicit contact pair.

    With ``friction`` the pair has sliding friction (condim 3, elliptic cone set on the model);
    without it the pair is frictionless (condim 1). ``solref`` (direct ``(−k, −b)``) makes it a
    spring-damper contact with constant impedance, see :func:`restitution_solref`.
    """
    pair = spec.add_pair(geomname1=geom1, geomname2=geom2)
    if friction is None:
        pair.condim = 1
    else:
        pair.condim = 3
        pair.friction = [friction, friction, 0.0, 0.0, 0.0]
    if solref is not None:
        pair.solref = list(solref)
        pair.solimp = list(_SOLIMP_HARD)


def solve_ik(
    model: mujoco.MjModel,
    site: str,
    position: np.ndarray,
    z_axis: np.ndarray,
    q_init: np.ndarray,
    n_iter: int = 200,
    damping: float = 1e-3,
) -> np.ndarray:
    """Damped least-squares IK of the arm (first 7 qpos) for a site position and z-axis direction.

    Args:
        model: compiled task model (the arm's joints are qpos[:7]).
        site: name of the site to place.
        position: desired world position `3`.
        z_axis: desired direction of the site's z axis `3` (normalised here).
        q_init: starting configuration `7`.

    Returns:
        Joint angles `7` within the joint ranges.
    """
    data = mujoco.MjData(model)
    site_id = model.site(site).id
    z_des = np.asarray(z_axis, dtype=np.float64) / np.linalg.norm(z_axis)
    q = np.array(q_init, dtype=np.float64)
    lo, hi = model.jnt_range[:7, 0], model.jnt_range[:7, 1]
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for _ in range(n_iter):
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        z_cur = data.site_xmat[site_id].reshape(3, 3)[:, 2]
        err = np.concatenate([position - data.site_xpos[site_id], np.cross(z_cur, z_des)])
        if np.linalg.norm(err) < 1e-10:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, site_id)
        jac = np.concatenate([jacp[:, :7], jacr[:, :7]])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
        q = np.clip(q + dq, lo, hi)
    return q


def _measured_restitution(
    stiffness: float, damping: float, timestep: float, n_phases: int = 8
) -> float:
    """Simulated e of a head-on impact of two equal frictionless pucks (no gravity, no table),
    averaged over ``n_phases`` arrival phases within a time step.

    The impact starts at the first step that finds the pucks overlapping, i.e. with an
    initial penetration anywhere between 0 and ``v · dt``; with a contact resolved in ~10
    steps this shifts e by a few hundredths from impact to impact, so the calibration targets
    the phase average.
    """
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.option.gravity = [0.0, 0.0, 0.0]
    for i, x in enumerate((0.0, 0.1)):
        body = spec.worldbody.add_body(name=f"p{i}", pos=[x, 0.0, 0.0])
        body.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0])
        body.add_geom(
            name=f"p{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.04, 0.0, 0.0],
            mass=0.1,
            contype=0,
            conaffinity=0,
        )
    add_contact_pair(spec, "p0", "p1", solref=(-stiffness, -damping))
    model = spec.compile()
    data = mujoco.MjData(model)
    v0 = 1.0
    # 0.02 m gap at 1 m/s, then the contact; simulate well past its end.
    n_steps = math.ceil((0.03 / v0 + 20.0 * math.pi / math.sqrt(stiffness)) / timestep)
    total = 0.0
    for phase in np.arange(n_phases) / n_phases:
        mujoco.mj_resetData(model, data)
        data.qpos[:] = [-phase * v0 * timestep, 0.0]
        data.qvel[:] = [v0, 0.0]
        for _ in range(n_steps):
            mujoco.mj_step(model, data)
        total += (data.qvel[1] - data.qvel[0]) / v0
    return float(total / n_phases)


@functools.lru_cache(maxsize=32)
def restitution_solref(
    restitution: float, contact_time: float = 0.02, timestep: float = 0.002
) -> tuple[float, float]:
    """Direct ``solref = (−k, −b)`` giving coefficient of restitution ``restitution``.

    k = (π / t_c)² sets the contact duration t_c (s) of the undamped contact; the damping b is
    found by bisection so that the simulated restitution at ``timestep``, averaged over the
    arrival phase within a step, equals ``restitution`` to 1e-3. Single impacts scatter by
    about ±0.02 around it (t_c = 0.02 s, 2 ms steps). Pure function of its arguments (cached).

    Raises:
        ValueError: if ``restitution`` is outside (0, 1] or the contact spans fewer than 4 steps.
    """
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    if contact_time < 4 * timestep:
        raise ValueError(
            f"contact_time must span at least 4 time steps ({4 * timestep} s), got {contact_time}"
        )
    stiffness = (math.pi / contact_time) ** 2
    omega = math.sqrt(stiffness)
    lo, hi = 0.0, 4.0 * omega
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _measured_restitution(stiffness, mid, timestep) > restitution:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-3 * omega:
            break
    return -stiffness, -0.5 * (lo + hi)


def minimum_jerk_hit(
    q_start: np.ndarray, q_hit: np.ndarray, qd_hit: np.ndarray, duration: float, dt: float
) -> np.ndarray:
    """Demonstration of a hit: quintic from rest at ``q_start`` to ``(q_hit, qd_hit)`` with zero
    acceleration at both ends, sampled at ``dt`` over ``duration`` s; `N x 7`."""
    t = np.arange(round(duration / dt) + 1)[:, None] * dt
    big_t = duration
    lhs = np.array(
        [
            [big_t**3, big_t**4, big_t**5],
            [3 * big_t**2, 4 * big_t**3, 5 * big_t**4],
            [6 * big_t, 12 * big_t**2, 20 * big_t**3],
        ]
    )
    coef = np.linalg.solve(lhs, np.stack([q_hit - q_start, qd_hit, np.zeros_like(qd_hit)]))
    return q_start + coef[0] * t**3 + coef[1] * t**4 + coef[2] * t**5
