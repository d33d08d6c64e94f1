"""Sequential hockey: zones, the per-shot protocol and the structure of the task (SPEC §7)."""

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
    zone_reward,
)

# Three shots from the target start (0.9, 0.7) that end in zone 3, found by CMA-ES (popsize 12,
# per shot, starting from SequentialHockey.aimed_params at the target's position with a
# 2.2 m/s mallet; objective: |x − x_k| + |y − 0.7| after shot k, x_k = 1.5, 2.0, 2.4 m);
# rounded to 1e-6. The target ends at (2.19, 0.81), 2.34 m from the robot (zone 3).
START = (0.9, 0.7)
THREE_SHOTS = [
    [
        1.688665, 0.957134, -0.020315, 1.06119, -0.035428,
        1.127523, 0.061139, -1.009177, 0.062839, -1.238617,
        0.168636, -1.323242, 0.555135, 0.032264,
    ],
    [
        1.662071, 0.995497, 0.020858, 1.035725, -0.019413,
        1.131037, 0.135749, -1.234589, -0.128878, -1.579509,
        0.13879, -1.459568, 0.419897, -0.059768,
    ],
    [
        1.704035, 1.007137, -0.060859, 1.111857, -0.058795,
        1.109789, 0.051446, -0.944659, -0.075543, -1.507273,
        0.353601, -1.457238, 0.166845, 0.125443,
    ],
]  # fmt: skip


@pytest.fixture(scope="module")
def task() -> SequentialHockey:
    return SequentialHockey(n_threads=2)


@pytest.mark.parametrize(
    ("distance", "zone"),
    [
        (1.0, 0.0), (1.39, 0.0), (1.41, 1.0), (1.79, 1.0), (1.81, 2.0), (2.19, 2.0),
        (2.21, 3.0), (2.59, 3.0), (2.61, 0.0), (3.5, 0.0),
    ],
)  # fmt: skip
@pytest.mark.parametrize("angle", [0.0, 0.6, -1.2])
def test_zone_boundaries(distance, zone, angle):
    xy = distance * torch.tensor([[math.cos(angle), math.sin(angle)]], dtype=torch.float64)
    assert float(zone_reward(xy)[0]) == zone


def test_zone_table_is_contiguous():
    assert [z[2] for z in ZONES] == [1.0, 2.0, 3.0]
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ZONES))
    assert float(zone_reward(torch.tensor([[float("nan"), 0.0]]))[0]) == 0.0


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


def _one_shot_distances(task: SequentialHockey, start: torch.Tensor, params: torch.Tensor):
    task.reset_to(start.expand(params.shape[0], 2).clone())
    _, nxt = task.step(params)
    return nxt.norm(dim=-1), task.last_info["valid"]


def test_no_single_shot_reaches_zone_3(task):
    """Sweeps of the shot strength and a random search from the farthest start position."""
    start = torch.tensor([task.context_high], dtype=torch.float64)  # 1.28 m from the robot
    lo, hi = task.param_bounds
    g = torch.Generator().manual_seed(0)
    base = task.initial_params()
    candidates = []
    # (a) strength sweep: the demonstration with its contact velocity scaled
    for f in torch.linspace(0.5, 1.6, 12):
        p = base.clone()
        p[7:] = p[7:] * f
        candidates.append(p)
    # (b) shots aimed at the target at mallet speeds up to the arm's limit
    for speed in (1.8, 2.1, 2.4, 2.7):
        for dy in (-0.04, 0.0, 0.04):
            aim = (float(start[0, 0]), float(start[0, 1]) + dy)
            candidates.append(task.aimed_params(aim, speed))
    # (c) random search around strong aimed shots
    strong = task.aimed_params(tuple(start[0].tolist()), 2.2)
    noise = torch.randn(160, 14, generator=g, dtype=torch.float64)
    scale = torch.cat([torch.full((7,), 0.03), torch.full((7,), 0.25)]).to(torch.float64)
    candidates.extend(strong + noise * scale)
    params = torch.maximum(torch.minimum(torch.stack(candidates), hi), lo)
    dist, valid = _one_shot_distances(task, start, params)
    assert valid.sum() >= 30  # the search really explored executable shots
    reached = dist[valid]
    assert reached.max() > ZONES[0][0]  # strong shots do reach zone 1 ...
    assert reached.max() < ZONES[2][0]  # ... but never zone 3


def test_three_shot_example_reaches_zone_3(task):
    """A shipped sequence of three shots (found by CMA-ES per shot, see the example module)."""
    out = task.run_episodes(
        torch.tensor([START], dtype=torch.float64), torch.tensor([THREE_SHOTS], dtype=torch.float64)
    )
    assert out["valid"].all()
    assert float(out["final"][0]) == 3.0
    assert float(out["return"][0]) > 2.5
    # the target moved out with every shot
    dist = out["targets"][0].norm(dim=-1)
    assert (dist.diff() > 0).all()


def test_episodic_view_matches_the_sequential_episode(task):
    """The 42-dimensional episodic task (episodic-REPS baseline) returns Σ r_k + r_F."""
    episodic = EpisodicSequentialHockey(task)
    assert episodic.param_dim == 42 and episodic.context_dim == 2
    contexts = torch.tensor([START], dtype=torch.float64)
    flat = torch.tensor([THREE_SHOTS], dtype=torch.float64).reshape(1, 42)
    expected = task.run_episodes(contexts, flat)["return"]
    torch.testing.assert_close(episodic.evaluate(contexts, flat), expected)
    lo, hi = episodic.param_bounds
    assert lo.shape == hi.shape == episodic.initial_params().shape == (42,)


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
    )["return"]
    assert total == pytest.approx(float(expected[0]))
