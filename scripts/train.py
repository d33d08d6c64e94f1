"""Train a contextual policy-search learner on a task, logging to TensorBoard.

    python scripts/train.py --task linear-quadratic --iterations 30
    tensorboard --logdir runs

Runs go to ``runs/{task}__{algo}__{seed}__{time}``; pass ``--run-dir`` of an existing run to
resume it from its checkpoint.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import tyro
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from torchreps import envs, learners
from torchreps.envs.wrappers import OpenLoopTask
from torchreps.training import train

Algo = Literal[tuple(learners.registered())]  # the learner registry's names


@dataclass
class Args:
    task: str = "linear-quadratic"
    """task name (see torchreps.envs.registered())"""
    task_config: str = "{}"
    """task keyword arguments as JSON, e.g. '{"duration": 2.0}'"""
    algo: Algo = "creps"
    """learner (torchreps.learners.registered()): creps, reps, hireps, sequential-hireps (for
    sequential tasks), gpreps (the task's learned forward models, e.g. hockey), gpdirect, crkr,
    cmaes. reps and cmaes ignore the context; on a sequential task the others run open loop (one
    ω for all steps). gpreps and gpdirect run --initial-samples real episodes first, then
    --samples per update"""
    iterations: int = 30
    """number of policy updates"""
    samples: int = 50
    """episodes per update"""
    epsilon: float = 0.5
    """KL bound per update"""
    features: str = "linear"
    """value-function features for creps: constant, linear, quadratic, rbf"""
    history: int = 1
    """number of past iterations whose samples are reused"""
    initial_samples: int = 20
    """gpdirect / gpreps: real episodes of the first update"""
    artificial_samples: int = 500
    """gpdirect / gpreps: artificial samples (s, ω) per update"""
    init_std: float = 1.0
    """initial exploration std as a multiple of the task's exploration_std()"""
    seed: int = 0
    """random seed of contexts and exploration"""
    run_dir: str | None = None
    """run folder (default: runs/{task}__{algo}__{seed}__{time}); an existing one is resumed"""
    device: str = "cpu"
    """torch device of the learner"""


#: The settings of :class:`Args` each learner takes (as its constructor arguments).
SETTINGS: dict[str, tuple[str, ...]] = {
    "creps": ("epsilon", "features", "history"),
    "reps": ("epsilon", "history"),
    "hireps": ("epsilon", "features", "history", "seed"),
    "sequential-hireps": ("epsilon", "history", "seed"),
    "gpreps": ("epsilon", "features", "initial_samples", "artificial_samples", "seed"),
    "gpdirect": ("epsilon", "features", "initial_samples", "artificial_samples", "seed"),
    "crkr": ("history",),
    "cmaes": ("seed",),
}
#: Learners whose initial exploration is a per-coordinate standard deviation (the task's
#: exploration_std() scaled by --init-std); the option learners spread random options instead.
SCALED_STD = ("creps", "reps", "gpreps", "gpdirect", "crkr", "cmaes")


def learner_config(args: Args, task: Any) -> dict[str, Any]:
    """The constructor arguments of ``args.algo`` from the command line."""
    config = {key: getattr(args, key) for key in SETTINGS[args.algo]}
    if args.algo in SCALED_STD:
        config["init_std"] = args.init_std * task.exploration_std()
    if args.algo == "cmaes":
        config["popsize"] = args.samples
    return config | {"device": args.device}


def main(args: Args) -> None:
    config = json.loads(args.task_config)
    if not isinstance(config, dict):
        raise ValueError(f"--task-config must be a JSON object, got {args.task_config!r}")
    task = envs.make(args.task, **config)
    default_dir = f"runs/{args.task}__{args.algo}__{args.seed}__{int(time.time())}"
    run_dir = Path(args.run_dir or default_dir)
    writer = SummaryWriter(str(run_dir))
    table = "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items())
    writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")

    if hasattr(task, "horizon") and args.algo != "sequential-hireps":
        task = OpenLoopTask(task)  # one ω for all steps, chosen at the first context
    learner = learners.make(args.algo, task, **learner_config(args, task))

    bar = tqdm(total=args.iterations, desc=f"{args.algo} on {args.task}", unit="it")

    def progress(it: int, info: dict[str, float]) -> None:
        bar.n = it + 1
        kl = info["kl"] if "kl" in info else info["policy_kl"]
        bar.set_postfix(ret=f"{info['mean_return']:.4g}", kl=f"{kl:.3f}")
        bar.refresh()

    train(
        learner,
        task,
        args.iterations,
        args.samples,
        seed=args.seed,
        checkpoint_path=run_dir / "checkpoint.pt",
        log=writer.add_scalar,
        progress=progress,
    )
    bar.close()
    writer.close()
    print(f"run saved to {run_dir} (tensorboard --logdir {run_dir.parent})")


if __name__ == "__main__":
    main(tyro.cli(Args))
