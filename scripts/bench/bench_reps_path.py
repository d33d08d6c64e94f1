"""Is the mean of contextual REPS still travelling when its covariance shrinks? Whitened mean
steps and their evolution path, per update.

    python scripts/bench/bench_reps_path.py --task lq --seeds 0 1 2 --out lq.json
    python scripts/bench/bench_reps_path.py --task hockey --seeds 0 1 2 --out hockey.json

Tasks as in ``_reps_probe.py`` (``lq``: the 6-D ω, 2-D context linear-quadratic task,
120 updates of 60 samples; ``hockey``: the CLI's contextual REPS, 25 updates of 50 episodes;
ε = 0.5). Per update, with w̃ the normalised REPS weights, r_i = ω_i − μ_old(s_i) the samples'
offsets from the old mean and ESS = 1/Σ w̃²:

* ``z``: sqrt(ESS) Σ_old^{-1/2} Σ_i w̃_i r_i, the whitened step of the mean at the weighted
  centre of the contexts s̄ = Σ w̃_i s_i (for a linear mean μ_new(s̄) − μ_old(s̄) = Σ w̃_i r_i
  without ridge). For weights independent of the exploration noise z ~ N(0, I_d) exactly;
* ``Z``: the whole coefficient step in centred features x = [1, ψ(s) − ψ̄], whitened by its
  noise covariance (K ⊗ Σ_old, K = G⁻¹XᵀW²XG⁻¹): N(0, I) in (1 + F) d dimensions likewise;
* the entropy, the ESS and (``lq``) the regret of the mean relative to the initial one and the
  whitened distance of the old mean at s̄ from the optimum, ‖Σ_old^{-1/2}(ω*(s̄) − μ_old(s̄))‖.

The JSON holds the per-update vectors; evolution paths with any constant are computed from them
(``--summary`` prints them for the CMA-ES constant c_σ = (ESS + 2)/(d + ESS + 5) and c = 0.3).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import torch
import tyro
from _reps_probe import run_probed

from torchreps.learners.step_size import whitened_mean_step


@dataclass
class Args:
    task: str = "lq"
    seeds: list[int] = field(default_factory=lambda: [0])
    iterations: int | None = None
    samples: int | None = None
    options: dict[str, str] = field(default_factory=dict)
    """learner options as name value pairs, e.g. ``--options step_size_control path``"""
    out: str = "path.json"


def _parse(value: str):
    if value in ("True", "False"):
        return value == "True"
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


def _sym_inv_sqrt(m: torch.Tensor) -> torch.Tensor:
    evals, evecs = torch.linalg.eigh(0.5 * (m + m.mT))
    return (evecs * evals.clamp_min(1e-300).rsqrt()) @ evecs.mT


def whitened_steps(old, contexts, params, weights):
    """(z, Z, ESS) of one update from the old policy and the REPS weights."""
    mean = old.mean(contexts)
    z, ess = whitened_mean_step(mean, old.cov, params, weights)  # what the learner uses
    w = weights / weights.sum()
    r = params - mean
    root = _sym_inv_sqrt(old.cov)
    psi = old._contexts(contexts)
    X = torch.cat([torch.ones_like(w)[:, None], psi - w @ psi], 1)
    G = (X.T * w) @ X
    g_inv = torch.linalg.pinv(G, hermitian=True)
    step = g_inv @ ((X.T * w) @ r)  # (1 + F) x d
    K = g_inv @ ((X.T * w**2) @ X) @ g_inv
    Z = _sym_inv_sqrt(K) @ step @ root
    return z, Z.reshape(-1), ess


def mean_steps(task, old, new, contexts, params, weights) -> dict:
    """z, Z and the ESS of the update; on ``lq`` the whitened gap to the optimum at s̄."""
    z, Z, ess = whitened_steps(old, contexts, params, weights)
    out = {"z": z.tolist(), "Z": Z.tolist(), "ess": ess}
    if hasattr(task, "optimal_params"):
        w = weights / weights.sum()
        s_bar = (w @ contexts)[None]
        gap = task.optimal_params(s_bar)[0] - old.mean(s_bar)[0]
        out["gap"] = float(torch.linalg.vector_norm(_sym_inv_sqrt(old.cov) @ gap))
    return out


def run_seed(args: Args, seed: int) -> dict:
    options = {k: _parse(v) for k, v in args.options.items()}
    return run_probed(args.task, seed, options, mean_steps, args.iterations, args.samples)


def main(args: Args) -> None:
    torch.set_num_threads(1)
    out = {"args": vars(args), "seeds": []}
    for seed in args.seeds:
        res = run_seed(args, seed)
        out["seeds"].append(res)
        print(seed, res["final"], flush=True)
        with open(args.out, "w") as f:
            json.dump(out, f)


if __name__ == "__main__":
    main(tyro.cli(Args))
