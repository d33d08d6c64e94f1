"""``torchreps-train``: train any registered learner on any task, logging to TensorBoard.

    torchreps-train --task hockey --algo creps --iterations 25 --samples 50
    torchreps-train --task bimodal --algo hireps --hireps.num-options 15
    torchreps-train --resume runs/hockey__creps__0__1700000000 --iterations 40
    tensorboard --logdir runs

(``python scripts/train.py`` is the same program.) A run lives in
``runs/{task}__{algo}__{seed}__{time}``: ``config.json`` (every setting), ``checkpoint.pt``
(resumable state, written atomically), ``policy.pt`` (the policy alone, for
:func:`torchreps.load_policy` and ``scripts/evaluate.py``), the TensorBoard events,
``curve.png`` (return against real episodes) and ``episode.gif`` (the greedy policy, where the
task renders and MuJoCo has an offscreen context). ``--resume`` continues a run with its saved
settings; ``--iterations`` may extend it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless offscreen rendering (read when mujoco loads)

from . import envs, learners
from .envs.wrappers import OpenLoopTask
from .features import make_features
from .learners.base import policy_reference
from .training import load_checkpoint, save_policy, train

__all__ = ["Args", "main", "run"]

Algo = Literal[tuple(learners.registered())]  # the learner registry's names


@dataclass
class HiREPSSettings:
    """Settings of ``hireps`` and ``sequential-hireps``."""

    num_options: int = 15
    """initial options (per step for sequential-hireps); superfluous ones are pruned"""
    entropy_fraction: float = 0.8
    """entropy bound κ as a fraction of the current responsibility entropy (Eq. 10)"""
    init_spread: float = 1.0
    """spread of the random option means, in units of the task's exploration_std()"""
    em_iterations: int = 2
    """EM iterations per update"""
    rbf_centers: int = 30
    """sequential-hireps: RBF centres of the value-function features"""


@dataclass
class ModelBasedSettings:
    """Settings of ``gpreps`` and ``gpdirect``."""

    initial_samples: int = 20
    """real episodes of the first update"""
    artificial_samples: int = 500
    """artificial samples (s, ω) per update, evaluated on the learned model"""
    density: Literal["gaussian", "uniform"] = "gaussian"
    """context density μ̂(s) of the artificial samples"""


@dataclass
class CrKRSettings:
    """Settings of ``crkr``."""

    lam: float = 0.1
    """λ, the weight of the costs"""
    beta: float = 5.0
    """sharpness of the rank costs (the worst sample costs e^β)"""


@dataclass
class Args:
    task: str = "linear-quadratic"
    """task name (torchreps.envs.registered())"""
    task_config: str = "{}"
    """task keyword arguments as JSON, e.g. '{"duration": 2.0}'"""
    algo: Algo = "creps"
    """learner (torchreps.learners.registered()). reps and cmaes ignore the context; on a
    sequential task every learner but sequential-hireps runs open loop (one ω for all steps)"""
    iterations: int = 30
    """policy updates in total (on --resume: may extend the run)"""
    samples: int = 50
    """episodes per update (CMA-ES: its population size)"""
    epsilon: float = 0.5
    """KL bound per update (REPS family)"""
    features: str = "linear"
    """value-function features of creps, hireps, gpreps and gpdirect: constant, linear,
    quadratic, rbf (sequential-hireps: RBF at sample points, see --hireps.rbf-centers)"""
    history: int = 1
    """number of past iterations whose samples are reused"""
    step_size_control: Literal["path", "none"] = "path"
    """creps and reps: scale the fitted covariance by CMA-ES's cumulative step-size adaptation
    of the mean's steps ("path"), or keep the seed paper's update ("none"). Runs saved before
    this setting existed resume with "none", the update they were trained with"""
    init_std: float = 1.0
    """initial exploration scale: the covariance is init_std² × the task's exploration_cov()
    (CMA-ES takes its diagonal)"""
    seed: int = 0
    """random seed of contexts and exploration"""
    hireps: HiREPSSettings = field(default_factory=HiREPSSettings)
    model: ModelBasedSettings = field(default_factory=ModelBasedSettings)
    crkr: CrKRSettings = field(default_factory=CrKRSettings)
    eval_every: int = 5
    """evaluate the greedy policy every this many updates (and after the last; 0: last only)"""
    eval_contexts: int = 100
    """held-out contexts (or episodes) of each evaluation"""
    video: bool = True
    """render the greedy policy into episode.gif at the end (MuJoCo tasks)"""
    video_every: int = 0
    """also render it every this many updates, into videos/episode_NNNN.gif (0: only at the
    end)"""
    run_dir: str | None = None
    """folder of a new run (default: runs/{task}__{algo}__{seed}__{time})"""
    resume: str | None = None
    """folder of an existing run to continue with its saved settings"""
    device: str = "cpu"
    """torch device of the learner"""
    torch_threads: int = 0
    """torch intra-op threads (0: torch's default, one per core); 1 is faster for GPREPS's many
    small operations where the cores are shared, e.g. with MuJoCo's rollout threads"""
    workers: int = 0
    """simulate episodes on this many Ray workers (0: in this process; needs
    torchreps[distributed])"""
    ray_address: str | None = None
    """Ray cluster to join with --workers (default: a local Ray instance started on demand)"""
    debug: bool = False
    """show full tracebacks instead of one-line errors"""


