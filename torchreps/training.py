"""A resumable training loop: episodes → learner updates, with checkpoints and logging hooks.

The loop owns no logger: scalars go to a ``log(tag, value, step)`` callable (e.g. the
``add_scalar`` of a TensorBoard ``SummaryWriter``), progress to an optional ``progress`` callable.
Checkpoints are written atomically (to a temporary file, then ``os.replace``) with a format tag
and a SHA-256 digest of their payload (:mod:`torchreps.io`), and the one before is kept: a run
killed at any moment resumes from its last complete checkpoint, and a damaged latest checkpoint
falls back to the previous one with a :class:`~torchreps.warnings.CheckpointWarning`.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from . import io as tio
from .learners.base import Learner
from .warnings import CheckpointWarning

__all__ = ["load_checkpoint", "load_policy", "save_checkpoint", "save_policy", "train"]

CHECKPOINT_FORMAT = "torchreps.checkpoint/1"
POLICY_FORMAT = "torchreps.policy/1"

LogFn = Callable[[str, float, int], Any]

# info key of Learner.tell → TensorBoard tag
TAGS = {
    "mean_return": "charts/return",
    "kl": "reps/kl",
    "eta": "reps/eta",
    "entropy": "policy/entropy",
    "policy_kl": "policy/kl_to_previous",
    "converged": "reps/converged",
    "iterations": "reps/newton_iterations",
    "active_options": "options/active",
    "responsibility_entropy": "options/responsibility_entropy",
    "xi": "options/xi",
    "episodes": "charts/episodes",
}


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Save a run's state to ``path`` atomically, with a format tag and a SHA-256 digest; the
    checkpoint it replaces is kept as ``path.prev`` (see :mod:`torchreps.io`)."""
    tio.save(path, state, CHECKPOINT_FORMAT)


def load_checkpoint(path: str | Path, fallback: bool = False) -> dict[str, Any]:
    """The state :func:`save_checkpoint` wrote to ``path``.

    Args:
        path: the checkpoint.
        fallback: if the file is damaged (or missing while ``path.prev`` exists), load the
            previous checkpoint instead, with a :class:`~torchreps.warnings.CheckpointWarning`.

    Raises:
        torchreps.io.FileFormatError: a damaged file (and, with ``fallback``, a damaged or
            missing previous one), naming the file and what is wrong.
    """
    try:
        return tio.load(path, CHECKPOINT_FORMAT)
    except (tio.FileFormatError, FileNotFoundError) as err:
        prev = tio.previous(path)
        if not fallback or not prev.exists():
            raise
        state = tio.load(prev, CHECKPOINT_FORMAT)
        warnings.warn(
            f"{err}; resuming from the previous checkpoint {prev} instead",
            CheckpointWarning,
            stacklevel=2,
        )
        return state


def save_policy(path: str | Path, policy: Any, metadata: dict[str, Any] | None = None) -> None:
    """Save ``policy`` (the object itself) atomically, loadable by :func:`load_policy`."""
    tio.save(path, {"policy": policy, "metadata": dict(metadata or {})}, POLICY_FORMAT)


def load_policy(path: str | Path, device: torch.device | str | None = None) -> Any:
    """The policy saved by a training run (``RUN/policy.pt``), moved to ``device``.

    Returns the policy object (a :class:`~torchreps.policies.LinearGaussianPolicy`, a
    :class:`~torchreps.policies.HierarchicalPolicy`, a CrKR policy, or the per-step sequence of
    time-indexed HiREPS) with ``sample``/``mean`` as in training; no learner is needed. The
    file is a pickle: load only files you trust.
    """
    policy = tio.load(path, POLICY_FORMAT)["policy"]
    if device is not None:
        for part in getattr(policy, "steps", [policy]):
            if isinstance(part, torch.nn.Module):
                part.to(device)
    return policy


def train(
    learner: Learner,
    task: Any,
    iterations: int,
    samples_per_iteration: int,
    seed: int = 0,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 1,
    log: LogFn | None = None,
    progress: Callable[[int, dict[str, float]], Any] | None = None,
    stop: Callable[[], bool] | None = None,
) -> list[dict[str, float]]:
    """Train ``learner`` on a contextual ``task`` for ``iterations`` updates in total.

    If ``checkpoint_path`` exists, the learner, the random generator and the iteration counter are
    restored from it and training continues where it stopped (so the total is ``iterations``).

    Args:
        learner: an ask/tell learner with ``state_dict``/``load_state_dict``.
        task: a :class:`torchreps.envs.ContextualTask`.
        iterations: total number of updates of the run.
        samples_per_iteration: episodes per update.
        seed: seed of the run's generator (contexts and exploration).
        checkpoint_path: where to save/resume (``None``: no checkpoints).
        checkpoint_every: save every this many updates (and after the last).
        log: ``log(tag, value, step)`` for scalars; ``step`` is the number of episodes so far.
        progress: called as ``progress(iteration, info)`` after each update (and its
            checkpoint).
        stop: polled after each update and its checkpoint; ``True`` ends the run there (e.g. a
            Ctrl-C handler's flag), to be resumed later from the checkpoint.

    Returns:
        The info dicts of the updates run in this call; each also holds ``episodes``, the real
        episodes of the run so far.
    """
    if int(iterations) < 0 or int(samples_per_iteration) < 1 or int(checkpoint_every) < 1:
        raise ValueError(
            "iterations must be >= 0, samples_per_iteration >= 1 and checkpoint_every >= 1"
        )
    generator = torch.Generator().manual_seed(int(seed))
    start, episodes = 0, 0
    checkpoint = None if checkpoint_path is None else Path(checkpoint_path)
    if checkpoint is not None and (checkpoint.exists() or tio.previous(checkpoint).exists()):
        state = load_checkpoint(checkpoint, fallback=True)
        learner.load_state_dict(state["learner"])
        generator.set_state(state["generator"])
        start, episodes = int(state["iteration"]), int(state["episodes"])
    history = []
    for it in range(start, int(iterations)):
        n = learner.batch_size(int(samples_per_iteration))
        info = learner.step(task, int(samples_per_iteration), generator)
        episodes += n
        info = info | {"episodes": float(episodes)}
        history.append(info)
        if log is not None:
            for key, value in info.items():
                log(TAGS.get(key, f"info/{key}"), float(value), episodes)
        last = it + 1 == int(iterations)
        stopping = stop is not None and bool(stop())
        due = (it + 1) % int(checkpoint_every) == 0 or last or stopping
        if checkpoint_path is not None and due:
            save_checkpoint(
                checkpoint_path,
                {
                    "learner": learner.state_dict(),
                    "generator": generator.get_state(),
                    "iteration": it + 1,
                    "episodes": episodes,
                },
            )
        if progress is not None:
            progress(it, info)
        if stopping:
            break
    return history
