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

__all__ = ["load_checkpoint", "save_checkpoint", "train"]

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
        progress: called as ``progress(iteration, info)`` after each update.

    Returns:
        The info dicts of the updates run in this call.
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
        history.append(info)
        if log is not None:
            for key, value in info.items():
                log(TAGS.get(key, f"info/{key}"), float(value), episodes)
        if progress is not None:
            progress(it, info)
        last = it + 1 == int(iterations)
        if checkpoint_path is not None and ((it + 1) % int(checkpoint_every) == 0 or last):
            save_checkpoint(
                checkpoint_path,
                {
                    "learner": learner.state_dict(),
                    "generator": generator.get_state(),
                    "iteration": it + 1,
                    "episodes": episodes,
                },
            )
    return history
