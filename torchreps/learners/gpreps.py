"""GPREPS: contextual REPS on artificial samples from learned models (Kupcsik et al.,
"Data-efficient generalization of robot skills with contextual policy search", AAAI 2013).

One update from a batch of *real* episodes:

1. add them to the real data and refit the return model on all of it;
2. fit the context density μ̂(s) to the real contexts by maximum likelihood;
3. draw M artificial pairs s_j ~ μ̂, ω_j ~ π(ω | s_j) and predict their expected returns R̂_j
   with the model (a trajectory model averages L sampled trajectories per pair);
4. run the contextual REPS update (:func:`~torchreps.duals.solve_creps`, weighted ML of the
   linear-Gaussian policy) on the artificial samples only.

The real data is never forgotten; it only trains the model. Few real episodes per update
(``initial_samples`` for the first, then whatever the loop passes, typically 1) is the point.

Return models. :class:`torchreps.models.ReturnModel` is the interface;
:class:`torchreps.models.GPDirect` is the "GP direct" baseline (one GP from (s, ω) to R, its
posterior mean as R̂); trajectory models of a task (e.g.
:class:`torchreps.envs.hockey_models.HockeyForwardModels`) learn the task's dynamics from the
episodes' ``info`` and set ``needs_info = True``, so the training loops pass ``task.rollout``'s
information to :meth:`GPREPS.tell`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import torch

from ..features import FeatureMap
from ..models import (
    ContextDensity,
    GaussianContextDensity,
    ReturnModel,
    UniformBoxContextDensity,
)
from ..timing import phase
from .base import SampleBuffer
from .reps import ContextualREPS, reps_update

__all__ = ["GPREPS"]

DENSITIES = {"gaussian": GaussianContextDensity, "uniform": UniformBoxContextDensity}


class GPREPS(ContextualREPS):
    """Model-based contextual REPS with a linear-Gaussian policy (steps in the module docstring):
    a :class:`ContextualREPS` whose update runs on artificial samples of a learned model, and
    whose sample set keeps every real episode (they train the model).

    Args:
        context_dim, param_dim: d_s, d_ω.
        model: the :class:`~torchreps.models.ReturnModel` (e.g.
            :class:`~torchreps.models.GPDirect`, or a task's trajectory models).
        epsilon: KL bound ε per update.
        features: value-function features of the REPS update (name, FeatureMap or callable).
        artificial_samples: M, artificial (s, ω) pairs per update.
        initial_samples: real episodes of the first update (:meth:`batch_size`).
        density: μ̂(s): ``"gaussian"``, ``"uniform"`` (the bounding box of the real contexts)
            or a :class:`~torchreps.models.ContextDensity` (refitted every update).
        init_mean, init_std: initial policy N(init_mean, diag(init_std²)).
        init_cov: initial covariance `d_ω x d_ω` in place of diag(init_std²) (e.g. a task's
            ``exploration_cov()``).
        policy_features: fixed context features ψ of the policy mean a + A ψ(s) (e.g.
            :class:`~torchreps.features.CenteredQuadratic`; default s itself).
        policy_ridge, dual_ridge, min_eigenvalue: as for :class:`ContextualREPS`.
        seed: seed of the generator of the artificial samples (kept in the checkpoints).
        covariance_estimate: how the weighted ML fit estimates the covariance:
            ``"reliability"`` (default, the seed paper's), ``"leverage"`` or ``"guarded"`` (no
            entropy lost to sampling noise; see
            :class:`~torchreps.policies.LinearGaussianPolicy`).
        dtype, device: of the policy.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        model: ReturnModel,
        epsilon: float = 0.5,
        features: str | FeatureMap | Callable[[torch.Tensor], torch.Tensor] = "linear",
        artificial_samples: int = 500,
        initial_samples: int = 20,
        density: Any = "gaussian",
        init_mean: torch.Tensor | None = None,
        init_std: float | torch.Tensor = 1.0,
        init_cov: torch.Tensor | None = None,
        policy_features: Callable[[torch.Tensor], torch.Tensor] | None = None,
        policy_ridge: float = 1e-6,
        dual_ridge: float = 0.0,
        min_eigenvalue: float = 1e-10,
        seed: int = 0,
        covariance_estimate: str = "reliability",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(model, ReturnModel):
            raise TypeError(f"model must be a ReturnModel, got {type(model).__name__}")
        if int(artificial_samples) < 2 or int(initial_samples) < 1:
            raise ValueError("artificial_samples must be >= 2 and initial_samples >= 1")
        if isinstance(density, str):
            if density not in DENSITIES:
                raise ValueError(f"density must be one of {sorted(DENSITIES)} or a ContextDensity")
            density = DENSITIES[density]()
        elif not isinstance(density, ContextDensity):
            raise TypeError(f"density must be a name or a ContextDensity, got {density!r}")
        super().__init__(
            context_dim,
            param_dim,
            epsilon=epsilon,
            features=features,
            init_mean=init_mean,
            init_std=init_std,
            init_cov=init_cov,
            policy_features=policy_features,
            policy_ridge=policy_ridge,
            dual_ridge=dual_ridge,
            min_eigenvalue=min_eigenvalue,
            covariance_estimate=covariance_estimate,
            step_size_control="none",  # the update runs on artificial samples (below)
            dtype=dtype,
            device=device,
        )
        self.model, self.density = model, density
        self.needs_info = model.needs_info
        self.artificial_samples = int(artificial_samples)
        self.initial_samples = int(initial_samples)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.buffer = SampleBuffer(history=None)  # every real episode; it only trains the model

    def batch_size(self, requested: int) -> int:
        """``initial_samples`` real episodes before the first update, ``requested`` after."""
        return self.initial_samples if self.iteration == 0 else int(requested)

    def tell(self, contexts, params, returns, info=None) -> dict[str, float]:
        """One GPREPS update from real episodes (``info``: ``task.rollout``'s dict, required
        when ``model.needs_info``).

        Returns ``kl``, ``eta``, ``converged``, ``iterations`` (of the dual on the artificial
        samples), ``mean_return`` (of the real batch), ``model_return`` (mean R̂ of the
        artificial samples), ``entropy``, ``policy_kl`` and ``samples`` (real episodes so far).
        """
        if self.model.needs_info and info is None:
            raise ValueError("info: this model learns from task.rollout()'s info; pass it")
        return super().tell(contexts, params, returns, info=info)

    def _update(self, batch, info=None) -> dict[str, float]:
        # A failed update leaves the learner as it was (the base class restores the buffer):
        # the model holds the batch from its first line on, and the policy is refitted in place.
        saved = copy.deepcopy(
            (self.model.state_dict(), self.density.state_dict(), self.policy.state_dict())
        )
        generator_state = self.generator.get_state()
        try:
            return self._refit_and_step(batch, info)
        except BaseException:
            model, density, policy = saved
            self.model.load_state_dict(model)
            self.density.load_state_dict(density)
            self.policy.load_state_dict(policy)
            self.generator.set_state(generator_state)
            raise

    def _refit_and_step(self, batch, info) -> dict[str, float]:
        contexts, params, returns = batch
        with phase("model refit"):
            self.model.add(contexts, params, returns, info)
            self.model.fit()
            real_contexts = self.buffer.data()[0].to("cpu", torch.float64)
            self.density.fit(real_contexts)

        g = self.generator
        with phase("sampling"):
            s = self.density.sample(self.artificial_samples, generator=g).to(self.policy.a)
            omega = self.policy.sample(s, generator=g)
            r_hat = self.model.expected_returns(s, omega, g).to(self.policy.a)
        if r_hat.shape != (self.artificial_samples,) or not torch.isfinite(r_hat).all():
            raise RuntimeError(
                f"model.expected_returns gave shape {tuple(r_hat.shape)} or non-finite values"
            )
        update = reps_update(
            self.policy, self.features, s, omega, r_hat, self.epsilon, self.dual_ridge
        )
        return update | {"model_return": float(r_hat.mean())}

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "model": self.model.state_dict(),
            "density": self.density.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.model.load_state_dict(state["model"])
        self.density.load_state_dict(state["density"])
        self.generator.set_state(state["generator"])


def __getattr__(name: str) -> Any:
    if name in ("GPDirect", "ReturnModel"):
        import warnings

        from .. import models

        warnings.warn(
            f"torchreps.learners.gpreps.{name} moved to torchreps.models.{name}; the old path "
            "goes away in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(models, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
