"""Robot hockey target shooting: learning curves over real episodes (the seed paper's first result).

Runs GPREPS (hockey forward models), GP direct, model-free contextual REPS and CrKR on the same
task from the same demonstration and the same initial exploration (the task's
``exploration_cov()``), and evaluates each policy's mean on fixed test contexts after every
update: mean return, median |d_T − d*| (how far the target puck's travel misses the desired
distance) and the fraction of test contexts where the control puck touches the target. Writes
``curves.json`` and ``curves.png`` (median miss against real episodes, log x axis, mean and
min–max over seeds) to ``--out`` and prints a table, with the real episodes each model-free
learner needed to match GPREPS's final median miss.

    python scripts/hockey_comparison.py                       # quick: 80 GPREPS episodes
    python scripts/hockey_comparison.py --seeds 3 --gpreps-updates 81 --model-free-updates 200
    python scripts/hockey_comparison.py --seeds 3 --ray   # every (seed, learner) a Ray task
    python scripts/hockey_comparison.py --seeds 3 --gpreps-updates 81 \
        --model-free-episodes 10000 --eval-every 500 --ray   # model-free to 10,000 episodes
    python scripts/hockey_comparison.py --seeds 3 --gpreps-updates 81 \
        --learners GPREPS "GP direct"                        # the model-based rows alone

``--ray`` runs each (seed, learner) pair as a Ray task (a local Ray started on demand, or
``--ray-address``); the per-run numbers are those of the run in this process.

Model-based learners use ``--initial-samples`` real episodes, then one per update; the
model-free ones ``--samples`` per update. GPREPS's context density μ̂(s) is the uniform box of
the real contexts (the task's contexts are uniform in a box); ``--gpreps-value-features rbf``
puts the value function V(s) of its REPS dual on 50 RBFs of the context instead of s itself
(GP direct and the model-free learners keep V linear in s).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import torch
import tyro
from tqdm import tqdm

import torchreps
from torchreps import envs
from torchreps.envs.hockey_models import HockeyForwardModels
from torchreps.features import CenteredQuadratic, RBFFeatures
from torchreps.models import GPDirect
from torchreps.sweep import sweep

LEARNERS = ("GPREPS", "GP direct", "REPS", "CrKR")
"""The learners compared, in the order of the table (the keys of :func:`learners`)."""


@dataclasses.dataclass
class Args:
    gpreps_updates: int = 61
    """updates of GPREPS and GP direct (one real episode each after the first)"""
    initial_samples: int = 20
    """real episodes of the model-based learners' first update"""
    model_free_updates: int = 40
    """updates of contextual REPS and CrKR"""
    model_free_episodes: int | None = None
    """real episodes of contextual REPS and CrKR in place of --model-free-updates
    (ceil(episodes / samples) updates), e.g. 10000 for the seed paper's comparison"""
    samples: int = 50
    """real episodes per update of the model-free learners"""
    eval_every: int | None = None
    """evaluate the model-free learners after the update that reaches each multiple of this many
    real episodes, and after the last (default: after every update). At 10,000 episodes and 50
    per update, evaluating after every update simulates twice as many test episodes as training
    ones; the curves' resolution, and the episodes-to-match column's, is then this interval"""
    gpreps_value_features: Literal["linear", "rbf"] = "linear"
    """V(s) of GPREPS's REPS dual: linear in s, or linear in 50 RBFs of the context (the hard
    corner of the box gets its share of the weights; README: better mean return, larger
    median miss)"""
    stick_inputs: Literal["plan", "stroke"] = "stroke"
    """what GPREPS's stick model sees of ω: the mallet's planned end state and how the executed
    stroke meets the puck (the arm simulated without the pucks), or the plan alone (README)"""
    epsilon: float = 0.5
    """KL bound of the REPS updates"""
    test_contexts: int = 100
    """fixed contexts the policies are evaluated on"""
    seeds: int = 1
    """independent runs of every learner (seeds 0 .. seeds − 1); the table shows their mean"""
    out: str = "results/hockey_comparison"
    """output folder"""
    ray: bool = False
    """run every (seed, learner) pair as a Ray task (one CPU each)"""
    ray_address: str | None = None
    """Ray cluster to join (e.g. "auto"); default: a local Ray started on demand"""
    learners: tuple[Literal["GPREPS", "GP direct", "REPS", "CrKR"], ...] = LEARNERS
    """the learners to run (e.g. ``--learners GPREPS "GP direct"`` to rerun the model-based
    rows); the episodes-to-match column needs GPREPS among them"""


METRICS = ("return", "median_miss", "contact")


