"""Benchmark: the wall time of one ``tell`` of every learner, split into its phases.

Each learner gets a batch of the size its task uses (the README's runs) and one 10 times
larger: episodic REPS (15-D ω, the issue's N = 1e3 and, with ``--large``, 1e6), contextual REPS
(hockey: 3-D context, 15-D ω, 50 episodes), HiREPS with 15 options (tetherball: 29-D ω, 15
rollouts × history 3), time-indexed HiREPS (sequential hockey: 3 shots, 2-D context, 14-D ω,
25 episodes × history 4), CrKR and CMA-ES (hockey's dimensions, 50 / 40 episodes), GP direct
and GPREPS (hockey, 20 real episodes, then one update on 1 more with M = 500 artificial
samples, L = 20 trajectories each for GPREPS). The model-free learners get synthetic
returns (a quadratic of ω and s with noise): the cost of an update does not depend on where the
data came from. GPREPS needs ``task.rollout``'s information and runs the MuJoCo task.

Every timed ``tell`` starts from the same learner (a deep copy of one that has made one update
already, so that options, buffers and models are in their working state); the best and the
median of ``--repeats`` calls are reported. The phases are the learners' own
:func:`torchreps.timing.phase` marks (features, dual, fit, responsibilities, model refit,
sampling, diagnostics); "other" is the rest of ``tell`` (checking, buffering).

Same-run baselines, where one applies:

* CMA-ES: pycma's own ``ask``/``tell`` on the same dimension and population, without the
  learner around it;
* episodic REPS: the "textbook" update — the dual g(η) by ``scipy.optimize.minimize``
  (L-BFGS-B, analytic gradient, returns scaled by their spread, tolerances that meet the
  learners' KL accuracy) and the weighted mean and covariance in numpy — and MushroomRL's
  REPS (full-covariance Gaussian; its ``_update``, what its ``fit`` runs) where it can be
  imported. Its pinned requirements (numpy 1.24, torch 2.5) do not install next to this
  project's; its REPS needs none of them, so install it beside them without dependencies:
  ``pip install --no-deps --target DIR mushroom-rl==1.10.2 opencv-python-headless pygame``
  (its package imports those two at import time) and run with ``PYTHONPATH=DIR``.

``--against REV`` times every row a second time with the library of git revision ``REV``
(exported to a temporary folder, run in a subprocess, interleaved with the current tree's
rows) and prints the ratio: before/after figures of one run.

    python scripts/bench/bench_learners.py --quick            # task sizes only, a few minutes
    python scripts/bench/bench_learners.py --large            # + 10x and REPS at N = 1e6
    python scripts/bench/bench_learners.py --quick --against main
"""

from __future__ import annotations

import atexit
import contextlib
import copy
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import tyro

import torchreps

try:  # the phases are marked from this project's version on; older trees give totals only
    from torchreps.timing import PhaseTimer
except ImportError:  # pragma: no cover - the --against subprocess of an older tree
    PhaseTimer = None


@dataclass
class Args:
    quick: bool = False
    """only the tasks' own sizes (no 10x rows), fewer repeats"""
    large: bool = False
    """also episodic REPS at N = 1e6 (the issue's large-N row)"""
    repeats: int = 0
    """timed calls per row (0: 20, 5 with --quick; 3 for rows over a second)"""
    threads: int = 1
    """torch threads (the issue's REPS figures are 1 thread, GPREPS's 2)"""
    gpreps_threads: int = 2
    """torch threads of the GPREPS and GP direct rows"""
    only: list[str] = field(default_factory=list)
    """run only these rows (names as printed)"""
    skip_mujoco: bool = False
    """skip the rows that need MuJoCo rollouts (GPREPS, GP direct)"""
    against: str = ""
    """a git revision to time every row against (same run, interleaved)"""
    rounds: int = 3
    """with --against: rounds of (revision, this tree) per row, the best of each kept"""
    seed: int = 0
    json_rows: bool = False
    """internal: print one JSON line per row (the --against subprocess)"""


