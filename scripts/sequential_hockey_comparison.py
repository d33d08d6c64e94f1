"""Sequential robot hockey: time-indexed HiREPS against episodic REPS (SPEC §8, third result).

Time-indexed HiREPS learns one gated policy per shot (context: where the target puck is now);
episodic REPS learns one 42-dimensional parameter vector for all three shots from the target's
start position (:class:`~torchreps.envs.sequential_hockey.EpisodicSequentialHockey`). Both
start from the demonstration shot with the task's exploration noise; after every update the
greedy policy is evaluated on ``--test-episodes`` fresh episodes (mean return: zone 0–3 plus
the per-shot penalties; the optimum is 3).

    python scripts/sequential_hockey_comparison.py            # 1,500 episodes each, ~5 min
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
import tyro
from tqdm import tqdm

import torchreps
from torchreps import envs
from torchreps.envs.sequential_hockey import EpisodicSequentialHockey
from torchreps.policies import GaussianGating, HierarchicalPolicy, LinearGaussianPolicy


@dataclasses.dataclass
class Args:
    iterations: int = 30
    """updates of each learner"""
    episodes: int = 50
    """episodes per update (the paper's 1,500 episodes = 30 × 50)"""
    options: int = 5
    """initial options per shot of time-indexed HiREPS"""
    epsilon: float = 0.5
    """KL bound per update"""
    history: int = 2
    """iterations whose samples are reused"""
    test_episodes: int = 100
    seed: int = 0
    out: str = "results/sequential_hockey"


def shot_policies(task, options: int, seed: int) -> list[HierarchicalPolicy]:
    """Per shot: options around the demonstration (spread of one exploration std), each with
    the task's exploration std, gating Gaussians of 1 m over the table."""
    g = torch.Generator().manual_seed(seed)
    std = task.exploration_std()
    lo, hi = (torch.tensor(b, dtype=torch.float64) for b in (task.context_low, task.context_high))
    policies = []
    for _ in range(task.horizon):
        z = torch.randn(options, task.param_dim, generator=g, dtype=torch.float64)
        means = task.initial_params() + std * z
        opts = [LinearGaussianPolicy.with_std(2, task.param_dim, m, std) for m in means]
        gating = GaussianGating(2, options, means=((lo + hi) / 2).expand(options, 2),
                                init_std=1.0)  # fmt: skip
        policies.append(HierarchicalPolicy(2, task.param_dim, gating=gating, options=opts))
    return policies


def main(args: Args) -> dict:
    task = envs.make("sequential-hockey")
    episodic_task = EpisodicSequentialHockey(task)
    test_g = 12345
    seq = torchreps.SequentialHiREPS(
        2, task.param_dim, task.horizon, epsilon=args.epsilon, history=args.history,
        policies=shot_policies(task, args.options, args.seed),
    )  # fmt: skip
    epi = torchreps.ContextualREPS(
        2, episodic_task.param_dim, epsilon=args.epsilon, history=args.history,
        init_mean=episodic_task.initial_params(), init_std=episodic_task.exploration_std(),
    )  # fmt: skip
    test_contexts = task.sample_contexts(args.test_episodes, torch.Generator().manual_seed(test_g))

    def seq_score() -> float:
        out = seq.run_episodes(task, args.test_episodes, torch.Generator().manual_seed(test_g),
                               explore=False)  # fmt: skip
        return float(out["returns"].mean())

    def epi_score() -> float:
        return float(episodic_task.evaluate(test_contexts, epi.policy.mean(test_contexts)).mean())

    g = torch.Generator().manual_seed(args.seed)
    curves = {"episodes": [0], "time-indexed HiREPS": [seq_score()],
              "episodic REPS (42 parameters)": [epi_score()]}  # fmt: skip
    for it in tqdm(range(args.iterations), desc="sequential hockey", unit="update"):
        ep = seq.run_episodes(task, args.episodes, g)
        seq.tell(ep["contexts"], ep["params"], ep["rewards"], ep["next_contexts"],
                 ep["final_rewards"])  # fmt: skip
        epi.step(episodic_task, args.episodes, g)
        curves["episodes"].append((it + 1) * args.episodes)
        curves["time-indexed HiREPS"].append(seq_score())
        curves["episodic REPS (42 parameters)"].append(epi_score())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "curves.json").write_text(json.dumps({"args": dataclasses.asdict(args),
                                                 "curves": curves}, indent=1))  # fmt: skip
    summary = {"bench": "sequential_hockey", "episodes": curves["episodes"][-1],
               "hireps": round(curves["time-indexed HiREPS"][-1], 3),
               "episodic_reps": round(curves["episodic REPS (42 parameters)"][-1], 3),
               "initial": round(curves["time-indexed HiREPS"][0], 3)}  # fmt: skip
    print(f"after {summary['episodes']} episodes (greedy policies, {args.test_episodes} test "
          f"episodes; optimum 3): time-indexed HiREPS {summary['hireps']}, episodic REPS "
          f"{summary['episodic_reps']} (initial {summary['initial']})")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
