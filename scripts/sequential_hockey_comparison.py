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
    # the earlier defaults (zone reward as is, isotropic exploration, "reliability"):
    python scripts/sequential_hockey_comparison.py --zone-smoothing 0 \
        --exploration isotropic --hireps-covariance reliability

``--ray`` runs the seeds as Ray tasks (a local Ray started on demand, or ``--ray-address``),
with the same per-seed numbers as the run in this process.

Writes ``curves.json`` (per-seed learning curves) and ``learning_curves.png`` (mean and ± one
standard deviation over seeds per learner, episodes on the x axis) to ``--out``, prints one line
per seed and a JSON summary (per-seed final rewards, mean ± std).

The shots are simulated for 1.5 s (``--shot-duration``) instead of the task's 2.5 s: a control
puck that has not reached the target 1.3 s after the strike is slower than 1.8 m/s and would
move it ≤ 0.12 m, and the rest of both slides is closed-form either way; it halves the cost.
The final greedy policies are evaluated with the default 2.5 s window as well
(``default_window_per_seed`` in the summary).

Settings the seed paper leaves open, chosen on seeds 0 and 1 (time-indexed HiREPS alone, 1,500
episodes, greedy return on the 100 test episodes; optimum 3):

* 5 options per shot (the earlier default) fits each option from ~10 effective samples in 14
  dimensions: its covariance loses most directions in the first update (option entropy −26 →
  −65 … −120 nats) and what is left depends on the draw (with the earlier μ_T = 0.1, seed 7
  ends at 0.48 against 1.14 for episodic REPS, the same seed with the learners on separate
  random streams at 1.65; the greedy shot 1 never leaves zone 0 there). One option
  per shot (a time-indexed contextual REPS; the per-shot context does the adapting) with
  the earlier 30 × 50 episodes and history 2: 0.98; history 4: 0.72; 2 × the exploration std:
  0.76 (seed 0);
* the demonstration at 2.2 m/s instead of 1.8 m/s (:class:`~torchreps.envs.SequentialHockey`'s
  ``demo_speed``): 1.78 (seed 0); with ε = 1 instead of 0.5: 0.71;
* 60 updates of 25 episodes with history 4 (the same 1,500 episodes; each fit still sees 100
  episodes, the policy takes twice as many KL-bounded steps): 2.74 / 2.76 (seeds 0 / 1); with
  the 1.8 m/s demonstration 1.70 (seed 0); with history 6 2.24 / 0.75.

Measured on the present task (μ_T = 0.18) with the isotropic exploration
(``--exploration isotropic --hireps-covariance reliability --zone-smoothing 0``, the earlier
defaults),
time-indexed HiREPS alone, same schedule:

* Why RBF value features and the default covariance estimate stop at zone 2 (seed 2, 30 RBF
  centres): the effective sample size stays at 40–58 of 100 in every step and update (no
  weight collapse), but the greedy shot 1 moves the target by 0.15–0.20 m in every one of the
  60 updates (the shots 2 and 3 grow to 0.38 / 0.34 m), leaving it at 1.12–1.42 m; the option
  entropies fall −26 → −87 / −87 / −94 nats, and by the last update all 25 exploring episodes
  end in zone 2 (the greedy targets at 1.65–1.96 m). The zone reward is flat inside a zone,
  so once no sample crosses 2.2 m nothing points further out. Zone 3 is within reach from
  there: the shots learned below move the target by 0.4–0.6 m each. A stronger
  demonstration (2.5 m/s) does not get there either: 1.52 (seed 0).
* Value features (the V_k of Eq. 12–15): "quadratic" (6 per shot) lets V_2 and V_3 rank the
  target's positions by how far out they are from few samples, and shot 1 learns (the greedy
  shot 1 moves the target 0.31 m after 20 updates on seed 0, 0.16 m with the RBF features and
  quadratic terms added); seeds 0 / 1: 2.09 / 2.74 (on seed 0 the greedy shot 1 breaks the
  joint limits in 11 of the 100 test episodes). RBF with quadratic terms: 0.56 after 40
  updates (seed 0); "linear": 1.17 (seed 0); [1, ρ, ρ², ρ³, s] with ρ = ‖s‖: 2.62 / 1.86.
  With the quadratic features, ε = 0.75: 2.76 / 1.65; 100 updates of 15 episodes with history
  6: 2.79 / 1.72; an entropy-loss bound of 0.5 nats per update: 1.81 (seed 1); 1.5 × the
  exploration std: 1.95 (seed 1). Where these stop short it is zone 2 with the exploration
  nearly gone (entropy −80 … −113 nats).
