"""The batch exact GP behind :class:`GPForwardModel` (private)."""

from __future__ import annotations

import math

import gpytorch
import torch
from linear_operator.utils.cholesky import psd_safe_cholesky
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

    # ------------------------------------------------------------------ exact posterior
    # GPyTorch's eval-mode call forms the full test-test covariance (O(n²) per batch of test
    # points) even when only its diagonal is needed. Sampling M·L trajectories needs the
    # diagonal only, so the posterior is computed here from the same kernel modules, with the
    # factorisation of the training covariance cached until data or hyperparameters change.

    def clear_posterior(self) -> None:
        """Drops the cached factorisation (call after changing θ or data by hand)."""
        self.__dict__["_posterior"] = None

    def set_train_data(self, inputs=None, targets=None, strict=True) -> None:
        self.clear_posterior()
        super().set_train_data(inputs, targets, strict)

    def _apply(self, fn, *args, **kwargs):
        self.clear_posterior()
        return super()._apply(fn, *args, **kwargs)

    def _load_from_state_dict(self, *args, **kwargs):
        self.clear_posterior()
        super()._load_from_state_dict(*args, **kwargs)

    def train(self, mode: bool = True):
        if mode:
            self.clear_posterior()  # training changes θ
        return super().train(mode)

    @torch.no_grad()
    def _posterior_cache(self) -> tuple[Tensor, Tensor | None, Tensor]:
        cache = self.__dict__.get("_posterior")
        if cache is None:
            (x,) = self.train_inputs
            # K + σ²_n I — shape [D, N, N]; L its Cholesky factor (jitter added if needed)
            K = self.covar_module(x).to_dense()
            K = K + torch.diag_embed(self.likelihood.noise.expand(K.shape[:-1]))
            L = psd_safe_cholesky(K)
            # α = (K + σ²_n I)⁻¹ (y − c) — GP weight vectors (R&W Eq. 2.25); shape [D, N, 1]
            residual = (self.train_targets - self.mean_module(x)).unsqueeze(-1)
            alpha = torch.cholesky_solve(residual, L)
            # In float64, L⁻¹ once, so that each prediction's L⁻¹ k(X, x*) is a matrix product
            # (several times faster than a triangular solve per batch of test points on CPU);
            # in lower precision the explicit inverse loses too much, so solve each time.
            L_inv = None
            if L.dtype == torch.float64:
                eye = torch.eye(L.shape[-1], dtype=L.dtype, device=L.device).expand_as(L)
                L_inv = torch.linalg.solve_triangular(L, eye, upper=False)
            cache = (L, L_inv, alpha)
            self.__dict__["_posterior"] = cache
        return cache

    @torch.no_grad()
    def posterior(self, z: Tensor, observation_noise: bool) -> tuple[Tensor, Tensor]:
        """Marginal posterior at standardised inputs ``z`` (`D x n x d`), R&W Eq. 2.25–2.26.

        Returns:
            Mean and variance, each `D x n`; the variance includes σ²_n if asked.
        """
        L, L_inv, alpha = self._posterior_cache()
        (x,) = self.train_inputs
        K_star = self.covar_module(z, x).to_dense()  # k(x*, X); shape [D, n, N]
        mean = self.mean_module(z) + (K_star @ alpha).squeeze(-1)
        if L_inv is None:  # L⁻¹ k(X, x*)
            v = torch.linalg.solve_triangular(L, K_star.mT, upper=False)
        else:
            v = L_inv @ K_star.mT
        variance = self.covar_module(z, diag=True) - v.square().sum(-2)
        if observation_noise:
            variance = variance + self.likelihood.noise
        return mean, variance.clamp_min(0.0)
