"""Sequential hockey: zones, the per-shot protocol and the structure the seed paper describes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from torchreps.envs.hockey import CTRL_START
from torchreps.envs.sequential_hockey import (
    ZONES,
    EpisodicSequentialHockey,
    SequentialHockey,
    smoothed_zone_reward,
    zone_reward,
)
from torchreps.envs.wrappers import OpenLoopTask
from torchreps.learners.cmaes import CMAES

# Three shots from the start box's nearest corner (0.8, 0.6) (1.0 m from the robot) that end in
# zone 3, found by CMA-ES per shot as in test_cma_es_finds_three_shots_into_zone_3 (popsize 12,
# 10 generations per shot); rounded to 1e-6. The target goes to 1.47, 1.93 and 2.39 m from the
# robot, ending at (2.22, 0.90) in zone 3; return 2.83.
START = (0.8, 0.6)
THREE_SHOTS = [
    [
        1.631701,
        0.932486,
        0.009716,
        1.108722,
        -0.049942,
        1.06847,
        0.101055,
        -1.411206,
        -0.06166,
        -1.475516,
        0.17153,
        -1.202087,
        0.447143,
        0.020277,
    ],
    [
        1.630753,
        0.989674,
        0.026253,
        1.072011,
        -0.002401,
        1.099804,
        0.088247,
        -1.307978,
        -0.21961,
        -1.745327,
        0.113451,
        -1.084281,
        0.535331,
        0.159363,
    ],
    [
        1.61801,
        0.988163,
        0.020066,
        1.089501,
        0.028076,
        1.093293,
        0.083758,
        -1.334216,
        -0.313865,
        -1.668041,
        0.077219,
        -1.147443,
        0.566786,
        0.154706,
    ],
]


@pytest.fixture(scope="module")
def task() -> SequentialHockey:
    return SequentialHockey(n_threads=2)


@pytest.mark.parametrize(
    ("distance", "zone"),
    [
        (1.0, 0.0),
        (1.39, 0.0),
        (1.41, 1.0),
        (1.79, 1.0),
        (1.81, 2.0),
        (2.19, 2.0),
        (2.21, 3.0),
        (2.59, 3.0),
        (2.61, 0.0),
        (3.5, 0.0),
    ],
)
@pytest.mark.parametrize("angle", [0.0, 0.6, -1.2])
def test_zone_boundaries(distance, zone, angle):
    xy = distance * torch.tensor([[math.cos(angle), math.sin(angle)]], dtype=torch.float64)
    assert float(zone_reward(xy)[0]) == zone


def test_zone_table_is_contiguous():
    assert [z[2] for z in ZONES] == [1.0, 2.0, 3.0]
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ZONES))
    assert float(zone_reward(torch.tensor([[float("nan"), 0.0]]))[0]) == 0.0


def _at_distances(d: torch.Tensor, angle: float = 0.4) -> torch.Tensor:
    return d[:, None] * torch.tensor([[math.cos(angle), math.sin(angle)]], dtype=torch.float64)


def test_smoothed_zone_reward_keeps_the_zones_and_rises_inside_them():
    d = torch.linspace(1.0, 3.0, 401, dtype=torch.float64)
    xy = _at_distances(d)
    torch.testing.assert_close(smoothed_zone_reward(xy, 0.0), zone_reward(xy))
    away = ((d - torch.tensor([z[0] for z in ZONES] + [ZONES[-1][1]])[:, None]).abs() > 0.1).all(0)
    torch.testing.assert_close(smoothed_zone_reward(xy, 0.01)[away], zone_reward(xy)[away])
    blurred = smoothed_zone_reward(xy, 0.1)
    rising = d < 2.35
    assert (blurred[rising].diff() > 0).all()  # further out pays more, inside every zone too
    best = float(d[blurred.argmax()])
    assert 2.3 < best < 2.45  # near the middle of zone 3, a little inside (the drop is to 0)
    edge = smoothed_zone_reward(_at_distances(torch.tensor([1.8, 2.2], dtype=torch.float64)), 0.1)
    # halfway between the two zones' values at an edge (the next edge, 4 σ away, adds < 1e-3)
    torch.testing.assert_close(
        edge, torch.tensor([1.5, 2.5], dtype=torch.float64), atol=1e-3, rtol=0
    )
    assert float(smoothed_zone_reward(torch.tensor([[float("nan"), 0.0]]), 0.1)[0]) == 0.0
    with pytest.raises(ValueError, match="std"):
        smoothed_zone_reward(xy, -0.1)


def test_zone_smoothing_blurs_only_the_final_reward():
    plain = SequentialHockey(shot_duration=0.3)
    blurred = SequentialHockey(shot_duration=0.3, zone_smoothing=0.1)
    start = torch.tensor([[0.9, 0.7], [1.3, 1.0], [1.5, 1.3]], dtype=torch.float64)
    params = plain.initial_params().expand(3, -1)
    for t in (plain, blurred):
        t.reset_to(start)
    (r_plain, s_plain), (r_blur, s_blur) = plain.step(params), blurred.step(params)
    torch.testing.assert_close(r_blur, r_plain)
    torch.testing.assert_close(s_blur, s_plain)
    torch.testing.assert_close(plain.final_reward(), zone_reward(s_plain))
    torch.testing.assert_close(blurred.final_reward(), smoothed_zone_reward(s_plain, 0.1))
    assert not torch.equal(blurred.final_reward(), plain.final_reward())
    with pytest.raises(ValueError, match="zone_smoothing"):
        SequentialHockey(zone_smoothing=-1.0)


def test_protocol_control_puck_returns_and_target_persists(task):
    contexts = task.reset(3, torch.Generator().manual_seed(0))
    assert contexts.shape == (3, 2)
    params = task.initial_params().expand(3, -1)
    previous = contexts
    for _ in range(task.horizon):
        rewards, nxt = task.step(params)
        info = task.last_info
        assert rewards.shape == (3,) and nxt.shape == (3, 2)
        # every shot starts with the control puck at rest at CTRL_START ...
        start = torch.tensor(CTRL_START, dtype=torch.float64).expand(3, 2)
        torch.testing.assert_close(info["ctrl_path"][:, 0], start)
        # ... and the target where the previous shot left it
        torch.testing.assert_close(info["target_start"], previous)
        torch.testing.assert_close(info["target_path"][:, 0], previous)
        torch.testing.assert_close(nxt, info["target_rest"])
        torch.testing.assert_close(rewards, -info["min_distance"])
        assert (rewards < 0).all()
        previous = nxt
    torch.testing.assert_close(task.final_reward(), zone_reward(previous))
    with pytest.raises(RuntimeError, match="reset"):
        task.step(params)


def test_step_rejects_bad_input(task):
    task.reset(2)
    with pytest.raises(ValueError, match="params"):
        task.step(torch.zeros(3, 14, dtype=torch.float64))
    with pytest.raises(ValueError, match="contexts"):
        task.reset_to(torch.zeros(2, 3))


def test_invalid_shot_is_penalised_and_leaves_the_target(task):
    contexts = task.reset_to(torch.tensor([[0.9, 0.7]], dtype=torch.float64))
    params = task.initial_params()[None].clone()
    params[0, 1] = 2.5  # beyond joint 2's range
    rewards, nxt = task.step(params)
    assert not bool(task.last_info["valid"][0])
    assert float(rewards[0]) <= -task.invalid_penalty
    torch.testing.assert_close(nxt, contexts)


def test_shaped_exploration_cov_spreads_the_shot_in_strength_and_heading(task):
    """The shaped covariance moves the mallet's planned state by the requested spreads (stroke
    frame), is symmetric positive definite, and its exploring shots from the start box's centre
    hit the target (≥ 90 %) where the isotropic diag(exploration_std²) misses most of them (a
    centimetre across the stroke turns the control puck by 0.13 rad)."""
    cov = task.shaped_exploration_cov()
    assert cov.shape == (14, 14)
    torch.testing.assert_close(cov, cov.mT, rtol=0, atol=0)
    assert torch.linalg.eigvalsh(cov).min() > 0
    w0 = task.initial_params()
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(4000, 14, generator=g, dtype=torch.float64)
    plan = task.mallet_plan(w0 + noise @ torch.linalg.cholesky(cov).mT)
    along = task.mallet_plan(w0[None])[0, 2:4]
    along = along / along.norm()
    across = torch.stack([-along[1], along[0]])
    pos, vel = plan[:, :2], plan[:, 2:4]
    spread = torch.stack([pos @ along, pos @ across, vel @ along, vel @ across]).std(1)
    requested = torch.tensor([0.005, 0.002, 0.2, 0.05], dtype=torch.float64)
    torch.testing.assert_close(spread, requested, rtol=0.1, atol=0.0)
    n = 200
    centre = torch.tensor([[0.9, 0.7]], dtype=torch.float64).expand(n, 2)
    hit = {}
    for name, c in (("shaped", cov), ("isotropic", torch.diag(task.exploration_std() ** 2))):
        omega = w0 + noise[:n] @ torch.linalg.cholesky(c).mT
        task.reset_to(centre.clone())
        _, nxt = task.step(omega)
        hit[name] = float(((nxt - centre).norm(dim=-1) > 1e-3).double().mean())
    assert hit["shaped"] >= 0.9 and hit["isotropic"] <= 0.5, hit
    with pytest.raises(ValueError, match="shaped_exploration_cov"):
        task.shaped_exploration_cov(velocity_std=(0.2, 0.0))


def _farthest_one_shot(task, start, generations, popsize=16):
    """CMA-ES (the project's CMAES) maximising the target's distance from the robot after one
    shot from ``start``: two runs of ``generations`` × ``popsize`` shots, one started at the
    demonstration, one at a shot aimed at the target with a 2.2 m/s mallet, σ = one exploration
    std, samples kept inside ``param_bounds``; an invalid shot scores 0. Returns the farthest
    distance (m), its ω and the number of shots."""
    lo, hi = task.param_bounds
    s = torch.tensor([start], dtype=torch.float64)
    best, best_params, shots = -1.0, None, 0
    for run, x0 in enumerate((task.initial_params(), task.aimed_params(start, 2.2))):
        es = CMAES(
            task.param_dim,
            init_mean=x0,
            init_std=task.exploration_std(),
            popsize=popsize,
            bounds=(lo, hi),
            seed=run,
        )
        for _ in range(generations):
            params = es.ask(popsize)
            task.reset_to(s.expand(popsize, 2).clone())
            _, nxt = task.step(params)
            dist = torch.where(task.last_info["valid"], nxt.norm(dim=-1), 0.0)
            es.tell(None, params, dist)
            shots += popsize
            i = int(dist.argmax())
            if float(dist[i]) > best:
                best, best_params = float(dist[i]), params[i].clone()
    return best, best_params, shots


#: Margin (m) the farthest one-shot target position must keep below zone 3.
MARGIN = 0.1


def test_cma_es_finds_no_single_shot_into_zone_3(task):
    """From the start box's farthest corner, 640 CMA-ES shots get no closer than MARGIN to zone 3.

    The shots run with a 1 s window: every shot strong enough to matter has hit the target by
    then (a control puck slower than ~1.3 m/s moves it < 6 cm), and the rest of both slides is
    the same closed form as in the default 2.5 s window (checked on the best shot below).
    """
    short = SequentialHockey(shot_duration=1.0, n_threads=2)
    start = task.context_high  # (1.0, 0.8), 1.28 m from the robot
    best, params, shots = _farthest_one_shot(short, start, generations=20)
    assert shots >= 600
    r0 = math.hypot(*start)
    assert best > r0 + 0.5  # the search found strong shots (zone 1 or 2) ...
    assert best < ZONES[2][0] - MARGIN  # ... but none within MARGIN of zone 3
    dist, valid = _one_shot_distances(
        task, torch.tensor([start], dtype=torch.float64), params[None]
    )
    assert bool(valid[0])
    assert float(dist[0]) == pytest.approx(best, abs=2e-3)  # same as with the full window


@pytest.mark.slow
@pytest.mark.parametrize("corner", ["far", "near-x", "near-y", "near", "centre"])
def test_cma_es_finds_no_single_shot_into_zone_3_from_any_start(task, corner):
    """The start box's corners and centre, 1,280 CMA-ES shots each, default 2.5 s window."""
    (x0, y0), (x1, y1) = task.context_low, task.context_high
    start = {
        "far": (x1, y1),
        "near-x": (x0, y1),
        "near-y": (x1, y0),
        "near": (x0, y0),
        "centre": (0.5 * (x0 + x1), 0.5 * (y0 + y1)),
    }[corner]
    best, _, shots = _farthest_one_shot(task, start, generations=40)
    assert shots >= 600
    assert best > math.hypot(*start) + 0.4
    assert best < ZONES[2][0] - MARGIN


def _one_shot_distances(task: SequentialHockey, start: torch.Tensor, params: torch.Tensor):
    task.reset_to(start.expand(params.shape[0], 2).clone())
    _, nxt = task.step(params)
    return nxt.norm(dim=-1), task.last_info["valid"]


def test_cma_es_finds_three_shots_into_zone_3(task):
    """From the start box's nearest corner (1.0 m from the robot), CMA-ES per shot (shot k aims
    at the radius r_0 + k (2.4 − r_0) / 3, the middle of zone 3 after the third; it starts at
    the demonstration, later shots at the shot before) finds a sequence that ends in zone 3."""
    lo, hi = task.param_bounds
    pos = torch.tensor([task.context_low], dtype=torch.float64)
    r0, popsize, shots = float(pos.norm()), 12, []
    for k in range(task.horizon):
        goal = r0 + (k + 1) * (2.4 - r0) / task.horizon
        x0 = shots[-1] if shots else task.initial_params()
        es = CMAES(
            task.param_dim,
            init_mean=x0,
            init_std=task.exploration_std(),
            popsize=popsize,
            bounds=(lo, hi),
            seed=k,
        )
        best = (-math.inf, None, None)
        for _ in range(10):
            params = es.ask(popsize)
            task.reset_to(pos.expand(popsize, 2).clone())
            _, nxt = task.step(params)
            score = torch.where(task.last_info["valid"], -(nxt.norm(dim=-1) - goal).abs(), -5.0)
            es.tell(None, params, score)
            i = int(score.argmax())
            if float(score[i]) > best[0]:
                best = (float(score[i]), params[i].clone(), nxt[i : i + 1].clone())
        shots.append(best[1])
        pos = best[2]
    out = task.run_episodes(
        torch.tensor([task.context_low], dtype=torch.float64), torch.stack(shots)[None]
    )
    assert out["valid"].all()
    assert float(out["final_rewards"][0]) == 3.0
    assert (out["targets"][:, 0].norm(dim=-1).diff() > 0).all()  # every shot moved it out


def test_three_shot_example_reaches_zone_3(task):
    """The shipped sequence of three shots (found by CMA-ES per shot, see THREE_SHOTS)."""
    out = task.run_episodes(
        torch.tensor([START], dtype=torch.float64), torch.tensor([THREE_SHOTS], dtype=torch.float64)
    )
    assert out["valid"].all()
    assert float(out["final_rewards"][0]) == 3.0
    assert float(out["returns"][0]) > 2.5
    # the target moved out with every shot
    dist = out["targets"][:, 0].norm(dim=-1)
    assert (dist.diff() > 0).all()


def test_episodic_view_matches_the_sequential_episode(task):
    """The 42-dimensional episodic task (episodic-REPS baseline) returns Σ r_k + r_F."""
    episodic = OpenLoopTask(task)
    assert episodic.param_dim == 42 and episodic.context_dim == 2
    contexts = torch.tensor([START], dtype=torch.float64)
    flat = torch.tensor([THREE_SHOTS], dtype=torch.float64).reshape(1, 42)
    expected = task.run_episodes(contexts, flat)["returns"]
    torch.testing.assert_close(episodic.evaluate(contexts, flat), expected)
    lo, hi = episodic.param_bounds
    assert lo.shape == hi.shape == episodic.initial_params().shape == (42,)
    with pytest.warns(DeprecationWarning, match="OpenLoopTask"):
        old = EpisodicSequentialHockey(task)
    torch.testing.assert_close(old.evaluate(contexts, flat), expected)


def test_gym_wrapper_pays_the_zone_at_the_last_shot(task):
    from torchreps.envs.wrappers import GymWrapper

    env = GymWrapper(task)
    obs, _ = env.reset(options={"context": START})
    np.testing.assert_allclose(obs, START)
    total, done, k = 0.0, False, 0
    while not done:
        obs, reward, done, _, info = env.step(np.asarray(THREE_SHOTS[k]))
        assert obs.shape == (2,)
        total += reward
        k += 1
    assert k == 3 and info["final_reward"] == 3.0
    expected = task.run_episodes(
        torch.tensor([START], dtype=torch.float64), torch.tensor([THREE_SHOTS], dtype=torch.float64)
    )["returns"]
    assert total == pytest.approx(float(expected[0]))


def test_a_contact_after_the_shot_window_is_simulated_not_passed_through():
    """A slow shot (0.5 m/s demonstration) meets the target at 2.03 s. With a 1 s window the
    closed-form slide after it would pass through the target (reward ≈ 0, target unmoved); the
    episode is simulated again with the resolving window instead, and scores as that window does:
    a contact, the target moved."""
    start = torch.tensor([[0.9, 0.7]], dtype=torch.float64)
    outcomes = []
    for window in (1.0, SequentialHockey().resolving_duration()):
        task = SequentialHockey(shot_duration=window, demo_speed=0.5)
        task.reset_to(start)
        reward, target = task.step(task.initial_params()[None])
        outcomes.append((reward, target, task.last_info))
    (r_short, x_short, short), (r_long, x_long, long) = outcomes
    assert bool(short["resimulated"][0]) and not bool(long["resimulated"][0])
    assert 1.0 < float(short["contact_time"][0]) < long["times"][-1]
    torch.testing.assert_close(r_short, r_long, atol=1e-12, rtol=0)
    torch.testing.assert_close(x_short, x_long, atol=1e-12, rtol=0)
    radii = task.shooter.ctrl_puck.radius + task.shooter.target_puck.radius
    assert float(-r_short[0]) > radii - 0.01  # a touch, not a pass through the target
    assert float((x_short - start).norm()) > 0.005
