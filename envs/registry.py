"""Name → task factory registry behind :func:`torchreps.envs.make`."""

from __future__ import annotations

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
    """
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown task name {name!r}; valid names: {', '.join(registered())}")
    return _REGISTRY[name](**config)
