"""Tetherball: the two winding solutions, the unwrapped-azimuth reward and the shaped penalty."""

from __future__ import annotations

import math

import pytest
import torch

from torchreps.envs.tetherball import POLE_XY, STRING_LENGTH, Tetherball, mirror_params


@pytest.fixture(scope="module")
def task() -> Tetherball:
    return Tetherball(n_threads=2)


@pytest.fixture(scope="module")
def left_right(task):
    """The demonstration (winds one way) and its mirror image (winds the other way)."""
    left = task.initial_params()
    params = torch.stack([left, mirror_params(left)])
    return params, task.rollout(torch.zeros(2, 0), params)


def test_two_solutions_wind_left_and_right_with_high_reward(left_right):
    _, info = left_right
    assert info["valid"].all()
    assert info["passed"].all()
    assert sorted(info["winding"].tolist()) == [-1.0, 1.0]
    # high reward: the ball passes the far side at more than 2 m/s
    assert (info["return"] > 2.0).all()
    torch.testing.assert_close(info["return"], info["pass_speed"])


def test_mirror_symmetry_of_the_task(left_right):
    """The mirrored parameters execute the mirrored movement: same speed, opposite azimuth."""
    _, info = left_right
    torch.testing.assert_close(info["return"][0], info["return"][1], rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(info["azimuth"][0], -info["azimuth"][1], rtol=1e-3, atol=1e-3)
    path = info["ball_path"]
    torch.testing.assert_close(path[0, :, 1], -path[1, :, 1], rtol=0, atol=1e-3)


def test_ball_stays_on_the_string(left_right):
    _, info = left_right
    anchor = torch.tensor([*POLE_XY, 1.6], dtype=torch.float64)
    radius = (info["ball_path"] - anchor).norm(dim=-1)
    torch.testing.assert_close(radius, torch.full_like(radius, STRING_LENGTH), rtol=0, atol=1e-6)


def test_unwrapped_azimuth_counts_turns(left_right):
    """The azimuth is continuous (no 2π jumps) and the ball winds more than one full turn."""
    _, info = left_right
    az = info["azimuth"]
    assert az.diff(dim=1).abs().max() < 0.5
    assert (info["max_azimuth"] > math.pi).all()
    first = (az.abs() >= math.pi).to(torch.int8).argmax(dim=1)
    assert torch.all(first > 0)


def test_weak_hit_gets_the_shaped_penalty(task):
    """No hit (the hitting DMP stops short of the ball) → a penalty in [−1, 0)."""
    params = task.initial_params()[None].clone()
    params[0, 15:22] = params[0, :7]  # the hit goes nowhere: hitting goal = swing-in goal
    params[0, 22:] = 0.0
    info = task.rollout(torch.zeros(1, 0), params)
    assert bool(info["valid"][0]) and not bool(info["passed"][0])
    assert -1.0 <= float(info["return"][0]) < 0.0
    assert float(info["return"][0]) == pytest.approx(-(1 - float(info["max_azimuth"][0]) / math.pi))


def test_joint_limit_violation_gets_a_penalty(task):
    params = task.initial_params()[None].clone()
    params[0, 22] = 4.0  # beyond joint 1's velocity limit
    info = task.rollout(torch.zeros(1, 0), params)
    assert not bool(info["valid"][0])
    assert float(info["return"][0]) <= -task.invalid_penalty


def test_rejects_bad_input(task):
    with pytest.raises(ValueError, match="params"):
        task.evaluate(torch.zeros(2, 0), torch.zeros(2, 28))
    with pytest.raises(ValueError, match="contexts"):
        task.evaluate(torch.zeros(3, 0), torch.zeros(2, 29))


def test_waiting_time_outside_its_bounds_is_invalid(task):
    params = task.initial_params().expand(3, -1).clone()
    params[0, 14] = -0.1
    params[1, 14] = task.max_wait + 0.1
    params[2, 14] = task.max_wait  # the longest allowed wait still winds the ball around
    info = task.rollout(torch.zeros(3, 0), params)
    assert info["valid"].tolist() == [False, False, True]
    assert (info["return"][:2] <= -task.invalid_penalty).all()
    assert bool(info["passed"][2])


def test_winding_direction_splits_the_two_solutions(task):
    neutral, direction = task.neutral_params(), task.winding_direction()
    torch.testing.assert_close(mirror_params(neutral), neutral)
    torch.testing.assert_close(mirror_params(direction), -direction)
    torch.testing.assert_close(neutral + direction, task.initial_params())
    z = torch.tensor([[-1.0], [-0.75], [0.75], [1.0]], dtype=torch.float64)
    info = task.rollout(torch.zeros(4, 0), neutral + z * direction)
    assert info["valid"].all() and info["passed"].all()
    assert info["winding"].tolist() == [1.0, 1.0, -1.0, -1.0]
