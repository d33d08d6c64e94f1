"""Sweeps of independent runs (seeds × learners × tasks), in-process or as Ray tasks.

Every table of results is a sweep: the same training function called for several seeds and
learners, each call a full run with its own generator seeds, sharing nothing with the others.
:func:`sweep` runs such calls one after the other in this process, or, with ``use_ray=True``, as
Ray tasks on a local Ray instance started on demand or on a cluster (``address``), one CPU each,
with one progress bar over the whole sweep. The calls are the same either way, so the results
are the same: a run's numbers depend only on its arguments, never on where or in which order it
ran (the scripts' tests check this for a two-seed sweep).

Ray is an optional extra (``pip install 'torchreps[distributed]'``); the in-process path does not
import it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any, NoReturn, TypeVar

import torch
from tqdm import tqdm

__all__ = ["sweep"]

T = TypeVar("T")


def sweep(
    fn: Callable[..., T],
    jobs: Iterable[Sequence[Any]],
    *,
    use_ray: bool = False,
    address: str | None = None,
    cpus_per_job: float = 1.0,
    threads: int = 1,
    desc: str = "runs",
) -> list[T]:
    """``[fn(*job) for job in jobs]``, in this process or as Ray tasks, results in job order.

    Args:
        fn: the run, a function of picklable arguments returning a picklable result (a
            script's module-level function is fine: Ray ships it by value).
        jobs: the positional arguments of each call.
        use_ray: run the calls as Ray tasks (in parallel, as many as the cluster has CPUs for).
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``); ``None`` starts (or
            reuses) a local instance. Only with ``use_ray``.
        cpus_per_job: CPUs Ray reserves for each call.
        threads: torch threads of each call (set before it starts, on either path).
        desc: label of the sweep's progress bar.

    Raises:
        ImportError: ``use_ray`` without Ray installed.
        Exception: the first failing call's exception, of its own type and message (not a Ray
            traceback).
    """
    jobs = [tuple(job) for job in jobs]
    if not use_ray:
        if address is not None:
            raise ValueError("address: only used with use_ray=True")
        previous = torch.get_num_threads()
        try:
            return [_call(fn, threads, *job) for job in tqdm(jobs, desc=desc, unit="run")]
        finally:
            torch.set_num_threads(previous)
    try:
        import ray
        from ray.exceptions import RayTaskError
    except ImportError as err:
        raise ImportError("use_ray needs Ray: pip install 'torchreps[distributed]'") from err
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address, include_dashboard=False, log_to_driver=False, configure_logging=False
        )
    try:
        remote = ray.remote(num_cpus=cpus_per_job)(_call)
        refs = [remote.remote(fn, threads, *job) for job in jobs]
        order = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        with tqdm(total=len(refs), desc=f"{desc} (Ray)", unit="run") as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        results[order[ref]] = ray.get(ref)
                    except RayTaskError as err:  # the run itself raised: re-raise its error
                        for other in pending:
                            ray.cancel(other)
                        raise_cause(err)
                    bar.update()
        return results
    finally:
        if started:
            ray.shutdown()


def raise_cause(err: BaseException) -> NoReturn:
    """Raise the exception a Ray task or actor call raised (a ``RayTaskError``'s cause) as
    itself, of its own type and message, without Ray's traceback dump."""
    cause = getattr(err, "cause", None)
    if isinstance(cause, BaseException):
        raise cause.with_traceback(None) from None
    raise RuntimeError(str(err)) from None


def _call(fn: Callable[..., T], threads: int, *args: Any) -> T:
    torch.set_num_threads(int(threads))
    return fn(*args)
