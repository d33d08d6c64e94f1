"""Benchmark of the HiREPS and time-indexed HiREPS duals against scipy on the same duals.

Reads top to bottom: arguments, a synthetic problem generator (contexts, returns, features,
responsibilities with exact zeros), an independent numpy/scipy L-BFGS-B solution of the same dual
(analytic gradient, bounds η ≥ 1e-8, ξ ≥ 0), then for HiREPS with O ∈ {1, 15} and for the
sequential dual with K = 3 the median time per solve of both and the constraints they achieve
(|KL − ε|/ε, entropy against κ, feature mismatch). The last line printed is one JSON object with
every figure: ``{"bench": "hireps", ...}``.

    python scripts/bench/bench_hireps.py
    python scripts/bench/bench_hireps.py --n 100000 --repeats 1
"""

from __future__ import annotations

import json
import math
import statistics
import time
from dataclasses import dataclass

import numpy as np
import torch
import tyro
from scipy.optimize import minimize
from scipy.special import logsumexp

from torchreps.duals import responsibility_entropy, solve_hireps, solve_sequential_hireps


@dataclass
class Args:
    n: int = 10_000
    """samples N per step"""
    options: tuple[int, ...] = (1, 15)
    """numbers of options O for the HiREPS dual"""
    steps: int = 3
    """decision steps K of the sequential dual"""
    sequential_options: int = 5
    """options per step of the sequential dual"""
    epsilon: float = 0.5
    """KL bound ε"""
    entropy_fraction: float = 0.8
    """κ = entropy_fraction × the entropy of the responsibilities"""
    repeats: int = 3
    """timed solves per configuration (the median is reported)"""
    threads: int = 1
    """torch intra-op threads"""
    seed: int = 0


# -- problems --------------------------------------------------------------------------------------
def features_of(s: torch.Tensor) -> torch.Tensor:
    """Quadratic features with cross terms of a 3-D context: F = 10."""
    i, j = torch.triu_indices(3, 3)
    return torch.cat([torch.ones(len(s), 1, dtype=s.dtype), s, s[:, i] * s[:, j]], 1)


