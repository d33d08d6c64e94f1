"""The hyperparameter objective against GPyTorch's ExactMarginalLogLikelihood and gradcheck."""

from __future__ import annotations

import gpytorch
import pytest
import torch
from torch.testing import assert_close

from torchreps.models import GPForwardModel
from torchreps.models._mll import _GaussianNLL, _SquaredExponentialNLL, negative_mll


@pytest.mark.parametrize("use_priors", [True, False])
def test_objective_and_gradient_equal_gpytorch_mll(use_priors):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(50, 3, generator=g, dtype=torch.float64)
    Y = torch.sin(3 * X[:, :2]) + 0.05 * torch.randn(50, 2, generator=g, dtype=torch.float64)
    model = GPForwardModel(use_priors=use_priors)
    model.fit(X, Y, optimize=False)
    gp = model.gp
    gp.train()
    gp.covar_module.base_kernel.lengthscale = torch.rand(2, 1, 3, generator=g).double() + 0.3
    gp.covar_module.outputscale = torch.tensor([0.7, 1.9], dtype=torch.float64)
    gp.likelihood.noise = torch.tensor([[0.01], [0.2]], dtype=torch.float64)
    params = [p for p in gp.parameters() if p.requires_grad]
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
    with gpytorch.settings.max_cholesky_size(10_000):
        reference = -mll(gp(*gp.train_inputs), gp.train_targets).sum()
    value = negative_mll(gp)
    assert_close(value, reference, rtol=1e-12, atol=1e-12)
    for ours, theirs in zip(
        torch.autograd.grad(value, params), torch.autograd.grad(reference, params), strict=True
    ):
        assert_close(ours, theirs, rtol=1e-9, atol=1e-12)


def test_gaussian_nll_gradcheck():
    g = torch.Generator().manual_seed(1)
    A = torch.randn(2, 6, 6, generator=g, dtype=torch.float64)
    K = (A @ A.mT + 6 * torch.eye(6, dtype=torch.float64)).requires_grad_()
    r = torch.randn(2, 6, generator=g, dtype=torch.float64, requires_grad=True)

    def symmetric(K, r):  # gradcheck perturbs entries one by one; keep K symmetric
        return _GaussianNLL.apply(0.5 * (K + K.mT), r)

    assert torch.autograd.gradcheck(symmetric, (K, r))
    # value: ½ rᵀK⁻¹r + ½ log|K|
    Ks = K.detach()
    expected = 0.5 * (r.detach() * torch.linalg.solve(Ks, r.detach())).sum(-1)
    expected = expected + 0.5 * torch.logdet(Ks)
    assert_close(_GaussianNLL.apply(Ks, r.detach()), expected)


def test_squared_exponential_nll_gradcheck_and_value():
    """The closed-form gradient in (ℓ, σ²_f, σ²_n, r) against finite differences, and the value
    against ½ rᵀK⁻¹r + ½ log|K| of the kernel written out densely."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(7, 3, generator=g, dtype=torch.float64).expand(2, 7, 3)
    lengthscale = (torch.rand(2, 1, 3, generator=g, dtype=torch.float64) + 0.4).requires_grad_()
    outputscale = torch.tensor([0.8, 2.1], dtype=torch.float64, requires_grad=True)
    noise = torch.tensor([[0.05], [0.3]], dtype=torch.float64, requires_grad=True)
    r = torch.randn(2, 7, generator=g, dtype=torch.float64, requires_grad=True)
    args = (x, lengthscale, outputscale, noise, r)
    assert torch.autograd.gradcheck(_SquaredExponentialNLL.apply, args)
    d2 = ((x[:, :, None, :] - x[:, None, :, :]) / lengthscale[:, :, None, :]).square().sum(-1)
    K = outputscale[:, None, None] * torch.exp(-0.5 * d2) + noise[:, :, None] * torch.eye(7)
    K, rr = K.detach(), r.detach()
    expected = 0.5 * (rr * torch.linalg.solve(K, rr)).sum(-1) + 0.5 * torch.logdet(K)
    assert_close(_SquaredExponentialNLL.apply(*(a.detach() for a in args)), expected)


def test_failed_factorisation_restores_best_hyperparameters(monkeypatch):
    from linear_operator.utils.errors import NotPSDError

    import torchreps.models._mll as mll_module
    from torchreps.warnings import ConvergenceWarning

    g = torch.Generator().manual_seed(2)
    X = torch.rand(30, 2, generator=g, dtype=torch.float64)
    Y = torch.sin(3 * X) + 0.05 * torch.randn(30, 2, generator=g, dtype=torch.float64)
    calls, values = [0], []
    original = mll_module.negative_mll

    def failing(gp):
        calls[0] += 1
        if calls[0] == 4:
            raise NotPSDError("simulated failure")
        value = original(gp)
        values.append(float(value))
        return value

    monkeypatch.setattr(mll_module, "negative_mll", failing)
    model = GPForwardModel()
    with pytest.warns(ConvergenceWarning, match="restored the best"):
        result = model.fit(X, Y)
    assert not result.converged
    assert result.neg_mll == pytest.approx(min(values[:3]), rel=1e-12)  # the restored θ
    mean, var = model.predict(X)
    assert bool(torch.isfinite(mean).all() and (var > 0).all())
