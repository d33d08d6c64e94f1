"""Wrappers that give a task another interface.

* :class:`OpenLoopTask` — a sequential task as one contextual episode (all K steps' parameters
  chosen at the first context): the episodic baseline of the sequential experiments;
* :class:`GymWrapper` — a Gymnasium-style ``reset``/``step`` view of any task.

GymWrapper needs no gymnasium dependency. One ``step`` is one episode of a contextual task
(observation = context, action = ω) or one shot of a sequential task (observation = the
current context s_k, action = ω_k; the final reward r_F is added to the reward of the last
step). Observations and actions are float64
NumPy arrays, as Gymnasium's ``Box`` spaces would hand them out::

    env = GymWrapper(make("hockey"), seed=0)
    obs, info = env.reset()
    obs, reward, terminated, truncated, info = env.step(env.initial_action())
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .base import ContextualTask, SequentialTask, check_batch

__all__ = ["Box", "GymWrapper", "OpenLoopTask"]


class OpenLoopTask(ContextualTask):
    """A :class:`SequentialTask` as one contextual episode: ω = [ω_1, …, ω_K] chosen at s_1.

    The episodic baseline of the sequential experiments (the seed paper's episodic
    REPS with one parameter vector for all steps). :meth:`sample_contexts` starts a batch of
    episodes; :meth:`evaluate` runs all K steps and returns the total reward Σ_k r_k + r_F. It
    must be called with the contexts of the last :meth:`sample_contexts`, unless the task can
    start episodes at given contexts (``reset_to``), in which case any contexts are accepted.

    Args:
        task: the sequential task.
    """

    def __init__(self, task: SequentialTask) -> None:
        self.task = task
        self.context_dim = task.context_dim
        self.param_dim = task.horizon * task.param_dim
        self._contexts: torch.Tensor | None = None

    @property
    def param_bounds(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        bounds = self.task.param_bounds
        if bounds is None:
            return None
        return tuple(torch.as_tensor(b).repeat(self.task.horizon) for b in bounds)

    def initial_params(self) -> torch.Tensor:
        return self.task.initial_params().repeat(self.task.horizon)

    def exploration_std(self) -> torch.Tensor:
        return self.task.exploration_std().repeat(self.task.horizon)

    def exploration_cov(self) -> torch.Tensor:
        """The steps' exploration covariances, independent of each other (block diagonal)."""
        return torch.block_diag(*[self.task.exploration_cov()] * self.task.horizon)

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        self._contexts = self.task.reset(n, generator)
        return self._contexts.clone()

    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        total, final = self._episodes(contexts, params)
        return total + final

    def metrics(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, float]:
        """Mean ``return`` and the wrapped task's :meth:`~SequentialTask.final_metrics` (e.g.
        the zones reached)."""
        total, final = self._episodes(contexts, params)
        return {"return": float((total + final).mean())} | self.task.final_metrics(final)

    def _episodes(
        self, contexts: torch.Tensor, params: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The sum of the step rewards and the final reward of each episode."""
        check_batch(self, contexts, params)
        same = (
            self._contexts is not None
            and contexts.shape == self._contexts.shape
            and bool(torch.equal(contexts.to(self._contexts), self._contexts))
        )
        if not same:
            if not hasattr(self.task, "reset_to"):
                raise ValueError(
                    "contexts must be the ones returned by the last sample_contexts() (the task "
                    "cannot start episodes at given contexts)"
                )
            self.task.reset_to(contexts)
        n = contexts.shape[0]
        total = torch.zeros(n, dtype=torch.float64)
        per_step = params.reshape(n, self.task.horizon, self.task.param_dim)
        for k in range(self.task.horizon):
            rewards, _ = self.task.step(per_step[:, k])
            total = total + rewards
        self._contexts = None
        return total, self.task.final_reward()


@dataclass(frozen=True)
class Box:
    """A box space like ``gymnasium.spaces.Box``: ``low`` and ``high`` of ``shape`` (float64)."""

    low: np.ndarray
    high: np.ndarray

    @property
    def shape(self) -> tuple[int, ...]:
        return self.low.shape

    def contains(self, x: np.ndarray) -> bool:
        x = np.asarray(x, dtype=np.float64)
        return x.shape == self.shape and bool(np.all(x >= self.low) and np.all(x <= self.high))


class GymWrapper:
    """``reset``/``step`` over one episode at a time of a :class:`ContextualTask` or
    :class:`SequentialTask`.

    Args:
        task: the task.
        seed: seed of the context sampler (re-seeded by ``reset(seed=...)``).
    """

    def __init__(self, task: ContextualTask | SequentialTask, seed: int | None = None) -> None:
        if not isinstance(task, (ContextualTask, SequentialTask)):
            raise TypeError(f"task must be a ContextualTask or SequentialTask, got {type(task)}")
        self.task = task
        self._generator = torch.Generator()
        if seed is not None:
            self._generator.manual_seed(seed)
        bounds = task.param_bounds
        inf = np.full(task.param_dim, np.inf)
        self.action_space = (
            Box(-inf, inf)
            if bounds is None
            else Box(bounds[0].double().numpy().copy(), bounds[1].double().numpy().copy())
        )
        low = np.array(getattr(task, "context_low", np.full(task.context_dim, -np.inf)), float)
        high = np.array(getattr(task, "context_high", np.full(task.context_dim, np.inf)), float)
        self.observation_space = Box(low, high)
        self._obs: np.ndarray | None = None
        self._k = 0

    @property
    def sequential(self) -> bool:
        return isinstance(self.task, SequentialTask)

    def initial_action(self) -> np.ndarray:
        """The task's initial (demonstration) parameters as an action."""
        return self.task.initial_params().double().numpy().copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(observation, info)``.

        ``options={"context": array}`` fixes the context (start position for sequential hockey).
        """
        if seed is not None:
            self._generator.manual_seed(seed)
        context = None if options is None else options.get("context")
        if self.sequential:
            if context is not None:
                obs = self.task.reset_to(torch.as_tensor(context, dtype=torch.float64)[None])
            else:
                obs = self.task.reset(1, self._generator)
        elif context is not None:
            obs = torch.as_tensor(context, dtype=torch.float64)[None]
            if obs.shape != (1, self.task.context_dim):
                raise ValueError(f"context must have shape ({self.task.context_dim},)")
        else:
            obs = self.task.sample_contexts(1, self._generator)
        self._obs = obs[0].numpy().copy()
        self._k = 0
        return self._obs.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ω; returns ``(observation, reward, terminated, truncated, info)``."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        params = torch.as_tensor(np.asarray(action, dtype=np.float64))
        if params.shape != (self.task.param_dim,):
            raise ValueError(f"action must have shape ({self.task.param_dim},), got {params.shape}")
        params = params[None]
        if self.sequential:
            rewards, nxt = self.task.step(params)
            self._k += 1
            terminated = self._k >= self.task.horizon
            reward = float(rewards[0])
            info: dict[str, Any] = {"shot": self._k}
            if terminated:
                final = float(self.task.final_reward()[0])
                reward += final
                info["final_reward"] = final
            self._obs = nxt[0].numpy().copy()
            obs = self._obs.copy()
            if terminated:
                self._obs = None
            return obs, reward, terminated, False, info
        ret = self.task.evaluate(torch.as_tensor(self._obs)[None], params)
        obs, self._obs = self._obs.copy(), None
        return obs, float(ret[0]), True, False, {}
