"""Name → task factory registry behind :func:`torchreps.envs.make`."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

__all__ = ["make", "register", "registered"]

_REGISTRY: dict[str, Callable[..., Any]] = {}


def register(name: str, factory: Callable[..., Any]) -> None:
    """Register ``factory`` (a task class or function returning a task) under ``name``."""
    if name in _REGISTRY and _REGISTRY[name] is not factory:
        raise ValueError(f"task name {name!r} is already registered")
    _REGISTRY[name] = factory


def registered() -> list[str]:
    """Sorted names of all registered tasks."""
    return sorted(_REGISTRY)


def make(name: str, **config: Any) -> Any:
    """Build the task registered as ``name`` with keyword configuration ``config``.

    Raises:
        ValueError: if ``name`` is unknown; the message lists the valid names.
        TypeError: if ``config`` has a key the task does not take; the message lists the
            valid ones.
    """
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown task name {name!r}; valid names: {', '.join(registered())}")
    factory = _REGISTRY[name]
    params = inspect.signature(factory).parameters.values()
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        keys = [p.name for p in params if p.kind is not inspect.Parameter.VAR_POSITIONAL]
        unknown = sorted(set(config) - set(keys))
        if unknown:
            raise TypeError(
                f"task {name!r} has no setting {', '.join(map(repr, unknown))}; "
                f"valid settings: {', '.join(keys)}"
            )
    return factory(**config)