#: Settings that describe how a run is driven, not what it learns: they may differ on resume.
RUN_CONTROL = (
    "iterations",
    "workers",
    "ray_address",
    "eval_every",
    "eval_contexts",
    "video",
    "video_every",
    "run_dir",
    "resume",
    "device",
    "torch_threads",
    "debug",
)


class UserError(Exception):
    """A mistake on the command line: printed as one line, exit status 2."""


# -- building ------------------------------------------------------------------------------------
def make_task(args: Args) -> Any:
    try:
        config = json.loads(args.task_config)
    except json.JSONDecodeError as err:
        raise UserError(
            f"--task-config is not valid JSON ({err.msg} at column {err.colno})"
        ) from None
    if not isinstance(config, dict):
        raise UserError(f"--task-config must be a JSON object, got {args.task_config!r}")
    try:
        return envs.make(args.task, **config)
    except TypeError as err:
        raise UserError(f"--task-config does not fit task {args.task!r}: {err}") from None
    except ValueError as err:
        raise UserError(f"--task: {err}") from None


def distributed_task(args: Args, task: Any) -> Any:
    """The task with its episodes simulated on ``args.workers`` Ray actors."""
    if is_sequential(task):
        raise UserError("--workers: sequential tasks run in this process (use --workers 0)")
    try:
        from .distributed import RayEvaluator
    except ImportError as err:
        raise UserError(f"--workers {args.workers}: {err}") from None
    config = json.loads(args.task_config)
    return RayEvaluator(args.task, config, num_workers=args.workers, address=args.ray_address)


def is_sequential(task: Any) -> bool:
    return hasattr(task, "horizon") and hasattr(task, "reset")


def learner_config(args: Args, task: Any) -> dict[str, Any]:
    """Constructor arguments of ``args.algo`` for ``task`` from the command line."""
    cov = args.init_std**2 * task.exploration_cov()
    reps = {"epsilon": args.epsilon, "history": args.history}
    control = {"step_size_control": args.step_size_control}
    options = {
        "num_options": args.hireps.num_options,
        "entropy_fraction": args.hireps.entropy_fraction,
        "init_spread": args.hireps.init_spread * task.exploration_std(),
        "init_std": float(args.init_std * task.exploration_std().mean()),
        "em_iterations": args.hireps.em_iterations,
        "seed": args.seed,
    }
    model_based = {
        "epsilon": args.epsilon,
        "features": args.features,
        "initial_samples": args.model.initial_samples,
        "artificial_samples": args.model.artificial_samples,
        "density": args.model.density,
        "init_cov": cov,
        "seed": args.seed,
    }
    config = {
        "creps": reps | control | {"features": args.features, "init_cov": cov},
        "reps": reps | control | {"init_cov": cov},
        "hireps": reps | options | {"features": args.features},
        "sequential-hireps": reps | options | {"rbf_centers": args.hireps.rbf_centers},
        "gpreps": model_based,
        "gpdirect": model_based,
        "crkr": {
            "history": args.history,
            "init_cov": cov,
            "lam": args.crkr.lam,
            "beta": args.crkr.beta,
        },
        "cmaes": {"init_std": cov.diagonal().sqrt(), "popsize": args.samples, "seed": args.seed},
    }[args.algo]
    return config | {"device": args.device}


