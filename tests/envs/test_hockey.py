"""Hockey target shooting: table physics (friction, restitution) and controllability of d_T."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from torchreps.envs import _hockey_common as hc
from torchreps.envs.base import ContextualTask
from torchreps.envs.hockey import CTRL_START, HockeyTargetShooting

# Parameter vectors found by CMA-ES (the search of test_search_controls_travel, seeds as
# there, rounded to 1e-6) for |d_T − d*| ≤ 5 cm at two target positions and d* ∈ {0.3, 0.8}.
SHIPPED = {
    (1.8, 0.6, 0.3): [
        1.653462,
        0.980199,
        -0.005016,
        1.189168,
        -0.070139,
        1.001371,
        0.165624,
        -0.643262,
        -0.146767,
        -0.422803,
        -0.010422,
        -0.485907,
        0.302838,
        0.110831,
        1.015968,
    ],
    (1.8, 0.6, 0.8): [
        1.592313,
        0.992797,
        -0.021821,
        1.108769,
        -0.053205,
        1.058891,
        0.184863,
        -0.624127,
        -0.010112,
        -0.539491,
        0.044415,
        -0.545143,
        -0.016423,
        0.100766,
        0.898584,
    ],
    (2.3, 0.9, 0.3): [
        1.65209,
        1.015595,
        -0.008563,
        1.131929,
        -0.061938,
        1.086119,
        0.111939,
        -0.723074,
        0.063161,
        -0.745433,
        0.238554,
        -0.584665,
        0.16509,
        0.304983,
        0.744608,
    ],
    (2.3, 0.9, 0.8): [
        1.665925,
        1.146523,
        -0.044286,
        1.151667,
        -0.028147,
        1.134176,
        0.111595,
        -0.650096,
        0.29299,
        -0.724136,
        0.087909,
        -0.47833,
        0.099175,
        0.415619,
        0.690099,
    ],
}


@pytest.fixture(scope="module")
def task() -> HockeyTargetShooting:
    return HockeyTargetShooting(n_threads=2)


def _slide(model: mujoco.MjModel, name: str, start, velocity, seconds: float) -> np.ndarray:
    """Free slide of puck ``name`` from ``start`` with planar ``velocity``; final (x, y)."""
    data = mujoco.MjData(model)
    sl = hc.puck_qpos_slice(model, name)
    data.qpos[sl.start : sl.start + 2] = start
    adr = model.jnt_dofadr[model.joint(f"{name}_x").id]
    data.qvel[adr : adr + 2] = velocity
    for _ in range(round(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert np.linalg.norm(data.qvel[adr : adr + 2]) < 1e-6  # it stopped
    return data.qpos[sl.start : sl.start + 2].copy()


@pytest.mark.parametrize(("speed", "angle"), [(0.5, 0.0), (1.0, 0.7), (1.5, -2.0)])
def test_friction_travel_is_v2_over_2_mu_g(task, speed, angle):
    """A puck launched at v stops after v² / (2 μ g) (Coulomb friction), in any direction."""
    mu = task.shooter.ctrl_puck.friction
    start = np.array([1.5, -0.5])  # clear of the arm and the other puck
    v = speed * np.array([math.cos(angle), math.sin(angle)])
    stop = _slide(task.model, "ctrl", start, v, seconds=speed / (mu * 9.81) + 0.3)
    travel = np.linalg.norm(stop - start)
    assert travel == pytest.approx(speed**2 / (2 * mu * hc.GRAVITY), rel=0.02)
    direction = (stop - start) / travel
    np.testing.assert_allclose(direction, v / speed, atol=1e-3)


def test_default_window_holds_the_slowest_contact(task):
    """The control puck, launched (in the simulator) just fast enough to touch a target at the
    far corner of the box, reaches it before the default window ends, even when it is struck
    at the end of the slowest movement: no contact can happen after the window, where the
    closed-form tail would let the puck slide through the target."""
    mu = task.shooter.ctrl_puck.friction
    corner = np.array([task.context_high[0], task.context_high[1]])
    start = np.asarray(CTRL_START)
    direction = (corner - start) / np.linalg.norm(corner - start)
    reach = np.linalg.norm(corner - start) - 2 * task.shooter.ctrl_puck.radius
    speed = 1.002 * math.sqrt(2 * mu * hc.GRAVITY * reach)
    model = task.model
    data = mujoco.MjData(model)
    sl = hc.puck_qpos_slice(model, "ctrl")
    data.qpos[sl.start : sl.start + 2] = [1.0, -0.5]  # clear of the arm and the other puck
    adr = model.jnt_dofadr[model.joint("ctrl_x").id]
    data.qvel[adr : adr + 2] = speed * direction
    origin = data.qpos[sl.start : sl.start + 2].copy()
    steps = 0
    while np.linalg.norm(data.qpos[sl.start : sl.start + 2] - origin) < reach:
        mujoco.mj_step(model, data)
        steps += 1
        assert np.linalg.norm(data.qvel[adr : adr + 2]) > 0, "stopped short"
    movement = task.tau_range[1] * task.shooter.movement_duration
    assert movement + steps * model.opt.timestep < task.shooter.duration
    assert task.shooter.duration == task.resolving_duration(
        mu, task.shooter.movement_duration, task.tau_range[1]
    )


def test_closed_form_rest_position_matches_simulation(task):
    mu = task.shooter.target_puck.friction
    start, v = np.array([2.0, -0.3]), np.array([0.6, 0.4])
    stop = _slide(task.model, "target", start, v, seconds=2.0)
    rest = hc.rest_position(torch.tensor(start), torch.tensor(v), mu)
    np.testing.assert_allclose(stop, rest.numpy(), atol=0.01)


def _measured_restitution(model: mujoco.MjModel, approach_speed: float, offset: float) -> float:
    """Head-on impact of the control puck on the resting target puck, table friction included;
    relative normal velocity right before the first contact and right after separation.
    ``offset`` (m) shifts the arrival phase of the impact within a time step."""
    data = mujoco.MjData(model)
    c, t = hc.puck_qpos_slice(model, "ctrl"), hc.puck_qpos_slice(model, "target")
    data.qpos[c.start : c.start + 2] = [1.0 - offset, -0.5]
    data.qpos[t.start : t.start + 2] = [1.2, -0.5]
    cv = model.jnt_dofadr[model.joint("ctrl_x").id]
    tv = model.jnt_dofadr[model.joint("target_x").id]
    data.qvel[cv] = approach_speed
    before = after = None
    for _ in range(600):
        prev = data.qvel[cv] - data.qvel[tv]
        mujoco.mj_step(model, data)
        touching = data.qpos[t.start] - data.qpos[c.start] < 0.08
        if touching and before is None:
            before = prev
        if before is not None and not touching:
            after = data.qvel[cv] - data.qvel[tv]
            break
    assert before is not None and after is not None
    return float(-after / before)


@pytest.mark.parametrize("timestep", [0.002, 0.0005])
@pytest.mark.parametrize("restitution", [0.5, 0.8])
@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_measured_restitution_equals_configured(restitution, speed, timestep):
    """Phase-averaged e equals the configured e at either time step; single impacts scatter
    by a few hundredths (the impact starts at the first step that finds the pucks
    overlapping)."""
    pucks = [hc.Puck("ctrl", friction=0.05), hc.Puck("target", friction=0.05)]
    model = hc.build_hockey_model(pucks, restitution=restitution, timestep=timestep)
    offsets = speed * model.opt.timestep * np.arange(8) / 8
    measured = np.array([_measured_restitution(model, speed, x) for x in offsets])
    assert measured.mean() == pytest.approx(restitution, abs=0.02)
    assert np.abs(measured - restitution).max() < 0.05


def test_restitution_solref_rejects_bad_input():
    with pytest.raises(ValueError, match="restitution"):
        hc.restitution_solref(1.5)
    with pytest.raises(ValueError, match="contact_time"):
        hc.restitution_solref(0.8, contact_time=0.001)


def test_demonstration_hits_the_target(task):
    """ω of the demonstration strikes the control puck, which reaches the target."""
    contexts = torch.tensor([[2.0, 0.75, 0.5]], dtype=torch.float64)
    info = task.rollout(contexts, task.initial_params()[None])
    assert bool(info["valid"][0])
    assert math.isfinite(float(info["hit_time"][0]))
    assert math.isfinite(float(info["contact_time"][0]))
    assert 0.05 < float(info["travel"][0]) < 1.5
    assert float(info["return"][0]) > -0.5
    # The control puck starts where the docs say, at rest.
    torch.testing.assert_close(
        info["ctrl_path"][0, 0], torch.tensor(CTRL_START, dtype=torch.float64)
    )


def test_return_is_the_spec_reward(task):
    contexts = task.sample_contexts(4, torch.Generator().manual_seed(3))
    params = task.initial_params().expand(4, -1)
    info = task.rollout(contexts, params)
    expected = -(info["min_distance"] ** 2) - (info["travel"] - contexts[:, 2]) ** 2
    torch.testing.assert_close(info["return"], expected)
    assert (info["min_distance"] >= 0).all()


def test_joint_limit_violation_gets_a_penalty_not_a_crash(task):
    params = task.initial_params().expand(2, -1).clone()
    params[0, 3] = 3.0  # beyond joint 4's range (±2.09 rad)
    params[1, 7] = 5.0  # beyond joint 1's velocity limit
    info = task.rollout(task.sample_contexts(2), params)
    assert not info["valid"].any()
    assert (info["return"] <= -task.invalid_penalty).all()
    assert torch.isfinite(info["return"]).all()
    assert (info["limit_excess"] > 0).all()


def test_shipped_parameters_control_the_travel(task):
    contexts = torch.tensor(list(SHIPPED), dtype=torch.float64)
    params = torch.tensor(list(SHIPPED.values()), dtype=torch.float64)
    info = task.rollout(contexts, params)
    assert info["valid"].all()
    assert not info["unresolved"].any()
    err = (info["travel"] - contexts[:, 2]).abs()
    assert (err <= 0.05).all(), err


@pytest.mark.parametrize("context", list(SHIPPED))
def test_search_controls_travel(task, context):
    """CMA-ES over ω from the demonstration reaches |d_T − d*| ≤ 5 cm (d* = 0.3, 0.8).

    About 1–40 generations of 12 episodes per context (≈ 20 s for all four on 2 cores).
    """
    cma = pytest.importorskip("cma")
    w0 = task.initial_params().numpy()
    ctx = torch.tensor([context], dtype=torch.float64)
    stds = np.r_[np.full(7, 0.05), np.full(7, 0.15), 0.1]
    es = cma.CMAEvolutionStrategy(
        np.zeros(15),
        1.0,
        {"CMA_stds": stds, "popsize": 12, "seed": 1, "verbose": -9, "maxiter": 60},
    )
    best = math.inf
    while not es.stop() and best > 0.015:
        x = np.array(es.ask())
        info = task.rollout(ctx.expand(len(x), 3), torch.tensor(w0 + x))
        es.tell(list(x), list(-info["return"].numpy()))
        err = (info["travel"] - context[2]).abs()
        best = min(best, float(err[info["valid"]].min()))
    assert best <= 0.05


def test_exploration_cov_spreads_the_mallet_as_specified(task):
    """The shaped covariance moves the mallet's planned state by the requested spreads (in the
    stroke frame), is symmetric positive definite, and its samples stay within the limits."""
    cov = task.exploration_cov()
    assert cov.shape == (15, 15)
    torch.testing.assert_close(cov, cov.mT, rtol=0, atol=0)
    assert torch.linalg.eigvalsh(cov).min() > 0
    g = torch.Generator().manual_seed(0)
    w0 = task.initial_params()
    w = w0 + torch.randn(4000, 15, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(cov).mT
    plan = task.mallet_plan(w)
    along = task.mallet_plan(w0[None])[0, 2:4]
    along = along / along.norm()
    across = torch.stack([-along[1], along[0]])
    pos, vel = plan[:, :2], plan[:, 2:4]
    spread = torch.stack([pos @ along, pos @ across, vel @ along, vel @ across, plan[:, 4]]).std(1)
    requested = torch.tensor([0.005, 0.01, 0.2, 0.1, 0.03], dtype=torch.float64)
    # + the isotropic part (0.3% of exploration_std: ~0.3% of the diagonal's plan spread).
    torch.testing.assert_close(spread, requested, rtol=0.1, atol=0.0)
    assert float((task.limit_excess(w[:500]) > 0).double().mean()) < 0.02
    flat = ContextualTask.exploration_cov(task)  # the default of every task
    torch.testing.assert_close(flat, torch.diag(task.exploration_std() ** 2))
    with pytest.raises(ValueError, match="exploration_cov"):
        task.exploration_cov(stroke_std=(0.0, 0.01))


def test_time_constants_outside_their_range_are_invalid_and_penalised(task):
    """τ = NaN, −inf, 0, −1 or 1e-9 is no movement: invalid, with the task's penalty."""
    s = task.sample_contexts(6, generator=torch.Generator().manual_seed(0))
    w = task.initial_params().expand(6, -1).clone()
    w[:, -1] = torch.tensor([float("nan"), -float("inf"), 0.0, -1.0, 1e-9, 1.0])
    info = task.rollout(s, w)
    assert info["valid"].tolist() == [False] * 5 + [True]
    assert (info["return"][:5] <= -task.invalid_penalty).all()
    assert (task.limit_excess(w)[:5] > 0).all() and float(task.limit_excess(w)[5]) == 0.0
    assert task.evaluate(s[:0], w[:0]).shape == (0,)  # an empty batch is no error


