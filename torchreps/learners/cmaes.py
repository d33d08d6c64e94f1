"""CMA-ES as an ask/tell learner, through the ``cma`` package: the black-box baseline users pick.

CMA-ES (Hansen's covariance matrix adaptation evolution strategy, as implemented by pycma) adapts
one Gaussian search distribution over ω from the *ranks* of the returns; it ignores contexts, so
on a contextual task it is a context-blind baseline like episodic REPS.

Coordinates. pycma searches in scaled coordinates ``z``, ``ω = init_mean + init_std ⊙ z``, and
starts at ``z = 0`` with step size 1, so its first population is ``N(init_mean, diag(init_std²))``,
the same initial distribution the REPS learners get. :attr:`CMAES.policy` mirrors the current
search distribution ``N(m, σ² diag(init_std) C diag(init_std))`` after every update (a
context-free :class:`~torchreps.policies.LinearGaussianPolicy`), so ``policy.mean``,
``log_prob``, ``entropy`` and ``kl`` work as for the other learners.

Randomness. pycma draws its standard normal samples through its ``randn`` option; here they come
from the torch ``generator`` given to :meth:`CMAES.ask` (the learner's own one when ``None``),
so a run is reproducible from its generator and resumes exactly from a checkpoint.
"""

from __future__ import annotations

import copy
import math
import pickle
from typing import Any

import cma
import numpy as np
import torch

from ..policies import LinearGaussianPolicy
from ..timing import phase
from .base import ContextBlind, Learner

__all__ = ["CMAES"]


class _TorchRandn:
    """pycma's ``randn(lam, n)`` drawing from a torch generator (picklable: no generator kept)."""

    def __init__(self) -> None:
        self.generator: torch.Generator | None = None

    def __call__(self, *shape: int) -> np.ndarray:
        return torch.randn(shape, generator=self.generator, dtype=torch.float64).numpy()

    def __getstate__(self) -> dict[str, Any]:
        return {}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.generator = None


