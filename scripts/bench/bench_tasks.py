"""Episodes per second of each MuJoCo task's ``evaluate`` next to raw ``mujoco.rollout``.

For every task, one batch of episodes (default 64) is evaluated through the task (ω → DMP →
limit checks → batched execution → rewards) and, in the same run, the very same model, initial
states and controls are simulated by a bare ``mujoco.rollout`` call with the same number of
threads. Goal: task ≥ 0.8 × raw. Prints a table, then one JSON line ``{"bench": "tasks", ...}``.

    python scripts/bench/bench_tasks.py --batch 64 --threads 2 --repeats 3
"""

from __future__ import annotations

import functools
import json
import statistics
import time
from dataclasses import dataclass

import mujoco
import numpy as np
import torch
import tyro
from mujoco import rollout as mj_rollout

from torchreps.envs import make


@dataclass
class Args:
    batch: int = 64
    """episodes per batch"""
    threads: int = 2
    """rollout threads (task executor and raw rollout alike)"""
    repeats: int = 5
    """timed repetitions of each (interleaved; medians reported), after one warm-up"""
    seed: int = 0
    """seed of contexts and parameter noise"""


def _batch(task, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    w0 = task.initial_params()
    params = w0 + 0.01 * torch.randn(n, task.param_dim, generator=g, dtype=torch.float64)
    return task.sample_contexts(n, g), params


def _raw_inputs(name: str, task, contexts, params) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    """The model, initial states and control sequences the task's evaluate simulates."""
    if name == "tetherball":
        q_des, qd_des = task.desired_trajectory(params)
        state0 = task.initial_states(params.shape[0])
        executor = task.executor
    else:
        shooter = task.shooter
        parts = task.layout.split(params)
        if "tau" in parts:
            tau = parts["tau"][:, 0]
        else:
            tau = torch.full((params.shape[0],), task.tau, dtype=torch.float64)
        q_des, qd_des = shooter.trajectories(parts["goal"], parts["goal_vel"], tau)
        state0 = shooter.initial_states(contexts[:, :2])
        executor = shooter.executor
    ctrl = executor.controls(q_des, qd_des)
    return executor.model, np.ascontiguousarray(state0.numpy()), np.ascontiguousarray(ctrl)


def _evaluate(name: str, task, contexts, params) -> torch.Tensor:
    if name == "sequential-hockey":  # one step = one shot of every episode
        task.reset_to(contexts)
        return task.step(params)[0]
    return task.evaluate(contexts, params)


def _time_pair(first, second, repeats: int) -> tuple[float, float]:
    """Median wall times of two callables, interleaved (so that load drifts hit both alike)."""
    first(), second()  # warm-up
    t1, t2 = [], []
    for _ in range(repeats):
        for fn, times in ((first, t1), (second, t2)):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    return statistics.median(t1), statistics.median(t2)


def main(args: Args) -> None:
    torch.set_num_threads(1)
    rows = {}
    for name in ("hockey", "sequential-hockey", "tetherball"):
        task = make(name, n_threads=args.threads)
        contexts, params = _batch(task, args.batch, args.seed)
        model, state0, ctrl = _raw_inputs(name, task, contexts, params)
        datas = [mujoco.MjData(model) for _ in range(max(args.threads, 1))]
        pool = mj_rollout.Rollout(nthread=args.threads if args.threads > 1 else 0)
        try:
            t_raw, t_task = _time_pair(
                functools.partial(pool.rollout, model, datas, state0, ctrl),
                functools.partial(_evaluate, name, task, contexts, params),
                args.repeats,
            )
        finally:
            pool.close()
        steps = ctrl.shape[1]
        rows[name] = {
            "episodes_per_s": args.batch / t_task,
            "raw_episodes_per_s": args.batch / t_raw,
            "ratio": t_raw / t_task,
            "steps_per_episode": steps,
        }
    print(f"{'task':<20}{'steps':>7}{'task ep/s':>12}{'raw ep/s':>12}{'ratio':>8}")
    for name, r in rows.items():
        print(
            f"{name:<20}{r['steps_per_episode']:>7d}{r['episodes_per_s']:>12.1f}"
            f"{r['raw_episodes_per_s']:>12.1f}{r['ratio']:>8.2f}"
        )
    print(
        json.dumps(
            {
                "bench": "tasks",
                "batch": args.batch,
                "threads": args.threads,
                "goal_ratio": 0.8,
                **{n: {k: round(v, 3) for k, v in r.items()} for n, r in rows.items()},
            }
        )
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
