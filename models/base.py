"""The model interfaces: a one-step :class:`ForwardModel` (``fit``/``predict``, sampling composed
on top) and a :class:`ReturnModel` (what model-based policy search needs: learn from real episodes,
predict expected returns)."""

from __future__ import annotations

import abc
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["ForwardModel", "ReturnModel"]


class ForwardModel(nn.Module, abc.ABC):
    """A probabilistic one-step model y ≈ f(x) with a factorised Gaussian predictive.

    Subclasses implement :meth:`fit` and :meth:`predict`; :meth:`sample` draws from the
    predictive distribution N(μ(x), diag σ²(x)) independently per input point and output
    dimension, which is how GPREPS propagates sampled trajectories (Kupcsik et al., AAAI 2013).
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


class ReturnModel(abc.ABC):
    """What GPREPS needs from a model: learn from real episodes, predict expected returns.

    Implementations: :class:`~torchreps.models.GPDirect` (one GP from (s, ω) to R) and the
    trajectory models of a task (e.g. ``torchreps.envs.hockey_models.HockeyForwardModels``),
    which learn the task's dynamics from the episodes' ``info`` and set :attr:`needs_info`.
    """

    #: Whether :meth:`add` needs the episodes' ``info`` (``task.rollout``'s dict).
    needs_info: bool = False

    @abc.abstractmethod
    def add(
        self,
        contexts: torch.Tensor,
        params: torch.Tensor,
        returns: torch.Tensor,
        info: Mapping[str, torch.Tensor] | None,
    ) -> None:
        """Store a batch of real episodes (`n x d_s`, `n x d_ω`, `n`, per-episode ``info``)."""

    @abc.abstractmethod
    def fit(self) -> None:
        """(Re)fit on everything stored."""

    @abc.abstractmethod
    def expected_returns(
        self, contexts: torch.Tensor, params: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        """R̂(s_j, ω_j) for `M x d_s`, `M x d_ω`; `M`."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]: ...

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...
