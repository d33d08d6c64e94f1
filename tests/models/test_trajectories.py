"""Tests of the batched trajectory sampler against analytic linear-Gaussian propagation."""

from __future__ import annotations

import warnings

import pytest
import torch
from torch.testing import assert_close

from torchreps.models import ForwardModel, GPForwardModel, sample_trajectories
from torchreps.warnings import ConvergenceWarning

A = torch.tensor([[0.9, 0.2], [-0.1, 0.8]], dtype=torch.float64)
B = torch.tensor([[0.5], [1.0]], dtype=torch.float64)
Q_DIAG = torch.tensor([0.02, 0.05], dtype=torch.float64) ** 2


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small solves; on shared cores extra intra-op threads only contend."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class LinearGaussian(ForwardModel):
    """x_{t+1} = A x_t + B u + ε, ε ~ N(0, diag Q): input [x, u] → x_{t+1}. Counts its calls."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[int] = []

    def fit(self, X, Y):  # a known system: nothing to learn
        return None

    def predict(self, X):
        self.calls.append(X.shape[0])
        x, u = X[..., :2], X[..., 2:]
        return x @ A.mT + u @ B.mT, Q_DIAG.expand(*X.shape[:-1], 2)


def analytic_moments(x0: torch.Tensor, u: torch.Tensor, horizon: int):
    """μ_{t+1} = A μ_t + B u and Σ_{t+1} = A Σ_t Aᵀ + Q for a deterministic x_0."""
    mu, sigma = x0.clone(), torch.zeros(*x0.shape[:-1], 2, 2, dtype=torch.float64)
    means, covs = [mu], [sigma]
    for _ in range(horizon):
        mu = mu @ A.mT + u @ B.mT
        sigma = A @ sigma @ A.mT + torch.diag(Q_DIAG)
        means.append(mu)
        covs.append(sigma)
    return torch.stack(means, -2), torch.stack(covs, -3)


def sample_moments(states: torch.Tensor):
    """Mean and covariance over the sample dimension (−3) of `M x L x T x d`."""
    mean = states.mean(-3)
    centred = states - mean.unsqueeze(-3)
    cov = torch.einsum("mltd,mlte->mtde", centred, centred) / (states.shape[-3] - 1)
    return mean, cov


def test_linear_system_matches_analytic_propagation():
    x0 = torch.tensor([[1.0, -0.5], [0.0, 2.0], [-1.0, 0.3]], dtype=torch.float64)
    u = torch.tensor([[0.1], [-0.2], [0.0]], dtype=torch.float64)
    model, horizon, L = LinearGaussian(), 12, 4000
    out = sample_trajectories(
        model, x0, horizon, num_samples=L, inputs=u, generator=torch.Generator().manual_seed(0)
    )
    assert out.states.shape == (3, L, horizon + 1, 2)
    assert model.calls == [3 * L] * horizon  # one batched call per step
    mu, sigma = analytic_moments(x0, u, horizon)
    mean, cov = sample_moments(out.states)
    var = sigma.diagonal(dim1=-2, dim2=-1)
    assert bool(((mean - mu).abs() <= 4.5 * (var / L).sqrt() + 1e-12).all())
    # sampling error of a covariance entry: sqrt((Σ_ii Σ_jj + Σ_ij²) / L)
    se = ((var.unsqueeze(-1) * var.unsqueeze(-2) + sigma.square()) / L).sqrt()
    assert bool(((cov - sigma).abs() <= 4.5 * se + 1e-12).all())
    assert not bool(out.stopped.any()) and bool((out.stop_step == -1).all())


def test_gp_model_of_linear_system_propagates_like_the_system():
    g = torch.Generator().manual_seed(3)
    X = torch.cat(
        [
            torch.randn(200, 2, generator=g, dtype=torch.float64) * 1.5,
            torch.randn(200, 1, generator=g, dtype=torch.float64) * 0.3,
        ],
        -1,
    )
    Y = X[:, :2] @ A.mT + X[:, 2:] @ B.mT
    Y = Y + Q_DIAG.sqrt() * torch.randn(Y.shape, generator=g, dtype=torch.float64)
    gp = GPForwardModel(predict_differences=True)
    gp.fit(X, Y)
    x0 = torch.tensor([[1.0, -0.5], [-0.5, 0.5]], dtype=torch.float64)
    u = torch.tensor([[0.1], [-0.2]], dtype=torch.float64)
    horizon, L = 5, 2000
    out = sample_trajectories(
        gp, x0, horizon, num_samples=L, inputs=u, generator=torch.Generator().manual_seed(1)
    )
    mu, sigma = analytic_moments(x0, u, horizon)
    mean, cov = sample_moments(out.states)
    # the learned model is not the system: allow sampling error plus a small model error
    assert_close(mean, mu, rtol=0, atol=0.05)
    std_ref, std = sigma.diagonal(dim1=-2, dim2=-1).sqrt(), cov.diagonal(dim1=-2, dim2=-1).sqrt()
    assert_close(std[:, 1:], std_ref[:, 1:], rtol=0.2, atol=0)


class Drift(ForwardModel):
    """Deterministic x_{t+1} = x_t + v with v the static input; counts its calls."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[int] = []

    def fit(self, X, Y):
        return None

    def predict(self, X):
        self.calls.append(X.shape[0])
        return X[..., :1] + X[..., 1:], torch.zeros_like(X[..., :1])