# ----------------------------------------------------------------------------- synthetic data


def quadratic_batch(n: int, d_s: int, d_w: int, seed: int):
    """Contexts in [0, 1]^d_s, parameters N(0, I), returns −‖ω − M s‖² + noise."""
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, d_s, generator=g, dtype=torch.float64)
    w = torch.randn(n, d_w, generator=g, dtype=torch.float64)
    target = s @ torch.ones(d_s, d_w, dtype=torch.float64) * 0.3 if d_s else 0.0
    r = -((w - target) ** 2).sum(1) + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    return s, w, r


@dataclass
class Row:
    name: str
    build: Callable[[], tuple[object, Callable[[object], object]]]
    """() -> (a learner after one update, tell(learner) doing the timed update)"""
    threads: int = 1
    slow: bool = False  # over a second per call: 3 repeats


def _contextual_row(name: str, make, n: int, d_s: int, d_w: int, seed: int, threads=1) -> Row:
    def build():
        learner = make()
        learner.tell(*quadratic_batch(n, d_s, d_w, seed))
        batch = quadratic_batch(n, d_s, d_w, seed + 1)
        return learner, lambda lr: lr.tell(*batch)

    return Row(name, build, threads)


def _update_row(n: int, seed: int) -> Row:
    """The issue's "episodic REPS update": the dual and the 15-D Gaussian fit alone, without
    the ``tell`` around them (checks, sample set, diagnostics)."""
    from torchreps.duals import solve_creps
    from torchreps.policies import LinearGaussianPolicy

    _, omega, returns = quadratic_batch(n, 0, 15, seed + 1)
    constant = torch.ones(n, 1, dtype=torch.float64)  # REPS's value features

    def update(policy):
        policy.fit(n, omega, solve_creps(returns, constant, 0.5).weights)

    return Row(f"reps update n={n} d=15", lambda: (LinearGaussianPolicy(0, 15), update))


def _sequential_row(n: int, seed: int) -> Row:
    horizon, d_s, d_w = 3, 2, 14

    def batch(k):
        g = torch.Generator().manual_seed(k)
        s = torch.rand(horizon, n, d_s, generator=g, dtype=torch.float64)
        w = torch.randn(horizon, n, d_w, generator=g, dtype=torch.float64)
        r = -(w**2).sum(-1) * 0.1 + torch.randn(horizon, n, generator=g, dtype=torch.float64)
        nxt = torch.rand(horizon, n, d_s, generator=g, dtype=torch.float64)
        return s, w, r, nxt, torch.randn(n, generator=g, dtype=torch.float64)

    def build():
        learner = torchreps.SequentialHiREPS(
            d_s, d_w, horizon=horizon, num_options=1, history=4, epsilon=0.5
        )
        for k in range(4):  # a full sample set (history 4)
            learner.tell(*batch(seed + k))
        new = batch(seed + 4)
        return learner, lambda lr: lr.tell(*new)

    return Row(f"sequential-hireps n={n}x4", build)


def _hockey_row(name: str, algo: str, m: int, threads: int, seed: int) -> Row:
    def build():
        from torchreps import envs, learners

        task = envs.make("hockey")
        g = torch.Generator().manual_seed(seed)
        config = {"artificial_samples": m, "density": "uniform"}
        learner = learners.make(algo, task, **config)
        contexts = task.sample_contexts(21, generator=g)
        params = learner.ask(contexts[:20], generator=g)
        info = task.rollout(contexts[:20], params)
        if not learner.needs_info:
            info = None
        learner.tell(contexts[:20], params, task.evaluate(contexts[:20], params), info=info)
        new_s = contexts[20:]
        new_w = learner.ask(new_s, generator=g)
        new_info = task.rollout(new_s, new_w)
        kw = {"info": new_info} if learner.needs_info else {}
        return learner, lambda lr: lr.tell(new_s, new_w, new_info["return"], **kw)

    return Row(name, build, threads, slow=True)


