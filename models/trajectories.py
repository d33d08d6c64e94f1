"""Batched sampling of trajectories through a one-step probabilistic model (as in GPREPS)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from ._checks import check_finite

__all__ = ["OneStepModel", "StopCondition", "TrajectoryBatch", "sample_trajectories"]

#: ``stop(x, u) -> done``: states `n x d_x`, static inputs `n x d_u` (or ``None``) → `n` bools.
StopCondition = Callable[[Tensor, Tensor | None], Tensor]


class OneStepModel(Protocol):
    """Anything that draws x_{t+1} ~ p(x_{t+1} | x_t, u) for a batch of rows."""

    def sample(self, X: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Draws one successor per row of ``X`` (`n x (d_x + d_u)`) → `n x d_x`."""
        ...


@dataclass
class TrajectoryBatch:
    """Sampled trajectories.

    Attributes:
        states: x_0 … x_T, `... x (T + 1) x d_x`; a stopped trajectory repeats its stopping state.
        stopped: Whether the stop condition fired, `...`.
        stop_step: First t with stop(x_t) true, or −1 if it never fired, `...` (int64).
    """

    states: Tensor
    stopped: Tensor
    stop_step: Tensor

    @property
    def final_states(self) -> Tensor:
        """x_T (the frozen state for stopped trajectories), `... x d_x`."""
        return self.states[..., -1, :]

    @property
    def active(self) -> Tensor:
        """Mask of time steps at which each trajectory was still moving, `... x (T + 1)`.

        Entry t is true for t ≤ stop_step (the stopping state itself counts), all true otherwise.
        """
        steps = torch.arange(self.states.shape[-2], device=self.states.device)
        limit = torch.where(self.stopped, self.stop_step, self.states.shape[-2] - 1)
        return steps <= limit.unsqueeze(-1)


@torch.no_grad()
def sample_trajectories(
    model: OneStepModel,
    initial_states: Tensor,
    horizon: int,
    *,
    num_samples: int | None = None,
    inputs: Tensor | None = None,
    stop_condition: StopCondition | None = None,
    generator: torch.Generator | None = None,
) -> TrajectoryBatch:
    """Propagates sampled trajectories x_{t+1} ~ p(· | x_t, u) for ``horizon`` steps.

    GPREPS (Kupcsik et al., AAAI 2013, Sec. 3) estimates the return of an artificial
    pair (s_j, ω_j) by sampling L trajectories from the learned model, drawing from the
    predictive distribution at every prediction step. Here all M·L trajectories advance together:
    each step is ONE ``model.sample`` call on the rows that are still active; a trajectory whose
    ``stop_condition`` fires (checked on x_0 and after every step) is frozen at that state.

    Args:
        model: One-step model: ``model.sample(X, generator=...)``, `n x (d_x + d_u)` → `n x d_x`.
        initial_states: x_0, `... x d_x` (e.g. `M x d_x`).
        horizon: Number of steps T ≥ 0.
        num_samples: L trajectories per initial state (adds a dimension before time); ``None``
            treats every row of ``initial_states`` as one trajectory.
        inputs: Static inputs u appended to the state at every step, `... x d_u` (same leading
            shape as ``initial_states``; shared by its L samples).
        stop_condition: ``stop(x, u) -> done`` (`n x d_x`, `n x d_u` or ``None`` → `n` bool),
            e.g. "pucks in contact" or "puck stopped".
        generator: Random generator passed to ``model.sample``.

    Returns:
        A :class:`TrajectoryBatch` with states `... [x L] x (T + 1) x d_x`.

    Raises:
        ValueError: On bad shapes, non-finite initial states or a negative horizon.
    """
    if not isinstance(initial_states, Tensor):
        raise TypeError(f"initial_states must be a tensor, got {type(initial_states)!r}")
    if initial_states.dim() < 1:
        raise ValueError("initial_states must have shape (..., d_x)")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
        raise ValueError(f"horizon must be a non-negative int, got {horizon!r}")
    if num_samples is not None and (not isinstance(num_samples, int) or num_samples < 1):
        raise ValueError(f"num_samples must be a positive int or None, got {num_samples!r}")
    check_finite(initial_states, "initial_states")
    x0, u = initial_states, inputs
    if u is not None:
        if not isinstance(u, Tensor) or u.dim() < 1 or u.shape[:-1] != x0.shape[:-1]:
            raise ValueError(
                f"inputs must have shape {(*x0.shape[:-1], 'd_u')}, got "
                f"{tuple(u.shape) if isinstance(u, Tensor) else type(u)!r}"
            )
        check_finite(u, "inputs")
        u = u.to(x0)
    if num_samples is not None:
        x0 = x0.unsqueeze(-2).expand(*x0.shape[:-1], num_samples, x0.shape[-1])
        if u is not None:
            u = u.unsqueeze(-2).expand(*u.shape[:-1], num_samples, u.shape[-1])
    batch_shape, state_dim = x0.shape[:-1], x0.shape[-1]
    x = x0.reshape(-1, state_dim).clone()  # x_t of every trajectory; shape [n, d_x]
    u_flat = None if u is None else u.reshape(-1, u.shape[-1])
    n = x.shape[0]
    states = x.new_empty(n, horizon + 1, state_dim)
    states[:, 0] = x
    active = torch.ones(n, dtype=torch.bool, device=x.device)
    stop_step = torch.full((n,), -1, dtype=torch.long, device=x.device)

    def check_stop(idx: Tensor, t: int) -> None:
        done = stop_condition(x[idx], None if u_flat is None else u_flat[idx])
        done = torch.as_tensor(done, device=x.device)
        if done.shape != idx.shape or done.dtype != torch.bool:
            raise ValueError(
                f"stop_condition must return {idx.numel()} bools, got {done.dtype} "
                f"of shape {tuple(done.shape)}"
            )
        finished = idx[done]
        active[finished] = False
        stop_step[finished] = t

    if stop_condition is not None:
        check_stop(torch.arange(n, device=x.device), 0)
    for t in range(1, horizon + 1):
        idx = active.nonzero().squeeze(-1)
        if idx.numel() == 0:
            states[:, t:] = x.unsqueeze(1)
            break
        model_in = x[idx] if u_flat is None else torch.cat([x[idx], u_flat[idx]], dim=-1)
        x_next = model.sample(model_in, generator=generator)
        if x_next.numel() != idx.numel() * state_dim:
            raise ValueError(
                f"model.sample returned shape {tuple(x_next.shape)} for {idx.numel()} rows; "
                f"expected ({idx.numel()}, {state_dim}) next states"
            )
        x[idx] = x_next.reshape(idx.numel(), state_dim).to(x)
        if stop_condition is not None:
            check_stop(idx, t)
        states[:, t] = x
    return TrajectoryBatch(
        states=states.reshape(*batch_shape, horizon + 1, state_dim),
        stopped=(stop_step >= 0).reshape(batch_shape),
        stop_step=stop_step.reshape(batch_shape),
    )
