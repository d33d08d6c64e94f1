"""Per-update diagnostics of contextual REPS's weighted ML step: where the entropy goes.

    python scripts/bench/bench_reps_collapse.py --task lq --seeds 0 1 2
    python scripts/bench/bench_reps_collapse.py --task hockey --seeds 0 --estimate guarded
    python scripts/bench/bench_reps_collapse.py --task hockey --seeds 0 --project
    python scripts/bench/bench_reps_collapse.py --task lq --seeds 2 --step-size-control none

Tasks: ``lq`` and ``hockey`` as in ``_reps_probe.py`` (the learners' 6-D linear-quadratic
collapse test, 120 × 60; the CLI's hockey, 25 × 50); ε = 0.5, history 1.

Per update (contextual REPS's dual on the batch, then the weighted ML fit): the fit's KL from
the old policy, E_s KL(π_fit ‖ π_old) over the batch's contexts, split into its mean and
covariance parts (before the trust-region projection where ``--project``), the entropy change,
the effective sample size 1/Σ w̃², the Satterthwaite degrees of freedom ν of the
leverage-corrected scatter and the entropy the sampling noise alone takes per update,
d(d + 1)/(4ν) to second order (:func:`torchreps.policies.weighted_fit.weighted_residual_
covariance`). After the run: the regret of the mean relative to the initial one (``lq``) or
the greedy policy's metrics on the CLI's 100 held-out contexts (``hockey``). Prints per seed
the averages over the first 5 updates and over the rest, then one JSON line (the same per seed).
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field

import torch
import tyro
from _reps_probe import run_probed

from torchreps.policies.weighted_fit import weighted_residual_covariance


@dataclass
class Args:
    task: str = "lq"
    """lq (6-D linear-quadratic) or hockey"""
    seeds: list[int] = field(default_factory=lambda: [0])
    iterations: int | None = None
    """updates (default: 120 for lq, 25 for hockey)"""
    samples: int | None = None
    """episodes per update (default: 60 for lq, 50 for hockey)"""
    estimate: str = "reliability"
    """covariance_estimate of the policy"""
    entropy_loss_bound: float | None = None
    project: bool = False
    """project the fit onto the dual's trust region"""
    step_size_control: str = "path"
    """step_size_control of the learner ("none": the seed paper's update)"""


def entropy_budget(task, old, new, contexts, params, weights) -> dict:
    """The fit's KL from the old policy split into mean and covariance parts, its entropy
    change, the ESS and the sampling noise's share of the entropy (the module docstring)."""
    w = weights / weights.sum()
    X = torch.cat([torch.ones_like(w)[:, None], old._contexts(contexts)], 1)
    d = old.param_dim
    eye = torch.eye(d, dtype=w.dtype)
    _, _, nu = weighted_residual_covariance(X, w, None, (X.T * w) @ X, eye, "leverage", scatter=eye)
    cov_part = 0.5 * float(
        torch.cholesky_solve(new.cov, old.scale_tril).diagonal().sum()
        - d
        + torch.logdet(old.cov)
        - torch.logdet(new.cov)
    )
    kl = float(new.kl(old, contexts))
    return {
        "fit_kl": kl,
        "fit_kl_mean": kl - cov_part,
        "fit_kl_cov": cov_part,
        "entropy_change": float(new.entropy() - old.entropy()),
        "ess": float(1.0 / (w @ w)),
        "nu": nu,
        "noise_entropy_loss": d * (d + 1) / (4.0 * nu),
    }


def run_seed(args: Args, seed: int) -> dict:
    options = {
        "covariance_estimate": args.estimate,
        "entropy_loss_bound": args.entropy_loss_bound,
        "project_onto_trust_region": args.project,
        "step_size_control": args.step_size_control,
    }
    return run_probed(args.task, seed, options, entropy_budget, args.iterations, args.samples)


def main(args: Args) -> dict:
    torch.set_num_threads(1)
    out = {"args": vars(args), "seeds": []}
    for seed in args.seeds:
        res = run_seed(args, seed)
        summary = {"seed": seed, "final": res["final"], "entropy": res["updates"][-1]["entropy"]}
        out["seeds"].append(summary)
        for label, rows in (("first 5", res["updates"][:5]), ("rest", res["updates"][5:])):
            if not rows:
                continue
            mean = {k: statistics.mean(r[k] for r in rows) for k in rows[0]}
            summary[label] = mean
            print(
                f"seed {seed} {label}: fit KL {mean['fit_kl']:.2f} (mean {mean['fit_kl_mean']:.2f}"
                f", cov {mean['fit_kl_cov']:.2f}), policy KL {mean['policy_kl']:.2f}, "
                f"ΔH(fit) {mean['entropy_change']:+.2f}, noise loss "
                f"{mean['noise_entropy_loss']:.2f}, ESS {mean['ess']:.1f}, ν {mean['nu']:.1f}"
            )
        print(f"seed {seed}: final {res['final']}, entropy {res['updates'][-1]['entropy']:.1f}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