def rows(args: Args) -> list[Row]:
    seed = args.seed
    scale = [1] if args.quick else [1, 10]
    out = []
    reps_sizes = [1000] if args.quick else [1000, 10_000]
    for n in reps_sizes + ([1_000_000] if args.large else []):
        row = _contextual_row(
            f"reps n={n} d=15", lambda: torchreps.REPS(15, epsilon=0.5), n, 0, 15, seed
        )
        row.slow = n >= 1_000_000
        out.append(row)
        update = _update_row(n, seed)
        update.slow = row.slow
        out.append(update)
    for k in scale:
        n = 50 * k
        out.append(
            _contextual_row(
                f"creps n={n} 3->15",
                lambda: torchreps.ContextualREPS(3, 15, epsilon=0.5, features="quadratic"),
                n,
                3,
                15,
                seed,
            )
        )
    for k in scale:
        n = 45 * k
        out.append(
            _contextual_row(
                f"hireps O=15 n={n} d=29",
                lambda: torchreps.HiREPS(
                    0, 29, num_options=15, epsilon=0.5, history=1, option_epsilon=0.0
                ),
                n,
                0,
                29,
                seed,
            )
        )
    for k in scale:
        out.append(_sequential_row(25 * k, seed))
    for k in scale:
        n = 50 * k
        out.append(
            _contextual_row(f"crkr n={n} 3->15", lambda: torchreps.CrKR(3, 15), n, 3, 15, seed)
        )
    for k in scale:
        pop = 40 * k

        def make_cmaes(pop=pop):
            return torchreps.CMAES(15, init_mean=torch.zeros(15), init_std=1.0, popsize=pop)

        out.append(_cmaes_row(f"cmaes pop={pop} d=15", make_cmaes, pop, seed))
    if not args.skip_mujoco:
        for k in scale:
            m = 500 * k
            out.append(_hockey_row(f"gpdirect M={m}", "gpdirect", m, args.gpreps_threads, seed))
            out.append(_hockey_row(f"gpreps M={m} L=20", "gpreps", m, args.gpreps_threads, seed))
    if args.only:
        out = [r for r in out if r.name in args.only]
    return out


def _cmaes_row(name: str, make, pop: int, seed: int) -> Row:
    def build():
        learner = make()
        g = torch.Generator().manual_seed(seed)
        w = learner.ask(pop, generator=g)
        learner.tell(None, w, -(w**2).sum(1))
        w = learner.ask(pop, generator=g)
        r = -(w**2).sum(1)
        return learner, lambda lr: lr.tell(None, w, r)

    return Row(name, build)


# ----------------------------------------------------------------------------- timing


def _copier(learner):
    """A function that returns the learner as it is now, at every call: a deep copy, or, for
    learners holding what cannot be copied (a task's MuJoCo rollout), the learner itself
    restored from a copy of its state."""
    try:
        copy.deepcopy(learner)
    except TypeError:
        state = copy.deepcopy(learner.state_dict())

        def restore():
            learner.load_state_dict(copy.deepcopy(state))
            return learner

        return restore
    return lambda: copy.deepcopy(learner)


def time_row(row: Row, repeats: int, fill: float = 1.0) -> dict:
    """Best and median seconds of one ``tell`` from the same learner state, and the phases of
    the best call."""
    torch.set_num_threads(row.threads)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        learner, tell = row.build()
        fresh = _copier(learner)
        tell(fresh())  # warm-up
        times, phases, spent = [], [], 0.0
        # fast rows: at least `repeats` calls and on until `fill` s are spent (at most 1,000):
        # on a loaded machine the best of many is what estimates the cost
        while len(times) < (3 if row.slow else repeats) or (
            not row.slow and spent < fill and len(times) < 1000
        ):
            current = fresh()
            timer = PhaseTimer() if PhaseTimer is not None else contextlib.nullcontext()
            t0 = time.perf_counter()
            with timer:
                tell(current)
            times.append(time.perf_counter() - t0)
            spent += times[-1]
            phases.append(dict(timer.seconds) if PhaseTimer is not None else {})
    best = min(range(len(times)), key=times.__getitem__)
    return {
        "row": row.name,
        "best": times[best],
        "median": statistics.median(times),
        "phases": phases[best],
    }


