"""HiREPS learner: contextual REPS with a gated mixture of options (seed paper, Eq. 7–11).

One update appends the batch to the sample set q (the last ``history`` iterations), then runs a
few EM iterations on it:

- E-step: responsibilities p̃(o | s_i, ω_i) of the current policy (Eq. 9, log space);
- M-step: the HiREPS dual (:func:`~torchreps.duals.solve_hireps`) for p(s_i, ω_i, o) (Eq. 11),
  then weighted ML of the gating and of every option policy, and removal of options whose prior
  falls under the threshold. With the option marginal held (``option_epsilon=0``) and a
  context, the gating is kept and only the options are refitted (``fit_gating``).

The entropy bound κ (Eq. 10) is set once per update to ``entropy_fraction`` times the expected
entropy of the current responsibilities, so options are pushed apart at a fixed relative rate.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from ..duals import responsibility_entropy, solve_hireps
from ..duals._checks import check_epsilon
from ..features import FeatureMap, make_features
from ..policies import HierarchicalPolicy
from ..policies.option_birth import birth_options
from ..policies.split_merge import split_and_merge
from ..timing import phase
from ..warnings import ConvergenceWarning
from .base import Learner, SampleBuffer

__all__ = ["HiREPS", "OptionsLearner", "em_update"]


def relaxing_entropy_bound(solve: Callable[[Any], Any], kappa) -> tuple[Any, bool]:
    """``solve(kappa)``; if that does not converge, ``solve(None)`` (no entropy bound) instead.
    Returns the result and whether the bound was dropped.

    With few samples the entropy bound κ can be infeasible together with the KL bound and the
    feature constraints (the dual then diverges, η, ξ → ∞, and warns). The M-step then falls back
    to the problem without the bound, whose solution always exists; the learner reports it in
    its info as ``entropy_bound_relaxed``. The warning of the first attempt is not repeated; one
    of the relaxed solve is.
    """
    if kappa is None:
        return solve(None), False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        result = solve(kappa)
    if result.converged:
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return result, False
    return solve(None), True


def check_entropy_fraction(entropy_fraction: float | None) -> float | None:
    if entropy_fraction is None:
        return None
    value = float(entropy_fraction)
    if not value > 0:
        raise ValueError(f"entropy_fraction must be > 0 (or None for no bound), got {value}")
    return value


@dataclass
class EMOutcome:
    """What :func:`em_update` did: the last M-step's dual result, the entropy bound used
    (``None`` if unbounded) and the totals over the EM iterations."""

    result: Any
    kappa: torch.Tensor | None
    iterations: int
    converged: bool
    relaxed: bool


def em_update(
    policies: Sequence[HierarchicalPolicy],
    contexts: Sequence[torch.Tensor],
    params: Sequence[torch.Tensor],
    solve: Callable[[list[torch.Tensor], torch.Tensor | None], Any],
    weights: Callable[[Any, list[torch.Tensor]], list[torch.Tensor]],
    entropy_fraction: float | None,
    em_iterations: int,
    fit_gating: bool = True,
) -> EMOutcome:
    """The EM loop of HiREPS (seed paper, Eq. 8–11), for one policy or one per step.

    Each iteration: E-step, the responsibilities p̃(o | s, ω) of every policy on its samples
    (Eq. 9, log space); M-step, ``solve(resps, kappa)`` (the dual), whose per-policy weights
    p(s, ω, o) ``weights(result, resps)`` gives (each `N x O_k`), then weighted ML of each
    policy (gating and options, with pruning). The entropy bound κ_k (Eq. 10) is set once, at
    the first E-step, to ``entropy_fraction`` × the expected entropy of policy k's
    responsibilities; if the bounded dual cannot be solved, the M-step drops the bound
    (:func:`relaxing_entropy_bound`).

    Args:
        policies: the K hierarchical policies (K = 1 for HiREPS).
        contexts, params: their samples, each `N x d_s` and `N x d_ω`.
        solve: the M-step's dual, ``solve(resps, kappa) -> result`` (kappa `K` or ``None``).
        weights: ``weights(result, resps)``, the list of the K policies' sample weights.
        entropy_fraction: see above; ``None`` for no bound.
        em_iterations: number of EM iterations.
        fit_gating: refit the gating of each policy in the M-step (``False``: options only).
    """
    kappa, iterations, converged, relaxed, result = None, 0, True, False, None
    for em in range(int(em_iterations)):
        with phase("responsibilities"):
            resps = [
                torch.exp(pol.log_responsibilities(s, w))
                for pol, s, w in zip(policies, contexts, params, strict=True)
            ]
            if em == 0 and entropy_fraction is not None:
                kappa = entropy_fraction * torch.stack([responsibility_entropy(rp) for rp in resps])
        with phase("dual"):
            result, dropped = relaxing_entropy_bound(
                lambda kap, resps=resps: solve(resps, kap), kappa
            )
        relaxed |= dropped
        with phase("fit"):
            p_all = weights(result, resps)
            for pol, s, w, p in zip(policies, contexts, params, p_all, strict=True):
                pol.fit(s, w, p, fit_gating=fit_gating)
        iterations += result.iterations
        converged &= bool(result.converged)
    return EMOutcome(result, kappa, iterations, converged, relaxed)


class OptionsLearner(Learner):
    """What HiREPS and time-indexed HiREPS share: the settings of the EM update
    (:func:`em_update`), the sample set and the random option initialisation."""

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        epsilon: float,
        entropy_fraction: float | None,
        history: int,
        em_iterations: int,
        dual_ridge: float,
    ) -> None:
        check_epsilon(epsilon)
        if int(em_iterations) < 1:
            raise ValueError(f"em_iterations must be >= 1, got {em_iterations}")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.epsilon = float(epsilon)
        self.entropy_fraction = check_entropy_fraction(entropy_fraction)
        self.em_iterations = int(em_iterations)
        self.dual_ridge = float(dual_ridge)
        self.buffer = SampleBuffer(history)
        self.iteration = 0

    def _random_policy(self, num_options: int, **options: Any) -> HierarchicalPolicy:
        """:meth:`HierarchicalPolicy.random` with the learner's dimensions."""
        return HierarchicalPolicy.random(
            self.context_dim, self.param_dim, int(num_options), **options
        )

    def _check_policy(self, policy: HierarchicalPolicy) -> HierarchicalPolicy:
        if (policy.context_dim, policy.param_dim) != (self.context_dim, self.param_dim):
            raise ValueError("policy must have the learner's context_dim and param_dim")
        return policy