class CMAES(ContextBlind, Learner):
    """CMA-ES over ω in ask/tell form (minimises −R; only the ranking of returns matters).

    Args:
        param_dim: d_ω.
        init_mean: initial mean (`d_ω`, default 0), e.g. a task's demonstration parameters.
        init_std: initial standard deviation per coordinate (scalar or `d_ω`).
        popsize: λ, episodes per update (default: the size of the first :meth:`ask`); every
            ``ask`` must then request exactly λ parameter vectors.
        bounds: ``(low, high)`` box of ω (`d_ω` each, ±inf allowed), e.g. a task's
            ``param_bounds``; pycma keeps its samples inside (``BoundTransform``).
        seed: seed of the learner's generator, used when ``ask`` gets none.
        options: further pycma options (``cma.CMAOptions``), e.g. ``{"CMA_diagonal": True}``.
        dtype, device: of the returned parameters and of :attr:`policy`.
    """

    def __init__(
        self,
        param_dim: int,
        init_mean: torch.Tensor | None = None,
        init_std: float | torch.Tensor = 1.0,
        popsize: int | None = None,
        bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
        seed: int = 0,
        options: dict[str, Any] | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        self.context_dim, self.param_dim = 0, int(param_dim)
        if self.param_dim < 2:
            raise ValueError(f"param_dim must be >= 2 (pycma needs it), got {param_dim}")
        d = self.param_dim
        mean = torch.zeros(d) if init_mean is None else torch.as_tensor(init_mean)
        mean = mean.to(torch.float64)
        if mean.shape != (d,):
            raise ValueError(f"init_mean must have shape ({d},), got {tuple(mean.shape)}")
        std = torch.as_tensor(init_std, dtype=torch.float64)
        if std.ndim > 1 or std.numel() not in (1, d):
            raise ValueError(f"init_std must be a scalar or have shape ({d},)")
        std = std.expand(d).clone()
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all() and (std > 0).all()):
            raise ValueError("init_mean must be finite and init_std finite and > 0")
        if popsize is not None and int(popsize) < 3:
            raise ValueError(f"popsize must be >= 3, got {popsize}")
        self._x0, self._std = mean.numpy(), std.numpy()
        self.popsize = None if popsize is None else int(popsize)
        self._bounds = self._scaled_bounds(bounds)
        self.options = dict(options or {})
        for key in ("popsize", "bounds", "seed", "randn"):
            if key in self.options:
                raise ValueError(
                    f"options: {key!r} is set by the learner (use its own argument, or the "
                    "generator of ask)"
                )
        self.policy = LinearGaussianPolicy(
            0, d, mean=mean, cov=torch.diag(std**2), dtype=dtype, device=device
        )
        self.generator = torch.Generator().manual_seed(int(seed))
        self.es: cma.CMAEvolutionStrategy | None = None  # built at the first ask
        self.buffer = None  # pycma keeps the search state
        self.iteration = 0

    def _scaled_bounds(self, bounds) -> list | None:
        if bounds is None:
            return None
        low, high = (torch.as_tensor(b, dtype=torch.float64) for b in bounds)
        for name, b in (("low", low), ("high", high)):
            if b.ndim > 1 or b.numel() not in (1, self.param_dim):
                raise ValueError(
                    f"bounds: {name} must be a scalar or have shape ({self.param_dim},), got "
                    f"{tuple(b.shape)}"
                )
        low, high = low.expand(self.param_dim), high.expand(self.param_dim)
        if not bool((low < high).all()) or bool(low.isnan().any() | high.isnan().any()):
            raise ValueError("bounds must satisfy low < high in every coordinate")
        x0 = torch.from_numpy(self._x0)
        if not bool(((low < x0) & (x0 < high)).all()):
            raise ValueError("init_mean must lie strictly inside bounds")
        std = torch.from_numpy(self._std)
        return [((low - x0) / std).tolist(), ((high - x0) / std).tolist()]

    def _start(self, n: int) -> cma.CMAEvolutionStrategy:
        opts = {
            "popsize": n,
            "randn": _TorchRandn(),
            "seed": math.nan,  # leave numpy's global state alone: samples come from randn
            "verbose": -9,
            "verb_log": 0,  # no output files
            "verb_disp": 0,
        }
        if self._bounds is not None:
            opts["bounds"] = self._bounds
        opts.update(self.options)
        return cma.CMAEvolutionStrategy(np.zeros(self.param_dim), 1.0, opts)

    @property
    def sigma(self) -> float:
        """pycma's current step size σ (in the scaled coordinates; 1 at the start)."""
        return 1.0 if self.es is None else float(self.es.sigma)

    def _ask(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """λ candidates, `λ x d_ω`; ``ask`` takes a batch size or a context tensor (only its
        length is used)."""
        if self.popsize is None:
            if n < 3:
                raise ValueError(f"CMA-ES needs at least 3 samples per update, got {n}")
            self.popsize = n
        if n != self.popsize:
            raise ValueError(f"contexts: CMA-ES asks popsize = {self.popsize} samples, got {n}")
        if self.es is None:
            self.es = self._start(n)
        randn = self.es.opts["randn"]
        randn.generator = self.generator if generator is None else generator
        try:
            z = np.asarray(self.es.ask())
        finally:
            randn.generator = None
        omega = self._x0 + self._std * z
        return torch.from_numpy(omega).to(self.policy.a)

    def _check(self, contexts, params, returns):
        """The λ asked parameters and their returns (contexts ignored)."""
        if self.es is None:
            raise RuntimeError("tell() before ask(): CMA-ES updates the population it asked for")
        batch = super()._check(contexts, params, returns)
        if batch[1].shape[0] != self.popsize:
            raise ValueError(
                f"params must have shape {(self.popsize, self.param_dim)} (the asked population), "
                f"got {tuple(batch[1].shape)}"
            )
        return batch

    def _update(self, batch, info=None) -> dict[str, float]:
        """One CMA-ES update from the asked population.

        Returns ``policy_kl`` (KL(new ‖ old) of the search distribution), ``entropy`` (of the new
        one), ``sigma`` (step size), ``best_return`` (best so far) and ``stopped`` (1.0 once one
        of pycma's termination criteria holds; updates go on regardless).
        """
        _, params, returns = batch
        r = returns.to("cpu", torch.float64)
        z = (params.to("cpu", torch.float64).numpy() - self._x0) / self._std
        old = copy.deepcopy(self.policy)
        with phase("fit"):
            self.es.tell(list(z), (-r).tolist())
            self._sync_policy()
        with phase("diagnostics"):
            return {
                "policy_kl": float(self.policy.kl(old, 1)),
                "entropy": float(self.policy.entropy()),
                "sigma": self.sigma,
                "best_return": -float(self.es.best.f),
                "stopped": float(bool(self.es.stop())),
            }

    def _sync_policy(self) -> None:
        es = self.es
        mean = self._x0 + self._std * np.asarray(es.gp.pheno(es.mean))
        scale = self._std * np.asarray(es.sigma_vec.scaling) * float(es.sigma)
        cov = scale[:, None] * np.asarray(es.sm.covariance_matrix) * scale[None, :]
        fresh = LinearGaussianPolicy(
            0,
            self.param_dim,
            mean=torch.from_numpy(mean),
            cov=torch.from_numpy(cov),
            min_eigenvalue=self.policy.min_eigenvalue,
            dtype=self.policy.a.dtype,
            device=self.policy.a.device,
        )
        self.policy.load_state_dict(fresh.state_dict())

    def state_dict(self) -> dict[str, Any]:
        """The pickled pycma state, the learner's generator, the policy and the counters."""
        return {
            "es": None if self.es is None else pickle.dumps(self.es),
            "generator": self.generator.get_state(),
            "popsize": self.popsize,
            **super().state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.es = None if state["es"] is None else pickle.loads(state["es"])
        self.generator.set_state(state["generator"])
        self.popsize = state["popsize"]
        super().load_state_dict(state)
