"""Episodic and contextual REPS learners (Eq. 2–6 of the seed paper).

One update: append the batch to the sample set q (the last ``history`` iterations), solve the
dual for the weights p_i (:func:`~torchreps.duals.solve_creps`), and refit the linear-Gaussian
policy by weighted maximum likelihood on (s_i, ω_i, p_i).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch

from ..duals import solve_creps
from ..duals._checks import check_epsilon
from ..features import FeatureMap, make_features
from ..policies import LinearGaussianPolicy
from ..timing import phase
from .base import ContextBlind, Learner, SampleBuffer
from .step_size import STEP_SIZE_CONTROLS, cumulate_path, whitened_mean_step

__all__ = ["REPS", "ContextualREPS", "reps_update"]


def reps_update(
    policy: LinearGaussianPolicy,
    features: FeatureMap,
    contexts: torch.Tensor,
    params: torch.Tensor,
    returns: torch.Tensor,
    epsilon: float,
    ridge: float = 0.0,
    project: bool = False,
    path: torch.Tensor | None = None,
    recent: int | None = None,
) -> dict[str, float]:
    """One contextual REPS step on samples (s_i, ω_i, R_i): solve the dual for the weights p_i,
    then refit ``policy`` in place by weighted ML and, with ``project``, move the fit back onto
    the trust region E_s KL(π_new ‖ π_old) ≤ ε, E_s over the contexts weighted by p_i
    (:func:`~torchreps.policies.weighted_fit.project_onto_trust_region`); with ``path``
    (the evolution path p, `d_ω`, updated in place) the fit's covariance is scaled, before any
    projection, by the cumulative step-size adaptation of :mod:`~torchreps.learners.step_size`
    from the whitened mean step of the last ``recent`` samples (those drawn from ``policy``;
    all if ``None``).
    Returns ``kl``, ``eta``, ``converged``, ``iterations`` (of the dual), ``entropy`` (new
    policy) and ``policy_kl`` (KL(new ‖ old), mean over the contexts); with ``project`` also
    ``fit_kl`` (the fit's KL before the projection) and ``projection_t`` (t of the geometric
    mixture, 1 where the fit was inside); with ``path`` also ``path_ratio`` (‖p‖ / E‖N(0, I)‖)
    and ``step_size_factor`` (the factor on the covariance)."""
    with phase("features"):
        phi = features.fit(contexts)(contexts)
    with phase("dual"):
        result = solve_creps(returns, phi, epsilon, ridge=ridge)
        weights = result.weights.to(params.dtype)  # the returns are float64 (check_episodes)
    old = copy.deepcopy(policy)
    with phase("fit"):
        extra = {}
        if path is not None:
            rows = slice(-int(recent) if recent else 0, None)
            own_contexts = contexts[rows] if isinstance(contexts, torch.Tensor) else contexts
            own_weights = weights[rows]
            if not float(own_weights.sum()) > 0:  # all weight on older samples: no step seen
                own_weights = torch.ones_like(own_weights)
            mean = old.average_mean(own_contexts, own_weights)
            z, ess = whitened_mean_step(mean, old.cov, params[rows], own_weights)
        policy.fit(contexts, params, weights)
        if path is not None:
            new_path, factor, ratio = cumulate_path(path, z, ess)
            path.copy_(new_path)
            policy.scale_covariance_(factor)
            extra = {"path_ratio": ratio, "step_size_factor": factor}
        if project:
            t, fit_kl = policy.project_onto_trust_region_(old, contexts, epsilon, weights)
            extra |= {"fit_kl": fit_kl, "projection_t": t}
    with phase("diagnostics"):
        return extra | {
            "kl": float(result.kl),
            "eta": float(result.eta),
            "converged": float(result.converged),
            "iterations": float(result.iterations),
            "entropy": float(policy.entropy()),
            "policy_kl": float(policy.kl(old, contexts)),
        }


class ContextualREPS(Learner):
    """Contextual REPS with a linear-Gaussian upper-level policy.

    Args:
        context_dim: d_s.
        param_dim: d_ω.
        epsilon: KL bound ε per update.
        features: value-function features φ(s): a name (``"linear"``, ``"quadratic"``,
            ``"rbf"``, ``"constant"``), a :class:`~torchreps.features.FeatureMap` or a callable.
        history: H, the number of past iterations whose samples form q.
        init_mean: initial policy offset a (`d_ω`), e.g. a task's demonstration parameters.
        init_std: initial exploration standard deviation (scalar or `d_ω`).
        init_cov: initial exploration covariance `d_ω x d_ω` (e.g. a task's
            ``exploration_cov()``); replaces ``init_std`` when given.
        policy_features: fixed context features ψ of the policy mean a + A ψ(s) (e.g.
            :class:`~torchreps.features.CenteredQuadratic`; default s itself, Eq. 6).
        policy_ridge: ridge λ on A in the weighted ML fit.
        dual_ridge: ridge ρ on θ in the dual.
        min_eigenvalue: covariance eigenvalue floor of the policy.
        covariance_estimate: how the weighted ML fit estimates the covariance:
            ``"reliability"`` (default, the seed paper's), ``"leverage"`` or ``"guarded"`` (no
            entropy lost to sampling noise; see
            :class:`~torchreps.policies.LinearGaussianPolicy`).
        entropy_loss_bound: γ, the most entropy (nats) one update may remove from the policy
            (:func:`~torchreps.policies.weighted_fit.bound_entropy_loss`); ``None``
            (default): no bound. γ = ε prevents the premature collapse of the 6-D
            linear-quadratic test but slows hockey (README). Opt-in.
        project_onto_trust_region: after the weighted ML fit, take the policy closest to it
            with E_s KL(π_new ‖ π_old) ≤ ε, the dual's own bound (a geometric mixture of the
            fit and the old policy,
            :func:`~torchreps.policies.weighted_fit.project_onto_trust_region`). With many
            samples the fit is inside and nothing changes; with few it overshoots (measured
            KL of the fit, ε = 0.5: ≈ 0.9 on the 6-D linear-quadratic test, 3–4.5 on hockey
            with 50 samples). Projected, the 6-D linear-quadratic test reaches ≤ 1 % of the
            initial regret in 8 of seeds 0–9 (default 7), since the projection shortens the
            mean's and the covariance's steps alike, and hockey (25 × 50 episodes, seeds
            0–2) ends at a greedy median miss of 18, 19, 12 cm against 7.6, 6.5, 9.3 cm
            (:class:`~torchreps.policies.LinearGaussianPolicy`). Off by default (the seed
            paper's update).
        step_size_control: ``"path"`` (default): after the weighted ML fit (before the projection,
            which keeps its bound), multiply the covariance by the cumulative step-size adaptation
            of CMA-ES on the whitened steps of the mean (:mod:`~torchreps.learners.step_size`,
            computed from this update's own samples): the search widens while the mean travels in
            one direction and is left to the fit where the mean's steps are as long as the
            exploration noise makes them, with CMA-ES's constants (no per-task tuning). ``"none"``:
            the seed paper's update. Why: the fit loses d(d + 1)/(4ν) nats per update to sampling
            noise (:class:`~torchreps.policies.LinearGaussianPolicy`); harmful where it outruns the
            mean (the 6-D linear-quadratic test, seeds 0–9: the path is 1.1–1.9 times its expected
            length over updates 5–15, and by update 25 the failing seeds' mean is 17–92 standard
            deviations of the shrunk search from the optimum), needed where the mean has no
            consistent direction (hockey, seeds 0–4: the path is 0.88–1.04 times its expected
            length from the first update on, so the factor stays near 1 and the fit's shrinkage
            converges as before). Measured with ε = 0.5: the 6-D linear-quadratic test (120 × 60)
            reaches ≤ 1 % of the initial regret in 20 of seeds 0–19 (worst 0.14 %; ``"none"``: 12
            of 20); hockey after 25 × 50 episodes, seeds 0–4, greedy mean return −0.042 (``"none"``
            −0.054), median miss 7.8 cm (7.8), contact 93 % (90 %). Seeds 5–9, harder for both:
            −0.25 (−0.35), 17.7 cm (15.0), 86 % (82 %) (means over seeds of the greedy return,
            median miss and contact rate). After 2,000 episodes (40 × 50), seeds 0–4: −0.040
            (−0.054), 6.9 cm (7.7), 94 % (90 %). Episodic REPS on sequential hockey (42-D, 60 × 25
            episodes, history 4), seeds 2–6: 0.80 ± 0.30 (0.77 ± 0.41). The 6-D linear-quadratic
            test at ε = 0.2: 10 of seeds 0–9 (``"none"``: 5); at ε = 1: 7 (4), since there the
            signal fades before the mean arrives (seed 2: the path is 0.9 of its expected length
            over updates 10–30, the regret still 4 % of the initial one). Not applied to the
            options of :class:`~torchreps.learners.HiREPS` nor to GPREPS's updates on artificial
            samples.
        dtype, device: of the policy and of all computations.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        epsilon: float = 0.5,
        features: str | FeatureMap | Callable[[torch.Tensor], torch.Tensor] = "linear",
        history: int = 1,
        init_mean: torch.Tensor | None = None,
        init_std: float | torch.Tensor = 1.0,
        init_cov: torch.Tensor | None = None,
        policy_features: Callable[[torch.Tensor], torch.Tensor] | None = None,
        policy_ridge: float = 1e-6,
        dual_ridge: float = 0.0,
        min_eigenvalue: float = 1e-10,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
        project_onto_trust_region: bool = False,
        step_size_control: str = "path",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        check_epsilon(epsilon)
        if not isinstance(step_size_control, str) or step_size_control not in STEP_SIZE_CONTROLS:
            raise ValueError(
                f"step_size_control must be one of {STEP_SIZE_CONTROLS}, got {step_size_control!r}"
            )
        self.step_size_control = step_size_control
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.epsilon = float(epsilon)
        self.features = make_features(features)
        self.dual_ridge = float(dual_ridge)
        self.project_onto_trust_region = bool(project_onto_trust_region)
        self.policy = LinearGaussianPolicy.with_std(
            self.context_dim,
            self.param_dim,
            init_mean,
            init_std,
            cov=init_cov,
            ridge=policy_ridge,
            min_eigenvalue=min_eigenvalue,
            dtype=dtype,
            device=device,
            context_features=policy_features,
            covariance_estimate=covariance_estimate,
            entropy_loss_bound=entropy_loss_bound,
        )
        self.buffer = SampleBuffer(history)
        self.iteration = 0
        #: the evolution path p of the step-size control (``"path"``), `d_ω`
        self.path = self.policy.a.new_zeros(self.param_dim)

    @property
    def device(self) -> torch.device:
        return self.policy.a.device

    def _update(self, batch, info=None) -> dict[str, float]:
        """One REPS update on the sample set. Returns ``kl`` (achieved dual KL), ``eta``,
        ``entropy`` (of the new policy), ``policy_kl`` (mean KL(new ‖ old) over the sample
        contexts), ``converged`` and ``iterations``."""
        s, omega, r = self.buffer.data()
        return reps_update(
            self.policy,
            self.features,
            s,
            omega,
            r,
            self.epsilon,
            self.dual_ridge,
            project=self.project_onto_trust_region,
            path=self.path if self.step_size_control == "path" else None,
            recent=batch[0].shape[0],
        )

    def state_dict(self) -> dict:
        """The learner's state (:meth:`Learner.state_dict`) and the evolution path."""
        return super().state_dict() | {"path": self.path.clone()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if "path" in state:  # states saved before the step-size control have none
            self.path = state["path"].to(self.policy.a).clone()


class REPS(ContextBlind, ContextualREPS):
    """Episodic REPS: one Gaussian search distribution N(a, Σ) over ω, blind to any context.

    ``ask`` takes a batch size or a context tensor of any width (only its length is used) and
    ``tell`` ignores the contexts, so the same object runs context-free tasks and serves as the
    context-blind baseline on contextual ones. The dual is the episodic one.
    """

    def __init__(
        self,
        param_dim: int,
        epsilon: float = 0.5,
        history: int = 1,
        init_mean: torch.Tensor | None = None,
        init_std: float | torch.Tensor = 1.0,
        init_cov: torch.Tensor | None = None,
        min_eigenvalue: float = 1e-10,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
        project_onto_trust_region: bool = False,
        step_size_control: str = "path",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(
            0,
            param_dim,
            epsilon=epsilon,
            features="constant",
            history=history,
            init_mean=init_mean,
            init_std=init_std,
            init_cov=init_cov,
            min_eigenvalue=min_eigenvalue,
            covariance_estimate=covariance_estimate,
            entropy_loss_bound=entropy_loss_bound,
            project_onto_trust_region=project_onto_trust_region,
            step_size_control=step_size_control,
            dtype=dtype,
            device=device,
        )
