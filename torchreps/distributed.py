"""Episodes on many cores or machines: a task evaluated by Ray actors (``torchreps[distributed]``).

:class:`RayEvaluator` stands in for a task wherever its ``evaluate``/``rollout`` is used (the
learners' loops, ``torchreps-train --workers N``): each Ray actor builds the task once (its MuJoCo
model and executor, from the task's registry name and keyword configuration) and evaluates one
shard of every batch; the shards' results are gathered in order. Contexts, the task's metadata
and everything but the simulation stay in the calling process.

- **Same numbers.** Every episode is simulated by the same task code on the same inputs: each
  shard's results equal the in-process ``task.rollout`` of that shard bit for bit, and the
  gathered batch equals the in-process rollout of the whole batch up to the rounding of the
  task's batched tensor arithmetic (hockey: exactly; tetherball: ≤ 1e-14, its DMP and azimuth
  post-processing round differently for different batch sizes even in one process).
- **What travels.** Per batch, each actor gets its shard of contexts and parameters through Ray's
  object store (``ray.put``) and sends back its shard's tensors; the model is never sent (each
  actor built its own).
- **Faults.** An actor that dies (killed, out of memory, its node lost) has its shard re-run on a
  fresh actor, with a :class:`WorkerWarning`; no episode is lost or counted twice. An exception
  raised by the task inside a worker is raised in the caller as the same type with the same
  message (``ValueError: ...``), not as a Ray traceback.
- **Where it runs.** ``address=None`` starts (or reuses) a local Ray instance on demand;
  ``address="auto"`` or ``"ray://host:10001"`` joins a cluster started with ``ray start --head``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import torch

from . import envs
from .sweep import raise_cause

try:
    import ray
    from ray.exceptions import RayActorError, RayTaskError
except ImportError as err:  # pragma: no cover - exercised where ray is missing
    raise ImportError(
        "torchreps.distributed needs Ray: pip install 'torchreps[distributed]'"
    ) from err

__all__ = ["RayEvaluator", "WorkerWarning"]


class WorkerWarning(UserWarning):
    """A Ray worker failed and its share of the work was re-run on a fresh one."""


@ray.remote
class _TaskWorker:
    """One task, built once, evaluating shards of batches."""

    def __init__(self, name: str, config: dict[str, Any], threads: int) -> None:
        torch.set_num_threads(int(threads))
        self.task = envs.make(name, **config)

    def rollout(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, torch.Tensor]:
        if hasattr(self.task, "rollout"):
            return dict(self.task.rollout(contexts, params))
        return {"return": self.task.evaluate(contexts, params)}

    def ping(self) -> bool:
        return True


class RayEvaluator:
    """A contextual task whose episodes Ray actors simulate (module docstring).

    Attributes other than ``evaluate``/``rollout`` (``context_dim``, ``sample_contexts``,
    ``initial_params``, ``metrics``, …) are those of a local copy of the task.

    Args:
        task_name: the task's registry name (:func:`torchreps.envs.make`).
        config: the task's keyword configuration.
        num_workers: number of actors (each takes one CPU).
        address: Ray cluster address; ``None`` starts or reuses a local instance.
        threads_per_worker: torch threads of each actor (its rollout threads are the task's
            own ``n_threads`` setting in ``config``).
        max_restarts: fresh actors started for one batch before it fails.
        startup_timeout: seconds to wait for the actors to start (each needs one free CPU of
            the cluster) before a ``RuntimeError`` says so.
    """

    def __init__(
        self,
        task_name: str,
        config: Mapping[str, Any] | None = None,
        num_workers: int = 2,
        address: str | None = None,
        threads_per_worker: int = 1,
        max_restarts: int = 3,
        startup_timeout: float = 120.0,
    ) -> None:
        if int(num_workers) < 1:
            raise ValueError(f"num_workers must be >= 1, got {num_workers}")
        self.task_name, self.config = task_name, dict(config or {})
        self.local = envs.make(task_name, **self.config)  # also checks the name and config
        if hasattr(self.local, "horizon"):
            raise ValueError(
                f"task_name: {task_name!r} is sequential; RayEvaluator runs "
                "contextual tasks (wrap whole episodes, e.g. with OpenLoopTask)"
            )
        if not ray.is_initialized():
            ray.init(
                address=address,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        self.threads = int(threads_per_worker)
        self.max_restarts = int(max_restarts)
        self._episode_keys: set[str] | None = None if hasattr(self.local, "rollout") else {"return"}
        self.actors = [self._new_actor() for _ in range(int(num_workers))]
        pings = [a.ping.remote() for a in self.actors]
        ready, _ = ray.wait(pings, num_returns=len(pings), timeout=float(startup_timeout))
        if len(ready) < len(pings):
            self.close()
            free = ray.available_resources().get("CPU", 0.0)
            raise RuntimeError(
                f"num_workers: only {len(ready)} of {num_workers} Ray workers started within "
                f"{startup_timeout:g} s; each needs one free CPU and the cluster has {free:g}"
            )
        ray.get(ready)  # a worker whose task failed to build raises here

    def _new_actor(self) -> Any:
        return _TaskWorker.options(num_cpus=1).remote(self.task_name, self.config, self.threads)

    def __getattr__(self, name: str) -> Any:
        if name in (
            "local",
            "actors",
            "_episode_keys",
        ):  # not yet set: no recursion during construction
            raise AttributeError(name)
        return getattr(self.local, name)

    # -- episodes --------------------------------------------------------------------------------
    def evaluate(self, contexts: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Returns `n`, as ``task.evaluate``."""
        return self.rollout(contexts, params)["return"]

    def rollout(self, contexts: torch.Tensor, params: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-episode information of the batch, as ``task.rollout``, gathered in order."""
        contexts, params = torch.as_tensor(contexts), torch.as_tensor(params)
        if contexts.ndim != 2 or params.ndim != 2 or contexts.shape[0] != params.shape[0]:
            raise ValueError(
                "contexts and params must be (n, d_s) and (n, d_ω) with the same n, got "
                f"{tuple(contexts.shape)} and {tuple(params.shape)}"
            )
        n = contexts.shape[0]
        if n == 0:
            return ray.get(self.actors[0].rollout.remote(contexts, params))
        bounds = _shards(n, len(self.actors))
        shards = [(ray.put(contexts[a:b]), ray.put(params[a:b])) for a, b in bounds]
        pending = {k: self.actors[k].rollout.remote(*shards[k]) for k in range(len(bounds))}
        results: dict[int, dict[str, torch.Tensor]] = {}
        restarts = 0
        while pending:
            k, ref = next(iter(pending.items()))
            try:
                results[k] = ray.get(ref)
                del pending[k]
            except RayTaskError as err:  # the task itself raised: the caller gets its error
                raise_cause(err)
            except RayActorError:
                restarts += 1
                if restarts > self.max_restarts:
                    raise RuntimeError(
                        f"Ray workers failed {restarts} times in one batch; giving up"
                    ) from None
                warnings.warn(
                    f"Ray worker {k} died during a batch; its {bounds[k][1] - bounds[k][0]} "
                    "episodes are re-run on a fresh worker",
                    WorkerWarning,
                    stacklevel=2,
                )
                self.actors[k] = self._new_actor()
                pending[k] = self.actors[k].rollout.remote(*shards[k])
        return _gather(
            [results[k] for k in range(len(bounds))], self._per_episode(contexts, params)
        )

    def _per_episode(self, contexts: torch.Tensor, params: torch.Tensor) -> set[str]:
        """The keys of the task's rollout information that hold one entry per episode: those
        whose leading dimension follows the batch size, found once from local rollouts of one
        and two episodes (a key of fixed size, such as the time grid, does not)."""
        if self._episode_keys is None:
            one = self.local.rollout(contexts[:1], params[:1])
            two = self.local.rollout(contexts[:1].repeat(2, 1), params[:1].repeat(2, 1))
            self._episode_keys = {
                key
                for key in one
                if isinstance(one[key], torch.Tensor)
                and one[key].ndim >= 1
                and one[key].shape[0] == 1
                and two[key].shape[0] == 2
            }
        return self._episode_keys

    def close(self) -> None:
        """Stop the actors (the Ray instance stays up for others)."""
        for actor in self.actors:
            ray.kill(actor)
        self.actors = []

    def __enter__(self) -> RayEvaluator:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _shards(n: int, workers: int) -> list[tuple[int, int]]:
    """Contiguous row ranges of (nearly) equal size, at most one per worker, none empty."""
    k = min(workers, n)
    size = math.ceil(n / k)
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def _gather(parts: list[dict[str, Any]], per_episode: set[str]) -> dict[str, Any]:
    """Concatenate the per-episode entries in shard order; the others (e.g. the time grid) are
    the same in every shard and kept once."""
    return {
        key: torch.cat([p[key] for p in parts]) if key in per_episode else parts[0][key]
        for key in parts[0]
    }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        return a.shape == b.shape and bool(torch.equal(a.nan_to_num(), b.nan_to_num()))
    return a == b
