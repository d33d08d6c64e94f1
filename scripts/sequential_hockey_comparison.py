"""Sequential robot hockey: time-indexed HiREPS against episodic REPS (the paper's third result).

Time-indexed HiREPS learns one gated policy per shot (context: where the target puck is now);
episodic REPS learns one 42-dimensional parameter vector for all three shots from the target's
start position (:class:`~torchreps.envs.OpenLoopTask`). Both
start from the demonstration shot with the same initial exploration (``--exploration``: by
default the task's ``shaped_exploration_cov()`` per shot, or diag(``exploration_std()``²);
block diagonal over the three shots for episodic REPS) and train on the zone reward with
blurred edges (``--zone-smoothing``, below); after every update the
greedy policy is evaluated on ``--test-episodes`` fresh episodes (mean return: zone 0–3 plus
the per-shot penalties; the optimum is 3). Each learner draws its episodes from its own
generator (seeded by the run's seed), so one learner's samples never depend on the other's.

    python scripts/sequential_hockey_comparison.py --seeds 5                  # seeds 0–4
    python scripts/sequential_hockey_comparison.py --seeds 5 --first-seed 2 --ray  # 2–6, on Ray
    # the zone reward as is (no blurring; see "Exact zones" below):
    python scripts/sequential_hockey_comparison.py --zone-smoothing 0 --shot-duration 2.5 \
        --iterations 100 --episodes 15 --history 7

``--ray`` runs the seeds as Ray tasks (a local Ray started on demand, or ``--ray-address``),
with the same per-seed numbers as the run in this process.

Writes ``curves.json`` (per-seed learning curves) and ``learning_curves.png`` (mean and ± one
standard deviation over seeds per learner, episodes on the x axis) to ``--out``, prints one line
per seed and a JSON summary (per-seed final rewards, mean ± std).

Shot window. While learning (and in the curves) the shots are simulated for 1.5 s
(``--shot-duration``) instead of the task's 2.5 s, which halves the cost; the rest of both
slides is closed-form, and a shot whose control puck is still on course to the target at the
end of the window is simulated again for the task's ``resolving_duration()`` (6.36 s), so a
late contact is a contact. Before the task did that, the closed-form tail passed through the
target (reward −min distance ≈ 0, better than the ≈ −0.074 m of a touch, target unmoved), and
with the exact zones a learner exploited it: on seed 14 (exact zones, 100 × 15 episodes) the
greedy third shot reached its target only after the window for 66 % of the targets beyond
1.85 m (6 % in the 2.5 s window), and every test episode ended in zone 2 near 1.9 m (1.70). The
exact-zone measurements below predate the fix, except those of ``--option-epsilon``. The final
greedy policies are also evaluated in the default 2.5 s window (``default_window_per_seed`` in
the summary).

Settings the seed paper leaves open (time-indexed HiREPS alone unless said; greedy return on
the 100 test episodes, optimum 3):

* Options per shot. Five options fit each from ~10 effective samples in 14 dimensions and lose
  most of their covariance in the first update (seed 7, earlier physics: 0.48 against 1.14
  for episodic REPS);
  one option per shot (a time-indexed contextual REPS; the per-shot context does the adapting)
  is the default. Several options started at different shot strengths (``--option-speeds``,
  shots aimed at the start box's centre; exact zones, shaped, "guarded", 1.5 s window): 2.2 /
  2.6 m/s 1.70 / 2.70 / 2.19 on seeds 12 / 15 / 17 (one option 2.41 / 1.70 / 2.15); 1.8 / 2.2 /
  2.5 m/s 1.87 after 60 updates (seed 12). The gating's prior follows the weights, and the
  weaker options of shots 2 and 3 are pruned within 20–50 updates: what is left is one option
  per shot from another start, not a strong and a soft shot chosen by the context.
  ``--option-epsilon`` bounds that (exact zones, 2.5 s window, 100 × 15, history 7, 2.2 / 2.6
  m/s, on the present task): 0 holds every shot's marginal (one KL bound and value function
  per option and shot), > 0 moves it towards the paper's by at most ε_o nats per update. Tuning
  seed 15: the paper's M-step 1.82, ε_o = 0 1.82 (both options kept at 0.5; the greedy policy
  takes the first of the tied options, and half the episodes go to each), 0.005 2.41, 0.02
  2.54 (one option 2.45; seed 12: the paper's 2.79, one option 2.80). Seeds 2–11, none used
  for a choice (one option and episodic REPS rerun on seeds 2–6 only):

  ===================  ========================  ========================  ===========
  exact zones          seeds 2–6                 seeds 7–11                mean ± std
  ===================  ========================  ========================  ===========
  one option           2.03 2.74 2.68 1.81 2.65                            2.38 ± 0.43
  2 options, paper's   2.18 1.80 1.79 1.82 1.70  2.80 2.63 2.81 2.75 2.81  2.31 ± 0.49
  2 options, ε_o 0.02  1.81 1.80 1.78 2.78 2.58  2.74 1.81 2.66 1.64 2.81  2.24 ± 0.51
  episodic REPS        0.04 0.15 0.39 0.29 0.13                            0.20 ± 0.14
  ===================  ========================  ========================  ===========

  The bound changes which seeds fail, not how many (paired −0.07 ± 0.64 against the paper's
  M-step, better in 2 of 10, worse in 5; ≥ 2.5 in 5 of 10 either way). It slows the first
  updates only: KL(c ‖ π) ≤ ε_o allows ever larger log-odds steps as an option's share falls,
  so the weaker option of each shot is still pruned within 40–60 updates (ε_o = 0.005: 40),
  while the exploring episodes are still in zones 0–2; what decides a run is still the plateau
  below, not the options. With the blurred zones (the defaults otherwise), 2 options and ε_o =
  0.02: 2.79 2.76 2.48 2.49 2.08 on seeds 2–6 (one option 2.74 2.73 2.82 2.65 2.72) and 2.21
  on seed 7 (one option 1.76 on this code).
* Schedule (seeds 0 / 1). 30 × 50 episodes, history 2: 0.98 (seed 0); 60 × 25, history 4 (each
  fit still sees 100 episodes, twice as many KL-bounded steps): 2.74 / 2.76, the default; with a
  1.8 m/s demonstration instead of 2.2 m/s 1.70; history 6 2.24 / 0.75.
* Value features (the V_k of Eq. 12–15; isotropic exploration): RBF (30 centres at sample
  points, median bandwidth), the default; "quadratic" 2.09 / 2.74 on seeds 0 / 1, with
  "guarded" 1.71 ± 0.30 on seeds 2–6 (RBF, "reliability" 1.79 ± 0.65); "linear" 1.17 (seed 0).
* Exploration and covariance. diag(``exploration_std()``²) spreads the mallet at the
  demonstration by 2.1 × 1.6 cm (along × across the stroke) but its speed by only 0.075 m/s:
  70 % of the shots at a target at the box centre miss it, and the shots' strength is hardly
  explored. :meth:`~torchreps.envs.SequentialHockey.shaped_exploration_cov` explores 2 mm
  across and 0.2 m/s of speed (2 % miss). The "reliability" fit loses ≈ d(d + 1)/(4ν) ≈ 1.2 nats
  per update to sampling noise (d = 14, ν ≈ 45), also in the strength still to be learned;
  "guarded" only what the weights ask for. Exact zones, seeds 12–17: shaped, "reliability" 1.35
  / 1.76 (12 / 13); shaped, "guarded" 2.41 / 2.77 / 2.46 / 1.70 / 2.81 / 2.15.

Episodic REPS's covariance. Its first update fits 42 parameters from 25 episodes, so the
weighted scatter spans at most 22 directions and the "reliability" fit puts the other 20–21 at
the eigenvalue floor (measured after update 1 on seeds 2–6; the entropy drops to −315 nats at
once), where they stay, since later samples have no spread there; the fit warns
(``NumericalWarning``). ``--reps-covariance guarded`` keeps them (entropy −262 after update 1)
but not the outcome: REPS alone, the defaults otherwise, seeds 2–6: "guarded" 1.02 0.37 0.34
0.93 0.74 (0.68 ± 0.30) against "reliability" 0.99 0.77 0.48 0.18 0.45 (0.57 ± 0.31), paired
+0.11 ± 0.44. The open-loop vector's weakness is its own, not this collapse; the default stays
"reliability" (the seed paper's), and the tables below use it.

Blurred zone edges (the defaults: ``--zone-smoothing 0.1 --exploration shaped
--hireps-covariance guarded``). The zone reward is flat inside a zone: shot 1 is paid only
through V_2, and once no sample crosses the next boundary nothing points further out (seed 12,
exact zones: the greedy shot 1 moves the target 0.07–0.14 m in every evaluation, every test
episode ends in zone 2). The learners therefore train on
:func:`~torchreps.envs.sequential_hockey.smoothed_zone_reward`, the expected zone value of the
final distance under N(0, σ²) noise: the same zone values (σ → 0 gives them), a slope inside
every zone towards the next one, its maximum inside zone 3 (2.37 m for σ = 0.1 m), a falling
edge at 2.6 m. The greedy scores still pay the zones. Screened on seeds 12–14 (σ = 0.2 m and
the other covariances and explorations did no better); validated with both learners on seeds
2–11, none used for any choice:

=================  =================================================  ==========
learner, σ = 0.1   seeds 2 … 11                                       mean ± std
=================  =================================================  ==========
HiREPS, shaped     2.74 2.73 2.82 2.65 2.72 1.78 2.79 2.78 2.80 2.65  2.64 ± 0.31
REPS, shaped       0.90 0.76 0.49 0.17 0.49 0.95 0.42 0.75 0.74 0.56  0.62 ± 0.24
HiREPS, isotropic  1.58 2.49 2.73 2.67 1.09 2.38 2.41 2.82 1.81 1.99  2.20 ± 0.57
REPS, isotropic    1.04 0.82 1.07 0.35 1.48 0.79 0.88 0.70 1.36 0.89  0.94 ± 0.32
=================  =================================================  ==========

Time-indexed HiREPS reaches ≥ 2.5 in 9 of 10 unseen seeds and is above episodic REPS in every
one (on seeds 18–20 2.79 / 2.70 / 2.35 against 0.60 / 0.16 / 0.82); the failure left, seed 7,
is a third shot that leaves the target alone (0.02 m; 98 % end in zone 2).

Exact zones (``--zone-smoothing 0``), both learners, seeds 2–11 and 18–20 (none used for a
choice). "before": the defaults otherwise (60 × 25, history 4, 1.5 s window; seeds 2 and 3
rerun on this code: the same 2.80 / 1.68 and 0.79 / 0.69); "after": the 2.5 s window and 100
updates of 15 episodes with history 7 (each fit still sees ~100 episodes, the policy takes
1.7 × as many KL-bounded steps):

==============  ========================  ========================  ==============
exact zones     seeds 2–6                 seeds 7–11                seeds 18–20
==============  ========================  ========================  ==============
HiREPS, before  2.80 1.68 2.27 1.77 2.79  1.08 2.80 1.76 2.55 2.07  2.52 2.61 2.81
HiREPS, after   2.65 2.74 2.52 1.82 2.71  1.74 2.57 2.18 2.78 1.77  2.60 1.81 2.49
REPS, before    0.79 0.69 0.34 0.47 0.10  0.85 0.43 0.75 0.56 0.46  0.70 −0.14 0.69
REPS, after     0.04 0.15 0.39 0.29 0.13  0.13 0.03 0.22 0.64 0.35  0.35 0.67 0.15
==============  ========================  ========================  ==============

Time-indexed HiREPS over the 13 seeds: 2.34 ± 0.41 after, 2.27 ± 0.55 before (paired +0.07 ±
0.48, better in 7 of 13: no measurable gain; seeds 2–11 alone +0.19), ≥ 2.5 in 7 of 13 either
way, above episodic REPS in every seed either way; episodic REPS does worse with the longer
schedule (0.27 ± 0.21 against 0.51 ± 0.29). So neither reaches ≥ 2.5 on the exact zones, and
the defaults keep the blurred training reward. Where "after" stops short (seeds 5, 7, 11, 19:
98–100 % of the test episodes in zone 2; seed 9: 58 %) the failure is the one below.

What stops it, measured per update (zones the exploring episodes reach, each shot's push,
option entropies, ESS, the dual's advantages): every failing run sits on a plateau of the zone
reward, all exploring episodes in one zone and none beyond the next boundary, where the
weights carry no information about the shots' strength (ESS 40–55 of ~100, the entropy
falling only slowly). Tuning seeds 12 / 14 / 15 / 17 (before 2.41 / 2.46 / 1.70 / 2.15):
2.5 s window alone 2.44 / 2.75 / 1.78 / 1.76; 100 × 15, history 7 (1.5 s) 2.82 / 1.70 / 2.80 /
1.79 (13: 2.50); both 1.82 on 14; 150 × 10, history 10 (1.5 s) 1.77 (17); an entropy-loss
bound γ = 0 (2.5 s) 1.80 / 2.36 (14 / 17), γ = 0.2 1.91 (17); "quadratic" value features
(2.5 s) 1.79 (17). The return-to-go of the exploring episodes does rise with the target's
distance before shots 2 and 3 (correlation 0.2–0.7), but the weights see it only where some
samples cross a zone boundary, and which seeds get there within 1,500 episodes varies.

Episodic REPS gets the same ε, history, schedule and initial exploration, and keeps the default
("reliability") covariance estimate and step-size control: with "guarded" (and the isotropic
exploration) it ended at 0.07 (see :class:`~torchreps.policies.LinearGaussianPolicy`).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
from pathlib import Path

import torch
import tyro
from tqdm import tqdm

import torchreps
from torchreps import envs
from torchreps.envs.wrappers import OpenLoopTask
from torchreps.policies import GaussianGating, HierarchicalPolicy, LinearGaussianPolicy
from torchreps.policies.weighted_fit import COVARIANCE_ESTIMATES
from torchreps.sweep import sweep

HIREPS, REPS = "time-indexed HiREPS", "episodic REPS (42 parameters)"
VALUE_FEATURES = ("rbf", "quadratic", "linear")
EXPLORATIONS = ("shaped", "isotropic")


@dataclasses.dataclass
class Args:
    iterations: int = 60
    """updates of each learner"""
    episodes: int = 25
    """episodes per update (the paper's 1,500 episodes = 60 × 25)"""
    options: int = 1
    """initial options per shot of time-indexed HiREPS (ignored with ``option_speeds``)"""
    option_speeds: tuple[float, ...] = ()
    """mallet speeds (m/s): one option per shot for each, starting at the task's
    ``aimed_params`` at the start box's centre with that speed (the demonstration is 2.2 m/s);
    empty: ``options`` options around the demonstration"""
    epsilon: float = 0.5
    """KL bound per update (both learners)"""
    history: int = 4
    """iterations whose samples are reused (both learners)"""
    value_features: str = "rbf"
    """value-function features φ_k(s) of time-indexed HiREPS: "rbf" (``rbf_centers`` Gaussians
    at sample points, the median bandwidth), "quadratic" (constant, linear and quadratic terms
    of the target's position) or "linear"; see the module docstring"""
    exploration: str = "shaped"
    """initial exploration of both learners: "shaped" (the task's ``shaped_exploration_cov()``,
    chosen in the mallet's strength and heading) or "isotropic" (diag(``exploration_std()``²),
    the earlier default); see the module docstring"""
    hireps_covariance: str = "guarded"
    """covariance estimate of time-indexed HiREPS's options (``covariance_estimate`` of
    :class:`~torchreps.policies.LinearGaussianPolicy`: "reliability", "guarded" or "leverage");
    episodic REPS has its own (``reps_covariance``); the earlier default was "reliability"; see
    the module docstring"""
    reps_covariance: str = "reliability"
    """covariance estimate of episodic REPS (as ``hireps_covariance``). With "reliability" its
    first update, 25 episodes for 42 parameters, floors 20–21 directions at the eigenvalue floor
    for good (the fit warns); "guarded" keeps them (see the module docstring)"""
    rbf_centers: int = 30
    """RBF centres of the "rbf" value-function features"""
    shot_duration: float = 1.5
    """simulated time per shot (s) while learning (the task's default is 2.5 s); shots that
    meet the target after it are simulated again with the task's resolving window (see the
    module docstring). The final policies are also evaluated with the default window"""
    test_episodes: int = 100
    eval_every: int = 10
    """updates between greedy evaluations (and after the last one)"""
    seeds: int = 1
    """number of seeds to run"""
    first_seed: int = 0
    """seeds are first_seed, first_seed + 1, ..."""
    zone_smoothing: float = 0.1
    """σ (m): both learners train on the zone reward with Gaussian-blurred edges
    (:func:`~torchreps.envs.sequential_hockey.smoothed_zone_reward`, the task's
    ``zone_smoothing``); the greedy evaluations always pay the zones as defined. 0: train on
    the zones themselves (the earlier default); see the module docstring"""
    option_epsilon: float | None = None
    """time-indexed HiREPS: None, the seed paper's M-step (each shot's marginal over options
    follows the weights, and the gating's prior with it); 0: every shot's marginal over options
    held, one KL bound and value function per option and shot, gating kept; > 0: the held
    marginal (and the prior) moved towards the paper's by at most this KL per update
    (``option_epsilon`` of :class:`~torchreps.SequentialHiREPS`); see the module docstring"""
    entropy_loss_bound: float | None = None
    """γ: the most entropy (nats) one update may remove from each policy, for both learners
    (None: no bound, the seed paper's update)"""
    ray: bool = False
    """run the seeds as Ray tasks (one CPU and one rollout thread each)"""
    ray_address: str | None = None
    """Ray cluster to join (e.g. "auto"); default: a local Ray started on demand"""
    out: str = "results/sequential_hockey"


def initial_cov(task, exploration: str) -> torch.Tensor:
    """One shot's initial exploration covariance: the task's ``shaped_exploration_cov()`` ("shaped")
    or diag(``exploration_std()``²) ("isotropic")."""
    if exploration not in EXPLORATIONS:
        raise ValueError(f"exploration must be one of {EXPLORATIONS}, got {exploration!r}")
    if exploration == "shaped":
        return task.shaped_exploration_cov()
    return torch.diag(task.exploration_std() ** 2)


def shot_policies(
    task,
    options: int,
    seed: int,
    entropy_loss_bound: float | None = None,
    covariance_estimate: str = "reliability",
    exploration: str = "isotropic",
    speeds: tuple[float, ...] = (),
) -> list[HierarchicalPolicy]:
    """Per shot: options around the demonstration (one at it, the others spread by one
    exploration std), or with ``speeds`` one option per mallet speed, aimed at the start box's
    centre (``task.aimed_params``); each with the initial exploration covariance of
    :func:`initial_cov`, gating Gaussians of 1 m over the table."""
    g = torch.Generator().manual_seed(seed)
    std = task.exploration_std()
    cov = initial_cov(task, exploration)
    lo, hi = (torch.tensor(b, dtype=torch.float64) for b in (task.context_low, task.context_high))
    if speeds:  # the same aimed shots for every step
        centre = tuple(float(c) for c in (lo + hi) / 2)
        aimed = torch.stack([task.aimed_params(centre, float(v)) for v in speeds])
        options = len(speeds)
    policies = []
    for _ in range(task.horizon):
        if speeds:
            means = aimed
        else:
            z = torch.randn(options, task.param_dim, generator=g, dtype=torch.float64)
            z[0] = 0.0
            means = task.initial_params() + std * z
        opts = [
            LinearGaussianPolicy.with_std(
                2,
                task.param_dim,
                m,
                std,
                cov=cov,
                entropy_loss_bound=entropy_loss_bound,
                covariance_estimate=covariance_estimate,
            )
            for m in means
        ]
        gating = GaussianGating(2, options, means=((lo + hi) / 2).expand(options, 2), init_std=1.0)
        policies.append(HierarchicalPolicy(2, task.param_dim, gating=gating, options=opts))
    return policies


def make_learners(
    args: Args, task, seed: int
) -> tuple[torchreps.SequentialHiREPS, torchreps.ContextualREPS]:
    """Time-indexed HiREPS (:func:`shot_policies`) and episodic REPS on
    ``OpenLoopTask(task)``, both from the demonstration with the initial exploration of
    :func:`initial_cov` (block diagonal over the shots for the 42-dimensional vector)."""
    seq = torchreps.SequentialHiREPS(
        2,
        task.param_dim,
        task.horizon,
        epsilon=args.epsilon,
        history=args.history,
        features=None if args.value_features == "rbf" else args.value_features,
        rbf_centers=args.rbf_centers,
        option_epsilon=args.option_epsilon,
        policies=shot_policies(
            task,
            args.options,
            seed,
            args.entropy_loss_bound,
            args.hireps_covariance,
            args.exploration,
            args.option_speeds,
        ),
    )
    epi = torchreps.ContextualREPS(
        2,
        task.horizon * task.param_dim,
        epsilon=args.epsilon,
        history=args.history,
        init_mean=task.initial_params().repeat(task.horizon),
        init_cov=torch.block_diag(*[initial_cov(task, args.exploration)] * task.horizon),
        entropy_loss_bound=args.entropy_loss_bound,
        covariance_estimate=args.reps_covariance,
    )
    return seq, epi


def final_shots(seq, task, n: int, seed: int) -> dict[str, list[float]]:
    """Per shot of time-indexed HiREPS's greedy policy on the ``n`` test episodes: the target's
    mean displacement (m) and the option's entropy (nats); and the fraction of the episodes
    ending in each zone (0: none, then 1–3)."""
    out = seq.run_episodes(task, n, torch.Generator().manual_seed(seed), explore=False)
    moved = (out["next_contexts"] - out["contexts"]).norm(dim=-1).mean(1)
    zones = torch.bincount(out["final_rewards"].round().long(), minlength=4).double() / n
    return {
        "displacement": [round(float(d), 3) for d in moved],
        "entropy": [round(float(p.options[0].entropy()), 1) for p in seq.policy],
        "zone_rates": [round(float(z), 2) for z in zones],
    }


def run_seed(args: Args, seed: int, n_threads: int | None = None) -> dict[str, list[float]]:
    """Learning curves of both learners for one seed (greedy test return every
    ``eval_every`` updates)."""
    torch.set_num_threads(1)
    task = envs.make("sequential-hockey", shot_duration=args.shot_duration, n_threads=n_threads)
    episodic_task = OpenLoopTask(task)
    if args.zone_smoothing > 0:  # what the learners train on; scores use the zones as defined
        train_task = envs.make(
            "sequential-hockey",
            shot_duration=args.shot_duration,
            n_threads=n_threads,
            zone_smoothing=args.zone_smoothing,
        )
    else:
        train_task = task
    episodic_train_task = OpenLoopTask(train_task)
    test_g = 12345
    seq, epi = make_learners(args, task, seed)
    test_contexts = task.sample_contexts(args.test_episodes, torch.Generator().manual_seed(test_g))

    def seq_score(task=task) -> float:
        out = seq.run_episodes(
            task, args.test_episodes, torch.Generator().manual_seed(test_g), explore=False
        )
        return float(out["returns"].mean())

    def epi_score(episodic_task=episodic_task) -> float:
        return float(episodic_task.evaluate(test_contexts, epi.policy.mean(test_contexts)).mean())

    g_seq = torch.Generator().manual_seed(seed)
    g_epi = torch.Generator().manual_seed(10_000 + seed)
    curves = {"episodes": [0], HIREPS: [seq_score()], REPS: [epi_score()]}
    for it in tqdm(range(args.iterations), desc=f"seed {seed}", unit="update", disable=args.ray):
        ep = seq.run_episodes(train_task, args.episodes, g_seq)
        seq.tell(
            ep["contexts"], ep["params"], ep["rewards"], ep["next_contexts"], ep["final_rewards"]
        )
        epi.step(episodic_train_task, args.episodes, g_epi)
        if (it + 1) % args.eval_every == 0 or it + 1 == args.iterations:
            curves["episodes"].append((it + 1) * args.episodes)
            curves[HIREPS].append(seq_score())
            curves[REPS].append(epi_score())
    curves["final_shots"] = final_shots(seq, task, args.test_episodes, test_g)
    full = envs.make("sequential-hockey", n_threads=n_threads)  # the default 2.5 s window
    full_epi = OpenLoopTask(full)
    curves["final_default_window"] = {
        "hireps": seq_score(full),
        "episodic_reps": epi_score(full_epi),
    }
    return curves


def main(args: Args) -> dict:
    if args.value_features not in VALUE_FEATURES:
        raise ValueError(
            f"value_features must be one of {VALUE_FEATURES}, got {args.value_features!r}"
        )
    if args.exploration not in EXPLORATIONS:
        raise ValueError(f"exploration must be one of {EXPLORATIONS}, got {args.exploration!r}")
    for name in ("hireps_covariance", "reps_covariance"):
        if getattr(args, name) not in COVARIANCE_ESTIMATES:
            raise ValueError(
                f"{name} must be one of {COVARIANCE_ESTIMATES}, got {getattr(args, name)!r}"
            )
    if not all(v > 0 for v in args.option_speeds):
        raise ValueError(f"option_speeds must all be > 0 (m/s), got {args.option_speeds}")
    if not args.zone_smoothing >= 0:
        raise ValueError(f"zone_smoothing must be >= 0, got {args.zone_smoothing}")
    for name in ("seeds", "eval_every"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(args, name)}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    threads = 1 if args.ray else None
    results = sweep(
        run_seed,
        [(args, seed, threads) for seed in seeds],
        use_ray=args.ray,
        address=args.ray_address,
        desc="seeds",
    )
    runs = dict(zip(seeds, results, strict=True))
    for seed, c in runs.items():
        print(
            f"seed {seed}: after {c['episodes'][-1]} episodes (greedy, {args.test_episodes} "
            f"test episodes; optimum 3): time-indexed HiREPS {c[HIREPS][-1]:.3f}, episodic "
            f"REPS {c[REPS][-1]:.3f} (initial {c[HIREPS][0]:.3f}); HiREPS's greedy shots "
            f"move the target {c['final_shots']['displacement']} m, zones 0-3 "
            f"{c['final_shots']['zone_rates']}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "curves.json").write_text(
        json.dumps({"args": dataclasses.asdict(args), "curves": runs}, indent=1)
    )
    _plot(runs, out / "learning_curves.png")
    finals = {name: [runs[s][name][-1] for s in seeds] for name in (HIREPS, REPS)}

    def mean_std(values: list[float]) -> tuple[float, float]:
        return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0

    (h_mean, h_std), (r_mean, r_std) = mean_std(finals[HIREPS]), mean_std(finals[REPS])
    summary = {
        "bench": "sequential_hockey",
        "episodes": runs[seeds[0]]["episodes"][-1],
        "seeds": seeds,
        "hireps": round(h_mean, 3),
        "hireps_std": round(h_std, 3),
        "episodic_reps": round(r_mean, 3),
        "episodic_reps_std": round(r_std, 3),
        "hireps_per_seed": [round(v, 3) for v in finals[HIREPS]],
        "episodic_reps_per_seed": [round(v, 3) for v in finals[REPS]],
        "hireps_above_in_every_seed": all(
            h > r for h, r in zip(finals[HIREPS], finals[REPS], strict=True)
        ),
        "initial": round(statistics.fmean(runs[s][HIREPS][0] for s in seeds), 3),
        "default_window_per_seed": {
            name: [round(runs[s]["final_default_window"][name], 3) for s in seeds]
            for name in ("hireps", "episodic_reps")
        },
    }
    print(
        f"{len(seeds)} seeds: time-indexed HiREPS {h_mean:.3f} ± {h_std:.3f}, episodic REPS "
        f"{r_mean:.3f} ± {r_std:.3f} (mean ± std of the final greedy return; results in {out})"
    )
    print(json.dumps(summary))
    return summary


def _plot(runs: dict[int, dict[str, list[float]]], path: Path) -> None:
    """Mean and ± one standard deviation over seeds of each learner's curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(runs.values()))
    x = torch.tensor(first["episodes"], dtype=torch.float64)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in (HIREPS, REPS):
        y = torch.tensor([c[name] for c in runs.values()], dtype=torch.float64)
        mean = y.mean(0)
        std = y.std(0) if y.shape[0] > 1 else torch.zeros_like(mean)
        (line,) = ax.plot(x, mean, label=name)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.25)
    ax.axhline(3.0, color="0.5", linestyle=":", linewidth=1, label="optimum (zone 3)")
    ax.set_xlabel("episodes")
    ax.set_ylabel("mean return (greedy policy)")
    ax.set_title(f"sequential robot hockey, {len(runs)} seed(s), mean ± std")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main(tyro.cli(Args))