* The "guarded" covariance estimate of the options (an update loses no entropy to the
  sampling noise of ~45 effective samples in 14 dimensions, only what the weights ask for):
  2.83 / 2.63 on seeds 0 / 1 with the quadratic features, entropy −26 → −58 … −63 nats, 100 %
  / 85 % of the test episodes in zone 3.
* That pair does not carry over to seeds it was not tuned on: ``--value-features quadratic
  --hireps-covariance guarded --seeds 5 --first-seed 2`` gives time-indexed HiREPS 1.33 /
  2.15 / 1.78 / 1.57 / 1.72 (1.71 ± 0.30) against episodic REPS 1.06 / 1.18 / 0.89 / 0.16 /
  0.57, where the defaults give 1.79 ± 0.65 (seeds 2–4: 1.82 each). On seed 4 the exploring
  episodes of the last 20 updates end 84–100 % in zone 2 and none in zone 3, at 1.94–2.02 m
  on average (entropy still −55 … −63 nats): the greedy shots 1 and 2 move the target only
  0.23 / 0.26 m, shot 3 (paid by r_F directly) 0.56 m. Inside zone 2 the final reward is flat,
  so the weights see no difference between a target left at 1.85 m and one at 2.15 m, and a
  KL-bounded step moves the shots only where some samples cross a zone boundary. Wider
  exploration to make them cross (2 × the exploration std, guarded): 0.64 / 0.58 (seeds
  2 / 4, the shots learn slower); ε = 1 (guarded, quadratic): 1.40 (seed 4); two options per
  shot started at the demonstration and at a 2.5 m/s shot at the start box's centre (diverse
  shot strengths for the options to choose from; guarded, quadratic): 2.70 / 1.17 on seeds
  2 / 4, 1.36 / 1.76 / 0.75 / 1.00 / 1.86 on seeds 7–11 (mean 1.35). With the
  isotropic exploration the defaults therefore stay at the RBF features and the
  "reliability" estimate, and no setting measured reached ≥ 2.5 on unseen seeds.

Shaped exploration (``--exploration shaped --hireps-covariance guarded``; with the zone reward
as is, ``--zone-smoothing 0``).
The isotropic exploration std above spreads the mallet at the demonstration by 2.1 × 1.6 cm
(along × across the stroke) but its speed by only 0.075 m/s: 70 % of exploring shots at a
target at the start box's centre miss it (a centimetre across turns the control puck by
0.13 rad), and the shots' strength, which decides how far the target goes, is hardly explored.
:meth:`~torchreps.envs.SequentialHockey.shaped_exploration_cov` explores in the mallet's terms
instead (2 mm across, 0.2 m/s of speed along, 0.05 m/s across): 2 % miss. Screened on new
seeds 12–17 (time-indexed HiREPS alone, same schedule, greedy return):

* shaped, "reliability": 1.35 / 1.76 (seeds 12 / 13). Every test episode still ends in zone 2
  and no exploring episode reaches zone 3 in any update; the greedy shot 1 keeps the
  demonstration's planned mallet speed (2.17–2.2 m/s, 0.22–0.24 m of displacement), shots 2
  and 3 reach 2.5–2.6 m/s. The exploration of the shots' speed falls from 0.2 to 0.02–0.05 m/s
  by update 60 (entropy −84 → −118 … −121 nats): the "reliability" fit loses about
  d(d + 1)/(4 ν) ≈ 1.2 nats per update to sampling noise (d = 14, ν ≈ 45), spread over all
  directions, also over the strength that is still to be learned.
* + the evolution-path step-size control per option (as episodic REPS has it): 1.37 / 1.61;
  its path stays at 0.6–1.3 times its expected length (10 of the 14 whitened directions carry
  sampling noise only), so it does not widen the search. + "quadratic" value features:
  1.69 / 1.67; value features [1, ρ, ρ²] (ρ = ‖s‖): 1.40 / 1.17; 0.3 m/s of speed: 1.80 (13).
