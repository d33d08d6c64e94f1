"""Tests of torchreps.envs.sim.execution: batched mujoco.rollout execution of arm trajectories."""

import mujoco
import numpy as np
import pytest
import torch
from torch.testing import assert_close

from torchreps.envs.sim.arm import HOME, VELOCITY_LIMITS, Kinematics, arm_spec
from torchreps.envs.sim.execution import Executor, _interleaved
from torchreps.primitives import DMP
from torchreps.warnings import NumericalWarning

DT = 0.002


def _quintic(q0, q1, v1, duration, dt=DT):
    """Rest-to-(q1, v1) quintic with zero end acceleration: a smooth hitting swing, `N x 7`."""
    n = round(duration / dt) + 1
    s = (torch.arange(n, dtype=torch.float64) * dt / duration)[:, None]
    d, v = q1 - q0, v1 * duration
    return q0 + (10 * d - 4 * v) * s**3 + (-15 * d + 7 * v) * s**4 + (6 * d - 3 * v) * s**5


def _swing(batch=4, horizon=1.2):
    """A standard swing: a DMP imitating a quintic hitting demo, slowed by τ ∈ [1, 1.3]."""
    duration = 0.8
    goal = torch.tensor([0.6, 0.9, 0.4, -0.8, 0.6, 0.0, 0.8], dtype=torch.float64)
    goal_vel = 0.4 * VELOCITY_LIMITS * torch.tensor([1, 1, 0, 1, 0, 1, 0.0])
    demo = _quintic(HOME, goal, goal_vel, duration)
    dmp = DMP(7, 25, duration=duration, dt=DT, horizon=horizon)
    weights = dmp.imitate(demo)
    tau = torch.linspace(1.0, 1.3, batch, dtype=torch.float64)
    pos, vel, _ = dmp.trajectory(HOME, 0 * HOME, goal, goal_vel / tau[:, None], tau, weights)
    return pos, vel


@pytest.fixture(scope="module")
def arm_model():
    return arm_spec().compile()


@pytest.fixture(scope="module")
def executor(arm_model):
    ex = Executor(arm_model, n_threads=2)
    yield ex
    ex.close()


@pytest.fixture(scope="module")
def swing_result(executor):
    pos, vel = _swing()
    return pos, vel, executor.run(pos, vel)


def test_tracking_of_a_swing(swing_result):
    pos, _, res = swing_result
    assert bool(res.ok.all()), res.report()
    assert res.arm_q.shape == pos.shape
    err = (res.arm_q - pos).abs()
    assert err.mean() <= 0.02
    assert err.amax() <= 0.1
    assert_close(res.arm_q[:, 0], pos[:, 0])  # row 0 is the initial state


def test_fk_matches_simulated_tool_path(swing_result, executor):
    """The tool sensor of every recorded state equals FK of that state's joints.

    This also checks the sensor re-alignment: with the raw one-step shift of mujoco.rollout the
    error would be about |v| dt ≈ 1e-3 m.
    """
    _, _, res = swing_result
    kin = Kinematics()
    fk = kin.position(res.arm_q)
    tool = executor.sensor(res, "tool_pos")
    assert_close(tool, fk, atol=1e-6, rtol=0)
    # The tool moved a lot, so a shifted alignment could not pass.
    assert (fk[:, 1:] - fk[:, :-1]).norm(dim=-1).amax() > 1e-3
    n = res.arm_q.shape[1]
    assert_close(res.time, torch.arange(n, dtype=torch.float64) * DT)
    assert res.sensordata.shape[1] == n


def test_threads_and_substeps(arm_model, swing_result):
    pos, vel, res = swing_result
    with Executor(arm_model, n_threads=0) as ex:
        res0 = ex.run(pos, vel)
    assert_close(res0.state, res.state, atol=0, rtol=0)
    with Executor(arm_model, n_threads=2, substeps=2) as ex:
        res2 = ex.run(pos[:, ::2], vel[:, ::2])
    assert ex.dt == pytest.approx(2 * DT)
    assert bool(res2.ok.all())
    assert (res2.arm_q - pos[:, ::2]).abs().mean() <= 0.02
    assert_close(res2.time, torch.arange(res2.arm_q.shape[1], dtype=torch.float64) * 2 * DT)
    tool = ex.sensor(res2, "tool_pos")  # sensors of the recorded states with substeps too
    assert_close(tool, Kinematics().position(res2.arm_q), atol=1e-6, rtol=0)


