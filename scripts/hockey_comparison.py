"""Robot hockey target shooting: learning curves over real episodes (SPEC §8, first result).

Runs GPREPS (hockey forward models), GP direct, model-free contextual REPS and CrKR on the same
task from the same demonstration, and evaluates each policy's mean on fixed test contexts after
every update: mean return and median |d_T − d*| (how far the target puck's travel misses the
desired distance). Writes ``curves.json`` and ``curves.png`` to ``--out`` and prints a table.

    python scripts/hockey_comparison.py                       # about 6 minutes on 2 cores
    python scripts/hockey_comparison.py --gpreps-updates 100  # the 120-episode budget
    python scripts/hockey_comparison.py --seeds 3             # mean of three runs each

Model-based learners use ``--initial-samples`` real episodes, then one per update; the
model-free ones ``--samples`` per update.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch
import tyro
from tqdm import tqdm

import torchreps
from torchreps import envs
from torchreps.envs.hockey_models import HockeyForwardModels


@dataclasses.dataclass
class Args:
    gpreps_updates: int = 60
    """updates of GPREPS and GP direct (one real episode each after the first)"""
    initial_samples: int = 20
    """real episodes of the model-based learners' first update"""
    model_free_updates: int = 40
    """updates of contextual REPS and CrKR"""
    samples: int = 50
    """real episodes per update of the model-free learners"""
    epsilon: float = 0.5
    """KL bound of the REPS updates"""
    test_contexts: int = 100
    """fixed contexts the policies are evaluated on"""
    seeds: int = 1
    """independent runs of every learner (seeds 0 .. seeds − 1); the table shows their mean"""
    out: str = "results/hockey_comparison"
    """output folder"""


def evaluate(task, policy_mean, contexts) -> tuple[float, float]:
    info = task.rollout(contexts, policy_mean(contexts))
    miss = (info["travel"] - contexts[:, 2]).abs()
    return float(info["return"].mean()), float(miss.nanmedian())  # NaN: not simulated


def run(name: str, learner, task, updates: int, samples: int, test, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    curve = {"episodes": [0], "return": [], "median_miss": []}
    ret, miss = evaluate(task, learner.policy.mean, test)
    curve["return"].append(ret)
    curve["median_miss"].append(miss)
    start = time.perf_counter()
    episodes = 0
    for _ in tqdm(range(updates), desc=name, unit="update"):
        episodes += learner.batch_size(samples)
        learner.step(task, samples, g)
        ret, miss = evaluate(task, learner.policy.mean, test)
        curve["episodes"].append(episodes)
        curve["return"].append(ret)
        curve["median_miss"].append(miss)
    curve["seconds"] = time.perf_counter() - start
    return curve


def learners(task, args: Args, seed: int) -> dict:
    """name -> (learner, updates, real episodes per update after the first)."""
    # Every learner starts from the demonstration with the task's shaped exploration.
    common = {"init_mean": task.initial_params(), "init_cov": task.exploration_cov()}
    d_s, d_w = task.context_dim, task.param_dim
    return {
        "GPREPS": (torchreps.GPREPS(d_s, d_w, HockeyForwardModels(task), epsilon=args.epsilon,
                                    initial_samples=args.initial_samples, seed=seed,
                                    **common), args.gpreps_updates, 1),
        "GP direct": (torchreps.GPREPS(d_s, d_w, torchreps.GPDirect(), epsilon=args.epsilon,
                                       initial_samples=args.initial_samples, seed=seed,
                                       **common), args.gpreps_updates, 1),
        "REPS": (torchreps.ContextualREPS(d_s, d_w, epsilon=args.epsilon, **common),
                 args.model_free_updates, args.samples),
        "CrKR": (torchreps.CrKR(d_s, d_w, **common), args.model_free_updates, args.samples),
    }  # fmt: skip


def main(args: Args) -> dict:
    task = envs.make("hockey")
    test = task.sample_contexts(args.test_contexts, generator=torch.Generator().manual_seed(999))
    runs: dict[str, list[dict]] = {}
    for seed in range(args.seeds):
        for name, (learner, updates, samples) in learners(task, args, seed).items():
            curve = run(f"{name} (seed {seed})", learner, task, updates, samples, test, seed)
            runs.setdefault(name, []).append(curve)
    curves = {name: _mean_curve(c) for name, c in runs.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "curves.json").write_text(json.dumps({"args": dataclasses.asdict(args), "mean": curves,
                                                 "runs": runs}, indent=1))  # fmt: skip
    _plot(curves, out / "curves.png")

    print(f"mean over {args.seeds} seed(s); spread = (min, max) over seeds")
    print(f"{'learner':10s} {'episodes':>8s} {'return':>8s} {'spread':>17s} "
          f"{'median |d_T − d*|':>18s} {'return at ~80':>14s} {'s/seed':>7s}")  # fmt: skip
    summary = {}
    for name, c in curves.items():
        k80 = min(range(len(c["episodes"])), key=lambda i: abs(c["episodes"][i] - 80))
        finals = [r["return"][-1] for r in runs[name]]
        print(f"{name:10s} {c['episodes'][-1]:8d} {c['return'][-1]:8.3f} "
              f"({min(finals):6.3f}, {max(finals):6.3f}) {c['median_miss'][-1]:18.3f} "
              f"{c['return'][k80]:14.3f} {c['seconds']:7.0f}")  # fmt: skip
        summary[name] = {"episodes": c["episodes"][-1], "return": round(c["return"][-1], 4),
                         "return_min": round(min(finals), 4),
                         "return_max": round(max(finals), 4),
                         "median_miss": round(c["median_miss"][-1], 4),
                         "return_at_80": round(c["return"][k80], 4)}  # fmt: skip
    print(f"(initial policy: return {curves['REPS']['return'][0]:.3f}, median miss "
          f"{curves['REPS']['median_miss'][0]:.3f} m; results in {out})")
    print(json.dumps({"bench": "hockey_comparison", "seeds": args.seeds, **summary}))
    return curves


def _mean_curve(runs: list[dict]) -> dict:
    """Pointwise mean over seeds (the runs of one learner share their episode grid)."""
    mean = {"episodes": runs[0]["episodes"]}
    for key in ("return", "median_miss"):
        mean[key] = [sum(r[key][i] for r in runs) / len(runs) for i in range(len(mean["episodes"]))]
    mean["seconds"] = sum(r["seconds"] for r in runs) / len(runs)
    return mean


def _plot(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, c in curves.items():
        axes[0].plot(c["episodes"], c["return"], label=name)
        axes[1].plot(c["episodes"], c["median_miss"], label=name)
    for ax, label in zip(axes, ("mean return", r"median $|d_T - d^*|$ (m)"), strict=True):
        ax.set_xscale("symlog", linthresh=100)
        ax.set_xlabel("real episodes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main(tyro.cli(Args))