# ----------------------------------------------------------------------------- baselines


def textbook_reps(returns: np.ndarray, params: np.ndarray, epsilon: float):
    """Episodic REPS as written by hand: scipy L-BFGS-B on g(η) = ηε + η log mean exp(r/η)
    (r the returns minus their maximum over their spread, analytic gradient), then the weighted
    mean and the weighted covariance of ω in numpy. No input checks, no diagnostics."""
    from scipy.optimize import minimize

    r = (returns - returns.max()) / (returns.std() or 1.0)
    n = len(r)

    def dual(x):
        eta = x[0]
        z = r / eta
        z_max = z.max()
        e = np.exp(z - z_max)
        total = e.sum()
        lse = z_max + math.log(total / n)
        p = e / total
        return eta * epsilon + eta * lse, np.array([epsilon + lse - p @ z])

    res = minimize(  # tolerances that meet |KL − ε| ≤ 1e-3·ε, as the learners do
        dual,
        np.array([1.0]),
        jac=True,
        method="L-BFGS-B",
        bounds=[(1e-8, None)],
        options={"ftol": 1e-13, "gtol": 1e-10},
    )
    z = r / res.x[0]
    w = np.exp(z - z.max())
    w /= w.sum()
    mean = w @ params
    centred = params - mean
    cov = (centred.T * w) @ centred / (1.0 - w @ w)
    return mean, cov


MUSHROOM_MAX_N = 10_000
"""MushroomRL's weighted covariance forms the `N x N` matrix diag(w): 8 TB at N = 1e6."""

MUSHROOM_INSTALL = (
    "pip install --no-deps --target DIR mushroom-rl==1.10.2 opencv-python-headless pygame, "
    "then PYTHONPATH=DIR"
)


def mushroom_reps_or_reason():
    """MushroomRL's episodic REPS update as ``update(returns, params, epsilon)``, and a line
    saying what it is (or why it is unavailable).

    The agent is a real ``mushroom_rl`` REPS over a ``GaussianCholeskyDistribution`` (full
    covariance, as our learner); the timed call is its ``_update(Jep, theta)``, the routine its
    ``fit`` runs after collecting the returns: scipy's L-BFGS-B on its dual (its own default
    tolerances), the weights, the weighted mean and covariance. The MDP and the policy are
    placeholders the update never reads (a deterministic linear policy of the ω's size).
    """
    try:
        from mushroom_rl.algorithms.policy_search.black_box_optimization import REPS
        from mushroom_rl.approximators import Regressor
        from mushroom_rl.approximators.parametric import LinearApproximator
        from mushroom_rl.core import MDPInfo
        from mushroom_rl.distributions import GaussianCholeskyDistribution
        from mushroom_rl.policy import DeterministicPolicy
        from mushroom_rl.utils.spaces import Box
    except Exception as err:  # any import problem (missing, incompatible numpy, ...)
        return None, f"mushroom_rl not importable ({type(err).__name__}: {err})"
    import mushroom_rl

    agents = {}  # (d, ε) -> agent, built outside the timed calls

    def update(returns: np.ndarray, params: np.ndarray, epsilon: float):
        d = params.shape[1]
        if (d, epsilon) not in agents:
            mdp = MDPInfo(Box(-1.0, 1.0, (1,)), Box(-1.0, 1.0, (d,)), 1.0, 1)
            linear = Regressor(LinearApproximator, input_shape=(1,), output_shape=(d,))
            dist = GaussianCholeskyDistribution(np.zeros(d), np.eye(d))
            agents[d, epsilon] = REPS(mdp, dist, DeterministicPolicy(linear), epsilon)
        agent = agents[d, epsilon]
        agent._update(returns.copy(), params)  # it shifts Jep in place
        return agent.distribution.get_parameters()[:d], agent.distribution._chol_sigma

    return update, f"MushroomRL {mushroom_rl.__version__} REPS (GaussianCholeskyDistribution)"