def make_learner(args: Args, task: Any) -> Any:
    try:
        return learners.make(args.algo, task, **learner_config(args, task))
    except (ValueError, TypeError) as err:
        raise UserError(f"--algo {args.algo}: {err}") from None


#: The learners whose value function takes ``--features``.
FEATURE_ALGOS = ("creps", "hireps", "gpreps", "gpdirect")


def check_features_apply(args: Args, argv: list[str]) -> None:
    """Refuse ``--features`` for a learner that would ignore it."""
    if "features" in _given(argv) and args.algo not in FEATURE_ALGOS:
        hint = " (it uses RBF features at sample points: --hireps.rbf-centers N)"
        raise UserError(
            f"--features {args.features}: --algo {args.algo} does not use value-function "
            f"features{hint if args.algo == 'sequential-hireps' else ''}; they apply to "
            f"{', '.join(FEATURE_ALGOS)}"
        )


def check_batch_size(args: Args, task: Any, learner: Any) -> None:
    """Refuse batches too small for the learner's update to move at all."""
    if args.algo in ("creps", "hireps") and not is_sequential(task):
        contexts = task.sample_contexts(max(args.samples, 2), generator=torch.Generator())
        n_features = make_features(args.features).fit(contexts)(contexts).shape[1]
        minimum = n_features + 2
        if args.samples * args.history < minimum:
            raise UserError(
                f"--samples {args.samples}: {args.algo} with {args.features} features on this "
                f"task matches {n_features} feature averages, so an update needs at least "
                f"{minimum} samples (--samples × --history)"
            )
    if args.algo == "reps" and args.samples * args.history < 2:
        raise UserError(f"--samples {args.samples}: episodic REPS needs at least 2 samples")


# -- evaluation ----------------------------------------------------------------------------------
def greedy(policy: Any, contexts: torch.Tensor, step: int | None = None) -> torch.Tensor:
    """The greedy parameters of a policy: the most probable option's mean (mixtures) or the
    mean."""
    if step is not None:
        policy = policy[step]
    if getattr(policy, "context_dim", None) == 0:  # context-blind: only the batch size counts
        contexts = contexts.shape[0]
    if hasattr(policy, "mode_params"):
        return policy.mode_params(contexts)
    return policy.mean(contexts)


def evaluate(task: Any, policy: Any, n: int, seed: int) -> dict[str, float]:
    """The greedy policy on ``n`` held-out contexts (episodes for sequential tasks), the same
    ones at every evaluation (drawn from their own generator): the task's metrics (for
    sequential tasks the mean return and the task's ``final_metrics``, e.g. the zones
    reached)."""
    g = torch.Generator().manual_seed(seed)
    if is_sequential(task):
        s = task.reset(n, g)
        total = torch.zeros(n, dtype=torch.float64)
        for k in range(task.horizon):
            rewards, s = task.step(greedy(policy, s, k).to("cpu"))
            total = total + torch.as_tensor(rewards, dtype=torch.float64)
        final = torch.as_tensor(task.final_reward(), dtype=torch.float64)
        return {"return": float((total + final).mean())} | task.final_metrics(final)
    s = task.sample_contexts(n, generator=g)
    omega = greedy(policy, s.to(policy_reference(policy))).to("cpu")
    return task.metrics(s, omega)


def evaluate_options(task: Any, policy: Any, n: int, seed: int) -> list[dict[str, float]]:
    """Each option of a mixture policy (HiREPS) on its own: its mean executed on the first
    ``min(n, 20)`` held-out contexts of :func:`evaluate` (one episode for a context-free task,
    whose episodes are deterministic), the task's metrics and the option's prior π(o).
    Empty for other policies and for sequential tasks."""
    if is_sequential(task) or not hasattr(policy, "option_means"):
        return []
    g = torch.Generator().manual_seed(seed)
    k = 1 if task.context_dim == 0 else min(n, 20)
    s = task.sample_contexts(n, generator=g)[:k]
    means = policy.option_means(s.to(policy_reference(policy)) if task.context_dim else k)
    prior = policy.gating.prior.tolist()
    return [
        {"prior": prior[o]} | task.metrics(s, means[:, o].to("cpu"))
        for o in range(policy.num_options)
    ]


