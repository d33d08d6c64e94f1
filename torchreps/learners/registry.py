"""Name → learner factory registry behind :func:`torchreps.learners.make`.

Every factory builds a learner *for a task*: dimensions, the demonstration (``initial_params``),
the exploration (``exploration_std``) and bounds come from the task, and keyword ``config``
overrides any constructor argument of the learner. Register more with :func:`register`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .. import models
from .base import Learner
from .cmaes import CMAES
from .crkr import CrKR
from .gpreps import GPREPS
from .hireps import HiREPS
from .reps import REPS, ContextualREPS
from .sequential import SequentialHiREPS

__all__ = ["make", "register", "registered"]

Factory = Callable[..., Learner]
_REGISTRY: dict[str, tuple[Factory, str]] = {}


def register(name: str, factory: Factory, summary: str = "") -> None:
    """Register ``factory(task, **config) -> Learner`` under ``name`` (with a one-line
    ``summary`` for command-line help)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and _REGISTRY[name][0] is not factory:
        raise ValueError(f"learner name {name!r} is already registered")
    _REGISTRY[name] = (factory, summary)


def registered() -> dict[str, str]:
    """The registered names (sorted) with their summaries."""
    return {name: _REGISTRY[name][1] for name in sorted(_REGISTRY)}


def make(name: str, task: Any, **config: Any) -> Learner:
    """Build the learner registered as ``name`` for ``task``.

    Args:
        name: one of :func:`registered`.
        task: a :class:`~torchreps.envs.ContextualTask` (a
            :class:`~torchreps.envs.SequentialTask` for ``sequential-hireps``).
        config: constructor arguments of the learner, overriding the task-derived defaults.

    Raises:
        ValueError: for an unknown ``name`` (the message lists the valid ones), or a learner
            that does not apply to ``task``.
    """
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown learner name {name!r}; valid names: {', '.join(registered())}")
    return _REGISTRY[name][0](task, **config)


def _is_sequential(task: Any) -> bool:
    return hasattr(task, "horizon") and hasattr(task, "reset")


def _contextual(name: str, task: Any) -> None:
    if _is_sequential(task):
        raise ValueError(
            f"learner {name!r} needs a contextual task; for a sequential task use "
            "'sequential-hireps', or wrap it with torchreps.envs.wrappers.OpenLoopTask"
        )


def _start(task: Any) -> dict[str, Any]:
    """The demonstration and the task's initial exploration covariance (``exploration_cov``,
    shaped in the directions that decide the outcome where the task knows them)."""
    return {"init_mean": task.initial_params(), "init_cov": task.exploration_cov()}


def _creps(task: Any, **config: Any) -> Learner:
    _contextual("creps", task)
    return ContextualREPS(task.context_dim, task.param_dim, **(_start(task) | config))


def _reps(task: Any, **config: Any) -> Learner:
    _contextual("reps", task)
    return REPS(task.param_dim, **(_start(task) | config))


def _hireps(task: Any, **config: Any) -> Learner:
    _contextual("hireps", task)
    start = {"init_mean": task.initial_params()}
    return HiREPS(task.context_dim, task.param_dim, **(start | config))


def _sequential_hireps(task: Any, **config: Any) -> Learner:
    if not _is_sequential(task):
        raise ValueError("learner 'sequential-hireps' needs a sequential task (reset/step)")
    start = {"init_mean": task.initial_params()}
    return SequentialHiREPS(task.context_dim, task.param_dim, task.horizon, **(start | config))


def _crkr(task: Any, **config: Any) -> Learner:
    _contextual("crkr", task)
    return CrKR(task.context_dim, task.param_dim, **(_start(task) | config))


def _cmaes(task: Any, **config: Any) -> Learner:
    _contextual("cmaes", task)
    start = {  # pycma scales its coordinates by a standard deviation: the covariance's diagonal
        "init_mean": task.initial_params(),
        "init_std": task.exploration_cov().diagonal().sqrt(),
        "bounds": task.param_bounds,
    }
    return CMAES(task.param_dim, **(start | config))


def _gpreps(task: Any, **config: Any) -> Learner:
    _contextual("gpreps", task)
    model = config.pop("model", None)
    if model is None:
        model = task.return_model()
    if model is None:
        raise ValueError(
            f"learner 'gpreps' needs a learned model of the task; {type(task).__name__} has "
            "none (pass model=..., or use 'gpdirect')"
        )
    return GPREPS(task.context_dim, task.param_dim, model, **(_start(task) | config))


def _gpdirect(task: Any, **config: Any) -> Learner:
    _contextual("gpdirect", task)
    model = models.GPDirect(config.pop("gp_options", None))  # first access loads gpytorch
    return GPREPS(task.context_dim, task.param_dim, model, **(_start(task) | config))


register("creps", _creps, "contextual REPS, linear-Gaussian policy (Eq. 2-6)")
register("reps", _reps, "episodic REPS, one Gaussian blind to the context")
register("hireps", _hireps, "HiREPS, gated mixture of options (Eq. 7-11)")
register("sequential-hireps", _sequential_hireps, "time-indexed HiREPS (Eq. 12-15)")
register("gpreps", _gpreps, "GPREPS on the task's learned forward models")
register("gpdirect", _gpdirect, "contextual REPS on a GP of the return (GP direct)")
register("crkr", _crkr, "cost-regularised kernel regression")
register("cmaes", _cmaes, "CMA-ES (pycma), blind to the context")