def time_baseline(fn, args: tuple, repeats: int, fill: float = 1.0) -> tuple[float, float]:
    """Best and median seconds of ≥ ``repeats`` calls, on until ``fill`` s are spent."""
    times = []
    while len(times) < repeats or (sum(times) < fill and len(times) < 1000):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def baselines(args: Args, repeats: int) -> dict[str, dict]:
    """Same-run baselines per row (a list each): textbook REPS and, where it can be imported,
    MushroomRL's REPS at the REPS rows' sizes; pycma's raw ask/tell."""
    import cma

    mushroom, _ = mushroom_reps_or_reason()
    out: dict[str, list[dict]] = {}
    torch.set_num_threads(args.threads)
    sizes = [1000] if args.quick else [1000, 10_000]
    for n in sizes + ([1_000_000] if args.large else []):
        _, w, r = quadratic_batch(n, 0, 15, args.seed + 1)
        reps = 3 if n >= 1_000_000 else repeats
        peers = [("textbook", "textbook REPS (scipy + numpy)", textbook_reps)]
        if mushroom is not None and n <= MUSHROOM_MAX_N:
            peers.append(("mushroomrl", "MushroomRL REPS", mushroom))
        for short, name, fn in peers:
            best, median = time_baseline(fn, (r.numpy(), w.numpy(), 0.5), reps)
            for key in (f"reps n={n} d=15", f"reps update n={n} d=15"):
                out.setdefault(key, []).append(
                    {"short": short, "name": name, "best": best, "median": median}
                )
    for k in [1] if args.quick else [1, 10]:
        pop = 40 * k
        es = cma.CMAEvolutionStrategy(np.zeros(15), 1.0, {"popsize": pop, "verbose": -9})
        es.tell(es.ask(), [0.0] * pop)

        def raw(es=es, pop=pop):
            e = copy.deepcopy(es)
            x = e.ask()
            f = [float(np.sum(np.square(xi))) for xi in x]
            t0 = time.perf_counter()
            e.tell(x, f)
            return time.perf_counter() - t0

        times = [raw() for _ in range(repeats)]
        while sum(times) < 0.5 and len(times) < 1000:  # as many as half a second allows
            times.append(raw())
        out[f"cmaes pop={pop} d=15"] = [
            {
                "short": "pycma",
                "name": "pycma tell",
                "best": min(times),
                "median": statistics.median(times),
            }
        ]
    return out


def machine_rates(threads: int) -> dict[str, float]:
    """This machine's memory bandwidth (best copy of 128 MB into an existing tensor: bytes read
    plus written per second) and float64 matrix-product rate (1024², FLOP/s), for the rooflines
    of the rows."""
    torch.set_num_threads(threads)
    src = torch.rand(16_000_000, dtype=torch.float64)
    dst = torch.empty_like(src)
    a = torch.rand(1024, 1024, dtype=torch.float64)
    copy_s, mm_s = math.inf, math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        dst.copy_(src)
        copy_s = min(copy_s, time.perf_counter() - t0)
        t0 = time.perf_counter()
        a @ a
        mm_s = min(mm_s, time.perf_counter() - t0)
    return {
        "copy_GB_s": 2 * src.numel() * 8 / copy_s / 1e9,
        "dgemm_GFLOP_s": 2 * 1024**3 / mm_s / 1e9,
    }


# ----------------------------------------------------------------------------- against a revision


