"""Benchmark of the GP forward models: hyperparameter fit time and batched trajectory sampling.

Reads top to bottom: arguments, a synthetic system (6 inputs → 4 outputs), the fit timings for
each N, one fit against the plain GPyTorch recipe (the same batch ARD-SE GP on the same
standardised data, Adam × 100 on ``ExactMarginalLogLikelihood``) with both models' held-out
error, then M × L trajectories of T steps sampled in one batched call per step against a naive
loop over single trajectories on the same model, in the same run. The last line printed is one
JSON object with every figure: ``{"bench": "models", ...}``.

    python scripts/bench/bench_models.py                 # defaults of the issue
    python scripts/bench/bench_models.py --device cuda   # on a GPU
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass

import gpytorch
import torch
import tyro

from torchreps.models import GPForwardModel, sample_trajectories
from torchreps.warnings import ConvergenceWarning, NumericalWarning


@dataclass
class Args:
    fit_sizes: tuple[int, ...] = (200, 1000, 3000)
    """numbers of training points N for the fit timings"""
    fit_max_iter: int = 100
    """L-BFGS iterations per fit (a full fit may stop earlier at its tolerance)"""
    full_fit_limit: int = 1000
    """largest N fitted to completion; larger N run `large_fit_iter` iterations and the full
    fit time is extrapolated from the time per evaluation (said so in the output)"""
    large_fit_iter: int = 2
    """L-BFGS iterations actually run for N above `full_fit_limit`"""
    subset_points: int = 1000
    """also time fits whose θ comes from this many points for larger N (0: skip)"""
    warm_refit_iter: int = 10
    """then refit on all N warm-started from the subset θ, up to this many iterations (0: skip)"""
    baseline_points: int = 700
    """N of the fit against the plain GPyTorch recipe (0: skip)"""
    baseline_iter: int = 100
    """Adam iterations of the GPyTorch recipe"""
    baseline_lr: float = 0.1
    """Adam learning rate of the GPyTorch recipe"""
    test_points: int = 2000
    """held-out points for the error of both fits"""
    pairs: int = 500
    """M artificial (s, ω) pairs"""
    samples_per_pair: int = 20
    """L trajectories per pair"""
    horizon: int = 50
    """T prediction steps per trajectory"""
    sampler_train_points: int = 200
    """N of the one-step model used for trajectory sampling"""
    naive_trajectories: int = 20
    """trajectories timed in the naive per-trajectory loop (extrapolated to M·L)"""
    threads: int = 1
    """torch intra-op threads (1 avoids contention on shared cores)"""
    device: str = "cpu"
    seed: int = 0


def system(X: torch.Tensor) -> torch.Tensor:
    """A damped puck pushed by a static input: [p (2), v (2)], u (2) → next [p, v]."""
    dt = 0.05
    p, v, u = X[:, :2], X[:, 2:4], X[:, 4:6]
    v_next = v * math.exp(-0.8 * dt) + dt * torch.tanh(u)
    return torch.cat([p + dt * v, v_next], -1)


def make_data(n: int, g: torch.Generator, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    X = torch.rand(n, 6, generator=g, dtype=torch.float64) * 2 - 1
    Y = system(X) + 1e-3 * torch.randn(n, 4, generator=g, dtype=torch.float64)
    return X.to(device), Y.to(device)


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_fit(model: GPForwardModel, X: torch.Tensor, Y: torch.Tensor, args: Args) -> dict:
    """Fits once and returns the wall time and the optimiser's counts."""
    sync(args.device)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NumericalWarning)
        result = model.fit(X, Y)
    sync(args.device)
    seconds = time.perf_counter() - start
    return {
        "fit_s": seconds,
        "iterations": result.iterations,
        "evaluations": result.evaluations,
        "s_per_eval": seconds / max(result.evaluations, 1),
        "converged": result.converged,
        # ConvergenceWarning (max_iter reached) subclasses NumericalWarning; count jitter only
        "jitter": any(
            issubclass(w.category, NumericalWarning)
            and not issubclass(w.category, ConvergenceWarning)
            for w in caught
        ),
        "extrapolated": False,
    }


