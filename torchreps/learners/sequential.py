"""Time-indexed HiREPS learner: one hierarchical policy per decision step (seed paper, Eq. 12–15).

An episode has K steps; step k draws ω_k ~ π_k(ω | s_k) from its own hierarchical policy, the
task returns the step reward r_k and the next context s_{k+1}, and the final reward r_F(s_{K+1})
is paid at the end. One update solves the joint dual of all steps
(:func:`~torchreps.duals.solve_sequential_hireps`), in which the value function of step k+1 turns
the step reward into the advantage A_k = r_k + V_{k+1}(s') − V_k(s), and refits every step's
policy by weighted ML, with a few EM iterations as in :class:`~torchreps.learners.HiREPS`.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable
from typing import Any

import torch

from ..duals import solve_sequential_hireps
from ..features import FeatureMap, RBFFeatures, make_features
from ..policies import HierarchicalPolicy
from ..timing import phase
from ..warnings import ConvergenceWarning
from .hireps import OptionsLearner, em_update

__all__ = ["PolicySequence", "SequentialHiREPS"]


class PolicySequence:
    """The K per-step hierarchical policies of time-indexed HiREPS, as one policy object.

    Indexable and iterable like a list; ``state_dict``/``load_state_dict`` go through every
    step's :class:`~torchreps.policies.HierarchicalPolicy` (whose option counts change with
    pruning, which ``nn.ModuleList`` could not restore).
    """

    def __init__(self, policies: list[HierarchicalPolicy]) -> None:
        self.steps = list(policies)

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, k: int) -> HierarchicalPolicy:
        return self.steps[k]

    def __iter__(self):
        return iter(self.steps)

    def state_dict(self) -> dict[str, Any]:
        return {f"step{k}": pol.state_dict() for k, pol in enumerate(self.steps)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if len(state) != len(self.steps):
            raise ValueError(f"state holds {len(state)} steps, the sequence has {len(self.steps)}")
        for k, pol in enumerate(self.steps):
            pol.load_state_dict(state[f"step{k}"])


class SequentialHiREPS(OptionsLearner):
    """Time-indexed HiREPS with one gated mixture of linear-Gaussian options per step.

    The interface follows ask/tell, per step: :meth:`ask` takes the step index; :meth:`tell`
    takes whole episodes (per-step contexts, parameters, rewards, next contexts and the final
    reward). :meth:`run_episodes` and :meth:`optimize` drive a
    :class:`~torchreps.envs.SequentialTask`.

    Args:
        context_dim: d_s of every step.
        param_dim: d_ω of every step.
        horizon: K.
        num_options: initial options per step (randomly spread); ignored with ``policies``.
        epsilon: KL bound ε of every step.
        entropy_fraction: κ_k = entropy_fraction × the step's current responsibility entropy;
            ``None`` disables the bound.
        features: value-function features per step (each step gets its own copy, fitted to the
            step's samples); ``None`` gives RBF features at up to ``rbf_centers`` sample points
            with the median bandwidth.
        rbf_centers: number of RBF centres for the default features.
        history: H, iterations of episodes kept in the sample set.
        em_iterations: EM iterations per update.
        init_mean: centre of the random option means (`d_ω`, or `K x d_ω` per step).
        init_spread: standard deviation of the option means.
        init_std: initial exploration standard deviation.
        context_mean: initial gating centres (`d_s`, or `K x d_s`); context_std their spread.
        prune_threshold: options with prior below this are removed.
        policies: K ready :class:`~torchreps.policies.HierarchicalPolicy` (overrides the init).
        dual_ridge: ridge ρ on all θ_k (in reward units; RBF features at sample points are
            nearly collinear, and the small default keeps the joint Newton solve well posed).
        seed: seed of the random initialisation.
        covariance_estimate: how the weighted ML fit estimates the covariance:
            ``"reliability"`` (default, the seed paper's), ``"leverage"`` or ``"guarded"`` (no
            entropy lost to sampling noise; see
            :class:`~torchreps.policies.LinearGaussianPolicy`).
        option_epsilon: ``None`` (default): the seed paper's M-step, in which each step's
            marginal over options follows the weights (and the gating's prior with it, so an
            option whose samples score lower while it explores is pruned). 0: every step's
            marginal is held at the gating's prior on the step's samples, mean_i π_k(o | s_ki),
            with one KL bound and one value function per option and step
            (:func:`~torchreps.duals.solve_sequential_hireps` with ``option_epsilon=0``), and
            the gating is not refitted (see ``fit_gating``); as ``option_epsilon=0`` of
            :class:`~torchreps.learners.HiREPS`. ε_o > 0: the marginal held in the M-step is
            moved towards the paper's first: c_k ∝ π_k^{1−τ} p*_k^τ, p*_k the marginal of the
            paper's weights (Eq. 15) and τ ∈ [0, 1] the largest with KL(c_k ‖ π_k) ≤ ε_o (the
            maximiser of E_c log(p*_k / π_k) in that ball), and the gating's prior is set to c_k
            (and options under ``prune_threshold`` pruned), so the prior follows the returns at
            most ε_o nats per update while every option moves by ε. A two-stage scheme, not
            the joint dual of the bound.
        fit_gating: whether the M-step refits the gatings by weighted ML. ``None`` (default):
            not with ``option_epsilon=0`` (the held joint p_k(s, o) = μ_k(s) c_k(o) says nothing
            about which option suits which context), otherwise yes (the seed paper).
        dtype, device: of the policies and computations.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        horizon: int,
        num_options: int = 5,
        epsilon: float = 0.5,
        entropy_fraction: float | None = 0.8,
        features: str | FeatureMap | Callable[[torch.Tensor], torch.Tensor] | None = None,
        rbf_centers: int = 30,
        history: int = 1,
        em_iterations: int = 2,
        init_mean: torch.Tensor | None = None,
        init_spread: float | torch.Tensor = 1.0,
        init_std: float = 1.0,
        context_mean: torch.Tensor | None = None,
        context_std: float = 1.0,
        prune_threshold: float = 1e-4,
        policies: list[HierarchicalPolicy] | None = None,
        dual_ridge: float = 1e-6,
        seed: int = 0,
        covariance_estimate: str = "reliability",
        option_epsilon: float | None = None,
        fit_gating: bool | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if option_epsilon is not None and not float(option_epsilon) >= 0.0:
            raise ValueError(f"option_epsilon must be >= 0 (or None), got {option_epsilon}")
        self.option_epsilon = None if option_epsilon is None else float(option_epsilon)
        held = self.option_epsilon is not None
        self.fit_gating = not held if fit_gating is None else bool(fit_gating)
        super().__init__(
            context_dim, param_dim, epsilon, entropy_fraction, history, em_iterations, dual_ridge
        )
        self.horizon = int(horizon)
        base = (
            RBFFeatures(n_centers=int(rbf_centers)) if features is None else make_features(features)
        )
        self.features = [copy.deepcopy(base) for _ in range(self.horizon)]
        if policies is None:
            g = torch.Generator().manual_seed(int(seed))
            kw = {"dtype": dtype, "device": device}
            means = self._per_step(init_mean, self.param_dim, kw)
            c_means = self._per_step(context_mean, self.context_dim, kw)
            policies = [
                self._random_policy(
                    num_options,
                    mean=means[k],
                    spread=init_spread,
                    init_std=init_std,
                    context_mean=c_means[k],
                    context_std=context_std,
                    generator=g,
                    prune_threshold=prune_threshold,
                    covariance_estimate=covariance_estimate,
                    **kw,
                )
                for k in range(self.horizon)
            ]
        policies = list(policies)
        if len(policies) != self.horizon:
            raise ValueError(f"policies must hold one policy per step ({self.horizon})")
        self.policy = PolicySequence([self._check_policy(pol) for pol in policies])

    def _reference(self) -> torch.Tensor:
        return self.policy[0].gating.means

    @property
    def policies(self) -> PolicySequence:
        """The K step policies (:attr:`policy`)."""
        return self.policy

    def _per_step(self, value, dim: int, kw) -> torch.Tensor:
        if value is None:
            return torch.zeros(self.horizon, dim, **kw)
        value = torch.as_tensor(value).to(**kw)
        if value.shape == (dim,):
            return value.expand(self.horizon, dim)
        if value.shape != (self.horizon, dim):
            raise ValueError(f"per-step means must have shape ({dim},) or ({self.horizon}, {dim})")
        return value

    # -- acting ----------------------------------------------------------------------------------
    def _step_index(self, step: int) -> int:
        if not 0 <= int(step) < self.horizon:
            raise ValueError(f"step must be in [0, {self.horizon}), got {step}")
        return int(step)

    def ask(
        self, contexts: torch.Tensor, step: int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """ω_k ~ π_k(ω | s_k) for contexts `n x d_s` of step ``step`` (0-based); `n x d_ω`."""
        policy = self.policy[self._step_index(step)]
        return policy.sample(self._check_contexts(contexts), generator=generator)[0]

    def act(self, contexts: torch.Tensor, step: int) -> torch.Tensor:
        """Greedy parameters (mean of the most probable option) of step ``step``, `n x d_ω`."""
        return self.policy[self._step_index(step)].mode_params(self._check_contexts(contexts))

    def run_episodes(
        self,
        task: Any,
        n: int,
        generator: torch.Generator | None = None,
        explore: bool = True,
    ) -> dict[str, torch.Tensor]:
        """Run ``n`` episodes of a :class:`~torchreps.envs.SequentialTask`.

        Args:
            task: the task (its ``horizon`` must equal K).
            n: number of episodes.
            generator: random generator for the task and the exploration.
            explore: sample from the policies (``True``) or act greedily (:meth:`act`).

        Returns:
            ``contexts`` (`K x n x d_s`), ``params`` (`K x n x d_ω`), ``rewards`` (`K x n`),
            ``next_contexts`` (`K x n x d_s`), ``final_rewards`` (`n`) and ``returns`` (`n`, the
            total reward Σ_k r_k + r_F of each episode).
        """
        if int(task.horizon) != self.horizon:
            raise ValueError(f"task.horizon is {task.horizon}, the learner has K = {self.horizon}")
        s = task.reset(int(n), generator)
        contexts, params, rewards, nexts = [], [], [], []
        for k in range(self.horizon):
            omega = self.ask(s, k, generator) if explore else self.act(s, k)
            r, s_next = task.step(omega)
            contexts.append(s)
            params.append(omega)
            rewards.append(torch.as_tensor(r, dtype=torch.float64))
            nexts.append(s_next)
            s = s_next
        final = torch.as_tensor(task.final_reward(), dtype=torch.float64)
        out = {
            "contexts": torch.stack(contexts),
            "params": torch.stack(params),
            "rewards": torch.stack(rewards),
            "next_contexts": torch.stack(nexts),
            "final_rewards": final,
        }
        out["returns"] = out["rewards"].sum(0) + final
        return out

    # -- learning ------------------------------------------------------------------------------
    def tell(
        self,
        contexts: torch.Tensor,
        params: torch.Tensor,
        rewards: torch.Tensor,
        next_contexts: torch.Tensor,
        final_rewards: torch.Tensor,
        info: Any = None,
    ) -> dict[str, float]:
        """One time-indexed HiREPS update from a batch of n episodes.

        Args:
            contexts: s_k, `K x n x d_s`.
            params: ω_k, `K x n x d_ω`.
            rewards: r_k, `K x n`.
            next_contexts: s'_k (s_{k+1} of the same episode), `K x n x d_s`.
            final_rewards: r_F(s_{K+1}), `n`.
            info: unused (the learner learns no model).

        Returns:
            ``kl`` (largest step KL), ``eta``, ``xi``, ``responsibility_entropy`` (step means),
            ``active_options`` (summed over steps), ``mean_return`` (mean total reward of the
            batch), ``converged``, ``entropy_bound_relaxed`` (1 if an infeasible entropy bound
            was dropped in an M-step, see
            :func:`~torchreps.learners.hireps.relaxing_entropy_bound`),
            ``iterations``, ``samples`` (episodes in the sample set).
        """
        batch = self._check_episodes(contexts, params, rewards, next_contexts, final_rewards)
        returns = batch[2].sum(0) + batch[4]
        episodes_first = tuple(t.transpose(0, 1) if t.ndim > 1 else t for t in batch)
        return self._record(episodes_first, returns, info)

    def _update(self, batch, info=None) -> dict[str, float]:
        s, omega, r, s_next, r_final = self.buffer.data()  # episodes first
        s, omega, r, s_next = (t.transpose(0, 1) for t in (s, omega, r, s_next))
        k_steps = self.horizon
        with phase("features"):
            phis = [self.features[k].fit(s[k])(s[k]) for k in range(k_steps)]
            nxt = [self.features[k + 1](s_next[k]) for k in range(k_steps - 1)]
        width = max(p.shape[1] for p in phis)
        phi = torch.stack([_pad(p, width) for p in phis])
        phi_next = torch.stack([_pad(p, width) for p in nxt]) if nxt else phi[:0]

        held = {}  # the marginals c_k the M-steps of this update hold

        def solve(resps, kappa):
            n_opt = max(rp.shape[1] for rp in resps)
            resp = torch.stack([_pad(rp, n_opt) for rp in resps])

            def dual(option_epsilon, targets=None):
                return solve_sequential_hireps(
                    r,
                    phi,
                    r_final,
                    resp,
                    self.epsilon,
                    kappa,
                    next_features=phi_next,
                    ridge=self.dual_ridge,
                    option_epsilon=option_epsilon,
                    option_targets=targets,
                )

            if self.option_epsilon is None:
                return dual(None)
            if "c" not in held:  # the gating's prior on the step's samples, moved by ≤ ε_o
                probs = [self.policy[k].gating.probs(s[k]).mean(0) for k in range(k_steps)]
                prior = torch.stack([_pad(pr[None], n_opt)[0] for pr in probs])
                held["c"] = prior
                if self.option_epsilon > 0:
                    with warnings.catch_warnings():  # only its marginal is used
                        warnings.simplefilter("ignore", ConvergenceWarning)
                        paper = dual(None).weights.sum(1)
                    held["c"] = tilted_marginal(prior, paper, self.option_epsilon)
            return dual(0.0, held["c"])

        def weights(result, resps):
            return [result.weights[k][:, : rp.shape[1]] for k, rp in enumerate(resps)]

        em = em_update(
            list(self.policy),
            list(s),
            list(omega),
            solve,
            weights,
            self.entropy_fraction,
            self.em_iterations,
            fit_gating=self.fit_gating,
        )
        if self.option_epsilon is not None and self.option_epsilon > 0:
            for k, pol in enumerate(self.policy):
                c = held["c"][k, : pol.num_options]
                pol.gating.log_prior = torch.log(c / c.sum()).to(pol.gating.log_prior)
                pol.prune()
        return {
            "kl": float(em.result.kl.max()),
            "eta": float(em.result.eta.mean()),
            "xi": float(em.result.xi.mean()),
            "responsibility_entropy": float(em.result.entropy.mean()),
            "active_options": float(sum(p.num_options for p in self.policy)),
            "converged": float(em.converged),
            "entropy_bound_relaxed": float(em.relaxed),
            "iterations": float(em.iterations),
        }

    def _check_episodes(self, contexts, params, rewards, next_contexts, final_rewards):
        k, ref = self.horizon, self.policy[0].gating.means
        if (
            not isinstance(params, torch.Tensor)
            or params.ndim != 3
            or params.shape[0] != k
            or params.shape[2] != self.param_dim
            or params.shape[1] == 0
        ):
            raise ValueError(f"params must have shape ({k}, n, {self.param_dim}) with n >= 1")
        n = params.shape[1]
        for name, t, shape in (
            ("contexts", contexts, (k, n, self.context_dim)),
            ("next_contexts", next_contexts, (k, n, self.context_dim)),
            ("rewards", rewards, (k, n)),
            ("final_rewards", final_rewards, (n,)),
        ):
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
                got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise ValueError(f"{name} must have shape {shape}, got {got}")
            if not torch.isfinite(t).all():
                raise ValueError(f"{name} contains NaN/inf values")
        return tuple(t.to(ref) for t in (contexts, params, rewards, next_contexts, final_rewards))

    def step(
        self, task: Any, samples: int, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """One round on a :class:`~torchreps.envs.SequentialTask`: :meth:`run_episodes` of
        ``samples`` episodes, then :meth:`tell`."""
        ep = self.run_episodes(task, int(samples), generator)
        return self.tell(
            ep["contexts"], ep["params"], ep["rewards"], ep["next_contexts"], ep["final_rewards"]
        )

    def optimize(
        self,
        task: Any,
        iterations: int,
        samples_per_iteration: int | None = None,
        generator: torch.Generator | None = None,
        callback: Callable[[int, dict[str, float]], None] | None = None,
        episodes_per_iteration: int | None = None,
    ) -> list[dict[str, float]]:
        """``iterations`` rounds of :meth:`step` (``samples_per_iteration`` episodes each);
        ``episodes_per_iteration`` is its deprecated name."""
        if episodes_per_iteration is not None:
            warnings.warn(
                "optimize(episodes_per_iteration=...) is now samples_per_iteration=... (as for "
                "every learner); the old name goes away in the next release",
                DeprecationWarning,
                stacklevel=2,
            )
            samples_per_iteration = episodes_per_iteration
        if samples_per_iteration is None:
            raise TypeError("optimize() needs samples_per_iteration (episodes per update)")
        return super().optimize(task, iterations, samples_per_iteration, generator, callback)


def tilted_marginal(prior: torch.Tensor, target: torch.Tensor, bound: float) -> torch.Tensor:
    """Per row: c ∝ prior^{1−τ} target^τ with the largest τ ∈ [0, 1] such that KL(c ‖ prior) ≤
    ``bound`` (bisection; the KL grows with τ), `K x O`. Entries with prior 0 stay 0."""
    log_prior = torch.log(prior)
    log_ratio = torch.where(prior > 0, torch.log(target.clamp_min(1e-300)) - log_prior, 0.0)

    def at(tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        log_c = torch.log_softmax(log_prior + tau[:, None] * log_ratio, 1)
        c = torch.exp(log_c)
        return c, torch.where(c > 0, c * (log_c - log_prior), 0.0).sum(1)

    lo, hi = torch.zeros(len(prior), dtype=prior.dtype), torch.ones(len(prior), dtype=prior.dtype)
    inside = at(hi)[1] <= bound
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ok = at(mid)[1] <= bound
        lo, hi = torch.where(ok, mid, lo), torch.where(ok, hi, mid)
    return at(torch.where(inside, torch.ones_like(lo), lo))[0]


def _pad(x: torch.Tensor, width: int) -> torch.Tensor:
    """Zero columns up to ``width`` (constant features / zero responsibilities change nothing)."""
    return torch.nn.functional.pad(x, (0, width - x.shape[1]))
