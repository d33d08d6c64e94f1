"""Benchmark: contextual REPS dual (torchreps) against a plain scipy L-BFGS-B solution.

For N ∈ {1e3, 1e5, 1e6} samples and F ∈ {1, 10, 50} features (RBF features of 3-D contexts, as
contextual REPS uses them, and independent Gaussian columns, the easy case for L-BFGS), both
solvers get the same returns and features. The scipy baseline is what one would write by hand:
numpy dual with its analytic gradient, returns divided by their spread, L-BFGS-B on (η, θ) with
η ≥ 1e-10, tight tolerances.
Prints wall times (best of ``--repeats`` calls, or of as many as fit in one second), their
ratio and the achieved |KL − ε|/ε of both, then one JSON line.

    python scripts/bench/bench_duals.py            # full grid
    python scripts/bench/bench_duals.py --quick    # N ≤ 1e5
    python scripts/bench/bench_duals.py --no-hireps  # only the contextual REPS dual
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
import torch
import tyro
from scipy.optimize import minimize
from scipy.special import logsumexp

from torchreps.duals import solve_creps
from torchreps.features import RBFFeatures


@dataclass
class Args:
    epsilon: float = 0.5
    """KL bound"""
    repeats: int = 5
    """timing repeats per configuration and solver (best is reported); 3 for N = 1e6"""
    quick: bool = False
    """skip N = 1e6"""
    hireps: bool = True
    """also run scripts/bench/bench_hireps.py (HiREPS N = 1e4, O ∈ {1, 15}; sequential K = 3)"""
    scipy_budget: float = 120.0
    """wall-time budget of one scipy solve (s); a capped solve reports the KL it reached"""
    seed: int = 0


def make_problem(n: int, f: int, seed: int, kind: str = "rbf") -> tuple[torch.Tensor, torch.Tensor]:
    """Returns of a smooth contextual objective with noise, and F features of 3-D contexts.

    ``kind="rbf"``: a constant and F − 1 Gaussian RBFs centred at sample contexts with the median
    bandwidth — what contextual REPS is used with (correlated, ill-conditioned features).
    ``kind="gaussian"``: a constant and F − 1 independent standard-normal columns — the best case
    for a quasi-Newton method (well-conditioned, nearly orthogonal features).
    """
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, 3, generator=g, dtype=torch.float64)
    returns = -4.0 * ((s - 0.5) ** 2).sum(1) + torch.sin(6.0 * s[:, 0])
    returns = returns + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    if f == 1:
        return returns, torch.ones(n, 1, dtype=torch.float64)
    if kind == "rbf":
        return returns, RBFFeatures(n_centers=f - 1, seed=seed).fit(s)(s)
    rest = torch.randn(n, f - 1, generator=g, dtype=torch.float64)
    return returns + 0.3 * rest[:, 0], torch.cat([torch.ones(n, 1, dtype=torch.float64), rest], 1)


def scipy_creps(
    returns: np.ndarray, phi: np.ndarray, epsilon: float, time_budget: float = 120.0
) -> tuple[float, float]:
    """Plain numpy/scipy solution; returns (η, achieved KL). Stops after ``time_budget`` s."""
    n = len(returns)
    r = (returns - returns.max()) / (returns.std() or 1.0)
    phi_hat = phi.mean(0)
    log_n = math.log(n)

    def dual(x):
        eta, theta = x[0], x[1:]
        z = (r - phi @ theta) / eta
        lse = logsumexp(z) - log_n
        p = np.exp(z - log_n - lse)
        value = eta * epsilon + theta @ phi_hat + eta * lse
        grad = np.concatenate([[epsilon + lse - p @ z], phi_hat - phi.T @ p])
        return value, grad

    x0 = np.concatenate([[1.0], np.zeros(phi.shape[1])])
    bounds = [(1e-10, None)] + [(None, None)] * phi.shape[1]
    start = time.perf_counter()

    def budget(intermediate_result):  # stop (and report the KL reached) after time_budget s
        if time.perf_counter() - start > time_budget:
            raise StopIteration

    res = minimize(
        dual,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        callback=budget,
        options={"ftol": 1e-13, "gtol": 1e-9, "maxiter": 100_000},
    )
    eta, theta = res.x[0], res.x[1:]
    z = (r - phi @ theta) / eta
    log_p = z - logsumexp(z)
    kl = float(np.exp(log_p) @ (log_p + log_n))
    return float(eta), kl


def best_time(fn, args: tuple, repeats: int, budget: float = math.inf, fill: float = 1.0):
    """Best wall time of at least ``repeats`` calls, and the last output. Fast calls are repeated
    until ``fill`` seconds have been spent (at most 200 calls): on a shared machine the best of
    many is what estimates the cost, not the luck of five. A call that takes longer than
    ``budget`` seconds (a capped baseline) is not repeated."""
    # Let the other library's idle worker threads stop spinning first (OpenMP and OpenBLAS
    # busy-wait for a while after a parallel region and would steal the cores of this one).
    time.sleep(0.3)
    best, out, spent, calls = math.inf, None, 0.0, 0
    while calls < repeats or (spent < fill and calls < 200):
        t0 = time.perf_counter()
        out = fn(*args)
        elapsed = time.perf_counter() - t0
        best, spent, calls = min(best, elapsed), spent + elapsed, calls + 1
        if best >= budget:
            break
    return best, out


def main(args: Args) -> None:
    sizes = [1_000, 100_000] + ([] if args.quick else [1_000_000])
    solve_creps(*make_problem(100, 3, 0), args.epsilon)  # warm-up (first autograd call)
    figures: dict[str, float | str] = {"bench": "duals"}
    header = (
        f"{'features':>8} {'N':>9} {'F':>3} | {'torchreps s':>11} {'scipy s':>9} "
        f"{'speedup':>8} | {'|KL-eps|/eps ours':>17} {'scipy':>9}"
    )
    print(f"torch threads: {torch.get_num_threads()}")
    print(header)
    for kind in ("rbf", "gaussian"):
        for n in sizes:
            for f in (1, 10, 50):
                if kind == "gaussian" and f == 1:
                    continue  # F = 1 is the constant feature only: identical to the rbf row
                returns, phi = make_problem(n, f, args.seed, kind)
                reps = 3 if n >= 1_000_000 else args.repeats
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    t_ours, res = best_time(solve_creps, (returns, phi, args.epsilon), reps)
                baseline_args = (returns.numpy(), phi.numpy(), args.epsilon, args.scipy_budget)
                t_scipy, (_, kl_scipy) = best_time(
                    scipy_creps, baseline_args, reps, budget=args.scipy_budget
                )
                err_ours = abs(res.kl - args.epsilon) / args.epsilon
                err_scipy = abs(kl_scipy - args.epsilon) / args.epsilon
                speedup = t_scipy / t_ours
                print(
                    f"{kind:>8} {n:>9} {f:>3} | {t_ours:>11.4f} {t_scipy:>9.4f} "
                    f"{speedup:>7.2f}x | {err_ours:>17.2e} {err_scipy:>9.2e}"
                )
                key = f"{kind}_n{n:.0e}_f{f}".replace("+0", "").replace("+", "")
                figures[f"speedup_{key}"] = round(speedup, 3)
                figures[f"kl_relerr_{key}"] = float(f"{err_ours:.3e}")
                figures[f"scipy_kl_relerr_{key}"] = float(f"{err_scipy:.3e}")
    if args.hireps:
        import bench_hireps  # the sibling script (its folder is on sys.path when run as a script)

        print()
        threads = torch.get_num_threads()
        hireps = bench_hireps.run(bench_hireps.Args(threads=threads, seed=args.seed))
        torch.set_num_threads(threads)
        figures.update({k: v for k, v in hireps.items() if k != "bench"})
    print(json.dumps(figures))


if __name__ == "__main__":
    main(tyro.cli(Args))
