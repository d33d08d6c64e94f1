"""Robot tetherball, a task of the seed paper (Daniel, Neumann, Peters, AISTATS 2012, Sec. 4.3).

Geometry (metres, robot base frame, z up, the floor is z = 0):

* a pole of radius 2.5 cm stands at ``POLE_XY = (1.0, 0.0)`` and is 1.6 m high; the string is
  fixed at the top of its axis, ``(1.0, 0.0, 1.6)``;
* the string (length 1.0 m) is modelled as a massless taut rod on a ball joint at that point,
  so the ball (radius 8 cm, 0.3 kg) moves on a sphere around it; the string's wrapping around
  the thin pole is not modelled (it would shorten the string by 2π · 2.5 cm per turn);
* at the start the ball hangs at rest leaning against the pole on the robot's side (azimuth
  π around the pole, string tilted by asin(0.105) = 6°);
* a round paddle (radius 10 cm, face normal along the flange's y axis) on a 15 cm handle is
  mounted on the arm's flange; paddle–ball and pole–ball impacts are frictionless with
  restitution 0.7 and 0.5 (calibrated spring-damper contacts, see :mod:`._hockey_common`); the
  forearm, wrist, handle and paddle also collide with ball and pole (default soft contacts).

Movement (29 parameters, :attr:`Tetherball.layout`): a swing-in DMP from the rest pose to
(g₁, ġ₁) (7 + 7) — the backswing that brings the paddle beside the ball —, a waiting time
w ∈ [0, max_wait] s during which the swing-in DMP brakes and holds, and a hitting DMP from the
state reached at ``T₁ + w`` to (g₂, ġ₂) (7 + 7). Both DMPs have fixed durations; their shape
weights are imitated from a demonstration (a minimum-jerk backswing, then a hit that meets
the resting ball at 2 m/s towards +y) and scaled with the movement amplitude per joint
(Ijspeert et al. 2013), so that the parameterisation is mirror-equivariant.

Return: with φ(t) the ball's unwrapped azimuth around the pole, the ball *passes the opposite
side* when ``|φ(t) − φ(0)| ≥ π`` first; the return is then the ball's speed at that moment
(m/s, times ``speed_scale``). Otherwise a shaped penalty ``−(1 − max_t |φ(t) − φ(0)| / π)`` ∈
[−1, 0]. Parameters outside the joint limits, or with w outside [0, max_wait], are not
simulated and get ``−invalid_penalty · (1 + excess)``.

Two solutions: ``Δφ > 0`` (counter-clockwise seen from above; the ball first swings to the
robot's right, −y) is ``winding = +1``, the mirror image is ``winding = −1`` (the
demonstration, hit to the left). Scene and rest pose are mirror-symmetric about the x–z plane,
so :func:`mirror_params` maps a solution of one winding onto one of the other with the same
return (tested: 2.48 m/s for both).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import torch

from torchreps.primitives import DMP, ParamLayout

from ._tetherball_scene import (
    BALL_RADIUS,
    PADDLE_HALF_THICKNESS,
    POLE_XY,
    STRING_LENGTH,
    ball_rest,
    build_tetherball_model,
    tether_quat,
)
from .base import ContextualTask, MujocoTask
from .sim import physics as ph
from .sim.arm import N_DOFS, POSITION_LIMITS, VELOCITY_LIMITS
from .sim.execution import Execution, Executor

__all__ = ["POLE_XY", "STRING_LENGTH", "Tetherball", "build_tetherball_model", "mirror_params"]

#: Joints about the arm's vertical-in-zero-pose axes (z); negated by the x–z mirror.
_MIRROR_SIGN = torch.tensor([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0], dtype=torch.float64)


def mirror_params(params: torch.Tensor) -> torch.Tensor:
    """Mirror ω (`* x 29`) about the x–z plane: joints 1, 3, 5, 7 (z axes) change sign."""
    sign = torch.cat(
        [_MIRROR_SIGN, _MIRROR_SIGN, torch.ones(1, dtype=torch.float64), _MIRROR_SIGN, _MIRROR_SIGN]
    )
    return params * sign.to(params)


class Tetherball(ContextualTask, MujocoTask):
    """Robot tetherball: no context, 29 parameters, two solutions (module docstring).

    Args:
        duration: simulated time per episode (s).
        swing_duration: duration of the swing-in DMP (s).
        hit_speed: paddle speed (m/s) of the demonstrated hit.
        backswing: distance (m) the demonstrated hit accelerates over.
        max_wait: upper bound of the waiting time (s); with the default durations the ball
            still passes the far side within the episode after the longest wait.
        n_basis: basis functions per joint of each DMP.
        speed_scale: return per m/s of ball speed on the opposite side.
        invalid_penalty: returns outside the joint limits are ``−invalid_penalty · (1 + excess)``.
        n_threads: rollout threads.
    """

    context_dim = 0
    param_dim = 29
    #: ω: swing-in goal and goal velocity, waiting time (s), hitting goal and goal velocity.
    layout = ParamLayout(
        [
            ("goal_1", N_DOFS),
            ("goal_vel_1", N_DOFS),
            ("wait", 1),
            ("goal_2", N_DOFS),
            ("goal_vel_2", N_DOFS),
        ]
    )
    #: Symmetric rest pose of the arm (paddle in front of the robot, face down, clear of the ball).
    q_rest = torch.tensor([0.0, -0.2, 0.0, 1.5, 0.0, 0.5, 0.0], dtype=torch.float64)

    def __init__(
        self,
        duration: float = 3.2,
        swing_duration: float = 1.0,
        hit_speed: float = 2.0,
        backswing: float = 0.35,
        max_wait: float = 0.5,
        n_basis: int = 20,
        speed_scale: float = 1.0,
        invalid_penalty: float = 2.0,
        n_threads: int | None = None,
    ) -> None:
        for name, value in (
            ("duration", duration),
            ("swing_duration", swing_duration),
            ("hit_speed", hit_speed),
            ("backswing", backswing),
            ("speed_scale", speed_scale),
            ("invalid_penalty", invalid_penalty),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not max_wait >= 0:
            raise ValueError(f"max_wait must be >= 0, got {max_wait}")
        self.model = build_tetherball_model()
        self.dt = float(self.model.opt.timestep)
        self.duration = float(duration)
        self.max_wait = float(max_wait)
        self.speed_scale = float(speed_scale)
        self.invalid_penalty = float(invalid_penalty)
        self.n_steps = round(duration / self.dt)
        self.executor = Executor(self.model, n_threads=2 if n_threads is None else n_threads)
        self._tether = int(self.model.jnt_qposadr[self.model.joint("tether").id])

        # Demonstration: the "left" hit (ball pushed to +y, winding −1). Contact pose: paddle
        # face (normal +y) touching the resting ball; contact velocity hit_speed along +y.
        ball = ball_rest()
        contact = ball - np.array([0.0, BALL_RADIUS + PADDLE_HALF_THICKNESS, 0.0])
        # Turning the base joint alone keeps the flange's y axis horizontal and tangential to
        # the circle about the base, so the contact pose is reached with joints 3, 5, 7 at zero.
        q1 = math.atan2(contact[1], contact[0])
        seed = self.q_rest.numpy().copy()
        seed[0] = q1
        normal = np.array([-math.sin(q1), math.cos(q1), 0.0])
        q_hit = ph.solve_ik(self.model, "paddle_center", contact, normal, seed)
        data = mujoco.MjData(self.model)
        data.qpos[:N_DOFS] = q_hit
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)
        jacp = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, data, jacp, None, self.model.site("paddle_center").id)
        w = np.diag(VELOCITY_LIMITS.numpy())
        target_vel = np.array([0.0, hit_speed, 0.0])
        qd_hit = w @ np.linalg.lstsq(jacp[:, :N_DOFS] @ w, target_vel, rcond=None)[0]
        hit_time = 2.0 * backswing / hit_speed
        q_windup = q_hit - 0.5 * hit_time * qd_hit
        self.demo = {
            "q_hit": q_hit,
            "qd_hit": qd_hit,
            "q_windup": q_windup,
            "hit_time": hit_time,
            "wait": 0.3,
        }
        rest = self.q_rest.numpy()
        zeros = np.zeros(N_DOFS)
        swing_demo = ph.minimum_jerk_hit(rest, q_windup, zeros, swing_duration, self.dt)
        hit_demo = ph.minimum_jerk_hit(q_windup, q_hit, qd_hit, hit_time, self.dt)
        # DMP 1 covers the swing-in and the longest wait; DMP 2 the hit and its braking.
        self.dmp_1 = DMP(
            N_DOFS, n_basis, swing_duration, self.dt, horizon=swing_duration + max_wait
        )
        self.dmp_2 = DMP(N_DOFS, n_basis, hit_time, self.dt, horizon=hit_time + 0.5)
        #: Imitated shape weights of the two DMPs, `7 x n_basis` each.
        self.weights_1 = self.dmp_1.imitate(torch.from_numpy(swing_demo))
        self.weights_2 = self.dmp_2.imitate(torch.from_numpy(hit_demo))
        # The forced part of a DMP's response is linear in the weights and independent of the
        # start and goal states; with the time scale fixed, the response to the imitated
        # weights (positions, velocities `T x 7`) is computed once and scaled per episode.
        # The DMP objects keep zero weights and produce the unforced movements.
        zero = torch.zeros(N_DOFS, dtype=torch.float64)
        self._forced_1 = self.dmp_1.trajectory(zero, zero, zero, zero, 1.0, self.weights_1)[:2]
        self._forced_2 = self.dmp_2.trajectory(zero, zero, zero, zero, 1.0, self.weights_2)[:2]
        # Demonstrated amplitudes g − y(0) per joint, for the spatial scaling of the forcing term.
        self._amp_1 = torch.from_numpy(q_windup - rest)
        self._amp_2 = torch.from_numpy(q_hit - q_windup)
        self.swing_duration = float(swing_duration)

    # ------------------------------------------------------------------ protocol

    @property
    def param_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Goals within the joint ranges, goal velocities within the limits, 0 ≤ w ≤ max_wait."""
        wait_lo = torch.zeros(1, dtype=torch.float64)
        wait_hi = torch.full((1,), self.max_wait, dtype=torch.float64)
        lo = torch.cat(
            [-POSITION_LIMITS, -VELOCITY_LIMITS, wait_lo, -POSITION_LIMITS, -VELOCITY_LIMITS]
        )
        hi = torch.cat(
            [POSITION_LIMITS, VELOCITY_LIMITS, wait_hi, POSITION_LIMITS, VELOCITY_LIMITS]
        )
        return lo, hi

    def initial_params(self) -> torch.Tensor:
        """The demonstration's ω (a hit to the left, winding −1)."""
        d = self.demo
        return torch.from_numpy(
            np.concatenate([d["q_windup"], np.zeros(N_DOFS), [d["wait"]], d["q_hit"], d["qd_hit"]])
        )

    def neutral_params(self) -> torch.Tensor:
        """The mirror-symmetric part of the demonstration, ``(ω₀ + mirror(ω₀)) / 2`` (29).

        ``neutral_params() ± winding_direction()`` are the two demonstrated solutions. The
        neutral movement itself swings the paddle in the robot's symmetry plane, through the
        ball's rest position; which way the ball then goes is decided by the details of the
        impact. Options of HiREPS initialised at ``neutral_params() + z · winding_direction()``,
        z ~ N(0, 1), cover both windings (64 samples with half the exploration std on top: 80%
        within the limits, 21 wind left, 30 right), whereas independent noise of that size is
        almost never executable.
        """
        w0 = self.initial_params()
        return 0.5 * (w0 + mirror_params(w0))

    def winding_direction(self) -> torch.Tensor:
        """The antisymmetric part ``(ω₀ − mirror(ω₀)) / 2`` of the demonstration (29)."""
        w0 = self.initial_params()
        return 0.5 * (w0 - mirror_params(w0))

    def exploration_std(self) -> torch.Tensor:
        """Initial exploration std of ω: 0.015 rad on goals, 0.05 rad/s on goal velocities,
        0.03 s on the wait (all 64 of 64 samples around :meth:`initial_params` stay within the
        limits; twice that, 69%)."""
        goal = torch.full((N_DOFS,), 0.015, dtype=torch.float64)
        vel = torch.full((N_DOFS,), 0.05, dtype=torch.float64)
        wait = torch.full((1,), 0.03, dtype=torch.float64)
        return torch.cat([goal, vel, wait, goal, vel])

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The task has no context: an `n x 0` tensor."""
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")
        return torch.zeros(n, 0, dtype=torch.float64)

    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Returns `n` of one batched rollout (module docstring)."""
        return self.rollout(contexts, params)["return"]

    def metrics(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, float]:
        """Mean ``return``; ``winding`` (mean of +1 counter-clockwise / −1 clockwise / 0 for
        episodes that do not pass the pole), the fractions ``counterclockwise_rate`` /
        ``clockwise_rate`` that wind each way, ``pass_speed`` (mean ball speed on the opposite
        side over the episodes that pass, m/s; NaN if none does) and ``valid_rate``."""
        info = self.rollout(contexts, params)
        winding = info["winding"].to(torch.float64)
        passed = info["passed"].bool()
        speed = info["pass_speed"][passed]
        return {
            "return": float(info["return"].mean()),
            "winding": float(winding.mean()),
            "counterclockwise_rate": float((winding > 0).double().mean()),
            "clockwise_rate": float((winding < 0).double().mean()),
            "pass_speed": float(speed.mean()) if speed.numel() else math.nan,
            "valid_rate": float(info["valid"].double().mean()),
        }

    # ------------------------------------------------------------------ episodes

    @staticmethod
    def _forcing_scale(amplitude: torch.Tensor, demo_amplitude: torch.Tensor) -> torch.Tensor:
        """Spatial scaling `n x 7` of the demonstration's forcing term per joint:
        ``(g − y₀) / (g − y₀)_demo`` (Ijspeert et al. 2013, Sec. 2.1.3), clipped to ±2 and zero
        for joints the demonstration moves by less than 0.1 rad (their forcing term would
        otherwise be amplified by small denominators)."""
        moved = demo_amplitude.abs() > 0.1
        scale = torch.where(moved, amplitude / torch.where(moved, demo_amplitude, 1.0), 0.0)
        return scale.clamp(-2.0, 2.0)

    def desired_trajectory(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint positions and velocities `n x (n_steps + 1) x 7` of swing-in, wait and hit.

        The forcing terms are scaled with the movement amplitude, so the parameterisation is
        equivariant under the x–z mirror: ``mirror_params(ω)`` executes the mirror image of
        ω's movement (the rest pose is symmetric), and both windings are equally representable.
        """
        p = self.layout.split(params)
        n = params.shape[0]
        rest = self.q_rest.expand(n, N_DOFS)
        s1 = self._forcing_scale(p["goal_1"] - rest, self._amp_1)[:, None]
        q1, qd1, _ = self.dmp_1.trajectory(
            rest,
            torch.zeros(n, N_DOFS, dtype=torch.float64),
            p["goal_1"],
            p["goal_vel_1"],
            1.0,
            acceleration=False,
        )
        q1 = q1 + s1 * self._forced_1[0]
        qd1 = qd1 + s1 * self._forced_1[1]
        # Waits outside [0, max_wait] (or NaN) make the episode invalid in rollout(); the
        # trajectory itself is built with the nearest allowed wait.
        wait = torch.nan_to_num(p["wait"][:, 0], nan=0.0).clamp(0.0, self.max_wait)
        k2 = torch.round((self.swing_duration + wait) / self.dt).long()  # hit starts, `n`
        k2 = k2.clamp(max=q1.shape[1] - 1)
        rows = torch.arange(n)
        start_2 = q1[rows, k2]
        s2 = self._forcing_scale(p["goal_2"] - start_2, self._amp_2)[:, None]
        q2, qd2, _ = self.dmp_2.trajectory(
            start_2, qd1[rows, k2], p["goal_2"], p["goal_vel_2"], 1.0, acceleration=False
        )
        q2 = q2 + s2 * self._forced_2[0]
        qd2 = qd2 + s2 * self._forced_2[1]
        k = torch.arange(self.n_steps + 1)
        i1 = k.clamp(max=q1.shape[1] - 1).expand(n, -1)
        i2 = (k[None] - k2[:, None]).clamp(0, q2.shape[1] - 1)
        hold1 = (k[None] >= q1.shape[1])[..., None]
        hold2 = ((k[None] - k2[:, None]) >= q2.shape[1])[..., None]
        before = (k[None] < k2[:, None])[..., None]

        def take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
            return torch.gather(x, 1, idx[..., None].expand(-1, -1, N_DOFS))

        q = torch.where(before, take(q1, i1), take(q2, i2))
        qd = torch.where(
            before,
            torch.where(hold1, 0.0, take(qd1, i1)),
            torch.where(hold2, 0.0, take(qd2, i2)),
        )
        return q, qd

    #: Free camera for :func:`~.render.render`: (lookat, distance, azimuth, elevation).
    camera = ((0.7, 0.0, 0.8), 3.0, 200.0, -20.0)

    def _execute(self, contexts: torch.Tensor, params: torch.Tensor) -> Execution:
        if not isinstance(contexts, torch.Tensor) or not isinstance(params, torch.Tensor):
            raise TypeError("contexts and params must be torch.Tensor")
        if params.ndim != 2 or params.shape[1] != self.param_dim:
            raise ValueError(
                f"params must have shape (n, {self.param_dim}), got {tuple(params.shape)}"
            )
        if contexts.ndim != 2 or contexts.shape != (params.shape[0], 0):
            raise ValueError(
                f"contexts must have shape ({params.shape[0]}, 0), got {tuple(contexts.shape)}"
            )
        params = params.detach().to("cpu", torch.float64)
        q_des, qd_des = self.desired_trajectory(params)
        return self.executor.run(q_des, qd_des, initial_state=self.initial_states(params.shape[0]))

    def initial_states(self, n: int) -> torch.Tensor:
        """Full-physics start states `n x nstate`: arm at rest, ball resting against the pole."""
        quat = torch.from_numpy(tether_quat()).expand(n, 4)
        return self.executor.initial_state(self.q_rest.expand(n, N_DOFS), qpos={"tether": quat})

    def episode_qpos(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """qpos of every physics step of the episodes, `n x T x nq` (for rendering)."""
        return self._execute(contexts, params).qpos

    def rollout(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run the episodes and return returns and per-episode information.

        Returns:
            dict with ``return`` `n`; ``valid`` `n` (within the joint limits, simulated,
            stable); ``limit_excess`` `n`; ``ball_path`` `n x T x 3` and ``ball_speed``
            `n x T` (m, m/s at every physics step; NaN where not simulated); ``azimuth`` `n x T`
            (unwrapped φ(t) − φ(0), rad); ``passed`` `n` (reached the opposite side);
            ``pass_time`` `n` (s, NaN if not); ``pass_speed`` `n` (m/s, NaN if not);
            ``winding`` `n` (+1 counter-clockwise from above, −1 clockwise, 0 none);
            ``max_azimuth`` `n`; ``hit_time`` `n` (first paddle–ball contact... approximated by
            the first ball motion > 5 cm/s, s).
        """
        res = self._execute(contexts, params)
        n = res.qpos.shape[0]
        ball = self.executor.sensor(res, "ball_pos")
        vel = self.executor.sensor(res, "ball_vel")
        speed = vel.norm(dim=-1)
        rel = ball[..., :2] - torch.tensor(POLE_XY, dtype=torch.float64)
        phi = torch.atan2(rel[..., 1], rel[..., 0])
        dphi = torch.remainder(phi.diff(dim=1) + math.pi, 2 * math.pi) - math.pi
        azimuth = torch.cat([torch.zeros(n, 1, dtype=torch.float64), dphi.cumsum(1)], dim=1)
        crossed = azimuth.abs() >= math.pi
        passed = crossed.any(dim=1)
        first = crossed.to(torch.int8).argmax(dim=1)
        rows = torch.arange(n)
        pass_speed = torch.where(passed, speed[rows, first], float("nan"))
        pass_time = torch.where(passed, res.time[first], float("nan"))
        winding = torch.where(passed, torch.sign(azimuth[rows, first]), 0.0)
        max_az = azimuth.abs().nan_to_num(0.0).amax(dim=1)
        shaped = -(1.0 - max_az / math.pi).clamp(min=0.0)
        reward = torch.where(passed, self.speed_scale * pass_speed, shaped)
        # A waiting time outside [0, max_wait] is as invalid as a joint-limit violation.
        wait = params.detach().to("cpu", torch.float64)[:, self.layout["wait"]][:, 0]
        wait_excess = (-wait).clamp(min=0.0) + (wait - self.max_wait).clamp(min=0.0)
        wait_excess = torch.nan_to_num(wait_excess, nan=float("inf"))
        excess = res.position_excess + res.velocity_excess + wait_excess
        ok = res.ok & (wait_excess == 0)
        penalty = -self.invalid_penalty * (1.0 + excess.clamp(max=10.0))
        moving = speed > 0.05
        hit_time = torch.where(
            moving.any(1), res.time[moving.to(torch.int8).argmax(1)], float("nan")
        )
        return {
            "return": torch.where(ok, reward, penalty),
            "valid": ok,
            "limit_excess": excess,
            "ball_path": ball,
            "ball_speed": speed,
            "azimuth": azimuth,
            "passed": passed & ok,
            "pass_time": pass_time,
            "pass_speed": pass_speed,
            "winding": winding,
            "max_azimuth": max_az,
            "hit_time": hit_time,
        }