def responsibilities(n: int, o: int, g: torch.Generator) -> torch.Tensor:
    resp = torch.softmax(2.0 * torch.randn(n, o, generator=g, dtype=torch.float64), 1)
    if o > 1:  # a fifth of the samples assigned hard to one option: exact zeros
        resp[: n // 5] = 0.0
        resp[torch.arange(n // 5), torch.randint(o, (n // 5,), generator=g)] = 1.0
    return resp


def hireps_problem(n: int, o: int, g: torch.Generator):
    s = torch.rand(n, 3, generator=g, dtype=torch.float64)
    returns = -((s - 0.4) ** 2).sum(1) + 0.3 * torch.randn(n, generator=g, dtype=torch.float64)
    return returns, features_of(s), responsibilities(n, o, g)


def sequential_problem(k: int, n: int, o: int, g: torch.Generator):
    s = torch.zeros(k + 1, n, 3, dtype=torch.float64)
    s[0] = torch.rand(n, 3, generator=g, dtype=torch.float64)
    omega = torch.randn(k, n, 3, generator=g, dtype=torch.float64)
    for step in range(k):
        s[step + 1] = (
            s[step] + 0.3 * omega[step] + 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)
        )
    rewards = -0.1 * (omega**2).sum(-1)
    final = -((s[-1] - 1.0) ** 2).sum(-1)
    features = torch.stack([features_of(s[step]) for step in range(k)])
    resp = torch.stack([responsibilities(n, o, g) for _ in range(k)])
    return rewards, features, final, resp


# -- the independent scipy solution of the same dual ----------------------------------------
def scipy_sequential(rewards, features, final, resp, epsilon, kappa):
    """L-BFGS-B over (η_k, ξ_k, θ_k) of the joint dual (K = 1: HiREPS), numpy, analytic gradient.

    Returns the weights `K x N x O`. Returns are shifted by their maximum and divided by their
    spread (the dual is exactly invariant to this), as any careful implementation would do.
    """
    r = rewards.numpy().copy()
    r[-1] += final.numpy()
    phi, p_tilde = features.numpy(), resp.numpy()
    k_steps, n, f = phi.shape
    r = (r - r.max()) / (r.std() or 1.0)
    mask = p_tilde > 0
    logp = np.where(mask, np.log(np.where(mask, p_tilde, 1.0)), 0.0)
    kap = np.asarray(kappa, dtype=np.float64)
    bounded = np.isfinite(kap)
    kap_used = np.where(bounded, kap, 0.0)
    phi_hat = phi[0].mean(0)

    def parts(x):
        eta, xi, theta = x[:k_steps], x[k_steps : 2 * k_steps], x[2 * k_steps :].reshape(k_steps, f)
        adv = r - np.einsum("knf,kf->kn", phi, theta)
        adv[:-1] += np.einsum("knf,kf->kn", phi[1:], theta[1:])
        u = xi[:, None, None] * logp + adv[..., None]
        z = np.where(mask, -math.log(n) + logp + u / eta[:, None, None], -np.inf)
        return eta, xi, theta, u, z

    def dual(x):
        eta, xi, theta, u, z = parts(x)
        lse = logsumexp(z.reshape(k_steps, -1), axis=1)
        p = np.exp(z - lse[:, None, None])
        value = theta[0] @ phi_hat + (eta * epsilon + xi * kap_used + eta * lse).sum()
        d_eta = epsilon + lse - (p * u).sum((1, 2)) / eta
        d_xi = np.where(bounded, kap_used + (p * logp).sum((1, 2)), 0.0)
        ps = p.sum(2)
        d_theta = -np.einsum("kn,knf->kf", ps, phi)
        d_theta[0] += phi_hat
        d_theta[1:] += np.einsum("kn,knf->kf", ps[:-1], phi[1:])
        return value, np.concatenate([d_eta, d_xi, d_theta.ravel()])

    x0 = np.concatenate([np.ones(k_steps), np.zeros(k_steps), np.zeros(k_steps * f)])
    xi_bounds = [(0.0, None) if b else (0.0, 0.0) for b in bounded]
    bounds = [(1e-8, None)] * k_steps + xi_bounds + [(None, None)] * (k_steps * f)
    res = minimize(
        dual,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 20000, "maxfun": 40000},
    )
    z = parts(res.x)[4]
    lse = logsumexp(z.reshape(k_steps, -1), axis=1)
    return torch.from_numpy(np.exp(z - lse[:, None, None]))


# -- what a solution achieves, from its weights alone ---------------------------------------
def achieved(weights, features, resp, epsilon, kappa):
    """Per step: |KL − ε|/ε, entropy − κ (≤ 0 is feasible), worst feature mismatch (Eq. 14)."""
    k_steps, n, _ = weights.shape
    p, log_ref = weights, torch.log(resp / n)
    support = p > 0
    kl = torch.where(support, p * (torch.log(p.clamp_min(1e-300)) - log_ref), 0.0).sum((1, 2))
    ent = -torch.where(support, p * torch.log(resp.clamp_min(1e-300)), 0.0).sum((1, 2))
    ps = p.sum(2)
    gaps = [(ps[0] @ features[0] - features[0].mean(0)).abs().max()]
    gaps += [(ps[k - 1] @ features[k] - ps[k] @ features[k]).abs().max() for k in range(1, k_steps)]
    kap = torch.as_tensor(kappa, dtype=torch.float64).expand(k_steps)
    return {
        "kl_rel_err": float(((kl - epsilon).abs() / epsilon).max()),
        "entropy_excess": float((ent - kap).max()) if torch.isfinite(kap).all() else None,
        "feature_err": float(torch.stack(gaps).max()),
    }


def timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def run(args: Args) -> dict:
    """Run the benchmark, print its table and return its figures."""
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(args.seed)
    rows, figures = [], {"bench": "hireps", "n": args.n}
    solve_hireps(*hireps_problem(200, 2, g), args.epsilon, 0.5)  # warm-up (first-call overheads)

    for o in args.options:
        returns, phi, resp = hireps_problem(args.n, o, g)
        kappa = args.entropy_fraction * float(responsibility_entropy(resp)) if o > 1 else math.inf

        def ours_solve(returns=returns, phi=phi, resp=resp, kappa=kappa):
            return solve_hireps(returns, phi, resp, args.epsilon, kappa)

        def scipy_solve(returns=returns, phi=phi, resp=resp, kappa=kappa):
            zeros = torch.zeros(args.n, dtype=torch.float64)
            return scipy_sequential(
                returns[None], phi[None], zeros, resp[None], args.epsilon, [kappa]
            )

        t_ours, res = timed(ours_solve, args.repeats)
        t_scipy, p_scipy = timed(scipy_solve, args.repeats)
        ours = achieved(res.weights[None], phi[None], resp[None], args.epsilon, kappa)
        ref = achieved(p_scipy, phi[None], resp[None], args.epsilon, kappa)
        rows.append((f"HiREPS O={o}", t_ours, t_scipy, ours, ref, res.iterations, res.xi))
        figures[f"hireps_o{o}_time_s"] = t_ours
        figures[f"hireps_o{o}_scipy_time_s"] = t_scipy
        figures[f"hireps_o{o}_speedup"] = t_scipy / t_ours
        figures[f"hireps_o{o}_kl_rel_err"] = ours["kl_rel_err"]
        figures[f"hireps_o{o}_scipy_kl_rel_err"] = ref["kl_rel_err"]
        figures[f"hireps_o{o}_entropy_excess"] = ours["entropy_excess"]
        figures[f"hireps_o{o}_feature_err"] = ours["feature_err"]
        figures[f"hireps_o{o}_converged"] = res.converged

    rewards, phi, final, resp = sequential_problem(args.steps, args.n, args.sequential_options, g)
    kappa = args.entropy_fraction * torch.stack([responsibility_entropy(r) for r in resp])
    t_ours, res = timed(
        lambda: solve_sequential_hireps(rewards, phi, final, resp, args.epsilon, kappa),
        args.repeats,
    )
    t_scipy, p_scipy = timed(
        lambda: scipy_sequential(rewards, phi, final, resp, args.epsilon, kappa.tolist()),
        args.repeats,
    )
    ours = achieved(res.weights, phi, resp, args.epsilon, kappa)
    ref = achieved(p_scipy, phi, resp, args.epsilon, kappa)
    rows.append(
        (
            f"sequential K={args.steps} O={args.sequential_options}",
            t_ours,
            t_scipy,
            ours,
            ref,
            res.iterations,
            [round(float(x), 4) for x in res.xi],
        )
    )
    key = f"sequential_k{args.steps}"
    figures.update(
        {
            f"{key}_time_s": t_ours,
            f"{key}_scipy_time_s": t_scipy,
            f"{key}_speedup": t_scipy / t_ours,
            f"{key}_kl_rel_err": ours["kl_rel_err"],
            f"{key}_scipy_kl_rel_err": ref["kl_rel_err"],
            f"{key}_entropy_excess": ours["entropy_excess"],
            f"{key}_scipy_entropy_excess": ref["entropy_excess"],
            f"{key}_feature_err": ours["feature_err"],
            f"{key}_scipy_feature_err": ref["feature_err"],
            f"{key}_converged": res.converged,
        }
    )

    print(
        f"N = {args.n}, ε = {args.epsilon}, κ = {args.entropy_fraction} × entropy, "
        f"{args.threads} thread(s), median of {args.repeats}"
    )
    head = (
        f"{'dual':<22}{'torchreps s':>12}{'scipy s':>10}{'speedup':>9}{'|KL-ε|/ε':>11}"
        f"{'scipy':>10}{'H-κ':>10}{'scipy':>10}{'feat err':>10}{'scipy':>10}{'iters':>7}  ξ"
    )
    print(head)
    print("-" * len(head))
    for name, t1, t2, a, b, it, xi in rows:
        fmt = lambda v: "   -" if v is None else f"{v:.1e}"  # noqa: E731
        print(
            f"{name:<22}{t1:>12.3f}{t2:>10.3f}{t2 / t1:>9.1f}{a['kl_rel_err']:>11.1e}"
            f"{b['kl_rel_err']:>10.1e}{fmt(a['entropy_excess']):>10}{fmt(b['entropy_excess']):>10}"
            f"{a['feature_err']:>10.1e}{b['feature_err']:>10.1e}{it:>7}  {xi}"
        )
    return figures


def main(args: Args) -> None:
    print(json.dumps(run(args)))


if __name__ == "__main__":
    main(tyro.cli(Args))