# -- the run folder ------------------------------------------------------------------------------
def _given(argv: list[str]) -> set[str]:
    """The fields set on the command line (``--a.b-c`` → ``a.b_c``)."""
    names = set()
    for token in argv:
        if token.startswith("--"):
            name = token[2:].split("=")[0].replace("-", "_")
            names.add(name)
            head, _, last = name.rpartition(".")
            if last.startswith("no_"):  # --no-video sets video
                names.add(f"{head}.{last[3:]}" if head else last[3:])
    return names


def _flat(args: Args) -> dict[str, Any]:
    out = {}
    for key, value in asdict(args).items():
        if isinstance(value, dict):
            out |= {f"{key}.{k}": v for k, v in value.items()}
        else:
            out[key] = value
    return out


def _from_flat(flat: dict[str, Any]) -> Args:
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        head, _, tail = key.partition(".")
        if tail:
            nested.setdefault(head, {})[tail] = value
        else:
            nested[head] = value
    types = {f.name: f.type for f in dataclasses.fields(Args)}
    groups = {"hireps": HiREPSSettings, "model": ModelBasedSettings, "crkr": CrKRSettings}
    for name, cls in groups.items():
        nested[name] = cls(**nested.get(name, {}))
    unknown = set(nested) - set(types)
    if unknown:
        raise UserError(f"config.json has unknown settings {sorted(unknown)}")
    return Args(**nested)


def resolve_run(args: Args, argv: list[str]) -> tuple[Args, Path, bool]:
    """The settings and folder of the run, and whether it resumes an existing one."""
    if args.resume is not None and args.run_dir is not None:
        raise UserError("pass either --resume RUN (continue a run) or --run-dir DIR (a new run)")
    if args.resume is None:
        default = f"runs/{args.task}__{args.algo}__{args.seed}__{int(time.time())}"
        run_dir = Path(args.run_dir or default)
        if (run_dir / "config.json").exists():
            raise UserError(
                f"--run-dir {run_dir} already holds a run; continue it with --resume {run_dir}"
            )
        if run_dir.exists() and any(run_dir.iterdir()):
            raise UserError(f"--run-dir {run_dir} exists and is not empty")
        return args, run_dir, False
    run_dir = Path(args.resume)
    config_path = run_dir / "config.json"
    if not config_path.exists():
        raise UserError(f"--resume {run_dir}: no run there (no config.json)")
    try:
        saved = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise UserError(f"--resume {run_dir}: config.json is damaged ({err.msg})") from None
    current = _flat(args)
    given = _given(argv)
    clash = sorted(
        key
        for key, value in current.items()
        if key in given and key not in RUN_CONTROL and key in saved and saved[key] != value
    )
    if clash:
        detail = ", ".join(f"--{k.replace('_', '-')} (run: {saved[k]!r})" for k in clash)
        raise UserError(f"--resume {run_dir}: settings contradict the saved run: {detail}")
    merged = dict(saved)
    if "step_size_control" not in saved:  # saved before the setting (and its default) existed
        given_control = "step_size_control" in given
        merged["step_size_control"] = current["step_size_control"] if given_control else "none"
    for key in RUN_CONTROL:
        if key in given or key not in merged:
            merged[key] = current[key]
    merged["resume"], merged["run_dir"] = str(run_dir), None
    return _from_flat(merged), run_dir, True


