"""The batch exact GP behind :class:`GPForwardModel` (private)."""

from __future__ import annotations

import math

import gpytorch
import torch
from torch import Tensor


def _log_positive() -> gpytorch.constraints.Positive:
    return gpytorch.constraints.Positive(transform=torch.exp, inv_transform=torch.log)


class BatchExactGP(gpytorch.models.ExactGP):
    """Exact GP with ``batch_shape = [D]``: D independent outputs sharing one Cholesky call.

    Prior per output a: f_a ~ GP(c_a, σ²_f,a exp(−½ Σ_j (x_j − x'_j)² / ℓ²_a,j)) (ARD SE), and
    y_a = f_a(x) + ε_a with ε_a ~ N(0, σ²_n,a), all in standardised units.
    """

    def __init__(
        self,
        train_x: Tensor,
        train_y: Tensor,
        *,
        noise_lower_bound: float,
        use_priors: bool,
    ) -> None:
        num_outputs, _, num_inputs = train_x.shape
        batch = torch.Size([num_outputs])
        # Log-parametrised positive hyperparameters: long lengthscales (irrelevant inputs) stay
        # well scaled for L-BFGS, unlike softplus, whose gradient flattens out as ℓ grows.
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=batch,
            noise_constraint=gpytorch.constraints.GreaterThan(
                noise_lower_bound, transform=torch.exp, inv_transform=torch.log
            ),
        )
        super().__init__(train_x, train_y, likelihood)
        # Median lengthscale √d·e^½ with a broad log-normal prior (log-sd √3) keeps ℓ away from
        # 0 and ∞ in standardised units while barely constraining well-identified data.
        lengthscale_prior = (
            gpytorch.priors.LogNormalPrior(0.5 * math.log(num_inputs) + 0.5, math.sqrt(3.0))
            if use_priors
            else None
        )
        outputscale_prior = gpytorch.priors.LogNormalPrior(0.0, 1.5) if use_priors else None
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(
                ard_num_dims=num_inputs,
                batch_shape=batch,
                lengthscale_prior=lengthscale_prior,
                lengthscale_constraint=_log_positive(),
            ),
            batch_shape=batch,
            outputscale_prior=outputscale_prior,
            outputscale_constraint=_log_positive(),
        )
        self.covar_module.base_kernel.lengthscale = math.sqrt(num_inputs) * math.exp(0.5)
        self.covar_module.outputscale = 1.0
        self.likelihood.noise = max(1e-2, 10.0 * noise_lower_bound)

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))
