"""The ask/tell learner contract and the one ``tell`` template every learner shares.

A learner says only what its update is (:meth:`Learner._update`); checking the batch, adding it
to the sample set, counting iterations and merging the common diagnostics happen once, here
(the shape of MushroomRL's ``BlackBoxOptimization.fit`` and pycma's ``OOOptimizer.optimize``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any

import torch

__all__ = ["ContextBlind", "Learner", "SampleBuffer", "check_contexts", "check_episodes"]

#: ``task.rollout``'s per-episode information, passed to learners that learn models from it.
EpisodeInfo = Mapping[str, torch.Tensor]


def _as_batch_tensor(name: str, value: Any) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        return value.detach()
    try:
        return torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor (or a nested list of numbers): {err}") from None


def _all_finite(x: torch.Tensor) -> bool:
    """Every entry finite, in one reduction (a finite sum has finite terms; NaN and ±inf
    propagate); the elementwise test only where the sum is not finite (bad input or overflow)."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


def check_episodes(
    contexts: torch.Tensor,
    params: torch.Tensor,
    returns: torch.Tensor,
    context_dim: int,
    param_dim: int,
    ref: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Checks one ``tell`` batch (`n x d_s`, `n x d_ω`, `n`, all finite, n ≥ 1) and returns it
    detached, on ``ref``'s device: contexts and params in its dtype, returns in float64 (the
    duals solve in float64, and a float32 policy must not round its returns first: 1e8 plus
    O(1) in float32 is quantised in steps of 8). Lists are accepted like tensors."""
    params = _as_batch_tensor("params", params)
    if params.ndim != 2 or params.shape[0] == 0:
        raise ValueError(f"params must have shape (n, {param_dim}) with n >= 1 (an empty batch?)")
    n = params.shape[0]
    if params.shape[1] != param_dim:
        raise ValueError(f"params must have shape ({n}, {param_dim}), got {tuple(params.shape)}")
    contexts = _as_batch_tensor("contexts", contexts)
    if contexts.numel() == 0 and context_dim == 0:
        contexts = contexts.reshape(n, 0)
    if tuple(contexts.shape) != (n, context_dim):
        got = tuple(contexts.shape)
        raise ValueError(f"contexts must have shape ({n}, {context_dim}), got {got}")
    returns = _as_batch_tensor("returns", returns)
    if returns.shape != (n,):
        raise ValueError(f"returns must have shape ({n},), got {tuple(returns.shape)}")
    for name, t in (("params", params), ("contexts", contexts), ("returns", returns)):
        if not _all_finite(t):
            raise ValueError(f"{name} contains NaN/inf; every episode needs finite values")
    return contexts.to(ref), params.to(ref), returns.to(ref.device, torch.float64)


def check_contexts(contexts: Any, context_dim: int, ref: torch.Tensor) -> torch.Tensor:
    """Checks the contexts of an ``ask`` (`n x d_s`, n ≥ 1, finite; lists accepted)."""
    contexts = _as_batch_tensor("contexts", contexts)
    if contexts.ndim != 2 or contexts.shape[0] == 0 or contexts.shape[1] != context_dim:
        raise ValueError(
            f"contexts must have shape (n, {context_dim}) with n >= 1, got {tuple(contexts.shape)}"
        )
    if not _all_finite(contexts):
        raise ValueError("contexts contains NaN/inf values")
    return contexts.to(ref)


def policy_reference(policy: Any) -> torch.Tensor:
    """A floating-point tensor of ``policy`` (its device and dtype are the policy's)."""
    for t in policy.state_dict().values():
        if isinstance(t, torch.Tensor) and t.is_floating_point():
            return t
    raise TypeError(f"{type(policy).__name__} holds no floating-point tensor")


class SampleBuffer:
    """The sample set q(s, ω) of Eq. 3 of the seed paper: the data of the last ``history``
    iterations, reused without importance weights.

    Each :meth:`add` appends one iteration's batch; :meth:`data` returns all kept batches
    concatenated along the first dimension.

    Args:
        history: number of iterations H to keep (≥ 1), or ``None`` to keep every batch (the real
            episodes of a model-based learner).
    """

    def __init__(self, history: int | None = 1) -> None:
        if history is not None and (
            isinstance(history, bool) or int(history) != history or int(history) < 1
        ):
            raise ValueError(f"history must be an int >= 1 (or None for all), got {history!r}")
        self.history = None if history is None else int(history)
        self._batches: list[tuple[torch.Tensor, ...]] = []

    def add(self, *tensors: torch.Tensor) -> None:
        self._batches.append(tuple(t.detach() for t in tensors))
        if self.history is not None:
            del self._batches[: -self.history]

    def snapshot(self) -> list[tuple[torch.Tensor, ...]]:
        """The kept batches as they are now, for :meth:`restore` (the tensors are not copied:
        batches are never modified in place)."""
        return list(self._batches)

    def restore(self, snapshot: list[tuple[torch.Tensor, ...]]) -> None:
        self._batches = list(snapshot)

    def data(self) -> tuple[torch.Tensor, ...]:
        """All kept batches concatenated (the batch itself, uncopied, when only one is kept;
        like the batches, the result is never modified in place)."""
        if len(self._batches) == 1:
            return self._batches[0]
        return tuple(torch.cat(parts) for parts in zip(*self._batches, strict=True))

    def __len__(self) -> int:
        return sum(batch[0].shape[0] for batch in self._batches)

    def state_dict(self) -> dict[str, Any]:
        return {"history": self.history, "batches": [list(b) for b in self._batches]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        history = state["history"]
        self.history = None if history is None else int(history)
        self._batches = [tuple(b) for b in state["batches"]]


class Learner(ABC):
    """A policy-search algorithm in ask/tell form (the interface pycma users know).

    ``ask`` proposes parameters for given contexts from the current search distribution;
    ``tell`` takes the outcome of those episodes and updates the distribution, returning a dict
    of scalar diagnostics. ``tell`` is a template: it checks the batch (:meth:`_check`), adds it
    to :attr:`buffer`, calls the learner's one update method :meth:`_update`, counts the
    iteration and merges the diagnostics every learner reports (``mean_return`` of the batch and
    ``samples``, the size of the sample set the update used). A ``tell`` that raises leaves the
    learner's sample set as it was. Updates report a KL that measures the step: ``kl`` (the
    achieved KL of the REPS sample weights, with ``eta``) or ``policy_kl`` (KL(new ‖ old) of the
    policy).

    Attributes:
        context_dim, param_dim: d_s and d_ω.
        policy: the search distribution π(ω | s) (an ``nn.Module``-like object with
            ``state_dict``/``load_state_dict``).
        buffer: the sample set q of the update, or ``None`` for learners that keep their own
            state (CMA-ES).
        iteration: number of completed updates.
        needs_info: whether ``tell`` wants ``info=task.rollout(...)`` (model-based learners);
            the loops then call ``task.rollout`` instead of ``task.evaluate``.
    """

    context_dim: int
    param_dim: int
    policy: Any
    buffer: SampleBuffer | None
    iteration: int
    needs_info: bool = False

    def batch_size(self, requested: int) -> int:
        """Episodes of the next update given the loop's ``requested`` number (GPREPS starts
        with more)."""
        return int(requested)

    def ask(self, contexts: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Sample ω ~ π(ω | s) for `n x context_dim` contexts; returns `n x param_dim`.

        Raises:
            ValueError: if ``contexts`` does not have shape `n x context_dim` (n ≥ 1) or holds
                NaN/inf (checked here, once for every learner).
        """
        return self._ask(self._check_contexts(contexts), generator)

    def _ask(self, contexts: Any, generator: torch.Generator | None) -> torch.Tensor:
        """ω ~ π(ω | s) for checked contexts; by default the policy's sample (the parameters
        of a mixture's ``(ω, o)``)."""
        out = self.policy.sample(contexts, generator=generator)
        return out[0] if isinstance(out, tuple) else out

    def _check_contexts(self, contexts: Any) -> torch.Tensor:
        """``contexts`` as an `n x context_dim` tensor on the policy's device and dtype."""
        return check_contexts(contexts, self.context_dim, self._reference())

    @abstractmethod
    def _update(
        self, batch: tuple[torch.Tensor, ...], info: EpisodeInfo | None
    ) -> dict[str, float]:
        """Update the policy; :attr:`buffer` already holds ``batch`` (the checked new episodes).
        Returns the update's own diagnostics."""

    def _check(
        self, contexts: Any, params: Any, returns: Any
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The checked ``(contexts, params, returns)`` on the policy's device and dtype."""
        return check_episodes(
            contexts, params, returns, self.context_dim, self.param_dim, self._reference()
        )

    def _reference(self) -> torch.Tensor:
        """A tensor with the policy's device and dtype."""
        return policy_reference(self.policy)

    def tell(
        self,
        contexts: torch.Tensor,
        params: torch.Tensor,
        returns: torch.Tensor,
        info: EpisodeInfo | None = None,
    ) -> dict[str, float]:
        """Update from one batch of episodes.

        Args:
            contexts: s_i, `n x d_s` (context-free learners accept ``None``).
            params: ω_i, `n x d_ω`.
            returns: R_i, `n`, finite.
            info: ``task.rollout``'s per-episode information, for learners with
                :attr:`needs_info`.

        Returns:
            The update's diagnostics plus ``mean_return`` (of this batch) and ``samples``.
        """
        batch = self._check(contexts, params, returns)
        return self._record(batch, batch[2], info)

    def _record(
        self, batch: tuple[torch.Tensor, ...], returns: torch.Tensor, info: EpisodeInfo | None
    ) -> dict[str, float]:
        """The template shared by every ``tell``: buffer, update, count, merge diagnostics."""
        saved = None
        if self.buffer is not None:
            saved = self.buffer.snapshot()
            self.buffer.add(*batch)
        try:
            out = self._update(batch, info)
        except BaseException:
            if saved is not None:
                self.buffer.restore(saved)
            raise
        self.iteration += 1
        samples = len(self.buffer) if self.buffer is not None else returns.shape[0]
        return out | {"mean_return": float(returns.mean()), "samples": float(samples)}

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: the ``policy``, the sample ``buffer`` and the
        ``iteration`` counter (learners with more state extend this)."""
        state = {"policy": self.policy.state_dict(), "iteration": self.iteration}
        if self.buffer is not None:
            state["buffer"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        if self.buffer is not None:
            self.buffer.load_state_dict(state["buffer"])
        self.iteration = int(state["iteration"])

    def step(
        self, task: Any, samples: int, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """One round on a contextual ``task``: sample ``batch_size(samples)`` contexts, ask, run
        the episodes (``task.rollout`` when :attr:`needs_info`, else ``task.evaluate``), tell."""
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
        """Run ``iterations`` rounds of :meth:`step` on ``task``.

        Args:
            task: a :class:`torchreps.envs.ContextualTask` (a
                :class:`~torchreps.envs.SequentialTask` for sequential learners).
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


class ContextBlind:
    """Mixin of the learners that ignore the context (episodic REPS, CMA-ES), listed before
    :class:`Learner` among the bases: ``ask`` takes a batch size or contexts of any width (only
    their number counts) and ``tell`` any contexts, or ``None``."""

    def _check_contexts(self, contexts: torch.Tensor | int) -> int:
        if isinstance(contexts, int) and not isinstance(contexts, bool):
            n = contexts
        else:
            shape = torch.as_tensor(contexts).shape
            n = int(shape[0]) if len(shape) >= 1 else 0
        if n < 1:
            raise ValueError(
                f"contexts must be a batch size >= 1 or a tensor of n >= 1 rows, got {n}"
            )
        return n

    def _check(self, contexts: Any, params: Any, returns: Any):
        n = params.shape[0] if isinstance(params, torch.Tensor) and params.ndim == 2 else 0
        return super()._check(self._reference().new_zeros(n, 0), params, returns)
