"""Evaluate (and render) the policy of a training run, without its learner.

    python scripts/evaluate.py runs/hockey__creps__0__1700000000
    python scripts/evaluate.py RUN --contexts 500 --render greedy.gif

Loads ``RUN/config.json`` (to build the same task) and ``RUN/policy.pt``
(:func:`torchreps.load_policy`), runs the greedy policy (the most probable option's mean, or the
mean) on held-out contexts and prints the task's metrics as one JSON line.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

import torchreps
from torchreps import cli


@dataclass
class Args:
    run: tyro.conf.Positional[str]
    """the run folder (holds config.json and policy.pt)"""
    contexts: int = 100
    """held-out contexts (episodes for sequential tasks)"""
    seed: int = 12345
    """seed of the held-out contexts"""
    render: str | None = None
    """save an image strip (.png) or animation (.gif) of two greedy episodes here"""
    device: str = "cpu"
    """device to load the policy on"""


def main(args: Args) -> int:
    run = Path(args.run)
    if not (run / "config.json").exists() or not (run / "policy.pt").exists():
        print(
            f"error: {run} is not a finished training run (config.json, policy.pt)", file=sys.stderr
        )
        return 2
    config = cli._from_flat(json.loads((run / "config.json").read_text()))
    task = cli.make_task(config)
    if cli.is_sequential(task) and config.algo != "sequential-hireps":
        task = cli.OpenLoopTask(task)
    policy = torchreps.load_policy(run / "policy.pt", device=args.device)
    metrics = cli.evaluate(task, policy, args.contexts, args.seed)
    if args.render is not None:
        _, why_not = cli._video(Path(args.render), task, policy, args.seed)
        metrics["rendered"] = why_not is None
        if why_not is not None:
            print(f"no rendering: {why_not}", file=sys.stderr)
    print(json.dumps({"run": str(run), "task": config.task, "algo": config.algo} | metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
