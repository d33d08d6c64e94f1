"""The forward-model concept: ``fit`` and ``predict``; sampling is composed on top."""

from __future__ import annotations

import abc

import torch
from torch import Tensor, nn


class ForwardModel(nn.Module, abc.ABC):
    """A probabilistic one-step model y ≈ f(x) with a factorised Gaussian predictive.

    Subclasses implement :meth:`fit` and :meth:`predict`; :meth:`sample` draws from the
    predictive distribution N(μ(x), diag σ²(x)) independently per input point and output
    dimension, which is how GPREPS propagates sampled trajectories (SPEC §5).
    """

    @abc.abstractmethod
    def fit(self, X: Tensor, Y: Tensor) -> object:
        """Fits the model to inputs ``X`` (`N x d_in`) and targets ``Y`` (`N x d_out`)."""

    @abc.abstractmethod
    def predict(self, X: Tensor) -> tuple[Tensor, Tensor]:
        """Predictive mean and variance, each `... x d_out`, for ``X`` (`... x d_in`)."""

    def sample(
        self,
        X: Tensor,
        generator: torch.Generator | None = None,
        sample_shape: torch.Size | tuple[int, ...] = (),
    ) -> Tensor:
        """Draws y ~ N(μ(x), diag σ²(x)) independently for every row of ``X``.

        Args:
            X: Inputs, `... x d_in`.
            generator: Optional random generator (on the model's device) for reproducible draws.
            sample_shape: Leading shape of independent draws.

        Returns:
            Samples of shape `sample_shape x ... x d_out`.
        """
        mean, variance = self.predict(X)
        shape = torch.Size(sample_shape) + mean.shape
        eps = torch.randn(shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return mean + variance.clamp_min(0.0).sqrt() * eps