class HiREPS(OptionsLearner):
    """Hierarchical REPS with a Gaussian gating over linear-Gaussian options.

    Args:
        context_dim: d_s.
        param_dim: d_ω.
        num_options: initial number of options O (randomly spread, see
            :meth:`~torchreps.policies.HierarchicalPolicy.random`); ignored if ``policy`` is given.
        epsilon: KL bound ε per update (Eq. 8).
        entropy_fraction: κ = entropy_fraction × current expected responsibility entropy
            (Eq. 10); ``None`` (or inf) disables the bound (κ = ∞).
        features: value-function features φ(s) (a name, a FeatureMap or a callable).
        history: H, the number of past iterations whose samples form q.
        em_iterations: EM iterations per update (≥ 1).
        init_mean: centre of the random option means (`d_ω`; zeros if ``None``).
        init_spread: standard deviation of the option means around ``init_mean``.
        init_std: initial exploration standard deviation of every option.
        context_mean, context_std: initial gating Gaussians N(context_mean, context_std² I).
        prune_threshold: options with prior π(o) below this are removed.
        policy: a ready :class:`~torchreps.policies.HierarchicalPolicy` (overrides the init).
        dual_ridge: ridge ρ on θ in the dual.
        option_epsilon: bound ε_o on KL(p(o) ‖ q(o)), the change of the marginal over options
            per M-step (see :func:`~torchreps.duals.solve_hireps`); keeps options on solutions
            that score lower while they explore (a narrower optimum) from being pruned before
            they converge. ``None``: no bound, the seed paper's M-step. What it does not fix:
            an option learns from its share of the samples (N/O per update), and an option
            whose exploration spans two basins is averaged across by its weighted ML step, so
            a narrow optimum in more dimensions (4-D ω, README) is still lost.
        fit_gating: whether the M-step refits the gating π(o | s) ∝ π(o) N(s | μ_o, Σ_o) by
            weighted ML. ``None`` (default): not when ``option_epsilon`` is 0 and
            ``context_dim`` > 0, otherwise yes (the seed paper; without a context the gating is
            the prior, which ε_o = 0 holds anyway). Why: with ε_o = 0 the M-step keeps the
            joint over contexts and options, Σ_i p_io φ(s_i) = Σ_i q_i π(o | s_i) φ(s_i) for
            every o, i.e. p(s, o) = μ(s) π_old(o | s) in the features; under the exact
            constraint the conditional p(o | s) is π_old(o | s), so the gating is kept and only
            the options move. Refitting it fits each N(s | μ_o, Σ_o) to μ(s) π(o | s) instead,
            one EM step of a Gaussian mixture on the context density: a context Gaussian
            contracts towards the contexts where its option already wins, the gating tiles the
            context space, and options sitting on a solution lose their contexts, and prior,
            to their neighbours and are pruned (two optima of unequal width, seed 8: five
            options on the narrow optimum pruned within 20 updates). The cost: the prior stays
            where it was, no option is pruned and π(o | s) does not say which option is better
            (mixture mean return on ``bimodal`` after 30 × 200 samples −0.1 to −1.0, against
            ≈ 0 with the paper's M-step), so choose between options by evaluating them.
            ``True``: refit (the behaviour before, for comparison).
        split_merge: after every update, merge options whose weighted samples one Gaussian
            explains as well as two and split options whose weighted samples two Gaussians
            explain better than one (split-and-merge EM, Ueda et al. 2000, on the weights
            p(s_i, ω_i, o) of Eq. 11; BIC-penalised 1-D tests, see
            :mod:`torchreps.policies.split_merge`); the number of options never exceeds its
            initial value. With ``option_epsilon=0`` a merged option keeps one option's share
            of the held marginal (the larger of the two priors, then renormalised), so freed
            shares go to the remaining options and each learns from more samples. Default
            ``False`` (the seed paper). Measured on ``Bimodal(1, 4, widths=(1, 0.4), seed=1)``
            (15 options, ε = 0.5, history 2, 40 × 200 samples, ε_o = 0, seeds 0–9): the wide
            optimum is held in 10 of 10 (4 of 10 without), both optima in 3 of 10 (1 of 10
            without); with ``entropy_loss_bound=0.25`` both in 4 of 10 (5 of 10 with the bound
            alone); with ``em_iterations=1``, ``entropy_loss_bound=0.25`` and
            ``features="quadratic"`` both in 7 of 10, as without the moves (other seeds fail).
            Merges give the surviving options more samples, but while all options still
            explore broadly (the first updates) an option in the narrow optimum's basin is
            merged into a neighbour in the wide one, and the options end on 1–4 solutions.
        option_birth: after the moves, fill the slots that merges freed (up to the initial
            count) with options born where the M-step's weighted samples are explained worst by
            the new mixture (greedy mixture learning on the weights of Eq. 11, BIC-penalised;
            see :mod:`torchreps.policies.option_birth`): an option merged into, or pulled
            towards, a neighbour leaves its best samples behind, and the born option, a copy of
            the option that drew them, is placed on them. Needs ``split_merge`` (or pruning) to
            free slots; the count never exceeds its start. Default ``False``. Measured on
            ``Bimodal(1, 4, widths=(1, 0.4), seed=1)`` (15 options, ε = 0.5, history 2,
            40 × 200 samples, ε_o = 0, ``split_merge``, ``em_iterations=1``,
            ``entropy_loss_bound=0.25``, ``features="quadratic"``): both optima held in 7 of
            seeds 0–9 and 6 of seeds 10–19 (without the births 7 and 5: seed 18 is the one
            gained, its narrow optimum held by a born option); the wide one in 20 of 20. What
            it cannot mend: in the other failing seeds no option's weighted samples ever come
            near the narrow optimum (no sample within 0.4 of it in the first 10 updates), so
            there is nothing poorly explained to place an option on. The same setting holds
            both optima of the 2-D unequal widths (40 × 200) and of ``bimodal`` (ε = 0.2,
            30 × 200) in 10 of seeds 0–9 each.
        seed: seed of the random initialisation.
        covariance_estimate: how the weighted ML fit estimates the covariance:
            ``"reliability"`` (default, the seed paper's), ``"leverage"`` or ``"guarded"`` (no
            entropy lost to sampling noise; see
            :class:`~torchreps.policies.LinearGaussianPolicy`).
        entropy_loss_bound: γ, the most entropy (nats) one weighted ML fit may remove from an
            option (every EM iteration fits once; see
            :func:`~torchreps.policies.weighted_fit.bound_entropy_loss`); ``None``
            (default): no bound.
        dtype, device: of the policy and of all computations.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        num_options: int = 15,
        epsilon: float = 0.5,
        entropy_fraction: float | None = 0.8,
        features: str | FeatureMap | Callable[[torch.Tensor], torch.Tensor] = "linear",
        history: int = 1,
        em_iterations: int = 2,
        init_mean: torch.Tensor | None = None,
        init_spread: float | torch.Tensor = 1.0,
        init_std: float = 1.0,
        context_mean: torch.Tensor | None = None,
        context_std: float = 1.0,
        prune_threshold: float = 1e-4,
        policy: HierarchicalPolicy | None = None,
        dual_ridge: float = 0.0,
        option_epsilon: float | None = None,
        seed: int = 0,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
        fit_gating: bool | None = None,
        split_merge: bool = False,
        option_birth: bool = False,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(
            context_dim, param_dim, epsilon, entropy_fraction, history, em_iterations, dual_ridge
        )
        self.features = make_features(features)
        if option_epsilon is not None and not float(option_epsilon) >= 0:
            raise ValueError(f"option_epsilon must be >= 0 (or None), got {option_epsilon}")
        self.option_epsilon = None if option_epsilon is None else float(option_epsilon)
        held = self.option_epsilon == 0.0 and int(context_dim) > 0
        self.fit_gating = not held if fit_gating is None else bool(fit_gating)
        if policy is None:
            policy = self._random_policy(
                num_options,
                mean=init_mean,
                spread=init_spread,
                init_std=init_std,
                context_mean=context_mean,
                context_std=context_std,
                generator=torch.Generator().manual_seed(int(seed)),
                prune_threshold=prune_threshold,
                covariance_estimate=covariance_estimate,
                entropy_loss_bound=entropy_loss_bound,
                dtype=dtype,
                device=device,
            )
        self.policy = self._check_policy(policy)
        self.split_merge = bool(split_merge)
        self.option_birth = bool(option_birth)
        self.max_options = self.policy.num_options

    def state_dict(self) -> dict[str, Any]:
        """The learner's state (:meth:`Learner.state_dict`) and ``max_options``, the count the
        split and birth moves may refill up to (the start's, not the policy's present one)."""
        return super().state_dict() | {"max_options": self.max_options}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if "max_options" in state:  # states saved before the moves existed have none
            self.max_options = int(state["max_options"])

    def _update(self, batch, info=None) -> dict[str, float]:
        """One HiREPS update (EM on the sample set, :func:`em_update`).

        Returns:
            ``kl``, ``eta``, ``xi``, ``kappa`` (the entropy bound used, inf if none),
            ``responsibility_entropy`` (achieved −Σ p log p̃ of the last M-step),
            ``active_options``, ``entropy`` (Monte-Carlo entropy of the new mixture),
            ``entropy_bound_relaxed`` (1 if an infeasible bound was dropped, see
            :func:`relaxing_entropy_bound`), ``converged``, ``iterations`` and the counts of
            the moves, ``options_merged``, ``options_split`` and ``options_born``.
        """
        s, omega, r = self.buffer.data()
        # the policy that drew the samples: the born options' parents (option_birth)
        sampler = copy.deepcopy(self.policy) if self.option_birth else None
        with phase("features"):
            phi = self.features.fit(s)(s)

        def solve(resps, kappa):
            kap = None if kappa is None else float(kappa[0])
            resp, gate = resps[0], None
            if self.option_epsilon == 0.0:
                # with ε_o = 0 the M-step keeps the option marginal at that of the gating,
                # mean_i π(o | s_i), rather than at its noisy estimate mean_i p̃_io
                prior = self.policy.gating.probs(s).mean(0)
                gate = resp * (prior / resp.mean(0).clamp_min(1e-300))
            return solve_hireps(
                r,
                phi,
                resp,
                self.epsilon,
                kap,
                ridge=self.dual_ridge,
                option_epsilon=self.option_epsilon,
                option_targets=gate,
            )

        em = em_update(
            [self.policy],
            [s],
            [omega],
            solve,
            lambda res, resps: [res.weights],
            self.entropy_fraction,
            self.em_iterations,
            fit_gating=self.fit_gating,
        )
        merges = splits = 0
        if self.split_merge and em.result.weights.shape[1] == self.policy.num_options:
            with phase("split_merge"):
                merges, splits = split_and_merge(
                    self.policy,
                    s,
                    omega,
                    em.result.weights,
                    self.max_options,
                    share_per_solution=self.option_epsilon == 0.0,
                )
        born = 0
        if self.option_birth and self.policy.num_options < self.max_options:
            with phase("option_birth"):
                born = birth_options(
                    self.policy,
                    sampler,
                    s,
                    omega,
                    em.result.weights,
                    self.max_options,
                    share_per_solution=self.option_epsilon == 0.0,
                )
        g = torch.Generator().manual_seed(self.iteration + 1)
        return {
            "options_born": float(born),
            "options_merged": float(merges),
            "options_split": float(splits),
            "kl": float(em.result.kl),
            "eta": float(em.result.eta),
            "xi": float(em.result.xi),
            "kappa": float("inf") if em.kappa is None else float(em.kappa[0]),
            "responsibility_entropy": float(em.result.entropy),
            "active_options": float(self.policy.num_options),
            "entropy": float(self.policy.entropy(batch[0], num_samples=4, generator=g)),
            "converged": float(em.converged),
            "entropy_bound_relaxed": float(em.relaxed),
            "iterations": float(em.iterations),
        }