def evaluate(task, policy_mean, contexts) -> dict[str, float]:
    info = task.rollout(contexts, policy_mean(contexts))
    miss = (info["travel"] - contexts[:, 2]).abs()
    return {
        "return": float(info["return"].mean()),
        "median_miss": float(miss.nanmedian()),  # NaN: not simulated
        "contact": float(info["contact_time"].isfinite().double().mean()),
    }


def run(
    name: str,
    learner,
    task,
    updates: int,
    samples: int,
    test,
    seed: int,
    quiet: bool = False,
    eval_every: int | None = None,
) -> dict:
    """The learning curve: the policy mean evaluated on ``test`` before the first update and
    after every update (or, with ``eval_every``, after the update that crosses each multiple of
    ``eval_every`` real episodes, and after the last)."""
    g = torch.Generator().manual_seed(seed)
    curve = {"episodes": [0]} | {
        k: [v] for k, v in evaluate(task, learner.policy.mean, test).items()
    }
    start = time.perf_counter()
    episodes = 0
    for update in tqdm(range(updates), desc=name, unit="update", disable=quiet):
        before = episodes
        episodes += learner.batch_size(samples)
        learner.step(task, samples, g)
        last = update == updates - 1
        if eval_every is not None and not last and episodes // eval_every == before // eval_every:
            continue
        curve["episodes"].append(episodes)
        for key, value in evaluate(task, learner.policy.mean, test).items():
            curve[key].append(value)
    curve["seconds"] = time.perf_counter() - start
    return curve


def value_features(name: str):
    """GPREPS's value-function features. With V linear in s, the hard corner of the context
    box (targets near b_y = 1 with a long d*, where every shot is worse than elsewhere) got
    0.5 % of the REPS weights for 10 % of the artificial samples, so the weighted ML fit left
    the policy mean there to the rest of the box; 50 RBFs of the context give it its share."""
    if name not in ("linear", "rbf"):
        raise ValueError(f"gpreps_value_features must be 'linear' or 'rbf', got {name!r}")
    return RBFFeatures(n_centers=50) if name == "rbf" else "linear"


