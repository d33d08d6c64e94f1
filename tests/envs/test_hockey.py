"""Hockey target shooting: table physics (friction, restitution) and controllability of d_T."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch
from torchreps.envs import _hockey_common as hc
from torchreps.envs.hockey import CTRL_START, HockeyTargetShooting

# Parameter vectors found by CMA-ES (the search of test_search_controls_travel, seeds as
# there, rounded to 1e-6) for |d_T − d*| ≤ 5 cm at two target positions and d* ∈ {0.3, 0.8}.
SHIPPED = {
    (1.8, 0.6, 0.3): [1.603947, 0.987503, -0.043021, 1.112921, 0.010252, 1.066242, 0.077574,
                      -0.312506, 0.15965, -0.730024, 0.146812, -0.707707, 0.263601, 0.046838,
                      0.785824],
    (1.8, 0.6, 0.8): [1.525334, 0.995997, 0.057639, 1.020036, 0.009335, 1.142274, 0.083086,
                      -0.811398, -0.169247, -0.613842, 0.064139, -0.504266, -0.146618, 0.151233,
                      1.023282],
    (2.3, 0.9, 0.3): [1.673394, 1.05468, -0.038577, 1.146264, -0.044804, 1.114591, 0.103755,
                      -0.460266, 0.28914, -0.657647, -0.061789, -0.666161, 0.494195, 0.021083,
                      0.892275],
    (2.3, 0.9, 0.8): [1.641884, 1.089448, -0.0899, 1.105433, -0.050646, 1.165226, 0.133588,
                      -0.356239, 0.551528, -0.909341, 0.19405, -0.735629, 0.33362, 0.006426,
                      0.941687],
}  # fmt: skip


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


def test_closed_form_rest_position_matches_simulation(task):
    mu = task.shooter.target_puck.friction
    start, v = np.array([2.0, -0.3]), np.array([0.6, 0.4])
    stop = _slide(task.model, "target", start, v, seconds=2.0)
    rest = hc.rest_position(torch.tensor(start), torch.tensor(v), mu)
    np.testing.assert_allclose(stop, rest.numpy(), atol=0.01)


def _measured_restitution(model: mujoco.MjModel, approach_speed: float) -> float:
    """Head-on impact of the control puck on the resting target puck, table friction included;
    relative velocities right before the first contact and right after separation."""
    data = mujoco.MjData(model)
    c, t = hc.puck_qpos_slice(model, "ctrl"), hc.puck_qpos_slice(model, "target")
    data.qpos[c.start : c.start + 2] = [1.0, -0.5]
    data.qpos[t.start : t.start + 2] = [1.2, -0.5]
    cv = model.jnt_dofadr[model.joint("ctrl_x").id]
    tv = model.jnt_dofadr[model.joint("target_x").id]
    data.qvel[cv] = approach_speed
    gap, before, after = [], None, None
    for _ in range(400):
        prev = data.qvel[cv] - data.qvel[tv]
        mujoco.mj_step(model, data)
        touching = data.qpos[t.start] - data.qpos[c.start] < 0.08
        if touching and before is None:
            before = prev
        if before is not None and not touching and after is None:
            after = data.qvel[cv] - data.qvel[tv]
        gap.append(touching)
    assert before is not None and after is not None
    return float(-after / before)


@pytest.mark.parametrize("restitution", [0.5, 0.8])
@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_measured_restitution_equals_configured(restitution, speed):
    pucks = [hc.Puck("ctrl", friction=0.05), hc.Puck("target", friction=0.05)]
    model = hc.build_hockey_model(pucks, restitution=restitution)
    assert _measured_restitution(model, speed) == pytest.approx(restitution, abs=0.02)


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


@pytest.mark.slow
@pytest.mark.parametrize("context", list(SHIPPED))
def test_search_controls_travel(task, context):
    """CMA-ES over ω from the demonstration reaches |d_T − d*| ≤ 5 cm (d* = 0.3, 0.8)."""
    cma = pytest.importorskip("cma")
    w0 = task.initial_params().numpy()
    ctx = torch.tensor([context], dtype=torch.float64)
    stds = np.r_[np.full(7, 0.05), np.full(7, 0.15), 0.1]
    es = cma.CMAEvolutionStrategy(
        np.zeros(15), 1.0, {"CMA_stds": stds, "popsize": 12, "seed": 1, "verbose": -9,
                           "maxiter": 60},
    )  # fmt: skip
    best = math.inf
    while not es.stop() and best > 0.015:
        x = np.array(es.ask())
        info = task.rollout(ctx.expand(len(x), 3), torch.tensor(w0 + x))
        es.tell(list(x), list(-info["return"].numpy()))
        err = (info["travel"] - context[2]).abs()
        best = min(best, float(err[info["valid"]].min()))
    assert best <= 0.05
