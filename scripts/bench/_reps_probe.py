"""What ``bench_reps_collapse.py`` and ``bench_reps_path.py`` share: their two tasks and a run of
contextual REPS that hands every weighted ML fit to a probe.

``lq`` is the 6-D ω, 2-D context linear-quadratic objective of the learners' collapse test (120
updates of 60 samples by default), ``hockey`` the hockey task with the CLI's settings
(``learners.make("creps", task)``, 25 updates of 50 episodes); ε = 0.5, history 1.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch

import torchreps
from torchreps import envs, learners
from torchreps.cli import evaluate

Probe = Callable[..., dict]
"""``probe(task, old, new, contexts, params, weights) -> dict``: called after every fit with
the task, the policy before the fit (a copy) and after it, the fit's batch and its REPS
weights; the dict is recorded for the update."""


def build(task: str, seed: int, options: dict):
    """``(task, learner, iterations, samples)`` with the defaults above."""
    if task == "lq":
        env = envs.make("linear-quadratic", context_dim=2, param_dim=6, seed=seed)
        return env, torchreps.ContextualREPS(2, 6, epsilon=0.5, **options), 120, 60
    if task == "hockey":
        env = envs.make("hockey")
        return env, learners.make("creps", env, epsilon=0.5, **options), 25, 50
    raise ValueError(f"task must be lq or hockey, got {task!r}")


def run_probed(
    task: str,
    seed: int,
    options: dict,
    probe: Probe,
    iterations: int | None = None,
    samples: int | None = None,
) -> dict:
    """One seed's run: ``{"seed", "final", "updates"}``, an update's row the probe's dict plus
    the learner's ``policy_kl`` and ``entropy`` (with a projection onto the trust region the
    policy moves after the fit: these are the update's) and, on ``lq``, ``relative_regret``,
    the mean's regret over the initial one on 2,000 fixed contexts. ``final``: the last
    relative regret (``lq``) or the greedy policy's metrics on the CLI's 100 held-out contexts
    (``hockey``)."""
    env, learner, n_iter, n_samples = build(task, seed, options)
    policy = learner.policy
    fit, record = policy.fit, {}

    def probed_fit(contexts, params, weights):
        old = copy.deepcopy(policy)
        new = fit(contexts, params, weights)
        record.clear()
        record.update(probe(env, old, policy, contexts, params, weights))
        return new

    policy.fit = probed_fit

    def regret() -> float:
        s = env.sample_contexts(2000, generator=torch.Generator().manual_seed(123))
        return float((env.optimum(s) - env.evaluate(s, policy.mean(s))).mean())

    initial = regret() if task == "lq" else None
    g = torch.Generator().manual_seed(seed)
    rows = []
    for _ in range(iterations or n_iter):
        info = learner.step(env, samples or n_samples, g)
        row = record | {"policy_kl": info["policy_kl"], "entropy": info["entropy"]}
        if task == "lq":
            row["relative_regret"] = regret() / initial
        rows.append(row)
    if task == "lq":
        final = {"relative_regret": rows[-1]["relative_regret"]}
    else:
        final = evaluate(env, policy, 100, seed + 10_000)
    return {"seed": seed, "final": final, "updates": rows}
