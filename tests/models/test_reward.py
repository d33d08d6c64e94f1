"""Tests of the GP-direct reward model R(s, ω)."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

from torchreps.models import GPForwardModel, GPRewardModel


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small solves; on shared cores extra intra-op threads only contend."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def reward(s: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """A known task: the best ω tracks the context, R = −‖ω − (s, −s)‖²."""
    target = torch.cat([s, -s], -1)
    return -(w - target).square().sum(-1)


@pytest.fixture(scope="module")
def data():
    g = torch.Generator().manual_seed(0)
    s = torch.rand(80, 1, generator=g, dtype=torch.float64)
    w = torch.rand(80, 2, generator=g, dtype=torch.float64) * 2 - 1
    R = reward(s, w) + 0.01 * torch.randn(80, generator=g, dtype=torch.float64)
    return s, w, R


@pytest.fixture(scope="module")
def fitted(data):
    model = GPRewardModel()
    model.fit(*data)
    return model


def test_reward_model_predicts_held_out_returns(fitted):
    g = torch.Generator().manual_seed(1)
    s = torch.rand(100, 1, generator=g, dtype=torch.float64)
    w = torch.rand(100, 2, generator=g, dtype=torch.float64) * 2 - 1
    mean, var = fitted.predict(s, w)
    truth = reward(s, w)
    assert mean.shape == var.shape == (100,)
    rmse = float((mean - truth).square().mean().sqrt())
    assert rmse < 0.1 * float(truth.std())
    inside = ((mean - truth).abs() <= 2 * var.sqrt() + 0.02).double().mean()
    assert float(inside) >= 0.9


def test_reward_model_equals_gp_on_joined_inputs(fitted, data):
    s, w, _ = data
    gp = GPForwardModel.from_checkpoint(fitted.gp.to_checkpoint())
    joined = torch.cat([s, w], -1)
    assert_close(fitted.predict(s, w), gp.predict(joined), rtol=0, atol=0)
    draws = fitted.sample(s[:3], w[:3], generator=torch.Generator().manual_seed(0))
    assert draws.shape == (3,)


def test_batched_prediction_shapes(fitted):
    mean, var = fitted.predict(torch.zeros(4, 5, 1), torch.zeros(4, 5, 2))
    assert mean.shape == var.shape == (4, 5)
    assert fitted.sample(torch.zeros(6, 1), torch.zeros(6, 2), sample_shape=(3,)).shape == (3, 6)


def test_save_load_round_trip(tmp_path, fitted, data):
    s, w, _ = data
    fitted.save(tmp_path / "reward.pt")
    loaded = GPRewardModel.load(tmp_path / "reward.pt")
    assert loaded.context_dim == 1
    assert_close(loaded.predict(s, w), fitted.predict(s, w), rtol=0, atol=0)


def test_without_contexts():
    g = torch.Generator().manual_seed(2)
    w = torch.rand(30, 2, generator=g, dtype=torch.float64)
    R = -(w - 0.5).square().sum(-1) + 0.005 * torch.randn(30, generator=g, dtype=torch.float64)
    model = GPRewardModel(GPForwardModel(max_iter=100))
    model.fit(None, w, R)
    mean, _ = model.predict(None, torch.full((1, 2), 0.5, dtype=torch.float64))
    assert abs(float(mean)) < 0.02


def test_errors(fitted):
    with pytest.raises(ValueError, match="returns must be 1-D"):
        GPRewardModel().fit(torch.zeros(5, 1), torch.zeros(5, 2), torch.zeros(5, 1))
    with pytest.raises(ValueError, match=r"same rows|leading shape"):
        GPRewardModel().fit(torch.zeros(4, 1), torch.zeros(5, 2), torch.zeros(5))
    with pytest.raises(ValueError, match="returns must have one entry"):
        GPRewardModel().fit(torch.zeros(5, 1), torch.zeros(5, 2), torch.zeros(4))
    with pytest.raises(ValueError, match="contexts must have 1"):
        fitted.predict(torch.zeros(3, 2), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="predict_differences"):
        GPRewardModel(GPForwardModel(predict_differences=True))
    with pytest.raises(TypeError, match="gp must be"):
        GPRewardModel(gp="gp")
    with pytest.raises(RuntimeError, match="not fitted"):
        GPRewardModel().predict(torch.zeros(1, 1), torch.zeros(1, 2))
