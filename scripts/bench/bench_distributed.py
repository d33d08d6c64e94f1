"""Episodes per second of hockey batches: in-process against Ray actors (same run).

    python scripts/bench/bench_distributed.py
    python scripts/bench/bench_distributed.py --batches 64 256 --workers 1 2 --repeats 5

For each batch size: the in-process ``task.rollout`` (the task's own rollout threads) and
:class:`torchreps.distributed.RayEvaluator` with each number of local workers (one CPU and one
rollout thread each), the median of ``--repeats`` timed batches after one warm-up. The fixed
overhead of a Ray batch (scheduling, object-store transfer, gathering) is measured on a batch of
one episode per worker and subtracted from nothing: it is printed on its own. From these, a
projection of episodes per second against the number of workers on a cluster: throughput
grows like w · r₁ (r₁ one worker's episode rate) until the driver's per-batch overhead and its
share of the transfers dominate, at w ≈ T₁ / (overhead) for a batch that takes T₁ on one worker.
Ends with one JSON line.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass, field

import ray
import torch
import tyro

from torchreps import envs
from torchreps.distributed import RayEvaluator


@dataclass
class Args:
    batches: list[int] = field(default_factory=lambda: [64, 256, 1024])
    """batch sizes (episodes)"""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    """numbers of Ray workers"""
    repeats: int = 3
    """timed batches per configuration (median)"""
    threads: int = 2
    """rollout threads of the in-process task"""
    seed: int = 0


def _timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(args: Args) -> dict:
    torch.set_num_threads(1)
    ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False)
    local = envs.make("hockey", n_threads=args.threads)
    g = torch.Generator().manual_seed(args.seed)
    figures: dict[str, float] = {}
    print(
        f"{'batch':>6s} {'in-process ep/s':>16s} "
        + " ".join(f"{f'ray x{w} ep/s':>14s}" for w in args.workers)
    )
    batches = {}
    for n in args.batches:
        s = local.sample_contexts(n, generator=g)
        omega = local.initial_params() + local.exploration_std() * torch.randn(
            n, local.param_dim, dtype=torch.float64, generator=g
        )
        batches[n] = (s, omega)
        t_local = _timed(lambda s=s, o=omega: local.rollout(s, o), args.repeats)
        figures[f"local_eps_{n}"] = round(n / t_local, 1)
    for w in args.workers:  # one evaluator at a time: each worker holds a CPU
        with RayEvaluator("hockey", {"n_threads": 1}, num_workers=w) as ev:
            s = local.sample_contexts(w, generator=g)  # fixed cost: one episode per worker
            omega = local.initial_params().expand(w, -1).clone()
            one = _timed(lambda s=s, o=omega: local.rollout(s[:1], o[:1]), args.repeats)
            batch = _timed(lambda ev=ev, s=s, o=omega: ev.rollout(s, o), args.repeats)
            figures[f"overhead_ms_w{w}"] = round(1e3 * max(batch - one, 0.0), 2)
            for n, (s, omega) in batches.items():
                t = _timed(lambda ev=ev, s=s, o=omega: ev.rollout(s, o), args.repeats)
                figures[f"ray_w{w}_eps_{n}"] = round(n / t, 1)
                figures[f"ray_w{w}_over_local_{n}"] = round(n / t / figures[f"local_eps_{n}"], 3)
    for n in args.batches:
        row = [f"{n:6d} {figures[f'local_eps_{n}']:16.1f}"]
        row += [f"{figures[f'ray_w{w}_eps_{n}']:14.1f}" for w in args.workers]
        print(" ".join(row))
    w1 = min(args.workers)
    n = max(args.batches)
    rate1 = figures[f"ray_w{w1}_eps_{n}"] / w1
    overhead = figures[f"overhead_ms_w{max(args.workers)}"] / 1e3
    batch_time_one = n / rate1
    saturate = batch_time_one / max(overhead, 1e-6)
    print(
        f"overhead per Ray batch: {figures[f'overhead_ms_w{max(args.workers)}']:.1f} ms; one "
        f"worker {rate1:.0f} episodes/s; projection for batches of {n}: about "
        f"{rate1:.0f}·w episodes/s on w workers, flattening near w ≈ {saturate:.0f} where the "
        "per-batch overhead equals a worker's share of the batch"
    )
    figures["projected_saturation_workers"] = round(saturate, 1)
    ray.shutdown()
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main(tyro.cli(Args))