def _travel_scatter(task):
    """Std (m) of d_T, about a linear trend, when the demonstration's τ is swept over ±0.4 % in
    64 steps with the target at (2.0, 0.75); and the largest change between neighbours."""
    n = 64
    w = task.initial_params().repeat(n, 1)
    w[:, 14] *= 1 + torch.linspace(-0.004, 0.004, n, dtype=torch.float64)
    s = torch.tensor([[2.0, 0.75, 0.5]], dtype=torch.float64).repeat(n, 1)
    info = task.rollout(s, w)
    assert info["contact_time"].isfinite().all()
    d = info["travel"]
    x = torch.stack([torch.ones(n, dtype=torch.float64), torch.linspace(-1, 1, n)], 1)
    trend = x @ torch.linalg.lstsq(x, d[:, None]).solution
    return float((d - trend[:, 0]).std()), float((d[1:] - d[:-1]).abs().max())


@pytest.mark.slow
def test_fine_timestep_cuts_the_impact_scatter_and_keeps_the_physics(task):
    """At 2 ms steps d_T scatters by ~2.7 cm under a ±0.4 % change of τ (where d_T ∝ v² ∝ 1/τ²
    moves by < 1 mm per step of the sweep), from the arrival phase of the two impacts within a
    step; at 0.5 ms by ~0.5 cm, with the same slide law and phase-averaged restitution."""
    fine = HockeyTargetShooting(timestep=0.0005, n_threads=2)
    coarse_std, coarse_jump = _travel_scatter(task)
    fine_std, fine_jump = _travel_scatter(fine)
    assert coarse_std > 0.02 and fine_std < 0.01, (coarse_std, fine_std)
    assert fine_jump < 0.5 * coarse_jump, (coarse_jump, fine_jump)
    mu = fine.shooter.ctrl_puck.friction
    stop = _slide(fine.model, "ctrl", np.array([1.5, -0.5]), np.array([1.0, 0.0]), 2.5)
    assert stop[0] - 1.5 == pytest.approx(1.0 / (2 * mu * hc.GRAVITY), rel=0.02)