# -- the run -------------------------------------------------------------------------------------
class _StopFlag:
    """SIGINT once: finish the current update, checkpoint, stop; twice: stop at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def __enter__(self) -> _StopFlag:
        self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        signal.signal(signal.SIGINT, self._previous)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nstopping after this update (Ctrl-C again to stop at once)", file=sys.stderr)

    def __call__(self) -> bool:
        return self.requested


def _plot(path: Path, curve: dict[str, list[float]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(curve["episodes"], curve["return"], label="exploration batch (mean)", alpha=0.6)
    if curve["eval_episodes"]:
        ax.plot(curve["eval_episodes"], curve["eval_return"], "o-", label="greedy policy")
    ax.set_xlabel("real episodes")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _video(path: Path, task: Any, policy: Any, seed: int) -> tuple[Any, str | None]:
    """Render the greedy policy on two held-out contexts into ``path``; returns the frames
    (`2 x F x H x W x 3`) and ``None``, or ``None`` and the reason rendering is impossible."""
    from .envs.sim.base import MujocoTask
    from .envs.sim.render import render

    base = task.task if isinstance(task, OpenLoopTask) else task
    base = getattr(base, "local", base)  # a RayEvaluator's local copy of the task
    if not isinstance(base, MujocoTask):
        return None, "the task is not simulated in MuJoCo"
    g = torch.Generator().manual_seed(seed)
    if is_sequential(task):  # closed loop: each step's parameters from where the target is now
        s0 = task.reset(2, g)
        s, steps = s0, []
        for k in range(task.horizon):
            steps.append(greedy(policy, s, k).to("cpu"))
            _, s = task.step(steps[-1])
        contexts, omega = s0, torch.stack(steps, dim=1)
    else:
        contexts = task.sample_contexts(2, generator=g)
        omega = greedy(policy, contexts.to(policy_reference(policy))).to("cpu")
        if is_sequential(base):  # open loop: one vector holds every step's parameters
            omega = omega.reshape(2, base.horizon, base.param_dim)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # GLFW's complaints when no display is there
            frames = render(base, contexts, omega, path, width=240, height=180)
    except Exception as err:  # no offscreen OpenGL context on this machine
        return None, f"offscreen rendering unavailable ({type(err).__name__}: {err})"
    return frames, None


def run(args: Args, argv: list[str]) -> dict[str, Any]:
    """Train as ``args`` says; returns the final summary."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    args, run_dir, resuming = resolve_run(args, argv)
    check_features_apply(args, argv)
    if args.iterations < 1 or args.samples < 1:
        raise UserError("--iterations and --samples must be >= 1")
    if args.eval_every < 0 or args.video_every < 0:
        raise UserError("--eval-every and --video-every must be >= 0")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {args.device}: CUDA is not available on this machine")
    if args.torch_threads < 0:
        raise UserError("--torch-threads must be >= 0")
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    task = make_task(args)
    if args.workers > 0:
        task = distributed_task(args, task)
    if is_sequential(task) and args.algo != "sequential-hireps":
        task = OpenLoopTask(task)  # one ω for all steps, chosen at the first context
    learner = make_learner(args, task)
    check_batch_size(args, task, learner)
    ckpt = run_dir / "checkpoint.pt"
    done = 0
    if resuming:
        try:
            done = int(load_checkpoint(ckpt, fallback=True)["iteration"]) if ckpt.exists() else 0
        except Exception as err:
            raise UserError(f"--resume {run_dir}: checkpoint.pt cannot be read ({err})") from None
        if done >= args.iterations:
            raise UserError(
                f"--resume {run_dir}: the run is complete ({done} updates); pass "
                f"--iterations N > {done} to extend it"
            )

    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        config = _flat(args) | {"resume": None, "run_dir": None}
        (run_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        writer = SummaryWriter(str(run_dir))
    except BaseException:
        if created:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    if not resuming:
        table = "\n".join(f"|{k}|{v}|" for k, v in config.items())
        writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")
    print(
        f"{'resuming' if resuming else 'new run'}: {run_dir} ({done} of {args.iterations} "
        f"updates done)"
    )

    curve: dict[str, list[float]] = {
        "episodes": [],
        "return": [],
        "eval_episodes": [],
        "eval_return": [],
    }
    curve_path = run_dir / "curve.json"
    if resuming and curve_path.exists():
        curve = json.loads(curve_path.read_text())
    bar = tqdm(
        total=args.iterations, initial=done, desc=f"{args.algo} on {args.task}", unit="update"
    )
    started, last_eval = time.perf_counter(), {}
    last_options: list[dict[str, float]] = []
    episodes_at_start: list[float] = []

    def progress(it: int, info: dict[str, float]) -> None:
        nonlocal last_eval
        episodes = info["episodes"]
        if not episodes_at_start:
            episodes_at_start.append(episodes - learner.batch_size(args.samples))
        rate = (episodes - episodes_at_start[0]) / max(time.perf_counter() - started, 1e-9)
        writer.add_scalar("perf/episodes_per_second", rate, int(episodes))
        curve["episodes"].append(episodes)
        curve["return"].append(info["mean_return"])
        save_policy(
            run_dir / "policy.pt",
            learner.policy,
            {"task": args.task, "algo": args.algo, "iteration": it + 1},
        )
        last = it + 1 == args.iterations
        if last or (args.eval_every > 0 and (it + 1) % args.eval_every == 0):
            last_eval = evaluate(task, learner.policy, args.eval_contexts, args.seed + 10_000)
            for key, value in last_eval.items():
                writer.add_scalar(f"eval/{key}", value, int(episodes))
            options = evaluate_options(task, learner.policy, args.eval_contexts, args.seed + 10_000)
            for o, values in enumerate(options):  # indices are those after this update's pruning
                for key, value in values.items():
                    writer.add_scalar(f"options/{o}/{key}", value, int(episodes))
            last_options[:] = options
            curve["eval_episodes"].append(episodes)
            curve["eval_return"].append(last_eval["return"])
        if args.video and args.video_every > 0 and (it + 1) % args.video_every == 0 and not last:
            path = run_dir / "videos" / f"episode_{it + 1:04d}.gif"
            path.parent.mkdir(exist_ok=True)
            frames, _ = _video(path, task, learner.policy, args.seed + 10_000)
            if frames is not None:
                writer.add_images("video/greedy_episode", frames[0], it + 1, dataformats="NHWC")
        curve_path.write_text(json.dumps(curve) + "\n")
        kl = info.get("kl", info.get("policy_kl", math.nan))
        bar.n = it + 1
        bar.set_postfix(ret=f"{info['mean_return']:.4g}", kl=f"{kl:.3f}")
        bar.refresh()

    try:
        with _StopFlag() as stop:
            history = train(
                learner,
                task,
                args.iterations,
                args.samples,
                seed=args.seed,
                checkpoint_path=ckpt,
                log=writer.add_scalar,
                progress=progress,
                stop=stop,
            )
    except BaseException:
        writer.close()
        bar.close()
        if created and not ckpt.exists():  # a failed start leaves nothing behind
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    bar.close()
    reached = done + len(history)
    summary: dict[str, Any] = {
        "run": str(run_dir),
        "updates": reached,
        "episodes": int(history[-1]["episodes"]) if history else None,
        "wall_s": round(time.perf_counter() - started, 2),
    }
    if reached < args.iterations:
        writer.close()
        summary["stopped"] = True
        print(f"stopped at iteration {reached}; resume with: torchreps-train --resume {run_dir}")
        return summary
    summary["eval"] = last_eval
    if last_options:
        summary["options"] = last_options
    _plot(run_dir / "curve.png", curve, f"{args.algo} on {args.task}")
    summary["plot"] = str(run_dir / "curve.png")
    summary["policy"] = str(run_dir / "policy.pt")
    if args.video:
        frames, why_not = _video(run_dir / "episode.gif", task, learner.policy, args.seed + 10_000)
        summary["video"] = str(run_dir / "episode.gif") if why_not is None else None
        if why_not is not None:
            print(f"no video: {why_not}")
        else:  # the first episode's frames, in TensorBoard's image tab
            writer.add_images("video/greedy_episode", frames[0], reached, dataformats="NHWC")
    writer.close()
    metrics = ", ".join(f"{k} {v:.4g}" for k, v in last_eval.items())
    print(
        f"done: {reached} updates, {summary['episodes']} real episodes, "
        f"{summary['wall_s']:.1f} s; greedy policy on {args.eval_contexts} held-out contexts: "
        f"{metrics}"
    )
    if last_options:
        shown = "; ".join(
            f"{o}: π {v['prior']:.2f}, "
            + ", ".join(f"{k} {x:.3g}" for k, x in v.items() if k in ("return", "winding"))
            for o, v in enumerate(last_options)
        )
        print(f"options (greedy, each on its own): {shown}")
    print(
        f"run: {run_dir}  policy: {summary['policy']}  plot: {summary['plot']}"
        + (f"  video: {summary['video']}" if summary.get("video") else "")
        + f"  (tensorboard --logdir {run_dir.parent})"
    )
    return summary


def main(argv: list[str] | None = None) -> int:
    """The console script: parse, run, print one-line errors (exit status 2)."""
    import tyro

    argv = list(sys.argv[1:] if argv is None else argv)
    args = tyro.cli(Args, args=argv)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning, module="tensorboard")
            run(args, argv)
    except UserError as err:
        if args.debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "interrupted; the last checkpoint is kept (resume with --resume RUN)", file=sys.stderr
        )
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