def learners(task, args: Args, seed: int) -> dict:
    """name -> (learner, updates, real episodes per update after the first, evaluation
    interval in real episodes or None for every update)."""
    # Every learner starts from the demonstration with the task's shaped exploration. The
    # model-based ones have a policy mean quadratic in the context (a linear one cannot aim at
    # the corners of the target box: it left 18 % of the test contexts without contact); their
    # 500 artificial samples per update determine its 150 coefficients, the 50 real episodes of
    # a model-free update do not (quadratic: mean return −0.46 after 2,000 episodes).
    common = {"init_mean": task.initial_params(), "init_cov": task.exploration_cov()}
    low, high = (
        torch.tensor(b, dtype=torch.float64) for b in (task.context_low, task.context_high)
    )
    quadratic = {"policy_features": CenteredQuadratic(0.5 * (low + high), 0.5 * (high - low))}
    d_s, d_w = task.context_dim, task.param_dim
    model_free_updates = args.model_free_updates
    if args.model_free_episodes is not None:
        model_free_updates = -(-args.model_free_episodes // args.samples)  # ceil
    return {
        "GPREPS": (
            torchreps.GPREPS(
                d_s,
                d_w,
                HockeyForwardModels(task, stick_inputs=args.stick_inputs),
                epsilon=args.epsilon,
                initial_samples=args.initial_samples,
                seed=seed,
                density="uniform",
                # 500 artificial samples per update shrink the covariance fast; the guard keeps
                # the exploration the models need (README: 5 seeds with, 3 without)
                covariance_estimate="guarded",
                features=value_features(args.gpreps_value_features),
                **common,
                **quadratic,
            ),
            args.gpreps_updates,
            1,
            None,
        ),
        "GP direct": (
            torchreps.GPREPS(
                d_s,
                d_w,
                GPDirect(),
                epsilon=args.epsilon,
                initial_samples=args.initial_samples,
                seed=seed,
                density="uniform",
                **common,
                **quadratic,
            ),
            args.gpreps_updates,
            1,
            None,
        ),
        "REPS": (
            torchreps.ContextualREPS(d_s, d_w, epsilon=args.epsilon, **common),
            model_free_updates,
            args.samples,
            args.eval_every,
        ),
        "CrKR": (
            torchreps.CrKR(d_s, d_w, **common),
            model_free_updates,
            args.samples,
            args.eval_every,
        ),
    }


def run_one(args: Args, seed: int, name: str) -> dict:
    """The learning curve of one learner from one seed (a job of the sweep)."""
    task = envs.make("hockey")
    test = task.sample_contexts(args.test_contexts, generator=torch.Generator().manual_seed(999))
    learner, updates, samples, eval_every = learners(task, args, seed)[name]
    label = f"{name} (seed {seed})"
    return run(label, learner, task, updates, samples, test, seed, args.ray, eval_every)


def main(args: Args) -> dict:
    if args.model_free_episodes is not None and args.model_free_episodes < 1:
        raise ValueError(f"model_free_episodes must be >= 1, got {args.model_free_episodes}")
    if args.samples < 1:
        raise ValueError(f"samples must be >= 1, got {args.samples}")
    if args.eval_every is not None and args.eval_every < 1:
        raise ValueError(f"eval_every must be >= 1 episodes, got {args.eval_every}")
    if not args.learners:
        raise ValueError(f"learners: expected at least one of {', '.join(LEARNERS)}")
    names = [name for name in LEARNERS if name in args.learners]
    jobs = [(args, seed, name) for seed in range(args.seeds) for name in names]
    curves_per_job = sweep(run_one, jobs, use_ray=args.ray, address=args.ray_address)
    runs: dict[str, list[dict]] = {}
    for (_, _, name), curve in zip(jobs, curves_per_job, strict=True):
        runs.setdefault(name, []).append(curve)
    curves = {name: _mean_curve(c) for name, c in runs.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "curves.json").write_text(
        json.dumps({"args": dataclasses.asdict(args), "mean": curves, "runs": runs}, indent=1)
    )
    _plot(curves, out / "curves.png")

    print(f"mean over {args.seeds} seed(s); spread = (min, max) over seeds")
    print(
        f"{'learner':10s} {'episodes':>8s} {'return':>8s} {'spread':>17s} "
        f"{'median |d_T − d*|':>18s} {'contact':>8s} {'to match GPREPS':>16s} "
        f"{'s/seed':>7s}"
    )
    gpreps = curves.get("GPREPS")
    target = gpreps["median_miss"][-1] if gpreps else None
    summary = {}
    for name, c in curves.items():
        finals = [r["return"][-1] for r in runs[name]]
        match, shown = None, ""
        if gpreps:
            pairs = zip(c["episodes"], c["median_miss"], strict=True)
            match = next((e for e, m in pairs if m <= target), None)
            shown = f"{match:d}" if match is not None else f"> {c['episodes'][-1]}"
        print(
            f"{name:10s} {c['episodes'][-1]:8d} {c['return'][-1]:8.3f} "
            f"({min(finals):6.3f}, {max(finals):6.3f}) {c['median_miss'][-1]:18.3f} "
            f"{c['contact'][-1]:8.2f} {shown:>16s} {c['seconds']:7.0f}"
        )
        summary[name] = {
            "episodes": c["episodes"][-1],
            "return": round(c["return"][-1], 4),
            "return_min": round(min(finals), 4),
            "return_max": round(max(finals), 4),
            "median_miss": round(c["median_miss"][-1], 4),
            "contact": round(c["contact"][-1], 3),
            "episodes_to_match_gpreps": match,
            # how many times GPREPS's real episodes (None: not matched within the run)
            "episodes_ratio": (None if match is None else round(match / gpreps["episodes"][-1], 2)),
        }
    first = next(iter(curves.values()))  # every learner starts from the same policy
    print(
        f"(initial policy: return {first['return'][0]:.3f}, median miss "
        f"{first['median_miss'][0]:.3f} m; results in {out})"
    )
    print(json.dumps({"bench": "hockey_comparison", "seeds": args.seeds, **summary}))
    return curves


def _mean_curve(runs: list[dict]) -> dict:
    """Pointwise mean, min and max over seeds (the runs of one learner share their episodes)."""
    mean = {"episodes": runs[0]["episodes"]}
    for key in METRICS:
        values = list(zip(*(r[key] for r in runs), strict=True))
        mean[key] = [sum(v) / len(v) for v in values]
        mean[f"{key}_min"] = [min(v) for v in values]
        mean[f"{key}_max"] = [max(v) for v in values]
    mean["seconds"] = sum(r["seconds"] for r in runs) / len(runs)
    return mean


def _plot(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, c in curves.items():
        x = c["episodes"][1:]  # after the first update (log axis)
        for ax, key in zip(axes, ("median_miss", "return"), strict=True):
            (line,) = ax.plot(x, c[key][1:], label=name)
            ax.fill_between(
                x, c[f"{key}_min"][1:], c[f"{key}_max"][1:], alpha=0.2, color=line.get_color()
            )
    axes[0].axhline(0.05, color="grey", ls=":", lw=1)  # the paper's 5 cm
    labels = (r"median $|d_T - d^*|$ (m)", "mean return")
    for ax, label in zip(axes, labels, strict=True):
        ax.set_xscale("log")
        ax.set_xlabel("real episodes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main(tyro.cli(Args))