def export_tree(rev: str) -> str:
    """The library of ``rev`` in a temporary folder, importable as ``torchreps`` (the mapped
    folders linked where the package expects them)."""
    root = subprocess.run(
        ["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True
    ).stdout.strip()
    folder = tempfile.mkdtemp(prefix="bench_learners_")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    archive = subprocess.run(["git", "-C", root, "archive", rev], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", folder], input=archive.stdout, check=True)
    for name in ("models", "envs"):
        os.symlink(os.path.join(folder, name), os.path.join(folder, "torchreps", name))
    return folder


def run_against(folder: str, row: str, args: Args) -> dict | None:
    cmd = [
        sys.executable,
        __file__,
        "--json-rows",
        "--only",
        row,
        "--threads",
        str(args.threads),
        "--gpreps-threads",
        str(args.gpreps_threads),
        "--seed",
        str(args.seed),
    ]
    if args.quick:
        cmd.append("--quick")
    if args.large:
        cmd.append("--large")
    if args.repeats:
        cmd += ["--repeats", str(args.repeats)]
    env = dict(os.environ, PYTHONPATH=folder)
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    for line in done.stdout.splitlines():
        if line.startswith("{") and '"row"' in line:
            return json.loads(line)
    print(f"  (baseline tree failed on {row}: {done.stderr.strip().splitlines()[-1:]})")
    return None


# ----------------------------------------------------------------------------- main


def _phase_text(phases: dict) -> str:
    return " ".join(f"{k} {1e3 * v:.2f}" for k, v in phases.items())


def main(args: Args) -> None:
    repeats = args.repeats or (5 if args.quick else 20)
    todo = rows(args)
    if args.json_rows:
        for row in todo:
            print(json.dumps(time_row(row, repeats)))
        return
    print(
        f"torch {torch.__version__}, threads {args.threads} (GP rows {args.gpreps_threads}); "
        f"times in ms, best / median of >= {repeats} calls (3 for slow rows)"
    )
    mushroom, reason = mushroom_reps_or_reason()
    print(f"REPS peers: the textbook scipy + numpy update; {reason}")
    if mushroom is None:
        print(f"  (to include it: {MUSHROOM_INSTALL})")
    rates = machine_rates(args.threads)
    print(
        f"machine ({args.threads} thread(s)): copy {rates['copy_GB_s']:.1f} GB/s (read + write), "
        f"dgemm {rates['dgemm_GFLOP_s']:.1f} GFLOP/s; load average {os.getloadavg()[0]:.1f}"
    )
    base = baselines(args, repeats)
    folder = export_tree(args.against) if args.against else None
    figures: dict[str, float | str] = {"bench": "learners", "threads": args.threads}
    figures.update({k: round(v, 2) for k, v in rates.items()})
    figures["load_average"] = round(os.getloadavg()[0], 2)
    for row in todo:
        before, res = None, None
        for _ in range(args.rounds if folder else 1):  # interleaved: the load drifts
            if folder:
                again = run_against(folder, row.name, args)
                if again is not None and (before is None or again["best"] < before["best"]):
                    before = again
            now = time_row(row, repeats)
            res = now if res is None or now["best"] < res["best"] else res
        line = f"{row.name:<26} {1e3 * res['best']:>9.2f} / {1e3 * res['median']:>9.2f}"
        other = res["best"] - sum(res["phases"].values())  # the phases do not nest
        line += f" | {_phase_text(res['phases'])} other {1e3 * max(other, 0.0):.2f}"
        key = row.name.replace(" ", "_")
        figures[f"{key}_ms"] = round(1e3 * res["best"], 4)
        for b in base.get(row.name, []):
            ratio = b["best"] / res["best"]
            line += f" | {b['name']} {1e3 * b['best']:.2f} ms: {ratio:.2f}x"
            figures[f"{key}_{b['short']}_ms"] = round(1e3 * b["best"], 4)
            figures[f"{key}_vs_{b['short']}"] = round(ratio, 3)
        if before is not None:
            speedup = before["best"] / res["best"]
            line += f" | {args.against}: {1e3 * before['best']:.2f} ms, {speedup:.2f}x faster"
            figures[f"{key}_before_ms"] = round(1e3 * before["best"], 4)
            figures[f"{key}_speedup"] = round(speedup, 3)
        print(line, flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main(tyro.cli(Args))
