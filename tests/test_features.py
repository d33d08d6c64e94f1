"""Context feature maps."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

from torchreps.features import RBFFeatures, make_features


def test_linear_and_quadratic_shapes_and_terms():
    s = torch.tensor([[2.0, 3.0]])
    assert_close(make_features("linear")(s), torch.tensor([[1.0, 2.0, 3.0]]))
    # constant, linear, then s1², s1 s2, s2²
    assert_close(make_features("quadratic")(s), torch.tensor([[1.0, 2.0, 3.0, 4.0, 6.0, 9.0]]))
    assert make_features("constant")(torch.zeros(4, 0)).shape == (4, 1)


def test_rbf_centres_and_median_bandwidth():
    g = torch.Generator().manual_seed(0)
    s = torch.rand(30, 2, generator=g, dtype=torch.float64)
    rbf = RBFFeatures().fit(s)
    d = torch.cdist(s, s)
    assert rbf.bandwidth == pytest.approx(float(d[~torch.eye(30, dtype=torch.bool)].median()))
    phi = rbf(s)
    assert phi.shape == (30, 31)
    assert_close(phi[:, 1:].diagonal(), torch.ones(30, dtype=torch.float64))  # at its centre
    sub = RBFFeatures(n_centers=5, bandwidth=0.3).fit(s)
    assert sub(s).shape == (30, 6) and sub.bandwidth == 0.3


def test_callable_and_errors():
    f = make_features(lambda s: s**2)
    assert_close(f(torch.tensor([[2.0]])), torch.tensor([[4.0]]))
    with pytest.raises(ValueError, match="valid names"):
        make_features("cubic")
    with pytest.raises(ValueError, match="shape"):
        make_features(lambda s: s.sum())(torch.ones(3, 2))
    with pytest.raises(RuntimeError, match="fitted"):
        RBFFeatures()(torch.ones(3, 2))
    with pytest.raises(ValueError, match="contexts"):
        make_features("linear")(torch.ones(3))
