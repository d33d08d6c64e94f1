"""Sequential robot hockey (a task of the seed paper): three shots to push the target puck into
the best zone.

Same table, arm and stick as :mod:`.hockey` (robot base frame, metres). Per episode:

* the target puck starts at rest at the context position ``s_1 = x_target ∈ [0.8, 1.0] ×
  [0.6, 0.8]`` (1.0–1.28 m from the robot);
* each of the ``horizon = 3`` shots starts with the arm at rest and the control puck at rest at
  :data:`~.hockey.CTRL_START` (it is returned to the robot after every shot); the target puck
  stays where the previous shot left it (its rest position after the closed-form free slide);
* after every shot the reward is ``r_k = −min_t ‖x_ctrl(t) − x_target,k‖`` (m), with x_target,k
  the target's position at the start of shot k; the next context is the target's new position;
* a shot is simulated for ``shot_duration`` (2.5 s), the free slides after it in closed form;
  an episode whose control puck is then still on course to the target (the closed-form slide
  ignores the other puck and would pass through it) is simulated again for
  :meth:`SequentialHockey.resolving_duration`, so a late contact moves the target and scores
  as a contact;
* at the end, ``r_F`` pays the zone of the target's distance from the robot's base:
  1.4–1.8 m → 1, 1.8–2.2 m → 2, 2.2–2.6 m → 3, elsewhere 0.

Parameters per shot (14): the hitting DMP's final joint positions (7, rad) and velocities
(7, rad/s); its time scale is fixed to the demonstration's.

Physics chosen for the structure the seed paper describes (its "the best reward zone is
too far away from the robot to be reached with only one shot"): the control puck slides easily
(μ_c = 0.02, 0.1 kg), the target puck is heavier and brakes fast (μ_T = 0.18, 0.4 kg);
restitution e = 0.8 for puck–puck and mallet–puck impacts. Every shot moves the target by a
bounded distance, set by three laws:

* the mallet's speed is bounded by the arm's joint velocity limits. At the striking poses
  around :data:`~.hockey.CTRL_START` the box |q̇_j| ≤ q̇_max,j maps to planar mallet speeds of at
  most 4.2 m/s (every joint at its limit with the best signs, a vertex of the box); a hitting
  DMP from the fixed rest pose gets nowhere near that: the farthest shots CMA-ES finds strike at
  v_m = 2.73 m/s (joints 1 and 3 at their limits);
* impacts: the servoed arm launches the control puck at v_c = M (1 + e) / (M + m_c) v_m
  ≤ 1.8 v_m (measured 1.71 v_m: M ≈ 1.9 kg at the mallet), which keeps ≥ 95 % of its speed over
  the ≤ 2.3 m to the target (v² drops by 2 μ_c g d); the target gets
  v_T = m_c (1 + e) / (m_c + m_T) v_c cos φ ≤ 0.36 v_c (φ the angle between the line of centres
  and the control puck's path; measured 0.35 v_c for the farthest shot);
* slide: the target stops after v_T² / (2 μ_T g) = v_T² / 3.53 m/s².

With the measured factors the farthest shot moves the target (0.35 · 1.71 · 2.73 m/s)² /
3.53 m/s² = 0.75 m (the ideal 0.36 · 1.8 give 0.89 m), which takes the farthest start (1.0, 0.8)
(1.28 m from the robot) to 2.03 m. CMA-ES, not a random search, checks this from every corner
and the centre of the start box (``tests/envs/test_sequential_hockey.py``: 2 × 640 shots from
each, started at the demonstration and at a 2.2 m/s shot aimed at the target, σ = one
exploration std): the farthest target after one shot is 2.00 m from the farthest corner, 1.80
and 1.83 m from (0.8, 0.8) and (1.0, 0.6), all ≥ 10 cm short of zone 3 (the test asserts it
for the other corner and the centre too); with the earlier μ_T = 0.1 the same kind of search
reached 2.45 m, inside zone 3.
Two or three shots of 0.45–0.5 m reach the middle of zone 3: CMA-ES per shot from the nearest
start (0.8, 0.6) (1.0 m) takes the target to 1.47, 1.93 and 2.39 m (return 2.83).

The demonstration (:meth:`initial_params`) strikes the control puck at 2.2 m/s towards the
centre of the start box; executed through the DMP it moves a target at the box centre by
0.23 m. (With a 1.8 m/s demonstration it is 0.18 m, and time-indexed HiREPS needs more updates
to learn strong enough shots; see ``scripts/sequential_hockey_comparison.py``.)
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from torchreps.primitives import ParamLayout

from . import _hockey_common as hc
from .base import MujocoTask, SequentialTask
from .hockey import (
    CTRL_START,
    HockeyShooter,
    _mallet_offset,
    hit_demonstration,
    mallet_end_state,
    plan_shaped_covariance,
)
from .sim.arm import N_DOFS, POSITION_LIMITS, VELOCITY_LIMITS, Kinematics
from .wrappers import OpenLoopTask

__all__ = [
    "ZONES",
    "EpisodicSequentialHockey",
    "SequentialHockey",
    "smoothed_zone_reward",
    "zone_reward",
]

#: Zones as (inner radius, outer radius, reward) of the target's distance from the robot (m).
ZONES = ((1.4, 1.8, 1.0), (1.8, 2.2, 2.0), (2.2, 2.6, 3.0))


def zone_reward(target_xy: torch.Tensor) -> torch.Tensor:
    """Final reward r_F of target positions `* x 2`: the zone value of ‖x_target‖, else 0."""
    dist = target_xy.norm(dim=-1)
    reward = torch.zeros_like(dist)
    for inner, outer, value in ZONES:
        reward = torch.where((dist >= inner) & (dist < outer), value, reward)
    return torch.where(torch.isfinite(dist), reward, torch.zeros_like(dist))


def smoothed_zone_reward(target_xy: torch.Tensor, std: float) -> torch.Tensor:
    """The zone reward of target positions `* x 2` with Gaussian-blurred zone edges: the
    expected :func:`zone_reward` of a distance ‖x_target‖ + σ z, z ~ N(0, 1),

        r̃_F = Σ_zones value · (Φ((outer − d) / σ) − Φ((inner − d) / σ)),  d = ‖x_target‖.

    It keeps the zone values (σ → 0 gives :func:`zone_reward`) but rises inside a zone towards
    the next one and peaks inside zone 3 (at 2.37 m for σ = 0.1 m), so a learner whose samples
    all end in one zone still sees which of them got further; ``std`` = 0 is
    :func:`zone_reward` itself. Non-finite positions get 0.
    """
    std = float(std)
    if not std >= 0 or not np.isfinite(std):
        raise ValueError(f"std must be finite and >= 0, got {std}")
    if std == 0:
        return zone_reward(target_xy)
    dist = target_xy.norm(dim=-1)
    finite = torch.isfinite(dist)
    d = torch.where(finite, dist, torch.zeros_like(dist))
    normal = torch.distributions.Normal(d.new_zeros(()), d.new_ones(()))
    reward = torch.zeros_like(d)
    for inner, outer, value in ZONES:
        reward = reward + value * (normal.cdf((outer - d) / std) - normal.cdf((inner - d) / std))
    return torch.where(finite, reward, torch.zeros_like(d))


class SequentialHockey(SequentialTask, MujocoTask):
    """Three-shot hockey with the :class:`SequentialTask` protocol (reset, step, final_reward).

    Args:
        shot_duration: simulated time per shot (s); the free slides afterwards are closed-form.
        movement_duration: nominal DMP duration (s).
        n_basis: DMP basis functions per joint.
        ctrl_friction, target_friction: sliding friction μ of the control and target puck.
        ctrl_mass, target_mass: puck masses (kg).
        restitution: puck–puck and mallet–puck coefficient of restitution.
        demo_speed: mallet speed (m/s) of the demonstration shot at contact.
        zone_smoothing: σ (m) of :meth:`final_reward`'s zone edges
            (:func:`smoothed_zone_reward`): a learning signal inside the zones for a learner
            to train on; 0 (default) pays the zones as defined (:func:`zone_reward`), which is
            what results are reported on.
        invalid_penalty: reward of a shot outside the joint limits is
            ``−invalid_penalty · (1 + excess)`` and the target does not move.
        n_threads: rollout threads.
    """

    context_dim = 2
    param_dim = 14
    horizon = 3
    #: Layout of the per-shot ω: final joint positions (rad) and velocities (rad/s).
    layout = ParamLayout([("goal", N_DOFS), ("goal_vel", N_DOFS)])
    #: Start box of the target puck (m).
    context_low = (0.8, 0.6)
    context_high = (1.0, 0.8)

    def __init__(
        self,
        shot_duration: float = 2.5,
        movement_duration: float = 0.5,
        n_basis: int = 20,
        ctrl_friction: float = 0.02,
        target_friction: float = 0.18,
        ctrl_mass: float = 0.1,
        target_mass: float = 0.4,
        restitution: float = 0.8,
        demo_speed: float = 2.2,
        invalid_penalty: float = 1.0,
        n_threads: int | None = None,
        zone_smoothing: float = 0.0,
    ) -> None:
        if not (np.isfinite(zone_smoothing) and zone_smoothing >= 0):
            raise ValueError(f"zone_smoothing must be finite and >= 0, got {zone_smoothing}")
        self.zone_smoothing = float(zone_smoothing)
        for name, value in (
            ("ctrl_friction", ctrl_friction),
            ("target_friction", target_friction),
            ("ctrl_mass", ctrl_mass),
            ("target_mass", target_mass),
            ("invalid_penalty", invalid_penalty),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        self.invalid_penalty = float(invalid_penalty)
        aim = 0.5 * (np.array(self.context_low) + np.array(self.context_high))

        def shooter(duration: float) -> HockeyShooter:
            return HockeyShooter(
                hc.Puck("ctrl", mass=ctrl_mass, friction=ctrl_friction, rgba=(0.1, 0.3, 0.9, 1.0)),
                hc.Puck(
                    "target", mass=target_mass, friction=target_friction, rgba=(0.9, 0.2, 0.1, 1.0)
                ),
                restitution,
                restitution,
                duration,
                movement_duration,
                n_basis,
                tuple(aim),
                demo_speed,
                movement_duration * 2.0 + 0.5,
                n_threads,
            )

        self.shooter = shooter(shot_duration)
        self._make_shooter = shooter
        self._late_shooter: HockeyShooter | None = None  # see :meth:`resolving_duration`
        self.model = self.shooter.model
        self.tau = self.shooter.demo_tau
        self._kinematics = Kinematics()
        self._mallet_offset = _mallet_offset(self.model)  # the mallet's centre, tool frame
        self._target: torch.Tensor | None = None
        self._step = 0
        self.last_info: dict[str, torch.Tensor] | None = None

    # ------------------------------------------------------------------ protocol

    @property
    def param_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """g within the joint ranges, ġ within the velocity limits."""
        return torch.cat([-POSITION_LIMITS, -VELOCITY_LIMITS]), torch.cat(
            [POSITION_LIMITS, VELOCITY_LIMITS]
        )

    def initial_params(self) -> torch.Tensor:
        """The demonstration shot's ω (14): contact pose and velocity towards the start box."""
        demo = self.shooter.demo
        return torch.cat([torch.from_numpy(demo.q_hit), torch.from_numpy(demo.qd_hit)])

    def exploration_std(self) -> torch.Tensor:
        """Initial exploration std of one shot's ω: 0.02 rad on g, 0.07 rad/s on ġ (most
        samples around :meth:`initial_params` then stay within the joint limits)."""
        return torch.cat(
            [
                torch.full((N_DOFS,), 0.02, dtype=torch.float64),
                torch.full((N_DOFS,), 0.07, dtype=torch.float64),
            ]
        )

    def mallet_plan(self, params: torch.Tensor) -> torch.Tensor:
        """``[x, y, v_x, v_y]``: where and how fast one shot's ω (`n x 14`) plans the mallet's
        centre to meet the puck (the end of the movement), `n x 4`
        (:func:`~.hockey.mallet_end_state`)."""
        parts = self.layout.split(torch.as_tensor(params).to("cpu", torch.float64))
        return mallet_end_state(
            self._kinematics, self._mallet_offset, parts["goal"], parts["goal_vel"]
        )

    def shaped_exploration_cov(
        self,
        stroke_std: tuple[float, float] = (0.005, 0.002),
        velocity_std: tuple[float, float] = (0.2, 0.05),
        isotropic: float = 0.003,
    ) -> torch.Tensor:
        """An initial exploration covariance of one shot's ω, `14 x 14`, shaped by what decides
        the shot (as :meth:`.hockey.HockeyTargetShooting.exploration_cov`, without τ). Not the
        task's :meth:`exploration_cov` (diag(:meth:`exploration_std`²), which the learners get
        by default): on this task it measured no better for time-indexed HiREPS and worse for
        episodic REPS (``scripts/sequential_hockey_comparison.py --exploration shaped``).

        Chosen in the mallet's terms (:meth:`mallet_plan`) in the frame of the
        demonstration's stroke (along, across): its end position ``stroke_std``, its end
        velocity ``velocity_std`` (the along part is the shot's strength, the across parts its
        heading), mapped into ω with the D-weighted pseudo-inverse of ∂plan/∂ω at the
        demonstration, D = diag(:meth:`exploration_std`²), plus ``isotropic``² D
        (:func:`~.hockey.plan_shaped_covariance`).

        What diag(:meth:`exploration_std`²) does instead: at the demonstration it spreads the
        mallet's end position by 2.1 cm along and 1.6 cm across the stroke but its speed by only
        0.075 m/s along (0.077 across). The control puck leaves along the line of centres, so
        1 cm across turns it by ~0.13 rad, 12 cm at a target 0.9 m away: of 200 such shots at
        a target at the start box's centre 70 % miss it (moved < 1 mm), and the shots' strength,
        which decides how far the target goes, is hardly explored. With the defaults here
        (2 mm across, 0.2 m/s of speed) 2 % miss, and the target's displacement spreads over
        0.08–0.28 m (10–90 %) around the demonstration's 0.23 m.
        """
        return plan_shaped_covariance(
            self.mallet_plan,
            self.initial_params(),
            self.exploration_std(),
            (*stroke_std, *velocity_std),
            isotropic,
            caller="shaped_exploration_cov",
            names="stroke_std, velocity_std (2 each)",
        )

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Uniform start positions of the target puck, `n x 2`."""
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")
        lo = torch.tensor(self.context_low, dtype=torch.float64)
        hi = torch.tensor(self.context_high, dtype=torch.float64)
        return lo + (hi - lo) * torch.rand(n, 2, generator=generator, dtype=torch.float64)

    def reset(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Start ``n`` episodes at sampled target positions; returns them, `n x 2`."""
        return self.reset_to(self.sample_contexts(n, generator))

    def reset_to(self, contexts: torch.Tensor) -> torch.Tensor:
        """Start episodes with the target puck at ``contexts`` (`n x 2`, m)."""
        if not isinstance(contexts, torch.Tensor) or contexts.ndim != 2 or contexts.shape[1] != 2:
            raise ValueError(f"contexts must be an (n, 2) tensor, got {contexts!r}")
        if not torch.isfinite(contexts).all():
            raise ValueError("contexts must be finite")
        self._target = contexts.detach().to("cpu", torch.float64).clone()
        self._step = 0
        return self._target.clone()

    #: Farthest target (m from the robot) whose late contacts :meth:`resolving_duration` covers:
    #: beyond zone 3's outer edge (2.6 m) every position pays 0.
    RESOLVED_REACH = 3.0

    def resolving_duration(self, margin: float = 0.1) -> float:
        """A window (s) within which the control puck meets any target within
        :attr:`RESOLVED_REACH` of the robot, if it meets it at all.

        Struck by the end of the movement (τ · movement duration), the control puck reaches
        distance D after at most sqrt(2 D / (μ_c g)) s (equality when it stops there), D the
        largest distance from :data:`~.hockey.CTRL_START` to such a target less the two radii;
        plus ``margin`` s. The shot window (``shot_duration``) is usually shorter: episodes whose
        control puck is still on course to the target at its end (the closed-form slide after
        the window would pass within a contact distance of the target, which it ignores) are
        simulated again with this window (:meth:`step`).
        """
        shooter = self.shooter
        start = float(np.linalg.norm(np.asarray(CTRL_START)))
        reach = self.RESOLVED_REACH + start - shooter.ctrl_puck.radius - shooter.target_puck.radius
        slide = np.sqrt(2.0 * reach / (shooter.ctrl_puck.friction * hc.GRAVITY))
        movement = self.tau * shooter.movement_duration
        return float(np.ceil((movement + slide + margin) * 100) / 100)

    def _shoot(self, start, goal, goal_vel, tau) -> dict[str, torch.Tensor]:
        """``shooter.shoot``, with the episodes it leaves ``unresolved`` (the control puck would
        meet the target after the window) simulated again for :meth:`resolving_duration`:
        their outcome (``valid``, ``limit_excess``, ``ctrl_rest``, ``target_rest``,
        ``hit_time``, ``contact_time``, ``unresolved``) and ``min_distance`` come from that run,
        their paths stay the first window's; ``resimulated`` marks them."""

        def shoot(shooter: HockeyShooter, rows=slice(None)) -> dict[str, torch.Tensor]:
            out = shooter.shoot(start[rows], goal[rows], goal_vel[rows], tau[rows])
            path, target = out["ctrl_path"], start[rows]
            sim_min = (path - target[:, None]).norm(dim=-1).amin(dim=-1)
            tail_min = hc.closest_approach(path[:, -1], out["ctrl_rest"], target)
            out["min_distance"] = torch.minimum(sim_min, tail_min)
            return out

        info = shoot(self.shooter)
        late = info["valid"] & info["unresolved"]
        info["resimulated"] = late
        window = self.resolving_duration()
        if bool(late.any()) and window > self.shooter.duration:
            if self._late_shooter is None:
                self._late_shooter = self._make_shooter(window)
            rows = late.nonzero()[:, 0]
            again = shoot(self._late_shooter, rows)
            for key in (
                "valid",
                "limit_excess",
                "ctrl_rest",
                "target_rest",
                "hit_time",
                "contact_time",
                "unresolved",
                "min_distance",
            ):
                info[key] = info[key].clone()
                info[key][rows] = again[key].to(info[key].dtype)
        return info

    def step(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Shoot once per episode; returns rewards r_k `n` and the target's new positions `n x 2`.

        Per-shot information (paths, contacts, validity) is kept in :attr:`last_info`. An episode
        whose control puck is still on course to the target when the shot window ends is
        simulated again with :meth:`resolving_duration` (``last_info["resimulated"]``), so a
        late contact moves the target and scores as a contact, not as the closed-form slide's
        pass through it.
        """
        if self._target is None:
            raise RuntimeError("call reset() before step()")
        if self._step >= self.horizon:
            raise RuntimeError(f"the episodes already had their {self.horizon} shots; reset()")
        n = self._target.shape[0]
        if not isinstance(params, torch.Tensor):
            raise TypeError("params must be a torch.Tensor")
        if params.shape != (n, self.param_dim):
            raise ValueError(
                f"params must have shape ({n}, {self.param_dim}), got {tuple(params.shape)}"
            )
        params = params.detach().to("cpu", torch.float64)
        parts = self.layout.split(params)
        tau = torch.full((n,), self.tau, dtype=torch.float64)
        start = self._target
        info = self._shoot(start, parts["goal"], parts["goal_vel"], tau)
        penalty = -self.invalid_penalty * (1.0 + info["limit_excess"].clamp(max=10.0))
        reward = torch.where(info["valid"], -info["min_distance"], penalty)
        moved = info["valid"][:, None] & torch.isfinite(info["target_rest"])
        self._target = torch.where(moved, info["target_rest"], start)
        info["reward"] = reward
        info["target_start"] = start
        self.last_info = info
        self._step += 1
        return reward, self._target.clone()

    def final_reward(self) -> torch.Tensor:
        """Zone reward r_F of the target's current positions, `n` (see :data:`ZONES`; with
        ``zone_smoothing`` > 0 the blurred :func:`smoothed_zone_reward`)."""
        if self._target is None:
            raise RuntimeError("call reset() before final_reward()")
        return smoothed_zone_reward(self._target, self.zone_smoothing)

    def final_metrics(self, final_rewards: torch.Tensor) -> dict[str, float]:
        """Mean ``final_reward`` and ``zone{1,2,3}_rate``, the fraction of episodes whose target
        ends in each zone of :data:`ZONES` (the rest end in none; counted for
        ``zone_smoothing`` = 0, where r_F is the zone value)."""
        out = {"final_reward": float(final_rewards.double().mean())}
        for _, _, value in ZONES:
            out[f"zone{value:g}_rate"] = float((final_rewards == value).double().mean())
        return out

    # ------------------------------------------------------------------ helpers

    def aimed_params(self, target_xy: tuple[float, float], speed: float) -> torch.Tensor:
        """A hand-made shot (14) at a target position: the contact pose and velocity of
        :func:`~.hockey.hit_demonstration` aimed at ``target_xy`` with mallet ``speed`` (m/s),
        executed with this task's fixed rest pose, shape weights and time scale."""
        aim = np.asarray(target_xy, dtype=np.float64) - np.asarray(CTRL_START)
        demo = hit_demonstration(self.model, CTRL_START, aim, speed, dt=self.shooter.dt)
        return torch.cat([torch.from_numpy(demo.q_hit), torch.from_numpy(demo.qd_hit)])

    #: Free camera for :func:`~.render.render`: (lookat, distance, azimuth, elevation).
    camera = ((1.3, 0.6, 0.0), 3.0, 120.0, -50.0)

    def episode_qpos(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """qpos of every physics step of whole episodes (shots one after the other),
        `n x (horizon · T) x nq`; ``params`` as in :meth:`run_episodes` (for rendering)."""
        params = self._episode_params(contexts, params)
        self.reset_to(contexts)
        frames = []
        for k in range(self.horizon):  # the K = 3 decisions are sequential by definition
            start = self._target
            parts = self.layout.split(params[:, k])
            tau = torch.full((start.shape[0],), self.tau, dtype=torch.float64)
            frames.append(self.shooter.execute(start, parts["goal"], parts["goal_vel"], tau).qpos)
            self.step(params[:, k])
        return torch.cat(frames, dim=1)

    def _episode_params(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        n = contexts.shape[0] if isinstance(contexts, torch.Tensor) else -1
        if not isinstance(params, torch.Tensor):
            raise TypeError("params must be a torch.Tensor")
        if params.shape == (n, self.horizon * self.param_dim):
            params = params.reshape(n, self.horizon, self.param_dim)
        if params.shape != (n, self.horizon, self.param_dim):
            raise ValueError(
                f"params must have shape ({n}, {self.horizon}, {self.param_dim}) or "
                f"({n}, {self.horizon * self.param_dim}), got {tuple(params.shape)}"
            )
        return params.detach().to("cpu", torch.float64)

    def run_episodes(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run whole episodes with one parameter vector per shot.

        Args:
            contexts: target start positions `n x 2`.
            params: `n x horizon x 14` (or `n x 42`, shots concatenated).

        Returns:
            dict with the keys and layout of
            :meth:`torchreps.SequentialHiREPS.run_episodes` (steps first): ``returns``
            (Σ_k r_k + r_F) `n`, ``rewards`` `horizon x n`, ``final_rewards`` (r_F) `n`,
            ``targets`` `(horizon + 1) x n x 2` (target positions before each shot and at the
            end) and ``valid`` `horizon x n`.
        """
        params = self._episode_params(contexts, params)
        targets = [self.reset_to(contexts)]
        rewards, valid = [], []
        for k in range(self.horizon):  # the K = 3 decisions are sequential by definition
            r, nxt = self.step(params[:, k])
            rewards.append(r)
            valid.append(self.last_info["valid"])
            targets.append(nxt)
        final = self.final_reward()
        rewards_t = torch.stack(rewards)
        return {
            "returns": rewards_t.sum(0) + final,
            "rewards": rewards_t,
            "final_rewards": final,
            "targets": torch.stack(targets),
            "valid": torch.stack(valid),
        }


class EpisodicSequentialHockey(OpenLoopTask):
    """Deprecated: ``OpenLoopTask(SequentialHockey())`` (:class:`~torchreps.envs.OpenLoopTask`),
    the same 42-dimensional episodic view; the old name goes away in the next release."""

    def __init__(self, sequential: SequentialHockey | None = None) -> None:
        warnings.warn(
            "EpisodicSequentialHockey is now torchreps.envs.OpenLoopTask(SequentialHockey())",
            DeprecationWarning,
            stacklevel=2,
        )
        super().__init__(SequentialHockey() if sequential is None else sequential)

    @property
    def sequential(self) -> SequentialHockey:
        return self.task
