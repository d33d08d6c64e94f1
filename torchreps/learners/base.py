"""The ask/tell learner base class and the plain optimisation loop on top of it."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import torch

__all__ = ["Learner", "SampleBuffer", "check_episodes"]


def check_episodes(
    contexts: torch.Tensor,
    params: torch.Tensor,
    returns: torch.Tensor,
    context_dim: int,
    param_dim: int,
    ref: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Checks one ``tell`` batch (`n x d_s`, `n x d_ω`, finite `n`, n ≥ 1); returns it on
    ``ref``'s device and dtype."""
    if not isinstance(params, torch.Tensor) or params.ndim != 2 or params.shape[0] == 0:
        raise ValueError(f"params must have shape (n, {param_dim}) with n >= 1 (an empty batch?)")
    n = params.shape[0]
    if params.shape[1] != param_dim:
        raise ValueError(f"params must have shape ({n}, {param_dim}), got {tuple(params.shape)}")
    if not isinstance(contexts, torch.Tensor) or contexts.shape != (n, context_dim):
        got = tuple(contexts.shape) if isinstance(contexts, torch.Tensor) else contexts
        raise ValueError(f"contexts must have shape ({n}, {context_dim}), got {got}")
    returns = torch.as_tensor(returns)
    if returns.shape != (n,):
        raise ValueError(f"returns must have shape ({n},), got {tuple(returns.shape)}")
    if not torch.isfinite(returns).all():
        raise ValueError("returns contains NaN/inf; every episode needs a finite return")
    return contexts.to(ref), params.to(ref), returns.to(ref)


class SampleBuffer:
    """The sample set q(s, ω) of Eq. 3: the data of the last ``history`` iterations.

    Samples are reused without importance weights (SPEC §3). Each :meth:`add` appends one
    iteration's batch; :meth:`data` returns all kept batches concatenated.

    Args:
        history: number of iterations H to keep (≥ 1).
    """

    def __init__(self, history: int = 1) -> None:
        if int(history) < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        self.history = int(history)
        self._batches: list[tuple[torch.Tensor, ...]] = []

    def add(self, *tensors: torch.Tensor) -> None:
        self._batches.append(tuple(t.detach() for t in tensors))
        del self._batches[: -self.history]

    def data(self) -> tuple[torch.Tensor, ...]:
        return tuple(torch.cat(parts) for parts in zip(*self._batches, strict=True))

    def __len__(self) -> int:
        return sum(batch[0].shape[0] for batch in self._batches)

    def state_dict(self) -> dict[str, Any]:
        return {"history": self.history, "batches": [list(b) for b in self._batches]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.history = int(state["history"])
        self._batches = [tuple(b) for b in state["batches"]]


class Learner(ABC):
    """A policy-search algorithm in ask/tell form (the interface pycma users know).

    ``ask`` proposes parameters for given contexts from the current search distribution; ``tell``
    takes the outcome of those episodes and updates the distribution, returning a dict of scalar
    diagnostics: at least ``mean_return`` and a KL that measures the step, ``kl`` (the achieved
    KL of the REPS sample weights, with ``eta``) or ``policy_kl`` (KL(new ‖ old) of the policy).
    """

    context_dim: int
    param_dim: int
    #: Whether ``tell`` wants ``info=task.rollout(...)`` (model-based learners); the loops
    #: then call ``task.rollout`` instead of ``task.evaluate``.
    needs_info: bool = False

    def batch_size(self, requested: int) -> int:
        """Episodes of the next update given the loop's ``requested`` number (GPREPS starts
        with more)."""
        return int(requested)

    @abstractmethod
    def ask(self, contexts: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Sample ω ~ π(ω | s) for `n x context_dim` contexts; returns `n x param_dim`."""

    @abstractmethod
    def tell(
        self, contexts: torch.Tensor, params: torch.Tensor, returns: torch.Tensor
    ) -> dict[str, float]:
        """Update from one batch of episodes; returns diagnostics."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: the ``policy`` module, the sample ``buffer`` and the
        ``iteration`` counter (learners with more state extend this)."""
        return {
            "policy": self.policy.state_dict(),
            "buffer": self.buffer.state_dict(),
            "iteration": self.iteration,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.buffer.load_state_dict(state["buffer"])
        self.iteration = int(state["iteration"])

    def step(
        self, task: Any, samples: int, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """One round on ``task``: sample ``batch_size(samples)`` contexts, ask, run the
        episodes (``task.rollout`` when :attr:`needs_info`, else ``task.evaluate``), tell."""
        contexts = task.sample_contexts(self.batch_size(samples), generator=generator)
        params = self.ask(contexts, generator=generator)
        if self.needs_info:
            info = task.rollout(contexts, params)
            return self.tell(contexts, params, info["return"], info=info)
        return self.tell(contexts, params, task.evaluate(contexts, params))

    def optimize(
        self,
        task: Any,
        iterations: int,
        samples_per_iteration: int,
        generator: torch.Generator | None = None,
        callback: Callable[[int, dict[str, float]], None] | None = None,
    ) -> list[dict[str, float]]:
        """Run ``iterations`` rounds of sample contexts → ask → evaluate → tell on ``task``.

        Args:
            task: a :class:`torchreps.envs.ContextualTask`.
            iterations: number of policy updates.
            samples_per_iteration: episodes per update.
            generator: random generator for contexts and exploration.
            callback: called as ``callback(iteration, info)`` after each update (logging).

        Returns:
            The list of per-iteration ``info`` dicts.
        """
        if int(iterations) < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}")
        if int(samples_per_iteration) < 1:
            raise ValueError(f"samples_per_iteration must be >= 1, got {samples_per_iteration}")
        history = []
        for it in range(int(iterations)):
            info = self.step(task, int(samples_per_iteration), generator)
            history.append(info)
            if callback is not None:
                callback(it, info)
        return history
