"""A resumable training loop: episodes → learner updates, with checkpoints and logging hooks.

The loop owns no logger: scalars go to a ``log(tag, value, step)`` callable (e.g. the
``add_scalar`` of a TensorBoard ``SummaryWriter``), progress to an optional ``progress`` callable.
Checkpoints are written atomically (to a temporary file, then ``os.replace``), so a run killed at
any moment resumes from its last complete checkpoint.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from .learners.base import Learner

__all__ = ["load_checkpoint", "load_policy", "save_checkpoint", "save_policy", "train"]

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
    """``torch.save`` to ``path`` atomically (temporary file in the same folder + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    return torch.load(Path(path), map_location="cpu", weights_only=False)


def save_policy(path: str | Path, policy: Any, metadata: dict[str, Any] | None = None) -> None:
    """Save ``policy`` (the object itself) atomically, loadable by :func:`load_policy`."""
    save_checkpoint(path, {"format": POLICY_FORMAT, "policy": policy,
                           "metadata": dict(metadata or {})})  # fmt: skip


def load_policy(path: str | Path, device: torch.device | str | None = None) -> Any:
    """The policy saved by a training run (``RUN/policy.pt``), moved to ``device``.

    Returns the policy object (a :class:`~torchreps.policies.LinearGaussianPolicy`, a
    :class:`~torchreps.policies.HierarchicalPolicy`, a CrKR policy, or the per-step sequence of
    time-indexed HiREPS) with ``sample``/``mean`` as in training; no learner is needed. The
    file is a pickle: load only files you trust.
    """
    state = load_checkpoint(path)
    if not isinstance(state, dict) or state.get("format") != POLICY_FORMAT:
        raise ValueError(f"path: {path} is not a torchreps policy file")
    policy = state["policy"]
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
    if checkpoint_path is not None and Path(checkpoint_path).exists():
        state = load_checkpoint(checkpoint_path)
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