def test_limit_violations_are_reported_not_simulated(executor, swing_result):
    pos, vel, res = swing_result
    bad_pos, bad_vel = pos.clone(), vel.clone()
    bad_pos[1, 100, 1] = 2.5  # beyond 120°
    bad_vel[2, 50, 3] = VELOCITY_LIMITS[3] + 0.3
    out = executor.run(bad_pos, bad_vel)
    assert out.valid.tolist() == [True, False, False, True]
    assert out.position_excess[1] == pytest.approx(2.5 - 120 * np.pi / 180, abs=1e-5)
    assert out.velocity_excess[2] == pytest.approx(0.3, abs=1e-4)  # xml: 5 decimals
    assert out.velocity_excess[0] == 0 and out.position_excess[0] == 0
    assert bool(torch.isnan(out.state[1:3]).all())
    # The valid episodes are simulated exactly as in the full batch.
    assert_close(out.state[[0, 3]], res.state[[0, 3]], atol=0, rtol=0)
    assert "episode 1" in out.report() and "episode 2" in out.report()
    # Non-finite targets are an infinite violation, in positions or velocities.
    bad_pos[1, 100, 1], bad_vel[2, 50, 3] = float("nan"), float("inf")
    pos_excess, vel_excess = executor.check(bad_pos, bad_vel)
    assert pos_excess[1] == float("inf") and vel_excess[2] == float("inf")
    assert pos_excess[[0, 2, 3]].tolist() == [0.0] * 3
    assert vel_excess[[0, 1, 3]].tolist() == [0.0] * 3