def test_stop_condition_freezes_trajectories():
    x0 = torch.tensor([[0.0], [0.0], [5.0], [0.0]], dtype=torch.float64)
    v = torch.tensor([[1.0], [2.0], [1.0], [0.0]], dtype=torch.float64)
    model = Drift()

    def reached(x, u):  # "puck arrived": position ≥ 3
        return x[:, 0] >= 3.0

    out = sample_trajectories(model, x0, 6, inputs=v, stop_condition=reached)
    assert out.states.shape == (4, 7, 1)
    assert out.stop_step.tolist() == [3, 2, 0, -1]
    assert out.stopped.tolist() == [True, True, True, False]
    expected = torch.tensor(
        [[0, 1, 2, 3, 3, 3, 3], [0, 2, 4, 4, 4, 4, 4], [5] * 7, [0] * 7], dtype=torch.float64
    )
    assert_close(out.states[..., 0], expected)
    # only still-active rows are passed to the model, one call per step
    assert model.calls == [3, 3, 2, 1, 1, 1]
    assert out.active[0].tolist() == [True] * 4 + [False] * 3
    assert_close(out.final_states, expected[:, -1:])


def test_all_stopped_ends_early():
    model = Drift()
    out = sample_trajectories(
        model,
        torch.zeros(3, 1, dtype=torch.float64),
        10,
        num_samples=2,
        inputs=torch.ones(3, 1, dtype=torch.float64),
        stop_condition=lambda x, u: x[:, 0] >= 1.0,
    )
    assert model.calls == [6]
    assert out.states.shape == (3, 2, 11, 1)
    assert bool((out.states[..., 1:, 0] == 1.0).all()) and bool((out.stop_step == 1).all())


def test_reproducible_with_generator_and_horizon_zero():
    model = LinearGaussian()
    x0, u = torch.zeros(2, 2, dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64)
    runs = [
        sample_trajectories(
            model, x0, 4, num_samples=3, inputs=u, generator=torch.Generator().manual_seed(9)
        ).states
        for _ in range(2)
    ]
    assert_close(runs[0], runs[1], rtol=0, atol=0)
    out = sample_trajectories(model, x0, 0, inputs=u)
    assert out.states.shape == (2, 1, 2)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"horizon": -1}, ValueError, "horizon"),
        ({"num_samples": 0}, ValueError, "num_samples"),
        ({"inputs": torch.zeros(3, 1)}, ValueError, "inputs"),
        ({"initial_states": torch.full((2, 2), float("nan"))}, ValueError, "initial_states"),
        ({"initial_states": [[0.0, 0.0]]}, TypeError, "initial_states"),
        ({"stop_condition": lambda x, u: torch.zeros(1)}, ValueError, "stop_condition"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    args = {
        "initial_states": torch.zeros(2, 2, dtype=torch.float64),
        "horizon": 3,
        "inputs": torch.zeros(2, 1, dtype=torch.float64),
    }
    args.update(kwargs)
    with pytest.raises(error, match=match):
        sample_trajectories(LinearGaussian(), **args)


def test_model_returning_wrong_width_is_reported():
    class Bad(LinearGaussian):
        def predict(self, X):
            mean, var = super().predict(X)
            return mean[..., :1], var[..., :1]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        with pytest.raises(ValueError, match=r"model\.sample returned"):
            sample_trajectories(
                Bad(),
                torch.zeros(2, 2, dtype=torch.float64),
                2,
                inputs=torch.zeros(2, 1, dtype=torch.float64),
            )
