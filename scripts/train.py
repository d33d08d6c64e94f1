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

import tyro
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

import torchreps
from torchreps import envs
from torchreps.training import train


@dataclass
class Args:
    task: str = "linear-quadratic"
    """task name (see torchreps.envs.registered())"""
    task_config: str = "{}"
    """task keyword arguments as JSON, e.g. '{"duration": 2.0}'"""
    algo: str = "creps"
    """learner: creps (contextual REPS), reps (episodic REPS), cmaes (CMA-ES; reps and cmaes
    ignore the context), crkr (cost-regularised kernel regression), gpdirect (contextual REPS on
    a GP of the return) or gpreps (GPREPS with the hockey forward models; task hockey). The two
    model-based ones run --initial-samples real episodes first, then --samples per update"""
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
    """initial exploration std as a multiple of the task's (the covariance is init_std² times
    the task's exploration_cov(); CMA-ES takes its diagonal)"""
    seed: int = 0
    """random seed of contexts and exploration"""
    run_dir: str | None = None
    """run folder (default: runs/{task}__{algo}__{seed}__{time}); an existing one is resumed"""
    device: str = "cpu"
    """torch device of the learner"""


def common_model_based(common: dict) -> dict:
    """The REPS settings that GPREPS shares (it keeps all real data: no ``history``)."""
    return {k: v for k, v in common.items() if k != "history"}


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

    init_mean = task.initial_params()
    common = {
        "epsilon": args.epsilon,
        "history": args.history,
        "init_mean": init_mean,
        "init_cov": args.init_std**2 * task.exploration_cov(),
        "device": args.device,
    }
    if args.algo == "creps":
        learner = torchreps.ContextualREPS(
            task.context_dim, task.param_dim, features=args.features, **common
        )
    elif args.algo == "reps":
        learner = torchreps.REPS(task.param_dim, **common)
    elif args.algo == "cmaes":  # ε and history are REPS settings
        learner = torchreps.CMAES(
            task.param_dim, init_mean=init_mean, init_std=common["init_cov"].diagonal().sqrt(),
            popsize=args.samples, bounds=task.param_bounds, seed=args.seed, device=args.device,
        )  # fmt: skip
    elif args.algo == "crkr":  # keeps the samples of the last `history` iterations
        learner = torchreps.CrKR(
            task.context_dim, task.param_dim, init_mean=init_mean,
            init_cov=common["init_cov"], history=args.history, device=args.device,
        )  # fmt: skip
    elif args.algo in ("gpdirect", "gpreps"):
        if args.algo == "gpdirect":
            model = torchreps.GPDirect()
        else:
            from torchreps.envs.hockey_models import HockeyForwardModels

            model = HockeyForwardModels(task)
        learner = torchreps.GPREPS(
            task.context_dim, task.param_dim, model, features=args.features,
            artificial_samples=args.artificial_samples, initial_samples=args.initial_samples,
            seed=args.seed, **common_model_based(common),
        )  # fmt: skip
    else:
        raise ValueError(
            f"unknown algo {args.algo!r}; valid: creps, reps, cmaes, crkr, gpdirect, gpreps"
        )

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