* shaped, "guarded" (no entropy lost to sampling noise): 2.41 / 2.77 / 2.46 / 1.70 / 2.81 /
  2.15 (seeds 12–17); the speed's exploration keeps 0.04–0.09 m/s at update 60 (entropy
  −84 → −104 … −108 nats), exploring episodes cross into zone 3 from update 40 on and the
  greedy shots grow to 0.3–0.65 m. Where it stops short a shot's aim has drifted: its hits
  graze the target (seed 15: shot 1 touches in 89 % of the test episodes but moves the
  target only 0.13 m at 2.25 m/s, the demonstration's 0.23 m; seed 17: shot 2, 0.25 m at
  2.59 m/s). Inside the contact window the shot's own reward (−min distance ≈ −0.08 m for
  any touch) does not tell a centred hit from a grazing one; only V_{k+1} does.
  With it, "quadratic": 2.08 (13); 0.3 m/s of speed: 2.35 / 2.36 / 2.06 (12–14); ε = 0.75:
  2.72 / 1.89 (12 / 14; on 14 the third shot learns to miss the target, whose next zone
  boundary, 2.6 m, lies a strong shot away).

Validated with both learners on seeds 2–11, none used for any choice (``--seeds 5
--first-seed 2`` and ``--first-seed 7``), against the defaults on the same seeds (rerun on
the same code; seed 6 gives the same 1.719 / 0.840 with the code before this setting existed):

========================  ==============================  ==============================
learner, seeds            shaped, "guarded"               defaults
========================  ==============================  ==============================
time-indexed HiREPS, 2–6  2.80 1.68 2.27 1.77 2.79        1.81 1.82 1.44 2.73 1.72
time-indexed HiREPS, 7–11 1.08 2.80 1.76 2.55 2.07        1.93 2.83 2.78 0.81 2.63
episodic REPS, 2–6        0.79 0.69 0.34 0.47 0.10        0.82 1.06 1.00 0.29 0.84
episodic REPS, 7–11       0.85 0.43 0.75 0.56 0.46        0.72 0.96 0.45 1.61 0.35
========================  ==============================  ==============================

Time-indexed HiREPS: 2.16 ± 0.59 over the 10 seeds against 2.05 ± 0.67 (paired difference +0.11
± 0.99, better in 4 seeds of 10: no measurable gain), ≥ 2.5 in 4 of 10 seeds against 4 of 10,
above episodic REPS in 10 of 10 against 9 of 10 (seed 10: all of the defaults' greedy test
episodes end in zone 1, shots of 0.19 / 0.20 / 0.30 m); episodic REPS does worse with the
shaped exploration (0.54 ± 0.23 against 0.81 ± 0.39). The shaped exploration moves the failure
from the strength of the first shot to the last shot: where it stops short the third shot
mostly learns to leave the target alone (seeds 3 / 5 / 7 / 9 / 11: 0.10 / 0.15 / 0.02 / 0.06 /
0.13 m; seeds 3 and 5 end in zone 2 in 94 / 98 % of the test episodes, seed 7 in zone 1 in
72 %), and seed 4 overshoots zone 3 in 19 %. So the isotropic defaults stayed, and
time-indexed HiREPS's ≥ 2.5 on unseen seeds was reached by neither, until the zone edges were
blurred (below).

Blurred zone edges (``--zone-smoothing 0.1``, with ``--exploration shaped --hireps-covariance
guarded`` the defaults). Measured first (time-indexed HiREPS alone, per update: the zones the
exploring episodes reach, each shot's displacement, option entropies, ESS, greedy test
episodes every 10 updates), seed 12 with the earlier defaults: the greedy shot 1 moves the
target 0.07–0.14 m in every evaluation while shots 2 and 3 grow to 0.55 / 0.51 m, and every
test episode ends in zone 2 (1.89). Shot 1 is paid only through V_2, and while the zone
reward is flat inside zone 2 a target sent further by shot 1 ends in the same zone, so V_2
does not rise with the distance. The learners therefore train on
:func:`~torchreps.envs.sequential_hockey.smoothed_zone_reward`, the expected zone value of
the final distance under N(0, σ²) noise: the same zone values (σ → 0 gives them), a slope
inside every zone towards the next one, its maximum inside zone 3 (2.37 m for σ = 0.1 m),
and a falling edge at 2.6 m that a last shot sees before it overshoots. The greedy scores
still pay the zones. Seed 12: 2.65, shot 1 moves the target 0.28 m (0.07 before). Screened
on seeds 12–14 (time-indexed HiREPS alone; earlier defaults 1.89 / 1.35 / 1.65):

* σ = 0.1 m: 2.65 / 1.82 / 2.80; σ = 0.2 m: – / 1.82 / 2.79. Seed 13 stops at 2.06 m
  (every exploring episode of update 60 within 2.02–2.09 m, entropy −87 … −93 nats): the
  target still moves out by ~0.01 m per update, too slowly for 60 updates.
