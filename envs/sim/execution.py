"""Batched execution of desired joint trajectories on a MuJoCo model with ``mujoco.rollout``.

The model is the arm of :mod:`.arm` plus whatever a task attached (tools, pucks, balls, extra
actuators). The arm's 14 servos are the actuators named ``{arm_prefix}pos1 .. pos7`` and
``{arm_prefix}vel1 .. vel7`` (the first 14 actuators of ``arm_spec()``; ``arm_prefix`` is the
prefix given to ``MjSpec.attach``, if any); the arm joints are found through them, so non-arm
joints anywhere in ``qpos`` and extra actuators anywhere in ``ctrl`` are fine.

Timing convention. A desired trajectory ``(q_des, qd_des)`` of shape `B x T x 7` is sampled at
``t_k = t_0 + k dt`` with ``dt = substeps * model.opt.timestep``. Physics step ``i`` (from time
``i h`` to ``(i + 1) h``) gets the servo targets of its end time, linearly interpolated between
grid samples (one step of look-ahead compensates the servo's lag). The result holds the state
at the grid times ``t_0 .. t_{T-1}`` (row 0 is the initial state) and the sensor values *of
those states*: ``mujoco.rollout`` records in ``sensordata[i]`` the sensors computed at the start
of step ``i``, i.e. of ``state[i - 1]``, so one extra step is simulated and the rows are
re-aligned here.

Checks. Before simulating, every episode's ``q_des`` is checked against the joint ranges and
``qd_des`` against the velocity limits (the velocity actuators' ``ctrlrange``); violating
episodes are reported (``valid=False`` and the size of the violation) and not simulated (their
states are NaN). After simulating, each episode is checked for divergence from its own states
(``mujoco.rollout`` reuses one MjData per thread, so MuJoCo's warning counters cannot be
attributed to episodes): rollout stops an episode at its first MuJoCo warning of any kind
(``Nan, Inf or huge value`` in QPOS/QVEL/QACC, which also resets the data to the model defaults
at time 0, or in CTRL; full contact or constraint buffers) and repeats its last state, which
shows in the clock of the full physics state; non-finite or huge (``state_limit``) positions,
velocities or activations are flagged too. Such episodes get ``diverged=True`` and
``diverged_at`` (first bad grid index), ``report()`` lists them, and a
:class:`torchreps.NumericalWarning` is issued.

Example::

    model = spec.compile()
    with Executor(model, n_threads=2) as ex:
        res = ex.run(pos, vel, qpos={"puck/free": puck_qpos})   # pos, vel: B x T x 7
        res.ok, res.qpos, ex.sensor(res, "tool_pos")
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout
from torch import Tensor

from torchreps.warnings import NumericalWarning

__all__ = ["ARM_NU", "Execution", "Executor"]

#: Number of arm controls ``[q_des (7), qd_des (7)]``.
ARM_NU = 14
_N_ARM = 7
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclasses.dataclass(frozen=True)
class Execution:
    """Result of :meth:`Executor.run` for a batch of B episodes on a grid of T times.

    Attributes:
        time: grid times ``t_0 + k dt``, `T`.
        state: full physics state (``mjSTATE_FULLPHYSICS``) at the grid times, `B x T x nstate`.
        qpos: `B x T x nq` (a view into ``state``). qvel: `B x T x nv`.
        sensordata: sensor values of those states, `B x T x nsensordata`.
        arm_q, arm_qd: the arm's joint positions / velocities, `B x T x 7`.
        valid: `B` bool, the desired trajectory respected the limits (and was simulated).
        diverged: `B` bool, the simulation became unstable (MuJoCo reset the episode, or a
            non-finite or huge state); the rows from ``diverged_at`` on are not physics.
        position_excess: `B`, largest violation of a joint range by ``q_des`` (rad; 0 if none).
        velocity_excess: `B`, largest violation of a velocity limit by ``qd_des`` (rad/s).
        diverged_at: `B` int64, first grid index where the episode diverged (-1 if it did not).
    """

    time: Tensor
    state: Tensor
    qpos: Tensor
    qvel: Tensor
    sensordata: Tensor
    arm_q: Tensor
    arm_qd: Tensor
    valid: Tensor
    diverged: Tensor
    position_excess: Tensor
    velocity_excess: Tensor
    diverged_at: Tensor

    @property
    def ok(self) -> Tensor:
        """`B` bool: simulated and stable (``valid & ~diverged``)."""
        return self.valid & ~self.diverged

    def report(self) -> str:
        """One line per problematic episode (empty string if all are ok)."""
        lines = []
        for b in torch.nonzero(~self.ok).flatten().tolist():  # the problematic ones only
            if not self.valid[b]:
                lines.append(
                    f"episode {b}: not simulated, limits exceeded by "
                    f"{float(self.position_excess[b]):.4g} rad, "
                    f"{float(self.velocity_excess[b]):.4g} rad/s"
                )
            elif self.diverged[b]:
                lines.append(f"episode {b}: diverged at grid step {int(self.diverged_at[b])}")
        return "\n".join(lines)


class Executor:
    """Executes batches of desired arm trajectories on one model with a persistent thread pool.

    Args:
        model: compiled model containing the arm's 14 servos, e.g. ``arm_spec()`` plus a
            task's scene.
        n_threads: worker threads of ``mujoco.rollout`` (≤ 1: run on the calling thread).
            One :class:`mujoco.MjData` per thread is created once and reused.
        substeps: physics steps per trajectory sample (``dt = substeps * timestep``).
        check_limits: check position / velocity limits before simulating.
        limit_tol: tolerance of the limit checks (rad, rad/s).
        arm_prefix: name prefix of the arm's actuators (``MjSpec.attach(..., prefix=...)``).
        state_limit: an episode whose ``|qpos|``, ``|qvel|`` or ``|act|`` exceeds this
            (or is not finite) counts as diverged (MuJoCo itself only resets above
            ``mjMAXVAL`` = 1e10, and only at the start of a step).

    Attributes:
        arm_ctrl_idx: the 14 ``ctrl`` indices of ``[q_des, qd_des]``.
        extra_ctrl_idx: the other ``ctrl`` indices, in model order (``extra_ctrl`` columns).
        arm_qpos_adr, arm_qvel_adr: ``qpos`` / ``qvel`` addresses of the 7 arm joints.
        position_limits: `7 x 2` joint ranges (rad). velocity_limits: `7` (rad/s).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        n_threads: int = 2,
        substeps: int = 1,
        check_limits: bool = True,
        limit_tol: float = 1e-9,
        arm_prefix: str = "",
        state_limit: float = 1e6,
    ):
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(f"model: expected a mujoco.MjModel, got {type(model).__name__}")
        if not isinstance(n_threads, int) or n_threads < 0:
            raise ValueError(f"n_threads: expected an int >= 0, got {n_threads!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps: expected an int >= 1, got {substeps!r}")
        if limit_tol < 0:
            raise ValueError(f"limit_tol: expected >= 0, got {limit_tol!r}")
        if not 0 < state_limit <= mujoco.mjMAXVAL:
            raise ValueError(
                f"state_limit: expected 0 < state_limit <= mjMAXVAL (1e10), got {state_limit!r}"
            )
        self.model = model
        self.substeps = substeps
        self.check_limits = check_limits
        self.limit_tol = float(limit_tol)
        self.state_limit = float(state_limit)
        self.dt = substeps * float(model.opt.timestep)
        self.arm_ctrl_idx = _arm_actuators(model, arm_prefix)
        self.extra_ctrl_idx = np.setdiff1d(np.arange(model.nu), self.arm_ctrl_idx)
        j = _arm_joints(model, self.arm_ctrl_idx)
        self.arm_qpos_adr = np.asarray(model.jnt_qposadr[j], dtype=np.int64)
        self.arm_qvel_adr = np.asarray(model.jnt_dofadr[j], dtype=np.int64)
        #: Joint position limits of the arm, `7 x 2` (rad), from the model's ``jnt_range``.
        self.position_limits = torch.as_tensor(model.jnt_range[j].copy(), dtype=torch.float64)
        self.velocity_limits = torch.as_tensor(
            model.actuator_ctrlrange[self.arm_ctrl_idx[_N_ARM:], 1].copy(), dtype=torch.float64
        )
        self.nstate = mujoco.mj_stateSize(model, _FULL)
        self.n_threads = n_threads
        self._datas = [mujoco.MjData(model) for _ in range(max(n_threads, 1))]
        # Scratch control buffer of run(), reused while the batch shape stays the same: a
        # fresh 7 MB array per call (64 x 1000 steps) costs more in page faults than filling it.
        self._ctrl_workspace = np.empty((0, 0, model.nu))
        self._rollout = mj_rollout.Rollout(nthread=n_threads if n_threads > 1 else 0)
        # Reference initial state: model defaults (qpos0, zero velocity, time 0).
        d = mujoco.MjData(model)
        self._default_state = np.empty(self.nstate)
        mujoco.mj_getState(model, d, self._default_state, _FULL)
        # What a reset in the first physics step leaves behind: MuJoCo's instability check
        # (mj_checkPos/Vel/Acc) calls mj_resetData (model defaults, ctrl = 0) and finishes
        # the step from there. Its clock reads h, like a healthy first step from t = 0.
        mujoco.mj_step(model, d)
        self._reset_successor = np.empty(self.nstate)
        mujoco.mj_getState(model, d, self._reset_successor, _FULL)

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Shut the thread pool down (also done by ``with Executor(...)``)."""
        self._rollout.close()

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers

    def sensor(self, result: Execution, name: str) -> Tensor:
        """Columns of sensor ``name`` in ``result.sensordata``: `B x T x dim`."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, name)
        if sid < 0:
            raise ValueError(f"name: no sensor named {name!r} in the model")
        adr, dim = int(self.model.sensor_adr[sid]), int(self.model.sensor_dim[sid])
        return result.sensordata[..., adr : adr + dim]

    def initial_state(
        self,
        q0: Tensor,
        qd0: Tensor | None = None,
        qpos: Mapping[str, Tensor] | None = None,
        qvel: Mapping[str, Tensor] | None = None,
    ) -> Tensor:
        """Per-episode full physics states from the model defaults and overrides.

        Args:
            q0: arm joint positions, `B x 7`. qd0: arm joint velocities, `B x 7` (default 0).
            qpos: joint name -> values `B x nq_joint` (or `nq_joint`), e.g. a free joint's
                position and quaternion `B x 7`. qvel: joint name -> `B x nv_joint`.

        Returns:
            States `B x nstate` (float64, CPU), for ``run(..., initial_state=...)``.
        """
        q0 = _as_f64(q0, "q0")
        if q0.ndim != 2 or q0.shape[-1] != _N_ARM:
            raise ValueError(f"q0: expected shape (B, 7), got {tuple(q0.shape)}")
        b = q0.shape[0]
        state = torch.from_numpy(np.tile(self._default_state, (b, 1)))
        m = self.model
        qpos_off, qvel_off = 1, 1 + m.nq  # layout of mjSTATE_FULLPHYSICS: time, qpos, qvel, ...
        state[:, qpos_off + self.arm_qpos_adr] = q0
        if qd0 is not None:
            qd0 = _as_f64(qd0, "qd0")
            if qd0.shape != q0.shape:
                raise ValueError(f"qd0: expected shape {tuple(q0.shape)}, got {tuple(qd0.shape)}")
            state[:, qvel_off + self.arm_qvel_adr] = qd0
        for arg, overrides, adr_of, size_of, off in (
            ("qpos", qpos, m.jnt_qposadr, _qpos_size, qpos_off),
            ("qvel", qvel, m.jnt_dofadr, _qvel_size, qvel_off),
        ):
            for name, value in (overrides or {}).items():
                jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
                if jid < 0:
                    raise ValueError(f"{arg}: no joint named {name!r} in the model")
                size = size_of(int(m.jnt_type[jid]))
                v = _as_f64(value, f"{arg}[{name!r}]")
                if v.shape[-1:] != (size,) or v.ndim > 2 or (v.ndim == 2 and v.shape[0] != b):
                    raise ValueError(
                        f"{arg}[{name!r}]: expected shape ({b}, {size}) or ({size},), "
                        f"got {tuple(v.shape)}"
                    )
                start = off + int(adr_of[jid])
                state[:, start : start + size] = v
        return state

    def check(self, q_des: Tensor, qd_des: Tensor) -> tuple[Tensor, Tensor]:
        """Largest limit violations per episode: ``(position_excess, velocity_excess)``, `B`.

        Non-finite desired values count as an infinite violation.
        """
        # max_j max(lo_j − min_t q, max_t q − hi_j) = max_{t,j} (|q_tj − mid_j| − half_j): one
        # elementwise pass and a reduction over contiguous memory (a reduction over the time
        # axis of a `B x T x 7` view is several times slower).
        lo, hi = self.position_limits[:, 0], self.position_limits[:, 1]
        pos = (q_des - (lo + hi) / 2).abs_().sub_((hi - lo) / 2)  # NaN propagates
        vel = qd_des.abs().sub_(self.velocity_limits)
        inf = float("inf")
        pos_excess = pos.amax(dim=(-2, -1)).clamp(min=0.0).nan_to_num(nan=inf, posinf=inf)
        vel_excess = vel.amax(dim=(-2, -1)).clamp(min=0.0).nan_to_num(nan=inf, posinf=inf)
        return pos_excess, vel_excess

    def controls(
        self,
        q_des: Tensor,
        qd_des: Tensor,
        extra_ctrl: Tensor | None = None,
        *,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Control sequence `B x nstep x nu` (numpy float64) for the desired trajectory.

        ``nstep = (T − 1) substeps + 1``; step ``i`` targets the desired state at its end time
        ``(i + 1) h`` (linear interpolation; the last sample is held for the extra step).
        ``out``: a C-contiguous float64 array of that shape to fill instead of a new one.
        """
        q_des, qd_des = _as_f64(q_des, "q_des"), _as_f64(qd_des, "qd_des")
        b, t, _ = q_des.shape
        s = self.substeps
        nstep = (t - 1) * s + 1
        n_extra = self.extra_ctrl_idx.size
        shape = (b, nstep, self.model.nu)
        if out is None:
            ctrl = np.empty(shape)
        elif out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out: expected a C-contiguous float64 array of shape {shape}")
        else:
            ctrl = out
        ctrl_t = torch.from_numpy(ctrl)  # torch copies into the numpy buffer: strided, fast
        base = _interleaved(q_des, qd_des) if s == 1 else None
        cols = self.arm_ctrl_idx
        if base is not None and np.array_equal(cols, np.arange(cols[0], cols[0] + 2 * _N_ARM)):
            # [q_des, qd_des] already lie side by side, as the controls do: one block copy.
            dst = ctrl_t[..., cols[0] : cols[0] + 2 * _N_ARM]
            dst[:, :-1] = base[:, 1:]
            dst[:, -1] = base[:, -1]
            parts = ()
        else:
            parts = ((q_des, cols[:_N_ARM]), (qd_des, cols[_N_ARM:]))
        for part, cols in parts:
            if np.array_equal(cols, np.arange(cols[0], cols[0] + _N_ARM)):
                dst = ctrl_t[..., cols[0] : cols[0] + _N_ARM]  # contiguous: a plain slice
            else:
                dst = None
            if s == 1:
                target = part[:, 1:]
            else:
                frac = (torch.arange(1, s + 1, dtype=torch.float64) / s)[None, None, :, None]
                lo, hi = part[:, :-1, None], part[:, 1:, None]
                target = (lo + (hi - lo) * frac).reshape(b, (t - 1) * s, _N_ARM)
            if dst is not None:
                dst[:, :-1] = target
                dst[:, -1] = part[:, -1]
            else:
                ctrl_t[:, :-1, torch.from_numpy(cols)] = target
                ctrl_t[:, -1, torch.from_numpy(cols)] = part[:, -1]
        if n_extra:
            cols = torch.from_numpy(self.extra_ctrl_idx)
            if extra_ctrl is None:
                ctrl_t[..., cols] = 0.0
            else:
                extra = _as_f64(extra_ctrl, "extra_ctrl")
                if extra.shape[-1:] != (n_extra,):
                    raise ValueError(
                        f"extra_ctrl: expected last dimension {n_extra}, got shape "
                        f"{tuple(extra.shape)}"
                    )
                ctrl_t[..., cols] = extra
        return ctrl

    # ------------------------------------------------------------------ run

    def run(
        self,
        q_des: Tensor,
        qd_des: Tensor | None = None,
        *,
        initial_state: Tensor | None = None,
        qpos: Mapping[str, Tensor] | None = None,
        qvel: Mapping[str, Tensor] | None = None,
        extra_ctrl: Tensor | None = None,
    ) -> Execution:
        """Simulate B episodes tracking the desired joint trajectories.

        Args:
            q_des: desired joint positions `B x T x 7` on the grid ``t_0 + k dt``.
            qd_des: desired joint velocities `B x T x 7` (default: finite differences of
                ``q_des``).
            initial_state: full physics states `B x nstate` or `nstate` (see
                :meth:`initial_state`); default: model defaults with the arm at
                ``(q_des[:, 0], qd_des[:, 0])`` and the ``qpos``/``qvel`` overrides.
            qpos, qvel: joint-name overrides of the default initial state (ignored when
                ``initial_state`` is given).
            extra_ctrl: controls of the non-arm actuators (``extra_ctrl_idx``), broadcastable
                to `B x nstep x (nu − 14)`, ``nstep = (T − 1) substeps + 1`` (default 0).

        Returns:
            The :class:`Execution` (tensors float64 on ``q_des``'s device).
        """
        device = q_des.device if isinstance(q_des, Tensor) else torch.device("cpu")
        q_des = _as_f64(q_des, "q_des")
        if q_des.ndim != 3 or q_des.shape[-1] != _N_ARM or q_des.shape[1] < 2:
            raise ValueError(f"q_des: expected shape (B, T >= 2, 7), got {tuple(q_des.shape)}")
        if qd_des is None:
            qd_des = torch.gradient(q_des, spacing=self.dt, dim=1)[0]
        qd_des = _as_f64(qd_des, "qd_des")
        if qd_des.shape != q_des.shape:
            raise ValueError(f"qd_des: expected shape {tuple(q_des.shape)}, got {qd_des.shape}")
        b, t, _ = q_des.shape

        if initial_state is None:
            state0 = self.initial_state(q_des[:, 0], qd_des[:, 0], qpos, qvel)
        else:
            state0 = _as_f64(initial_state, "initial_state")
            if (
                state0.shape[-1:] != (self.nstate,)
                or state0.ndim > 2
                or (state0.ndim == 2 and state0.shape[0] not in (1, b))
            ):
                raise ValueError(
                    f"initial_state: expected shape ({b}, {self.nstate}) or ({self.nstate},), "
                    f"got {tuple(state0.shape)}"
                )
            state0 = state0.expand(b, self.nstate)

        if self.check_limits:
            pos_excess, vel_excess = self.check(q_des, qd_des)
            valid = (pos_excess <= self.limit_tol) & (vel_excess <= self.limit_tol)
        else:
            pos_excess = vel_excess = torch.zeros(b, dtype=torch.float64)
            valid = torch.ones(b, dtype=torch.bool)

        m = self.model
        valid_np = valid.numpy()
        idx = np.flatnonzero(valid_np)
        s = self.substeps
        init_all = np.ascontiguousarray(state0.numpy())
        if 0 < idx.size == b and s == 1:
            # Fast path: rollout writes straight into the result. Its state[i] (after step i)
            # is our row i + 1, so it gets the buffer shifted by one row; the row it writes
            # after the last step lands on the next episode's row 0, which is overwritten with
            # the initial states afterwards (the very last one goes to a spare row).
            shape = (b, t, m.nu)
            if self._ctrl_workspace.shape != shape:
                self._ctrl_workspace = np.empty(shape)
            ctrl = self.controls(q_des, qd_des, extra_ctrl, out=self._ctrl_workspace)
            flat = np.empty((b * t + 1) * self.nstate)
            states = flat[: b * t * self.nstate].reshape(b, t, self.nstate)
            sensors = np.empty((b, t, m.nsensordata))
            self._rollout.rollout(
                [m] * b,
                self._datas,
                init_all,
                ctrl,
                skip_checks=True,
                nstep=t,
                state=flat[self.nstate :].reshape(b, t, self.nstate),
                sensordata=sensors if m.nsensordata else None,
            )  # sensordata[i] belongs to the state before step i: our row i (no shift)
            # Clock of the state after the extra step, before row 0 is overwritten.
            extra_time = np.append(states[1:, 0, 0], flat[-self.nstate])
            states[:, 0] = init_all
        else:
            states = np.empty((b, t, self.nstate))
            sensors = np.empty((b, t, m.nsensordata))
            extra_time = np.full(b, np.nan)
            if idx.size < b:
                states[~valid_np] = np.nan
                sensors[~valid_np] = np.nan
            if idx.size:
                sub = slice(None) if idx.size == b else idx
                ctrl = self.controls(q_des[sub], qd_des[sub], _take(extra_ctrl, idx, b))
                init = init_all[sub]
                st, sd = self._rollout.rollout(m, self._datas, init, ctrl)
                extra_time[sub] = st[:, -1, 0]
                states[sub, 0] = init
                if s == 1:
                    states[sub, 1:] = st[:, : t - 1]
                    sensors[sub] = sd
                else:
                    states[sub, 1:] = st[:, s - 1 : (t - 1) * s : s]
                    sensors[sub] = sd[:, ::s]

        time0 = init_all[:, 0]
        grid = np.arange(t) * self.dt
        extra_expected = time0 + ((t - 1) * s + 1) * float(m.opt.timestep)
        bad = self._divergence(states, grid, extra_time, extra_expected)
        bad[~valid_np] = False
        diverged = bad.any(axis=1)
        diverged_at = np.full(b, -1)
        if diverged.any():
            diverged_at[diverged] = bad[diverged].argmax(axis=1)
            warnings.warn(
                f"{int(diverged.sum())} of {b} episodes diverged (MuJoCo instability); see "
                "Execution.diverged and Execution.report()",
                NumericalWarning,
                stacklevel=2,
            )

        def to(x):
            return torch.from_numpy(x).to(device)

        state_t = to(states)
        qpos_t = state_t[..., 1 : 1 + m.nq]
        qvel_t = state_t[..., 1 + m.nq : 1 + m.nq + m.nv]
        return Execution(
            time=to(time0[0] + grid if b else grid),
            state=state_t,
            qpos=qpos_t,
            qvel=qvel_t,
            sensordata=to(sensors),
            arm_q=_columns(qpos_t, self.arm_qpos_adr),
            arm_qd=_columns(qvel_t, self.arm_qvel_adr),
            valid=valid.to(device),
            diverged=to(diverged),
            position_excess=pos_excess.to(device),
            velocity_excess=vel_excess.to(device),
            diverged_at=to(diverged_at.astype(np.int64)),
        )

    def _divergence(
        self,
        states: np.ndarray,
        grid: np.ndarray,
        extra_time: np.ndarray,
        extra_expected: np.ndarray,
    ) -> np.ndarray:
        """`B x T` bool: rows that show MuJoCo's reaction to a warning, or a blow-up.

        ``mujoco.rollout`` clears the warning counters at the start of each episode and stops
        the episode at its first warning (any kind: instability, ``Nan, Inf or huge value in
        QPOS/QVEL/QACC``, a bad control, a full contact or constraint buffer), repeating the
        last state in the remaining rows; the instability warnings also reset the data to the
        model defaults at time 0 first. Both show in the clock of the full physics state:

        - a row whose time is not ``t_0 + k dt`` (reset or frozen clock) is flagged;
        - a row whose successor has the same time (the clock stopped: the warning came in the
          step that produced this row) is flagged; the successor of the last row is the state
          after the extra step (``extra_time``, `B`; ``extra_expected`` its due time), so a
          warning in the last recorded step is seen too, and so is a reset in the very first
          step (its clock reads h, like a healthy first step from t = 0);
        - as an independent check of the latter, row 1 is flagged when it equals, bit for bit,
          what a reset in the first step produces.

        A stopped episode's clock stays frozen to its end, the state after the extra step
        included, so only the episodes whose ``extra_time`` is not due are checked row by row
        (``grid``: the offsets ``k dt`` of the rows from each episode's ``t_0``); the others,
        nearly always all of them, cost one comparison each.

        Non-finite or huge (``> state_limit``) positions, velocities or activations are
        flagged as well (with ``mjDSBL_AUTORESET`` MuJoCo leaves them in place).
        """
        m = self.model
        tol = 0.25 * m.opt.timestep
        b, t = states.shape[:2]
        bad = np.zeros((b, t), dtype=bool)
        stopped = np.flatnonzero(~(np.abs(extra_time - extra_expected) <= tol))  # NaN: stopped
        if stopped.size and t:
            clock = states[stopped, :, 0]
            rows = ~(np.abs(clock - (states[stopped, 0, :1] + grid)) <= tol)
            successor = np.concatenate([clock[:, 1:], extra_time[stopped, None]], axis=1)
            rows |= successor == clock
            rows[:, -1] = True  # the state after the extra step is not due
            bad[stopped] = rows
        if t > 1 and self.substeps == 1:
            reset = np.all(states[:, 1] == self._reset_successor, axis=-1)
            # A healthy first step can only land there from the default state itself.
            reset &= ~np.all(states[:, 0] == self._default_state, axis=-1)
            bad[:, 1] |= reset
        phys = states[..., 1 : 1 + m.nq + m.nv + m.na]
        # One pass over the whole (contiguous) array first (torch's aminmax: one read for
        # both, where numpy's min and max make two); NaN propagates to both.
        lo, hi = (
            (float(v) for v in torch.aminmax(torch.from_numpy(states))) if states.size else (0, 0)
        )
        if not (-self.state_limit <= lo and hi <= self.state_limit):
            with np.errstate(invalid="ignore"):
                bad |= ~(np.abs(phys) <= self.state_limit).all(axis=-1)
        return bad


def _arm_actuators(model: mujoco.MjModel, prefix: str) -> np.ndarray:
    """``ctrl`` indices of ``{prefix}pos1..7`` followed by ``{prefix}vel1..7``."""
    names = [f"{prefix}pos{i}" for i in range(1, 8)] + [f"{prefix}vel{i}" for i in range(1, 8)]
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names]
    missing = [n for n, i in zip(names, ids, strict=True) if i < 0]
    if missing:
        raise ValueError(
            f"model: no arm actuators {missing} (wrong arm_prefix={prefix!r}?); build the "
            "model from torchreps.envs.sim.arm.arm_spec()"
        )
    return np.asarray(ids, dtype=np.int64)


def _arm_joints(model: mujoco.MjModel, ctrl_idx: np.ndarray) -> np.ndarray:
    """Joint ids driven by the arm's position and velocity servos; checks the layout."""
    if np.any(model.actuator_trntype[ctrl_idx] != int(mujoco.mjtTrn.mjTRN_JOINT)):
        raise ValueError("model: the arm actuators must act on joints")
    joints = model.actuator_trnid[ctrl_idx, 0]
    if np.any(joints[:_N_ARM] != joints[_N_ARM:]) or len(set(joints[:_N_ARM])) != _N_ARM:
        raise ValueError("model: pos_i and vel_i must drive the same joint, 7 distinct joints")
    if np.any(model.jnt_type[joints[:_N_ARM]] != int(mujoco.mjtJoint.mjJNT_HINGE)):
        raise ValueError("model: the arm joints must be hinges")
    return np.asarray(joints[:_N_ARM])


def _columns(x: Tensor, adr: np.ndarray) -> Tensor:
    """``x[..., adr]``: a view when the addresses are consecutive (the usual case)."""
    if np.array_equal(adr, np.arange(adr[0], adr[0] + adr.size)):
        return x[..., int(adr[0]) : int(adr[0]) + adr.size]
    return x[..., torch.from_numpy(adr).to(x.device)]


def _interleaved(q: Tensor, qd: Tensor) -> Tensor | None:
    """The `B x T x 14` tensor whose halves ``q`` and ``qd`` are, when they are views of one
    contiguous ``[q, qd]`` block per time step (what ``DMP.trajectory`` returns), else None."""
    b, t, d = q.shape
    if (
        qd.shape == q.shape
        and q.stride() == qd.stride() == (t * 2 * d, 2 * d, 1)
        and qd.storage_offset() == q.storage_offset() + d
        and q.untyped_storage().data_ptr() == qd.untyped_storage().data_ptr()
    ):
        return q.as_strided((b, t, 2 * d), (t * 2 * d, 2 * d, 1))
    return None


def _qpos_size(jnt_type: int) -> int:
    return {0: 7, 1: 4}.get(jnt_type, 1)  # free, ball, slide/hinge


def _qvel_size(jnt_type: int) -> int:
    return {0: 6, 1: 3}.get(jnt_type, 1)


def _as_f64(x, name: str) -> Tensor:
    try:
        return torch.as_tensor(x).detach().to(device="cpu", dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name}: expected a tensor, got {type(x).__name__}") from err


def _take(extra_ctrl, idx: np.ndarray, b: int):
    """Rows ``idx`` of ``extra_ctrl`` when it has a batch dimension of size ``b``."""
    if extra_ctrl is None:
        return None
    e = _as_f64(extra_ctrl, "extra_ctrl")
    if e.ndim == 3 and e.shape[0] == b:
        return e[torch.from_numpy(idx)]
    return e