class _RecipeGP(gpytorch.models.ExactGP):
    """GPyTorch's batch-independent multi-output recipe: one ARD-SE GP per output column."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor, likelihood) -> None:
        super().__init__(x, y, likelihood)
        batch = torch.Size([y.shape[0]])
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=x.shape[-1], batch_shape=batch),
            batch_shape=batch,
        )

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def recipe_fit(X, Y, X_test, args: Args) -> tuple[float, torch.Tensor, torch.Tensor]:
    """The plain GPyTorch recipe on the data GPForwardModel sees (differences Y − X[:, :4],
    inputs and targets standardised): Adam on the exact marginal likelihood. Returns the fit
    time and the predictive mean and variance (with noise) of y at ``X_test``, original units."""
    D = Y.shape[1]
    target = Y - X[:, :D]
    x_mu, x_sd = X.mean(0), X.std(0)
    y_mu, y_sd = target.mean(0), target.std(0)
    train_x = ((X - x_mu) / x_sd).expand(D, *X.shape)
    train_y = ((target - y_mu) / y_sd).mT.contiguous()
    sync(args.device)
    start = time.perf_counter()
    likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([D]))
    gp = _RecipeGP(train_x, train_y, likelihood).to(X)
    gp.train()
    likelihood.train()
    optimizer = torch.optim.Adam(gp.parameters(), lr=args.baseline_lr)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, gp)
    for _ in range(args.baseline_iter):
        optimizer.zero_grad()
        loss = -mll(gp(train_x), train_y).sum()
        loss.backward()
        optimizer.step()
    sync(args.device)
    seconds = time.perf_counter() - start
    gp.eval()
    likelihood.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var(False):
        test_x = ((X_test - x_mu) / x_sd).expand(D, *X_test.shape)
        pred = likelihood(gp(test_x))
        mean = pred.mean.mT * y_sd + y_mu + X_test[:, :D]
        var = pred.variance.mT * y_sd**2
    return seconds, mean, var


def held_out_error(mean, var, Y_test) -> dict:
    """RMSE and mean negative log predictive density (per output) on held-out points."""
    err = Y_test - mean
    nlpd = 0.5 * (err**2 / var + var.log() + math.log(2 * math.pi)).mean()
    return {"rmse": float(err.pow(2).mean().sqrt()), "nlpd": float(nlpd)}


def print_row(label: str, row: dict, note: str) -> None:
    if row["jitter"]:
        note += " (jitter added)"
    print(
        f"{label:>10} {row['fit_s']:>10.2f} {row['iterations']:>6} {row['evaluations']:>6} "
        f"{row['s_per_eval']:>8.3f}  {note}"
    )


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(args.seed)
    warnings.simplefilter("ignore", ConvergenceWarning)
    print(f"# torch {torch.__version__}, device {args.device}, threads {args.threads}, float64")
    print(f"# fits: 6 inputs, 4 outputs, L-BFGS up to {args.fit_max_iter} iterations\n")
    print(f"{'N':>10} {'fit [s]':>10} {'iters':>6} {'evals':>6} {'s/eval':>8}  note")
    common = {"predict_differences": True, "device": args.device}
    warm_up = make_data(50, torch.Generator().manual_seed(args.seed + 1), args.device)
    GPForwardModel(**common, max_iter=5).fit(*warm_up)  # one-time costs stay out of the table
    fits: dict[str, dict] = {}
    evals_of_full_fit = None
    for n in args.fit_sizes:
        X, Y = make_data(n, g, args.device)
        if n <= args.full_fit_limit:
            row = time_fit(GPForwardModel(**common, max_iter=args.fit_max_iter), X, Y, args)
            evals_of_full_fit = row["evaluations"]
            note = "converged" if row["converged"] else "max_iter"
        else:  # a few iterations, scaled to the evaluations the largest full fit needed
            row = time_fit(GPForwardModel(**common, max_iter=args.large_fit_iter), X, Y, args)
            evals = evals_of_full_fit or args.fit_max_iter
            row.update(measured_s=row["fit_s"], extrapolated=True)
            row["fit_s"] = row["s_per_eval"] * evals
            note = (
                f"EXTRAPOLATED: ran {row['evaluations']} evals ({row['measured_s']:.1f} s) "
                f"x {evals} evals of the largest full fit"
            )
        fits[str(n)] = row
        print_row(str(n), row, note)
        if args.subset_points and n > args.subset_points:
            model = GPForwardModel(
                **common, max_iter=args.fit_max_iter, max_fit_points=args.subset_points
            )
            row = time_fit(model, X, Y, args)
            fits[f"{n}_subset{args.subset_points}"] = row
            print_row(f"{n}/{args.subset_points}", row, "θ on a subset, posterior on all N")
            if args.warm_refit_iter:  # then all N, starting from that θ (an incremental refit)
                model.max_fit_points, model.max_iter = None, args.warm_refit_iter
                row = time_fit(model, X, Y, args)
                fits[f"{n}_warm_refit"] = row
                print_row(
                    f"{n} warm", row, f"refit on all N from the subset θ (≤ {model.max_iter} it)"
                )

    # ---------------------------------------------------------------- against GPyTorch's recipe
    baseline = None
    if args.baseline_points:
        n = args.baseline_points
        X, Y = make_data(n, g, args.device)
        X_test, Y_test = make_data(args.test_points, g, args.device)
        recipe_s, mean, var = recipe_fit(X, Y, X_test, args)
        recipe_err = held_out_error(mean, var, Y_test)
        model = GPForwardModel(**common, max_iter=args.fit_max_iter)
        ours = time_fit(model, X, Y, args)
        with torch.no_grad():
            ours_err = held_out_error(*model.predict(X_test), Y_test)
        baseline = {
            "points": n,
            "gpytorch_adam_s": round(recipe_s, 4),
            "gpytorch_adam_iter": args.baseline_iter,
            "gpytorch_adam_lr": args.baseline_lr,
            "gpytorch": recipe_err,
            "ours_s": round(ours["fit_s"], 4),
            "ours_evaluations": ours["evaluations"],
            "ours": ours_err,
            "speedup": round(recipe_s / ours["fit_s"], 2),
        }
        print(
            f"\n# fit of N = {n} against GPyTorch's recipe (Adam x {args.baseline_iter}, lr "
            f"{args.baseline_lr}); error on {args.test_points} held-out points"
        )
        print(f"{'fit':<26} {'time [s]':>9} {'RMSE':>10} {'NLPD':>8}")
        print(
            f"{'GPyTorch recipe (Adam)':<26} {recipe_s:>9.2f} {recipe_err['rmse']:>10.2e} "
            f"{recipe_err['nlpd']:>8.3f}"
        )
        print(
            f"{'GPForwardModel (L-BFGS)':<26} {ours['fit_s']:>9.2f} {ours_err['rmse']:>10.2e} "
            f"{ours_err['nlpd']:>8.3f}   {ours['evaluations']} evaluations"
        )
        print(f"speed-up: {recipe_s / ours['fit_s']:.1f}x")

    # ---------------------------------------------------------------- trajectory sampling
    M, L, T = args.pairs, args.samples_per_pair, args.horizon
    X, Y = make_data(args.sampler_train_points, g, args.device)
    model = GPForwardModel(
        predict_differences=True,
        state_columns=[0, 1, 2, 3],
        max_iter=args.fit_max_iter,
        device=args.device,
    )
    model.fit(X, Y)
    x0 = (torch.rand(M, 4, generator=g, dtype=torch.float64) * 0.5).to(args.device)
    u = (torch.rand(M, 2, generator=g, dtype=torch.float64) * 2 - 1).to(args.device)
    gen = torch.Generator(device=args.device).manual_seed(args.seed)

    sync(args.device)
    start = time.perf_counter()
    out = sample_trajectories(model, x0, T, num_samples=L, inputs=u, generator=gen)
    sync(args.device)
    batched_s = time.perf_counter() - start
    assert out.states.shape == (M, L, T + 1, 4)

    k = min(args.naive_trajectories, M * L)
    sync(args.device)
    start = time.perf_counter()
    for j in range(k):  # the naive baseline: one trajectory, one step, one predict call at a time
        m = j % M
        x = x0[m : m + 1]
        for _ in range(T):
            x = model.sample(torch.cat([x, u[m : m + 1]], -1), generator=gen)
    sync(args.device)
    naive_subset_s = time.perf_counter() - start
    naive_s = naive_subset_s * (M * L) / k

    print(f"\n# sampling {M} x {L} trajectories of {T} steps, model N={args.sampler_train_points}")
    print(f"{'method':<34} {'time [s]':>10} {'predict calls':>14}")
    print(f"{'batched (sample_trajectories)':<34} {batched_s:>10.2f} {T:>14}")
    print(
        f"{'naive per-trajectory loop':<34} {naive_s:>10.2f} {M * L * T:>14}   "
        f"EXTRAPOLATED from {k} trajectories ({naive_subset_s:.2f} s) x {M * L // k}"
    )
    print(f"speed-up: {naive_s / batched_s:.0f}x\n")
    record = {
        "bench": "models",
        "device": args.device,
        "threads": args.threads,
        "dtype": "float64",
        "fit": {
            key: {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
            for key, row in fits.items()
        },
        "against_gpytorch": baseline,
        "sampling": {
            "pairs": M,
            "samples_per_pair": L,
            "horizon": T,
            "model_train_points": args.sampler_train_points,
            "batched_s": round(batched_s, 4),
            "naive_s_extrapolated": round(naive_s, 4),
            "naive_subset_trajectories": k,
            "naive_subset_s": round(naive_subset_s, 4),
            "speedup": round(naive_s / batched_s, 1),
        },
    }
    print(json.dumps(record))


if __name__ == "__main__":
    main(tyro.cli(Args))
