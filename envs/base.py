"""Task protocols shared by analytic and MuJoCo tasks.

A *contextual task* is a black-box episodic objective ``R(s, ω)``: contexts ``s`` are drawn by the
task, parameters ``ω`` are chosen by the learner, and one call to :meth:`ContextualTask.evaluate`
runs a whole batch of episodes. A *sequential task* is the multi-step variant used by
time-indexed HiREPS (seed paper, Eq. 12–15): ``K`` decisions per episode, a reward after each
decision and a final reward.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import torch

from torchreps.models import ReturnModel

from .sim.base import MujocoTask

__all__ = ["ContextualTask", "MujocoTask", "SequentialTask", "check_batch"]


def check_batch(task: ContextualTask, contexts: torch.Tensor, params: torch.Tensor) -> None:
    """Raise ``TypeError``/``ValueError`` unless contexts are `n x context_dim` and params
    `n x param_dim` tensors with the same n."""
    if not isinstance(contexts, torch.Tensor) or not isinstance(params, torch.Tensor):
        raise TypeError("contexts and params must be torch.Tensor")
    if contexts.ndim != 2 or contexts.shape[1] != task.context_dim:
        raise ValueError(
            f"contexts must have shape (n, {task.context_dim}), got {tuple(contexts.shape)}"
        )
    if params.ndim != 2 or params.shape[1] != task.param_dim:
        raise ValueError(f"params must have shape (n, {task.param_dim}), got {tuple(params.shape)}")
    if contexts.shape[0] != params.shape[0]:
        raise ValueError(
            "contexts and params must have the same batch size, got "
            f"{contexts.shape[0]} and {params.shape[0]}"
        )


class ContextualTask(ABC):
    """Batched contextual episodic objective ``R(s, ω)``.

    Subclasses set :attr:`context_dim` and :attr:`param_dim` and implement
    :meth:`sample_contexts` and :meth:`evaluate`. ``context_dim = 0`` is the context-free case; its
    contexts are tensors of shape `n x 0`.
    """

    context_dim: int
    param_dim: int

    @abstractmethod
    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Draw ``n`` contexts from the task's context distribution μ(s).

        Returns:
            `n x context_dim` tensor.
        """

    @abstractmethod
    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Run one episode per row and return the returns.

        Args:
            contexts: `n x context_dim`.
            params: `n x param_dim` upper-level parameters ω.

        Returns:
            `n` returns R(s_i, ω_i).
        """

    @property
    def param_bounds(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Lower and upper bounds of ω (each `param_dim`), or ``None`` if unbounded."""
        return None

    def initial_params(self) -> torch.Tensor:
        """A sensible starting mean for ω (`param_dim`); zeros unless a task knows better."""
        return torch.zeros(self.param_dim, dtype=torch.float64)

    def exploration_std(self) -> torch.Tensor:
        """A sensible initial exploration standard deviation of ω (`param_dim`).

        5% of the parameter range where the task has bounds, else ones; tasks may override.
        """
        return _default_exploration_std(self)

    def exploration_cov(self) -> torch.Tensor:
        """A sensible initial exploration covariance of ω, `param_dim x param_dim`.

        ``diag(exploration_std()²)`` unless a task knows which directions of ω matter (the
        learners take it as ``init_cov``).
        """
        return torch.diag(self.exploration_std() ** 2)

    def optimum(self, contexts: torch.Tensor) -> torch.Tensor | None:
        """The best achievable return per context (`n`), where the task knows it."""
        return None

    def metrics(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, float]:
        """Summary figures of the episodes (for evaluation logs): ``return`` (the mean) and
        whatever the task measures besides (hockey: the median miss of the desired travel)."""
        return {"return": float(self.evaluate(contexts, params).mean())}

    def return_model(self, **options: Any) -> ReturnModel | None:
        """The task's learned model for model-based policy search (GPREPS), e.g. GP forward
        models of its dynamics; ``None`` if the task has none (then only a model of the return
        itself, GP direct, applies)."""
        return None


class SequentialTask(ABC):
    """Batched sequential task with ``horizon`` decisions per episode.

    The protocol is stateful over one batch of episodes: :meth:`reset` starts ``n`` episodes and
    returns their first contexts, each :meth:`step` applies one parameter vector per episode and
    returns the step rewards and next contexts, and :meth:`final_reward` pays r_F(s_{K+1}) after
    the last step.
    """

    context_dim: int
    param_dim: int
    horizon: int

    @abstractmethod
    def reset(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Start ``n`` episodes; returns the first contexts, `n x context_dim`."""

    @abstractmethod
    def step(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Apply ``params`` (`n x param_dim`); returns rewards `n` and next contexts."""

    @abstractmethod
    def final_reward(self) -> torch.Tensor:
        """Final reward r_F(s_{K+1}) of the current episodes, `n`."""

    def final_metrics(self, final_rewards: torch.Tensor) -> dict[str, float]:
        """Summary figures of episodes' final rewards (for evaluation logs): their mean
        ``final_reward`` and whatever the task measures besides (sequential hockey: the
        fraction of episodes ending in each zone)."""
        return {"final_reward": float(final_rewards.double().mean())}

    @property
    def param_bounds(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        return None

    def initial_params(self) -> torch.Tensor:
        return torch.zeros(self.param_dim, dtype=torch.float64)

    def exploration_std(self) -> torch.Tensor:
        """Initial exploration standard deviation of one step's ω (see ContextualTask)."""
        return _default_exploration_std(self)

    def exploration_cov(self) -> torch.Tensor:
        """Initial exploration covariance of one step's ω (see ContextualTask)."""
        return torch.diag(self.exploration_std() ** 2)


def _default_exploration_std(task: ContextualTask | SequentialTask) -> torch.Tensor:
    bounds = task.param_bounds
    if bounds is None:
        return torch.ones(task.param_dim, dtype=torch.float64)
    low, high = (torch.as_tensor(b, dtype=torch.float64) for b in bounds)
    return 0.05 * (high - low)