* σ = 0.1 m with "guarded": 2.30 / 1.67 / 2.73; with an entropy-loss bound of 0.5 nats per
  update (both learners): 2.53 / 1.82 / 2.72; with the shaped exploration and
  "reliability": 1.54 / 1.79 (12 / 13).
* σ = 0.1 m, shaped, "guarded": 2.69 / 2.70 (12 / 13; without the blurring 2.41 / 2.77): the
  shots' strength is explored (0.2 m/s) and not lost to sampling noise, and the blurred
  reward now says which strength is better inside a zone.

Validated with both learners on seeds 2–11, none used for any choice, σ = 0.1 m, with the
shaped exploration ("guarded" for HiREPS) and with the isotropic one ("reliability"); the
earlier defaults and shaped, "guarded" without blurring are in the table above:

=================  =================================================  ==========
learner, σ = 0.1   seeds 2 … 11                                       mean ± std
=================  =================================================  ==========
HiREPS, shaped     2.74 2.73 2.82 2.65 2.72 1.78 2.79 2.78 2.80 2.65  2.64 ± 0.31
REPS, shaped       0.90 0.76 0.49 0.17 0.49 0.95 0.42 0.75 0.74 0.56  0.62 ± 0.24
HiREPS, isotropic  1.58 2.49 2.73 2.67 1.09 2.38 2.41 2.82 1.81 1.99  2.20 ± 0.57
REPS, isotropic    1.04 0.82 1.07 0.35 1.48 0.79 0.88 0.70 1.36 0.89  0.94 ± 0.32
=================  =================================================  ==========

With the blurred zones, the shaped exploration and "guarded" (the defaults now), time-indexed
HiREPS reaches ≥ 2.5 in 9 of 10 unseen seeds (2.64 ± 0.31; the earlier defaults 2.05 ± 0.67,
4 of 10, paired +0.60; shaped, "guarded" without blurring 2.16 ± 0.59, paired +0.49, better
by > 0.2 in 7 of 10 and within 0.07 in the other 3) and is above episodic REPS in every seed,
whichever exploration episodic REPS gets (its best seed with any of the four settings is
1.61). The failure left is seed 7: the third shot learns to leave the target alone (0.02 m;
shots 1 and 2 move it 0.47 / 0.46 m, 98 % of the test episodes end in zone 2). With the
isotropic exploration the blurring alone gives +0.15 (better in 5 of 10): there the strength
of the shots is hardly explored. Episodic REPS does better with the isotropic exploration
(0.94 against 0.62), as without the blurring.

On seeds 18–20, also unseen: time-indexed HiREPS 2.79 / 2.70 / 2.35 (episodic REPS 0.60 /
0.16 / 0.82) with the defaults, against 0.80 / 2.81 / 0.83 (episodic REPS 0.51 / 0.59 / 0.62)
with the earlier ones (``--zone-smoothing 0 --exploration isotropic --hireps-covariance
reliability``; on seeds 18 and 20 the greedy shot 1 moves the target 0.03 / 0.06 m and every
test episode ends in zone 1).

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
    """initial options per shot of time-indexed HiREPS"""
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
    episodic REPS keeps "reliability"; the earlier default was "reliability"; see the module
    docstring"""
    rbf_centers: int = 30
    """RBF centres of the "rbf" value-function features"""
    shot_duration: float = 1.5
    """simulated time per shot (s) while learning (the task's default is 2.5 s; see the module
    docstring); the final policies are also evaluated with the default window"""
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
) -> list[HierarchicalPolicy]:
    """Per shot: options around the demonstration (one at it, the others spread by one
    exploration std), each with the initial exploration covariance of :func:`initial_cov`,
    gating Gaussians of 1 m over the table."""
    g = torch.Generator().manual_seed(seed)
    std = task.exploration_std()
    cov = initial_cov(task, exploration)
    lo, hi = (torch.tensor(b, dtype=torch.float64) for b in (task.context_low, task.context_high))
    policies = []
    for _ in range(task.horizon):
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
        policies=shot_policies(
            task,
            args.options,
            seed,
            args.entropy_loss_bound,
            args.hireps_covariance,
            args.exploration,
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
    if args.hireps_covariance not in COVARIANCE_ESTIMATES:
        raise ValueError(
            f"hireps_covariance must be one of {COVARIANCE_ESTIMATES}, "
            f"got {args.hireps_covariance!r}"
        )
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
