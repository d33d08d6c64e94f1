"""One contract battery run over every forward model (shapes, dtypes, determinism, moments)."""

from __future__ import annotations

import warnings

import pytest
import torch
from torch.testing import assert_close

from torchreps.models import ForwardModel, GPForwardModel
from torchreps.warnings import ConvergenceWarning

D_IN, D_OUT = 3, 2


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small solves; on shared cores extra intra-op threads only contend."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class AffineModel(ForwardModel):
    """Least-squares affine model with a constant residual variance (a non-GP reference)."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("weights", torch.zeros(D_IN + 1, D_OUT, dtype=torch.float64))
        self.register_buffer("noise", torch.ones(D_OUT, dtype=torch.float64))

    def fit(self, X, Y):
        design = torch.cat([X, torch.ones_like(X[:, :1])], -1)
        self.weights = torch.linalg.lstsq(design, Y).solution
        self.noise = (design @ self.weights - Y).var(0)
        return None

    def predict(self, X):
        X = X.to(self.weights)
        mean = X @ self.weights[:-1] + self.weights[-1]
        return mean, self.noise.expand_as(mean)


FACTORIES = {
    "gp": lambda: GPForwardModel(max_iter=60),
    "gp-differences": lambda: GPForwardModel(predict_differences=True, max_iter=60),
    "affine": AffineModel,
}


@pytest.fixture(scope="module", params=sorted(FACTORIES))
def model(request):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(30, D_IN, generator=g, dtype=torch.float64)
    Y = torch.stack([X[:, 0] + X[:, 1] ** 2, torch.sin(3 * X[:, 2])], -1)
    Y = Y + 0.02 * torch.randn(Y.shape, generator=g, dtype=torch.float64)
    instance = FACTORIES[request.param]()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        instance.fit(X, Y)
    return instance


@pytest.mark.parametrize("batch", [(5,), (2, 3), (0,)])
def test_predict_shapes_and_positive_variance(model, batch):
    X = torch.rand(*batch, D_IN, dtype=torch.float64)
    mean, var = model.predict(X)
    assert mean.shape == var.shape == (*batch, D_OUT)
    assert bool((var > 0).all())


def test_sample_shapes_and_reproducibility(model):
    X = torch.rand(4, D_IN, dtype=torch.float64)
    draw = model.sample(X, generator=torch.Generator().manual_seed(1), sample_shape=(3,))
    again = model.sample(X, generator=torch.Generator().manual_seed(1), sample_shape=(3,))
    assert draw.shape == (3, 4, D_OUT)
    assert_close(draw, again, rtol=0, atol=0)


def test_samples_follow_the_predictive(model):
    X = torch.rand(3, D_IN, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    mean, var = model.predict(X)
    draws = model.sample(X, generator=torch.Generator().manual_seed(3), sample_shape=(20000,))
    assert bool(((draws.mean(0) - mean).abs() <= 5 * (var / 20000).sqrt()).all())
    assert_close(draws.var(0), var, rtol=0.06, atol=0)


def test_predictions_deterministic(model):
    X = torch.rand(6, D_IN, dtype=torch.float64)
    assert_close(model.predict(X), model.predict(X), rtol=0, atol=0)
