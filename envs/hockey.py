"""Robot hockey target shooting, a task of the seed paper (Kupcsik et al., AAAI 2013, Sec. 5).

Geometry (metres, robot base frame, z up; the table top is z = 0, see :mod:`._hockey_common`):

* the arm stands at the origin; a stick with a cylindrical mallet head (radius 3.5 cm) is
  mounted on its flange, pointing down;
* the *control puck* (radius 4 cm, 0.1 kg) starts at rest at ``CTRL_START = (0.0, 0.7)``, beside
  the robot, so that a sweep of the arm about its base joint drives it along +x;
* the *target puck* (same puck) starts at ``b = (b_x, b_y)``, b_x ∈ [1.5, 2.5], b_y ∈ [0.5, 1.0]
  (the simulation ranges of the original work, unchanged);
* both pucks slide with Coulomb friction μ = 0.05 (an air-hockey-like table: a puck launched at
  1 m/s slides 1.02 m); puck–puck and mallet–puck impacts are frictionless with restitution 0.8.

Context ``s = [b_x, b_y, d*]``, d* ∈ [0, 1] m the desired travel distance of the target puck.

Parameters ω (15): the hitting DMP's final joint positions g (7, rad), final joint velocities ġ
(7, rad/s) and its time scale τ (1; the movement lasts ``τ · movement_duration`` s). The shape
weights are fixed, imitated from a demonstration (:func:`hit_demonstration`): a minimum-jerk
swing from rest, 0.2 m behind the control puck, that strikes it at 1.1 m/s towards the centre
of the target range (the target then travels ≈ 0.5 m); :meth:`initial_params` returns that
demonstration's ω. After the movement the DMP brakes (its follow-through) and the arm holds.

Return (the seed paper's): ``R = −min_t ‖x_ctrl(t) − b‖² − (d_T − d*)²`` with d_T the distance
between
the target puck's start and rest positions. The episode is simulated for ``duration`` s; the
remaining free slide of each puck afterwards is added in closed form (a puck at speed v on
Coulomb friction stops after v²/(2μg) along a straight line), and ``info["unresolved"]`` flags
episodes where the control puck would still reach the target after the simulated window (the
closed form cannot simulate that contact: the control puck would slide through the target).
The default window, :meth:`HockeyTargetShooting.resolving_duration` (4.26 s = 2130 steps of
2 ms), is long enough that this cannot happen: the control puck meets the puck by the end of
the slowest movement, and a puck that reaches distance D at all gets there within
sqrt(2 D / (μ g)) s (the slowest arrival comes to rest on the target). With the 2.5 s window of
earlier versions, slow shots for small d* met the target after the window in up to 14 of 100
test contexts of a learned policy and were scored as misses that the forward models (which
simulate to the end) predicted as touches.
Parameters whose DMP leaves the joint position or velocity limits are not simulated and get
``−invalid_penalty · (1 + excess)``.

Impact noise (the simulator's floor for d_T). A shot is deterministic, but not smooth in ω:
sweeping the demonstration's τ over ±0.4 % in 64 steps (target at (2.0, 0.75), d_T ≈ 0.5 m),
where d_T ∝ v² ∝ 1/τ² moves by well under 1 mm per step, d_T scatters about its trend with a
standard deviation of 2.7 cm and jumps by up to 8.6 cm between neighbouring τ. The cause is
the time step: an impact starts at the first step that finds the bodies overlapping, so its
arrival phase within the step (an initial penetration between 0 and v · dt) changes the
spring-damper contact's outcome by a few per cent from shot to shot (the restitution is
calibrated on the phase average, :func:`.sim.physics.restitution_solref`). The mallet's launch
speed scatters by 0.6 % and the puck–puck speed ratio by 0.6 %; the slide to the target
amplifies the launch error about threefold, and d_T goes with the square of both. Measured
(same sweep; launch / ratio scatter, d_T scatter, largest jump):

=============  ==============  =======  ========  ================================
time step      launch, ratio   d_T      jump      cost
=============  ==============  =======  ========  ================================
2 ms (default) 0.61 %, 0.62 %  2.70 cm  8.6 cm    1
1 ms           0.30 %, 0.31 %  1.21 cm  3.6 cm    2×
0.5 ms         0.12 %, 0.16 %  0.51 cm  1.7 cm    4×
2 ms, RK4      0.34 %, 0.37 %  1.27 cm  2.2 cm    ≈ 4× (and e off its calibration)
=============  ==============  =======  ========  ================================

The implicit-fast integrator changes nothing (2.70 cm): the error is in where the impact
starts, not in how it is integrated. ``timestep=0.0005`` gives a scatter below 1 cm with the
same slide law and phase-averaged restitution (tests/envs/test_hockey.py); the default stays
2 ms, at which the learning results in README were measured.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import torch

from torchreps.models import ReturnModel
from torchreps.primitives import DMP, ParamLayout

from . import _hockey_common as hc
from ._hockey_common import hit_demonstration
from .base import ContextualTask, MujocoTask, check_batch
from .sim.arm import N_DOFS, POSITION_LIMITS, TOOL_SITE, VELOCITY_LIMITS, Kinematics
from .sim.execution import Execution, Executor

__all__ = [
    "CTRL_START",
    "HockeyTargetShooting",
    "hit_demonstration",
    "mallet_end_state",
    "plan_shaped_covariance",
]

#: Start of the control puck on the table (m).
CTRL_START = (0.0, 0.7)
#: Where :meth:`HockeyShooter.stroke` puts the two pucks: on the table, out of the arm's reach.
_OFF_PATH = ((2.4, -0.8), (2.4, 0.8))


class HockeyShooter:
    """The arm shooting the control puck at a resting target puck: scene, DMP and batched shots.

    Shared by :class:`HockeyTargetShooting` and the sequential hockey task. Every shot starts
    with the arm at rest in the demonstration's rest pose, the control puck at rest at
    :data:`CTRL_START` and the target puck at rest at a given position.

    Args:
        ctrl_puck, target_puck: the two pucks (their friction and mass set the physics).
        restitution, stick_restitution: puck–puck and mallet–puck restitution.
        duration: simulated time per shot (s).
        movement_duration: nominal DMP duration (s).
        n_basis: DMP basis functions per joint.
        demo_aim: a point (m) the demonstration shoots at.
        demo_speed: mallet speed of the demonstration at contact (m/s).
        movement_horizon: time (s) after which every movement has ended and braked; the arm
            holds its position from then on.
        n_threads: rollout threads.
        timestep: physics time step (s); the impacts' restitution is calibrated at it.
    """

    def __init__(
        self,
        ctrl_puck: hc.Puck,
        target_puck: hc.Puck,
        restitution: float,
        stick_restitution: float,
        duration: float,
        movement_duration: float,
        n_basis: int,
        demo_aim: tuple[float, float],
        demo_speed: float,
        movement_horizon: float,
        n_threads: int | None,
        timestep: float = 0.002,
    ) -> None:
        if not duration > 0:
            raise ValueError(f"duration must be > 0 s, got {duration}")
        self.ctrl_puck, self.target_puck = ctrl_puck, target_puck
        self.restitution = float(restitution)  # puck–puck
        if not 0 < timestep <= 0.005:
            raise ValueError(f"timestep must be in (0, 0.005] s, got {timestep}")
        self.model = hc.build_hockey_model(
            [ctrl_puck, target_puck], restitution, stick_restitution, timestep=timestep
        )
        self.dt = float(self.model.opt.timestep)
        self.duration = float(duration)
        self.movement_duration = float(movement_duration)
        self._c = hc.puck_qpos_slice(self.model, ctrl_puck.name).start
        self._t = hc.puck_qpos_slice(self.model, target_puck.name).start
        aim = np.asarray(demo_aim, dtype=np.float64) - np.asarray(CTRL_START)
        self.demo = hit_demonstration(
            self.model, CTRL_START, aim, demo_speed, ctrl_puck.radius, dt=self.dt
        )
        self.demo_tau = self.demo.movement_time / self.movement_duration
        # The DMP grid covers the longest movement plus its braking phase; afterwards the arm
        # holds the (settled) final position, which saves DMP work on the puck-sliding phase.
        dmp_horizon = min(duration, movement_horizon)
        self.dmp = DMP(N_DOFS, n_basis, movement_duration, self.dt, horizon=dmp_horizon)
        self.n_steps = round(duration / self.dt)
        self.dmp.weights.copy_(self.dmp.imitate(torch.from_numpy(self.demo.positions)))
        self.q_rest = torch.from_numpy(self.demo.q_rest)
        self.executor = Executor(self.model, n_threads=2 if n_threads is None else n_threads)

    def trajectories(
        self, goal: torch.Tensor, goal_vel: torch.Tensor, tau: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Desired joint positions and velocities `n x (n_steps + 1) x 7` from the rest pose."""
        n = goal.shape[0]
        q, qd = self._movement(goal, goal_vel, tau)
        hold = self.n_steps + 1 - q.shape[1]
        if hold > 0:
            q = torch.cat([q, q[:, -1:].expand(n, hold, N_DOFS)], dim=1)
            qd = torch.cat([qd, torch.zeros(n, hold, N_DOFS, dtype=qd.dtype)], dim=1)
        return q, qd

    def _movement(
        self, goal: torch.Tensor, goal_vel: torch.Tensor, tau: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The DMP's desired positions and velocities on its own grid, `n x T_dmp x 7`."""
        n = goal.shape[0]
        q, qd, _ = self.dmp.trajectory(
            self.q_rest.expand(n, N_DOFS),
            torch.zeros(n, N_DOFS, dtype=torch.float64),
            goal,
            goal_vel,
            tau,
            acceleration=False,
        )
        return q, qd

    def stroke(
        self, goal: torch.Tensor, goal_vel: torch.Tensor, tau: torch.Tensor, horizon: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The mallet's executed stroke with both pucks off its path: the position and velocity
        of the mallet head's centre in the world, `n x T x 3` each, over the first ``horizon``
        s (at most the DMP's grid) of physics steps. Same arm, servos, table and time step as
        a shot: nothing before the first contact with a puck differs from the shot itself."""
        n = goal.shape[0]
        frames = min(self.dmp.n_steps, round(horizon / self.dt) + 1)
        q, qd = (x[:, :frames] for x in self._movement(goal, goal_vel, tau))
        away = torch.tensor(_OFF_PATH, dtype=torch.float64)
        names = (self.ctrl_puck.name, self.target_puck.name)
        qpos = {
            f"{name}_{axis}": away[k, i].expand(n, 1)
            for k, name in enumerate(names)
            for i, axis in enumerate("xy")
        }
        state = self.executor.initial_state(self.q_rest.expand(n, N_DOFS), qpos=qpos)
        res = self.executor.run(q, qd, initial_state=state)
        return self.executor.sensor(res, "mallet_pos"), self.executor.sensor(res, "mallet_linvel")

    def initial_states(self, target_xy: torch.Tensor) -> torch.Tensor:
        """Full-physics start states `n x nstate` for target positions `n x 2`."""
        n = target_xy.shape[0]
        ctrl_xy = torch.tensor(CTRL_START, dtype=torch.float64).expand(n, 2)
        names = (self.ctrl_puck.name, self.target_puck.name)
        qpos = {
            f"{name}_{axis}": xy[:, i : i + 1]
            for name, xy in zip(names, (ctrl_xy, target_xy), strict=True)
            for i, axis in enumerate("xy")
        }
        return self.executor.initial_state(self.q_rest.expand(n, N_DOFS), qpos=qpos)

    def execute(
        self,
        target_xy: torch.Tensor,
        goal: torch.Tensor,
        goal_vel: torch.Tensor,
        tau: torch.Tensor,
    ) -> Execution:
        """Simulate the shots and return the raw :class:`~.execution.Execution` (all states)."""
        q_des, qd_des = self.trajectories(goal, goal_vel, tau)
        return self.executor.run(q_des, qd_des, initial_state=self.initial_states(target_xy))

    def shoot(
        self,
        target_xy: torch.Tensor,
        goal: torch.Tensor,
        goal_vel: torch.Tensor,
        tau: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """Execute one shot per row (one batched rollout).

        Args:
            target_xy: target puck positions `n x 2` (m). goal, goal_vel: `n x 7`. tau: `n`.

        Returns:
            dict of `n`-leading tensors: ``valid`` (within the joint limits, simulated and
            stable), ``limit_excess`` (largest joint position (rad) plus velocity (rad/s)
            excess of the desired trajectory; 0 if within the limits), ``ctrl_path``,
            ``target_path`` (`n x T x 2` at every physics step, NaN where not simulated),
            ``ctrl_vel``, ``target_vel`` (their velocities, `n x T x 2`), ``times`` (`T`, s),
            ``ctrl_rest``, ``target_rest`` (`n x 2`, where each puck stops after its
            closed-form free slide), ``hit_time`` (first motion of the control puck, s),
            ``contact_time`` (first puck–puck contact, s; NaN if none) and ``unresolved`` (the
            control puck would still reach the target after the simulated window).
        """
        res = self.execute(target_xy, goal, goal_vel, tau)
        qpos, qvel = res.qpos, res.qvel
        c, t = self._c, self._t
        ctrl_path, target_path = qpos[..., c : c + 2], qpos[..., t : t + 2]
        ctrl_rest = hc.rest_position(
            ctrl_path[:, -1], qvel[:, -1, c : c + 2], self.ctrl_puck.friction
        )
        target_rest = hc.rest_position(
            target_path[:, -1], qvel[:, -1, t : t + 2], self.target_puck.friction
        )
        times = res.time
        speed = qvel[..., c : c + 2].norm(dim=-1)
        gap = (
            (ctrl_path - target_path).norm(dim=-1) - self.ctrl_puck.radius - self.target_puck.radius
        )
        tail_gap = hc.closest_approach(ctrl_path[:, -1], ctrl_rest, target_path[:, -1])
        return {
            "valid": res.ok,
            "limit_excess": res.position_excess + res.velocity_excess,
            "ctrl_path": ctrl_path,
            "target_path": target_path,
            "ctrl_vel": qvel[..., c : c + 2],
            "target_vel": qvel[..., t : t + 2],
            "times": times,
            "ctrl_rest": ctrl_rest,
            "target_rest": target_rest,
            "hit_time": _first_time(speed > 1e-2, times),
            "contact_time": _first_time(gap < 1e-3, times),
            "unresolved": tail_gap < self.ctrl_puck.radius + self.target_puck.radius,
        }


def mallet_end_state(
    kinematics: Kinematics, mallet_offset: torch.Tensor, goal: torch.Tensor, goal_vel: torch.Tensor
) -> torch.Tensor:
    """``[x, y, v_x, v_y]`` of the mallet's centre at joint positions ``goal`` and velocities
    ``goal_vel`` (`n x 7` each), `n x 4`: forward kinematics, ``p = p_tool + R o``,
    ``v = J_p ġ + (J_r ġ) × R o`` with o the mallet's centre in the tool frame."""
    pose = kinematics.forward(goal)
    jac = kinematics.jacobian(goal)
    arm = pose[:, :3, :3] @ mallet_offset  # R o, n x 3
    pos = pose[:, :3, 3] + arm
    vel = (jac[:, :3] @ goal_vel[..., None])[..., 0] + torch.linalg.cross(
        (jac[:, 3:] @ goal_vel[..., None])[..., 0], arm
    )
    return torch.cat([pos[:, :2], vel[:, :2]], -1)


def plan_shaped_covariance(
    plan: Callable[[torch.Tensor], torch.Tensor],
    w0: torch.Tensor,
    std: torch.Tensor,
    plan_std: tuple[float, ...],
    isotropic: float,
    *,
    caller: str = "plan_shaped_covariance",
    names: str = "plan_std",
) -> torch.Tensor:
    """A covariance of ω chosen in the mallet's terms, `d_ω x d_ω`.

    ``plan(ω)`` starts with the mallet's ``[x, y, v_x, v_y]`` (then, optionally, further
    coordinates such as τ); ``plan_std`` are the stds of its position along and across the
    demonstration's stroke, of its velocity along and across, and of the further coordinates.
    Mapped into ω with the pseudo-inverse J⁺ = D Jᵀ (J D Jᵀ)⁻¹ of J = ∂plan/∂ω at ``w0``
    (central differences), D = diag(``std``²), plus ``isotropic``² D:
    Σ = J⁺ Σ_plan J⁺ᵀ + isotropic² D.

    ``caller`` and ``names`` (how the caller's arguments make up ``plan_std``) name them in
    the error raised when ``plan_std`` does not give one std > 0 per plan coordinate or
    ``isotropic`` < 0.
    """
    step = 1e-6
    e = step * torch.eye(w0.shape[0], dtype=torch.float64)
    jac = ((plan(w0 + e) - plan(w0 - e)) / (2 * step)).mT  # P x d_ω
    if (
        len(plan_std) != jac.shape[0]
        or not all(float(v) > 0 for v in plan_std)
        or not isotropic >= 0
    ):
        raise ValueError(
            f"{caller}: {names} must be {jac.shape[0]} stds > 0 and isotropic >= 0, got "
            f"{tuple(plan_std)}, {isotropic}"
        )
    d = torch.diag(std**2)
    along = plan(w0[None])[0, 2:4]
    along = along / along.norm()
    frame = torch.stack([along, torch.stack([-along[1], along[0]])])  # rows: along, across
    extra = jac.shape[0] - 4
    rot = torch.block_diag(frame.mT, frame.mT, torch.eye(extra, dtype=torch.float64))
    sd = torch.tensor(plan_std, dtype=torch.float64)
    cov_plan = rot @ torch.diag(sd**2) @ rot.mT  # in table coordinates
    pinv = d @ jac.mT @ torch.linalg.inv(jac @ d @ jac.mT)  # d_ω x P
    cov = pinv @ cov_plan @ pinv.mT + isotropic**2 * d
    return 0.5 * (cov + cov.mT)


def _mallet_offset(model: mujoco.MjModel) -> torch.Tensor:
    """The mallet's centre in the tool site's frame (from the compiled model), `3`."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    tool, mallet = (data.site(name) for name in (TOOL_SITE, "mallet_center"))
    offset = tool.xmat.reshape(3, 3).T @ (mallet.xpos - tool.xpos)
    return torch.from_numpy(offset.copy())


def _first_time(event: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """First time of ``event`` (`n x T` bool) per row, NaN if it never happens."""
    first = torch.where(event.any(-1), times[event.to(torch.int8).argmax(-1)], float("nan"))
    return first.to(torch.float64)


def check_inputs(
    task: ContextualTask, contexts: torch.Tensor, params: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a batch (shapes, finiteness) and return float64 CPU copies."""
    check_batch(task, contexts, params)
    contexts = contexts.detach().to("cpu", torch.float64)
    params = params.detach().to("cpu", torch.float64)
    if not torch.isfinite(contexts).all():
        raise ValueError("contexts must be finite")
    return contexts, params


class HockeyTargetShooting(ContextualTask, MujocoTask):
    """Contextual hockey target shooting: 3 context and 15 parameter dimensions (module doc).

    Args:
        duration: simulated time per episode (s); the free slides afterwards are closed-form.
            Default :meth:`resolving_duration` (every contact happens within the window).
        movement_duration: nominal DMP duration (s); the movement lasts ``τ`` times this.
        n_basis: DMP basis functions per joint.
        friction: sliding friction μ of both pucks on the table.
        puck_mass: mass of each puck (kg).
        restitution: puck–puck coefficient of restitution.
        stick_restitution: mallet–puck coefficient of restitution.
        demo_speed: mallet speed (m/s) of the demonstration swing at contact.
        tau_range: bounds of τ.
        invalid_penalty: returns of parameters outside the joint limits are
            ``−invalid_penalty · (1 + excess)`` (excess: relative limit excess, capped at 10).
        n_threads: rollout threads.
        timestep: physics time step (s). The default 2 ms leaves d_T of a shot scattering by
            2.7 cm under a ±0.4 % change of τ (the impacts' arrival phase within a step, see the
            module docstring); 0.5 ms brings it to 0.5 cm at four times the simulation cost.
    """

    context_dim = 3
    param_dim = 15
    #: Layout of ω: final joint positions (rad), final joint velocities (rad/s), time scale.
    layout = ParamLayout([("goal", N_DOFS), ("goal_vel", N_DOFS), ("tau", 1)])
    #: Context box: b_x, b_y (m) and d* (m).
    context_low = (1.5, 0.5, 0.0)
    context_high = (2.5, 1.0, 1.0)

    def __init__(
        self,
        duration: float | None = None,
        movement_duration: float = 0.5,
        n_basis: int = 20,
        friction: float = 0.05,
        puck_mass: float = 0.1,
        restitution: float = 0.8,
        stick_restitution: float = 0.8,
        demo_speed: float = 1.1,
        tau_range: tuple[float, float] = (0.3, 2.0),
        invalid_penalty: float = 10.0,
        n_threads: int | None = None,
        timestep: float = 0.002,
    ) -> None:
        if not 0.0 < tau_range[0] < tau_range[1]:
            raise ValueError(f"tau_range must satisfy 0 < low < high, got {tau_range}")
        if not friction > 0:
            raise ValueError(f"friction must be > 0, got {friction}")
        if not invalid_penalty > 0:
            raise ValueError(f"invalid_penalty must be > 0, got {invalid_penalty}")
        self.invalid_penalty = float(invalid_penalty)
        self.tau_range = (float(tau_range[0]), float(tau_range[1]))
        aim = 0.5 * (np.array(self.context_low[:2]) + np.array(self.context_high[:2]))
        if duration is None:
            duration = self.resolving_duration(friction, movement_duration, self.tau_range[1])
        self.shooter = HockeyShooter(
            hc.Puck("ctrl", mass=puck_mass, friction=friction, rgba=(0.1, 0.3, 0.9, 1.0)),
            hc.Puck("target", mass=puck_mass, friction=friction, rgba=(0.9, 0.2, 0.1, 1.0)),
            restitution,
            stick_restitution,
            duration,
            movement_duration,
            n_basis,
            tuple(aim),
            demo_speed,
            self.tau_range[1] * movement_duration + 0.5,
            n_threads,
            timestep,
        )
        self.model = self.shooter.model
        self._kinematics = Kinematics()
        self._mallet_offset = _mallet_offset(self.model)  # the mallet's centre, tool frame

    @classmethod
    def resolving_duration(
        cls, friction: float, movement_duration: float, tau_max: float, margin: float = 0.1
    ) -> float:
        """A window (s) within which every puck–puck contact of an episode happens.

        The control puck is struck by the end of the movement, at most ``tau_max ·
        movement_duration`` s; launched at v, it reaches distance D after
        (v − sqrt(v² − 2 μ g D)) / (μ g) ≤ sqrt(2 D / (μ g)) s (equality when it stops there),
        and the farthest target it can meet is D = |corner − CTRL_START| − 2 r from its start
        (centres 2 r apart at contact). Plus ``margin`` s.
        """
        start = np.asarray(CTRL_START)
        corners = np.array(
            [
                [x, y]
                for x in (cls.context_low[0], cls.context_high[0])
                for y in (cls.context_low[1], cls.context_high[1])
            ]
        )
        reach = np.linalg.norm(corners - start, axis=1).max() - 2 * hc.Puck("p").radius
        slide = np.sqrt(2.0 * reach / (friction * hc.GRAVITY))
        return float(np.ceil((tau_max * movement_duration + slide + margin) * 100) / 100)

    @property
    def param_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """g within the joint ranges, ġ within the velocity limits, τ within ``tau_range``."""
        lo = torch.cat([-POSITION_LIMITS, -VELOCITY_LIMITS, torch.tensor([self.tau_range[0]])])
        hi = torch.cat([POSITION_LIMITS, VELOCITY_LIMITS, torch.tensor([self.tau_range[1]])])
        return lo, hi

    def initial_params(self) -> torch.Tensor:
        """The demonstration's ω: contact pose, contact velocity and time scale."""
        demo = self.shooter.demo
        return torch.cat(
            [
                torch.from_numpy(demo.q_hit),
                torch.from_numpy(demo.qd_hit),
                torch.tensor([self.shooter.demo_tau], dtype=torch.float64),
            ]
        )

    def exploration_std(self) -> torch.Tensor:
        """Initial exploration std of ω: 0.03 rad on g, 0.1 rad/s on ġ, 0.05 on τ.

        About 98% of such samples around :meth:`initial_params` stay within the joint limits;
        the default 5% of the (joint-range) bounds would leave most of them.
        """
        return torch.cat(
            [
                torch.full((N_DOFS,), 0.03, dtype=torch.float64),
                torch.full((N_DOFS,), 0.1, dtype=torch.float64),
                torch.full((1,), 0.05, dtype=torch.float64),
            ]
        )

    def metrics(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, float]:
        """Mean ``return``, ``median_miss`` (median |d_T − d*| over the simulated episodes, m),
        ``contact_rate`` (fraction of episodes whose control puck touches the target) and
        ``valid_rate`` (fraction within the joint limits)."""
        info = self.rollout(contexts, params)
        miss = (info["travel"] - contexts[:, 2].to(info["travel"])).abs()
        return {
            "return": float(info["return"].mean()),
            "median_miss": float(miss.nanmedian()),
            "contact_rate": float(torch.isfinite(info["contact_time"]).double().mean()),
            "valid_rate": float(info["valid"].double().mean()),
        }

    def return_model(self, **options: Any) -> ReturnModel:
        """GPREPS's forward models of this task (stick → puck, free slide, puck–puck contact):
        a :class:`~torchreps.envs.hockey_models.HockeyForwardModels` with ``options``."""
        from .hockey_models import HockeyForwardModels  # that module builds on this one

        return HockeyForwardModels(self, **options)

    def mallet_plan(self, params: torch.Tensor) -> torch.Tensor:
        """``[x, y, v_x, v_y, τ]``: what ω plans for the mallet's centre, `n x 5`.

        The horizontal position and velocity of the mallet's centre where the DMP reaches
        (g, ġ) at the end of the movement (:func:`mallet_end_state`; the demonstration meets
        the puck there), and τ.
        """
        parts = self.layout.split(torch.as_tensor(params).to("cpu", torch.float64))
        end = mallet_end_state(
            self._kinematics, self._mallet_offset, parts["goal"], parts["goal_vel"]
        )
        return torch.cat([end, parts["tau"]], -1)

    def mallet_contact(self, params: torch.Tensor, impact: float = 0.02) -> torch.Tensor:
        """``[α, v_n, v_t, v_n⁺, Δ_t⁺, φ]``: how the executed stroke meets the control puck,
        `n x 6`.

        The arm executes ω with the pucks off its path (:meth:`HockeyShooter.stroke`; the
        arm's dynamics and servos are the robot's own, known model). Where the mallet head's
        centre first comes within hitting distance r_m + r_p of the control puck's centre c
        (linear interpolation between physics steps): α, the direction of the line of centres
        n = (c − p)/|c − p|, along which a frictionless hit launches the puck, and the mallet's
        velocity along n and across it; then, ``impact`` s later (the mallet–puck contact's
        duration, 20 ms in the task's model), the stroke's velocity along that n and how far
        it has moved across it. The mallet does not bounce off freely: the servos drive it
        through the impact while the DMP already brakes (about half of v_n is left 20 ms
        after the touch), so the launch speed follows how fast it still moves at the impact's
        end, and the line of centres turns by about Δ_t⁺ / (r_m + r_p) while they touch.
        Last, φ ∈ [0, 1], how far into its physics step the touch falls: the simulator starts
        the impact at the first step that finds the bodies overlapping, with a penetration of
        about φ v_n dt, and the spring-damper contact's outcome depends on it (the launch speed
        scatters by 0.6 % with this arrival phase at 2 ms, see the module docstring); the shot
        runs on the same step grid, so φ is its own. A
        stroke that never gets that close gives its state at the closest approach; one outside
        the joint limits is not simulated (NaN). Unlike :meth:`mallet_plan` this sees how the
        servos track the plan: on glancing strokes they put the mallet 7–16 mm beside its
        planned path at the hit, where one millimetre sideways turns the launch by about
        13 mrad.

        Args:
            params: ω, `n x 15`.
            impact: time after the touch (s) at which ``v_n⁺`` and ``Δ_t⁺`` are taken.
        """
        if not impact >= 0:
            raise ValueError(f"impact must be >= 0 s, got {impact}")
        parts = self.layout.split(torch.as_tensor(params).to("cpu", torch.float64))
        tau = parts["tau"][:, 0]
        sh = self.shooter
        # The strokes meet the puck within a few steps of the movement's end (at most τ T).
        horizon = float(tau.max()) * sh.movement_duration + 0.06 + impact
        pos, vel = sh.stroke(parts["goal"], parts["goal_vel"], tau, horizon)
        pos, vel = pos[..., :2], vel[..., :2]
        centre = torch.tensor(CTRL_START, dtype=torch.float64)
        reach = sh.ctrl_puck.radius + float(sh.model.geom(hc.MALLET_GEOM).size[0])
        dist = (pos - centre).norm(dim=-1)  # n x T
        n = dist.shape[0]
        within = dist <= reach
        closest = dist.argmin(1)
        first = torch.where(within.any(1), within.to(torch.int8).argmax(1), closest).clamp(min=1)
        rows = torch.arange(n)
        d0, d1 = dist[rows, first - 1], dist[rows, first]
        frac = torch.where(
            within.any(1), ((d0 - reach) / (d0 - d1)).clamp(0.0, 1.0), torch.ones_like(d0)
        )

        def at(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            """Position and velocity at the fractional frames t, linearly interpolated."""
            low = t.floor().long().clamp(max=pos.shape[1] - 2)
            f = (t - low)[:, None]
            return (
                pos[rows, low] + f * (pos[rows, low + 1] - pos[rows, low]),
                vel[rows, low] + f * (vel[rows, low + 1] - vel[rows, low]),
            )

        touch = first - 1 + frac
        p, v = at(touch)
        p_end, v_end = at(touch + impact / sh.dt)
        normal = (centre - p) / (centre - p).norm(dim=-1, keepdim=True)
        across = torch.stack([-normal[:, 1], normal[:, 0]], -1)
        return torch.stack(
            [
                torch.atan2(normal[:, 1], normal[:, 0]),
                (v * normal).sum(-1),
                (v * across).sum(-1),
                (v_end * normal).sum(-1),
                ((p_end - p) * across).sum(-1),
                1.0 - frac,
            ],
            -1,
        )

    def exploration_cov(
        self,
        stroke_std: tuple[float, float] = (0.005, 0.01),
        velocity_std: tuple[float, float] = (0.2, 0.1),
        tau_std: float = 0.03,
        isotropic: float = 0.003,
    ) -> torch.Tensor:
        """Initial exploration covariance of ω, `15 x 15`, shaped by what decides the shot.

        A shot's outcome depends on ω almost only through :meth:`mallet_plan` (where and how
        fast the mallet meets the puck, and τ); the other 10 directions of ω change the arm's
        path in ways that a model of the shot sees as noise. The covariance is chosen in the
        mallet's terms, in the frame of the demonstration's stroke (along, across):

        * its end position: 5 mm along (further and the mallet meets the puck earlier; much
          shorter and it misses it), 1 cm across (the puck leaves along the line of centres:
          ±0.13 rad of heading, the spread of the targets seen from the puck);
        * its end velocity: 0.2 m/s along (launch speeds of about 0.4–2.3 m/s) and 0.1 m/s
          across; τ: 0.03;

        and mapped into ω with the pseudo-inverse J⁺ = D Jᵀ (J D Jᵀ)⁻¹ of J = ∂plan/∂ω at the
        demonstration (central differences of the exact kinematics), weighted by
        D = diag(:meth:`exploration_std`²): Σ = J⁺ Σ_plan J⁺ᵀ + isotropic² D. The small
        isotropic part keeps Σ full rank; it is kept tiny (0.3 % of exploration_std) because a
        learner's mean moves in every explored direction, also in the 10 that the mallet's plan
        does not see, and there it moves by sampling noise alone (no return depends on it as far
        as the plan tells): with 3 %, GPREPS's policy mean had wandered 0.03–0.04 rad off the
        demonstration in those directions after 40–100 real episodes, and a step of 0.04 rad
        along them (plan unchanged) turns the launch by 20–210 mrad, so the forward models,
        which see only the plan, mispredicted the fast shots and the policy drifted (README).
        Compared with diag(exploration_std²) (a mallet spread
        of 3.1 × 2.3 cm, a third of the swings missing the puck) the puck's launch is learnable
        from few episodes (README, results).

        Args:
            stroke_std: std of the mallet's end position along and across the stroke (m).
            velocity_std: std of its end velocity along and across the stroke (m/s).
            tau_std: std of τ.
            isotropic: std of the isotropic part, in units of :meth:`exploration_std`.
        """
        return plan_shaped_covariance(
            self.mallet_plan,
            self.initial_params(),
            self.exploration_std(),
            (*stroke_std, *velocity_std, tau_std),
            isotropic,
            caller="exploration_cov",
            names="stroke_std, velocity_std (2 each), tau_std",
        )

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Uniform contexts in the box ``context_low`` – ``context_high``; `n x 3`."""
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")
        lo = torch.tensor(self.context_low, dtype=torch.float64)
        hi = torch.tensor(self.context_high, dtype=torch.float64)
        return lo + (hi - lo) * torch.rand(n, 3, generator=generator, dtype=torch.float64)

    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Returns `n` of one batched rollout (module docstring)."""
        return self.rollout(contexts, params)["return"]

    #: Free camera for :func:`~.render.render`: (lookat, distance, azimuth, elevation).
    camera = ((1.3, 0.6, 0.0), 3.0, 120.0, -50.0)

    def _safe_tau(self, tau: torch.Tensor) -> torch.Tensor:
        """τ ≤ 0 or NaN → a tiny τ, whose movement leaves the velocity limits (→ penalty)."""
        tiny = self.tau_range[0] * 1e-3
        return torch.nan_to_num(tau, nan=tiny).clamp(min=tiny)

    def limit_excess(self, params: torch.Tensor) -> torch.Tensor:
        """Largest joint position (rad) plus velocity (rad/s) excess of each ω's desired
        trajectory, `n` (0 within the limits); no simulation. The penalty of :meth:`rollout`
        for ω with a positive excess is ``−invalid_penalty · (1 + min(excess, 10))``."""
        parts = self.layout.split(torch.as_tensor(params, dtype=torch.float64))
        q, qd = self.shooter.trajectories(
            parts["goal"], parts["goal_vel"], self._safe_tau(parts["tau"][:, 0])
        )
        pos, vel = self.shooter.executor.check(q, qd)
        return pos + vel + self._tau_excess(parts["tau"][:, 0])

    def _tau_excess(self, tau: torch.Tensor) -> torch.Tensor:
        """How far τ lies outside ``tau_range``, relative to the range's width (0 inside; 10,
        the penalty's cap, for NaN/±inf): τ ≤ 0 or NaN is no movement at all, and a τ far
        outside the range a movement the demonstration's DMP was not made for."""
        lo, hi = self.tau_range
        outside = (lo - tau).clamp(min=0) + (tau - hi).clamp(min=0)
        return torch.where(torch.isfinite(tau), outside / (hi - lo), torch.full_like(tau, 10.0))

    def episode_qpos(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """qpos of every physics step of the episodes, `n x T x nq` (for rendering)."""
        contexts, params = check_inputs(self, contexts, params)
        parts = self.layout.split(params)
        tau = self._safe_tau(parts["tau"][:, 0])
        return self.shooter.execute(contexts[:, :2], parts["goal"], parts["goal_vel"], tau).qpos

    def rollout(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run the episodes; returns the per-episode information of :meth:`HockeyShooter.shoot`
        plus ``return`` `n`, ``min_distance`` (min_t ‖x_ctrl − b‖, m) and ``travel`` (d_T, m)."""
        contexts, params = check_inputs(self, contexts, params)
        if contexts.shape[0] == 0:
            return {"return": params.new_zeros(0), "valid": torch.zeros(0, dtype=torch.bool)}
        parts = self.layout.split(params)
        tau = self._safe_tau(parts["tau"][:, 0])
        info = self.shooter.shoot(contexts[:, :2], parts["goal"], parts["goal_vel"], tau)
        tau_excess = self._tau_excess(parts["tau"][:, 0])  # no movement for τ ≤ 0, NaN, ±inf
        info["limit_excess"] = info["limit_excess"] + tau_excess
        info["valid"] = info["valid"] & (tau_excess == 0)
        b, d_star = contexts[:, :2], contexts[:, 2]
        sim_min = (info["ctrl_path"] - b[:, None]).norm(dim=-1).amin(dim=-1)
        tail_min = hc.closest_approach(info["ctrl_path"][:, -1], info["ctrl_rest"], b)
        info["min_distance"] = torch.minimum(sim_min, tail_min)
        info["travel"] = (info["target_rest"] - b).norm(dim=-1)
        info["return"] = self.reward(
            info["min_distance"], info["travel"], d_star, info["valid"], info["limit_excess"]
        )
        return info

    def reward(
        self,
        min_distance: torch.Tensor,
        travel: torch.Tensor,
        d_star: torch.Tensor,
        valid: torch.Tensor,
        limit_excess: torch.Tensor,
    ) -> torch.Tensor:
        """The task's return, defined once (the simulator and the learned models use it):
        ``−min_t ‖x_ctrl(t) − b‖² − (d_T − d*)²`` for valid episodes, else
        ``−invalid_penalty · (1 + min(limit_excess, 10))``. All arguments broadcast (`n`)."""
        reward = -(min_distance**2) - (travel - d_star) ** 2
        penalty = -self.invalid_penalty * (1.0 + limit_excess.clamp(max=10.0))
        return torch.where(valid, reward, penalty)