def test_divergence_is_detected_per_episode(executor, swing_result, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    pos, vel, _ = swing_result
    state0 = executor.initial_state(pos[:, 0], vel[:, 0])
    state0[2, 1 + 7 + 6] = 1e12  # absurd joint-7 velocity: MuJoCo resets the data
    with pytest.warns(NumericalWarning, match="1 of 4"):
        out = executor.run(pos, vel, initial_state=state0)
    assert out.diverged.tolist() == [False, False, True, False]
    assert out.ok.tolist() == [True, True, False, True]
    assert int(out.diverged_at[2]) >= 0 and int(out.diverged_at[0]) == -1
    assert "diverged" in out.report()


def _pushed_slider_scene(disable_autoreset=False):
    """The arm (prefixed) next to a 1 kg slider whose force actuator has gear 1e6 (no limits).

    A control of 1e6 gives qacc = 1e12 > mjMAXVAL: MuJoCo resets the data in that step.
    """
    scene = mujoco.MjSpec()
    scene.option.timestep = DT
    scene.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if disable_autoreset:
        scene.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    slider = scene.worldbody.add_body(name="slider", pos=[-1.0, 0.0, 0.5])
    slider.add_joint(name="slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    slider.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05] * 3, mass=1.0)
    scene.add_actuator(
        name="push", target="slide", trntype=mujoco.mjtTrn.mjTRN_JOINT, gear=[1e6, 0, 0, 0, 0, 0]
    )
    scene.attach(arm_spec(), prefix="arm/", frame=scene.worldbody.add_frame())
    return scene.compile()


def test_divergence_in_one_episode_of_a_batch(tmp_path, monkeypatch):
    """MuJoCo resets an unstable episode (and rollout stops it); only that one is flagged.

    The per-thread MjData are reused across episodes, so MuJoCo's warning counters cannot
    say which episode it was; the states can: a reset shows in the clock, and a reset in the
    very first step in the state itself.
    """
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    model = _pushed_slider_scene()
    pos, vel = _swing(batch=5, horizon=1.0)
    n = pos.shape[1]
    push = torch.zeros(5, n, 1, dtype=torch.float64)
    push[1] = 1e-3  # a gentle push: fine
    push[2] = 1e6  # unstable from the first step
    push[4, 300:] = 1e6  # unstable from step 300 on
    with Executor(model, n_threads=2, arm_prefix="arm/") as ex:
        with pytest.warns(NumericalWarning, match="2 of 5"):
            out = ex.run(pos, vel, extra_ctrl=push)
        assert out.valid.all()
        assert out.diverged.tolist() == [False, False, True, False, True]
        assert out.diverged_at.tolist() == [-1, -1, 1, -1, 301]
        assert out.ok.tolist() == [True, True, False, True, False]
        assert "episode 2: diverged at grid step 1" in out.report()
        assert "episode 4: diverged at grid step 301" in out.report()
        assert "episode 0" not in out.report() and "episode 3" not in out.report()
        # Before its divergence episode 4 is the healthy movement, and the healthy episodes
        # are exactly what they are in a batch without the unstable ones (no state leaks
        # between episodes through the reused MjData).
        calm = push.clone()
        calm[[2, 4]] = 0.0
        ref = ex.run(pos, vel, extra_ctrl=calm)
    assert not ref.diverged.any()
    assert_close(out.state[4, :301], ref.state[4, :301], atol=0, rtol=0)
    assert_close(out.state[[0, 1, 3]], ref.state[[0, 1, 3]], atol=0, rtol=0)


def test_reset_in_the_first_step_is_caught_without_the_clock(tmp_path, monkeypatch):
    """A reset in step 0 leaves the clock at h, as a healthy step from t = 0 does."""
    monkeypatch.chdir(tmp_path)
    model = _pushed_slider_scene()
    pos, vel = _swing(batch=2, horizon=1.0)
    push = torch.tensor([[[0.0]], [[1e6]]], dtype=torch.float64)
    with Executor(model, n_threads=0, arm_prefix="arm/") as ex:
        with pytest.warns(NumericalWarning, match="1 of 2"):
            out = ex.run(pos[:, :2], vel[:, :2], extra_ctrl=push)  # a grid of two samples
    assert_close(out.time, torch.tensor([0.0, DT], dtype=torch.float64))
    assert_close(out.state[:, 1, 0], torch.full((2,), DT, dtype=torch.float64))
    assert out.diverged.tolist() == [False, True]
    assert out.diverged_at.tolist() == [-1, 1]


def test_warning_without_reset_is_attributed_to_its_episode_and_step(tmp_path, monkeypatch):
    """A NaN control: MuJoCo warns (mjWARN_BADCTRL) and zeroes the controls, no reset; rollout
    stops that episode. The stopped clock gives the step, also for the last recorded step
    (seen through the state after the extra step)."""
    monkeypatch.chdir(tmp_path)
    model = _pushed_slider_scene()
    pos, vel = _swing(batch=4, horizon=0.4)
    n = pos.shape[1]
    push = torch.zeros(4, n, 1, dtype=torch.float64)
    push[1, 100] = float("nan")  # step 100 produces row 101
    push[3, n - 2] = float("nan")  # the step producing the last row
    with Executor(model, n_threads=2, arm_prefix="arm/") as ex:
        with pytest.warns(NumericalWarning, match="2 of 4"):
            out = ex.run(pos, vel, extra_ctrl=push)
    assert out.diverged.tolist() == [False, True, False, True]
    assert out.diverged_at.tolist() == [-1, 101, -1, n - 1]
    assert_close(out.time[:102], out.state[1, :102, 0])  # the clock was fine up to row 101


def test_huge_and_non_finite_states_are_flagged(tmp_path, monkeypatch):
    """Blow-ups MuJoCo leaves in place: above state_limit (below its own 1e10), or NaN with
    mjDSBL_AUTORESET."""
    monkeypatch.chdir(tmp_path)
    pos, vel = _swing(batch=3, horizon=0.2)
    for disable_autoreset, bad_speed in ((False, 1e7), (True, float("nan"))):
        model = _pushed_slider_scene(disable_autoreset)
        with Executor(model, n_threads=2, arm_prefix="arm/", state_limit=1e6) as ex:
            qvel = {"slide": torch.tensor([[0.0], [bad_speed], [1.0]], dtype=torch.float64)}
            with pytest.warns(NumericalWarning, match="1 of 3"):
                out = ex.run(pos, vel, qvel=qvel)
        assert out.diverged.tolist() == [False, True, False]
        assert out.diverged_at.tolist() == [-1, 0, -1]
        assert bool(torch.isfinite(out.state[[0, 2]]).all())
    with pytest.raises(ValueError, match="state_limit"):
        Executor(model, arm_prefix="arm/", state_limit=0.0)


def _scene_with_ball():
    """The arm attached (with a prefix) after a free ball and an extra actuator."""
    scene = mujoco.MjSpec()
    scene.option.timestep = DT
    scene.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    ball = scene.worldbody.add_body(name="ball", pos=[1.0, 0.0, 1.0])
    ball.add_freejoint(name="ball_free")
    ball.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], mass=0.1)
    slider = scene.worldbody.add_body(name="slider", pos=[-1.0, 0.0, 0.5])
    slider.add_joint(name="slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    slider.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05] * 3, mass=1.0)
    scene.add_actuator(name="push", target="slide", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    frame = scene.worldbody.add_frame()
    scene.attach(arm_spec(), prefix="arm/", frame=frame)
    return scene.compile()


def test_extra_dofs_actuators_and_initial_overrides():
    model = _scene_with_ball()
    pos, vel = _swing(batch=2, horizon=0.4)
    balls = torch.tensor([[1.0, 0.2, 1.5, 1, 0, 0, 0], [1.2, -0.3, 2.0, 1, 0, 0, 0]])
    with Executor(model, n_threads=2, arm_prefix="arm/") as ex:
        assert ex.arm_qpos_adr.tolist() == list(range(8, 15))
        assert ex.extra_ctrl_idx.tolist() == [0]
        out = ex.run(pos, vel, qpos={"ball_free": balls}, extra_ctrl=torch.tensor([2.0]))
    assert bool(out.ok.all()), out.report()
    assert (out.arm_q - pos).abs().mean() <= 0.02
    # The ball starts where asked and falls freely: z = z0 − g t² / 2 (semi-implicit Euler:
    # the exact discrete solution is z0 − g dt² k (k + 1) / 2).
    g = -model.opt.gravity[2]
    k = torch.arange(out.qpos.shape[1], dtype=torch.float64)
    z_ref = balls[:, 2:3].double() - g * DT**2 * k * (k + 1) / 2
    assert_close(out.qpos[:, :, 2], z_ref, atol=1e-9, rtol=0)
    assert_close(out.qpos[:, 0, :7], balls.double())
    # The pushed slider (unit force, 1 kg) accelerates along x.
    assert bool((out.qpos[:, -1, 7] > out.qpos[:, 0, 7] + 0.1).all())


def test_invalid_arguments(arm_model, executor):
    with pytest.raises(ValueError, match="q_des"):
        executor.run(torch.zeros(2, 10, 6))
    with pytest.raises(ValueError, match="qd_des"):
        executor.run(torch.zeros(2, 10, 7), torch.zeros(2, 9, 7))
    with pytest.raises(ValueError, match="initial_state"):
        executor.run(torch.zeros(2, 10, 7), initial_state=torch.zeros(3, executor.nstate))
    with pytest.raises(ValueError, match="qpos"):
        executor.run(torch.zeros(1, 10, 7), qpos={"nope": torch.zeros(1)})
    with pytest.raises(ValueError, match="out"):
        executor.controls(torch.zeros(2, 10, 7), torch.zeros(2, 10, 7), out=np.empty((2, 9, 14)))
    with pytest.raises(ValueError, match="n_threads"):
        Executor(arm_model, n_threads=-1)
    with pytest.raises(ValueError, match="arm_prefix"):
        Executor(arm_model, arm_prefix="x/")
    with pytest.raises(TypeError, match="model"):
        Executor("arm.xml")


def test_empty_batch_and_model_without_sensors():
    spec = arm_spec()
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    model = spec.compile()
    pos, vel = _swing(batch=3, horizon=0.1)
    with Executor(model, n_threads=2) as ex:
        out = ex.run(pos, vel)
        assert bool(out.ok.all()) and out.sensordata.shape == (3, pos.shape[1], 0)
        empty = ex.run(pos[:0], vel[:0])
    assert empty.state.shape == (0, pos.shape[1], ex.nstate)
    assert empty.report() == ""


def test_interleaved_dmp_output_gives_the_same_controls_and_run(executor, swing_result):
    # DMP.trajectory returns [q, qd] side by side per time step; the executor then copies them
    # as one block. The result must equal, bit for bit, that of separate contiguous tensors.
    pos, vel, result = swing_result
    both = torch.stack([pos, vel], dim=-2)  # B x T x 2 x 7: the layout without accelerations
    q, qd = both[..., 0, :], both[..., 1, :]
    assert _interleaved(q, qd) is not None and _interleaved(pos, vel) is None  # the block path
    apart = executor.controls(pos.contiguous(), vel.contiguous())
    together = executor.controls(q, qd)
    np.testing.assert_array_equal(together, apart)
    assert np.array_equal(together[:, :-1, :7], pos[:, 1:].numpy())
    assert np.array_equal(together[:, -1, 7:], vel[:, -1].numpy())
    again = executor.run(q, qd)
    assert torch.equal(again.state, result.state)
    assert torch.equal(again.sensordata, result.sensordata)
