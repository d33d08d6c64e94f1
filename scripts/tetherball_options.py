"""Robot tetherball with HiREPS: are both solutions found? (the seed paper's tetherball result.)

HiREPS with 15 options and 15 rollouts per iteration for 50 iterations on the tetherball task,
which has two mirror-image solutions (the ball winds to the left or to the right around the
pole). The options start at ``neutral_params() + z · winding_direction()``, z ~ N(0, 1), i.e.
spread along the line between the two demonstrated solutions (see
:meth:`~torchreps.envs.Tetherball.neutral_params`). After training, each surviving option's
mean movement is executed and classified by its winding; the run "finds both solutions" when at
least one option winds each way. The same is run with one Gaussian (contextual REPS started at
the neutral movement) for comparison: it can only keep one.

    python scripts/tetherball_options.py --seeds 3         # about 2 minutes per seed on 2 cores
    python scripts/tetherball_options.py --seeds 5 --ray   # the seeds as Ray tasks, in parallel

``--ray`` runs every seed as a Ray task (a local Ray started on demand, or ``--ray-address``);
the per-seed numbers are those of the run in this process.

Prints one line per seed and a JSON summary; the winding of every option goes to ``--out``,
and with ``--gifs`` an animation of each winding's best option (``seed{N}_winding{+1,-1}.gif``;
MuJoCo's offscreen renderer, EGL by default when there is no display).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import torch
import tyro
from tqdm import tqdm

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless offscreen rendering (read when mujoco loads)

import torchreps
from torchreps import envs
from torchreps.envs.sim.render import render
from torchreps.policies import (
    GaussianGating,
    HierarchicalPolicy,
    LinearGaussianPolicy,
)
from torchreps.sweep import sweep


@dataclasses.dataclass
class Args:
    options: int = 15
    """initial number of options"""
    rollouts: int = 15
    """episodes per iteration"""
    iterations: int = 50
    epsilon: float = 0.5
    """KL bound per update"""
    entropy_fraction: float = 0.8
    """κ as a fraction of the current responsibility entropy"""
    history: int = 3
    """iterations whose samples are reused"""
    option_epsilon: float | None = 0.0
    """bound on the change of the option marginal per update (0: fixed, one trust region per
    option; None: the seed paper's M-step, whose prior follows the return difference)"""
    covariance_estimate: str = "guarded"
    """covariance of the options' weighted ML fits: guarded (no entropy lost to sampling
    noise; the setting of the README's result), leverage or reliability (the seed paper's)"""
    first_seed: int = 0
    seeds: int = 3
    compare_reps: bool = True
    """also run one Gaussian (episodic REPS) per seed"""
    out: str = "results/tetherball_options"
    gifs: bool = False
    """render each winding's best option of every run into --out (GIF)"""
    ray: bool = False
    """run the seeds as Ray tasks (one CPU each)"""
    ray_address: str | None = None
    """Ray cluster to join (e.g. "auto"); default: a local Ray started on demand"""


def initial_policy(
    task, num_options: int, seed: int, covariance_estimate: str = "guarded"
) -> HierarchicalPolicy:
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(num_options, 1, generator=g, dtype=torch.float64)
    means = task.neutral_params() + z * task.winding_direction()
    cov = torch.diag((0.5 * task.exploration_std()) ** 2)
    options = [
        LinearGaussianPolicy(
            0, task.param_dim, mean=m, cov=cov, covariance_estimate=covariance_estimate
        )
        for m in means
    ]
    return HierarchicalPolicy(
        0,
        task.param_dim,
        gating=GaussianGating(0, num_options),
        options=options,
        covariance_estimate=covariance_estimate,
    )


def windings(task, policy) -> list[dict]:
    """Execute each option's mean movement once; its winding, return and prior."""
    means = policy.option_means(1)[0]  # O x d_ω (no context)
    info = task.rollout(task.sample_contexts(means.shape[0]), means)
    prior = policy.gating.prior
    return [
        {
            "winding": int(info["winding"][o]),
            "return": round(float(info["return"][o]), 3),
            "prior": round(float(prior[o]), 4),
        }
        for o in range(means.shape[0])
    ]


def winding_gifs(task, policy, options: list[dict], out: Path, seed: int) -> list[str]:
    """One animation per winding direction: the option with the best return that winds so."""
    out.mkdir(parents=True, exist_ok=True)
    means = policy.option_means(1)[0]
    paths = []
    for side in (1, -1):
        candidates = [o for o, opt in enumerate(options) if opt["winding"] == side]
        if not candidates:
            continue
        best = max(candidates, key=lambda o: options[o]["return"])
        path = out / f"seed{seed}_winding{side:+d}.gif"
        try:
            render(task, task.sample_contexts(1), means[best : best + 1], path, fps=15)
        except Exception as err:  # no offscreen OpenGL context here
            print(f"no GIF: offscreen rendering unavailable ({type(err).__name__}: {err})")
            return paths
        paths.append(str(path))
    return paths


def run_seed(args: Args, seed: int) -> dict:
    """One run of HiREPS (and of one Gaussian) from the seed: the options' windings and returns."""
    task = envs.make("tetherball")
    learner = torchreps.HiREPS(
        0,
        task.param_dim,
        epsilon=args.epsilon,
        entropy_fraction=args.entropy_fraction,
        features="constant",
        history=args.history,
        option_epsilon=args.option_epsilon,
        policy=initial_policy(task, args.options, seed, args.covariance_estimate),
    )
    g = torch.Generator().manual_seed(seed)
    quiet = args.ray
    for _ in tqdm(range(args.iterations), desc=f"HiREPS seed {seed}", unit="it", disable=quiet):
        info = learner.step(task, args.rollouts, g)
    options = windings(task, learner.policy)
    sides = {o["winding"] for o in options if o["return"] > 0}
    row = {
        "seed": seed,
        "both_found": sides >= {-1, 1},
        "options": options,
        "last_mean_return": info["mean_return"],
        "reps_winding": None,
        "reps_return": None,
    }
    if args.compare_reps:
        reps = torchreps.REPS(
            task.param_dim,
            epsilon=args.epsilon,
            history=args.history,
            init_mean=task.neutral_params(),
            init_std=task.exploration_std(),
        )
        for _ in tqdm(range(args.iterations), desc=f"REPS seed {seed}", unit="it", disable=quiet):
            reps.step(task, args.rollouts, g)
        reps_info = task.rollout(task.sample_contexts(1), reps.policy.mean(1))
        row["reps_winding"] = int(reps_info["winding"][0])
        row["reps_return"] = round(float(reps_info["return"][0]), 3)
    if args.gifs:
        row["gifs"] = winding_gifs(task, learner.policy, options, Path(args.out), seed)
    return row


def main(args: Args) -> dict:
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(args, seed) for seed in seeds]
    results = sweep(run_seed, jobs, use_ray=args.ray, address=args.ray_address, desc="seeds")
    for row in results:
        options = row["options"]
        print(
            f"seed {row['seed']}: {len(options)} options left, windings "
            f"{[o['winding'] for o in options]}, returns {[o['return'] for o in options]}; "
            f"both solutions: {row['both_found']}; one Gaussian (REPS): winding "
            f"{row['reps_winding']}, return {row['reps_return']}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "options.json").write_text(
        json.dumps({"args": dataclasses.asdict(args), "runs": results}, indent=1)
    )
    summary = {
        "bench": "tetherball_options",
        "seeds": args.seeds,
        "both_found": sum(r["both_found"] for r in results),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
