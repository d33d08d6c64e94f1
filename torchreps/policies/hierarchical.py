"""Hierarchical upper-level policy π(ω | s) = Σ_o π(o | s) π(ω | s, o) (Eq. 7 of the seed paper)."""

from __future__ import annotations

import warnings
from typing import Any

import torch
from torch import nn

from ..warnings import NumericalWarning
from .gating import GaussianGating
from .linear_gaussian import LinearGaussianPolicy

__all__ = ["HierarchicalPolicy"]


class HierarchicalPolicy(nn.Module):
    """Mixture of linear-Gaussian option policies selected by a Gaussian gating (Eq. 7).

    The options are latent: :meth:`sample` draws o ~ π(o | s), then ω ~ π(ω | s, o), and returns
    both; :meth:`log_responsibilities` gives the E-step posterior p̃(o | s, ω) ∝ π(o | s) π(ω | s, o)
    (Eq. 9) in log space; :meth:`fit` is the weighted ML step of HiREPS from weights
    p(s_i, ω_i, o) (`n x O`), after which options whose prior π(o) falls under
    ``prune_threshold`` are removed.

    Args:
        context_dim: d_s (≥ 0).
        param_dim: d_ω (≥ 1).
        num_options: O when ``gating``/``options`` are not given.
        gating: a :class:`GaussianGating` (uniform prior, unit context Gaussians if ``None``).
        options: O :class:`LinearGaussianPolicy` option policies (all at ``init_std`` around zero
            if ``None``; see :meth:`random` for a spread-out initialisation).
        init_std: initial exploration standard deviation of default options.
        prune_threshold: options with π(o) below this are removed by :meth:`fit` (default 1e-4).
        ridge, min_eigenvalue: passed to default option policies.
        covariance_estimate, entropy_loss_bound: passed to default option policies (see
            :class:`LinearGaussianPolicy`).
        dtype, device: of the buffers.
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        num_options: int = 1,
        gating: GaussianGating | None = None,
        options: list[LinearGaussianPolicy] | None = None,
        init_std: float = 1.0,
        prune_threshold: float = 1e-4,
        ridge: float = 1e-6,
        min_eigenvalue: float = 1e-10,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 <= float(prune_threshold) < 1.0:
            raise ValueError(f"prune_threshold must be in [0, 1), got {prune_threshold}")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.prune_threshold = float(prune_threshold)
        self._option_kw = {
            "ridge": float(ridge),
            "min_eigenvalue": float(min_eigenvalue),
            "covariance_estimate": covariance_estimate,
            "entropy_loss_bound": entropy_loss_bound,
        }
        if options is None:
            num = gating.num_options if gating is not None else int(num_options)
            if num < 1:
                raise ValueError(f"num_options must be >= 1, got {num_options}")
            options = [
                LinearGaussianPolicy(
                    context_dim,
                    param_dim,
                    init_std=init_std,
                    dtype=dtype,
                    device=device,
                    **self._option_kw,
                )
                for _ in range(num)
            ]
        options = list(options)
        if gating is None:
            gating = GaussianGating(context_dim, len(options), dtype=dtype, device=device)
        if gating.num_options != len(options) or len(options) < 1:
            raise ValueError(
                f"gating has {gating.num_options} options but {len(options)} option policies given"
            )
        for pol in options:
            if (pol.context_dim, pol.param_dim) != (self.context_dim, self.param_dim):
                raise ValueError("every option policy must have the policy's context/param dims")
        if gating.context_dim != self.context_dim:
            raise ValueError(f"gating.context_dim must be {self.context_dim}")
        self.gating = gating
        self.options = nn.ModuleList(options)

    @classmethod
    def random(
        cls,
        context_dim: int,
        param_dim: int,
        num_options: int,
        mean: torch.Tensor | None = None,
        spread: float | torch.Tensor = 1.0,
        init_std: float = 1.0,
        context_mean: torch.Tensor | None = None,
        context_std: float = 1.0,
        generator: torch.Generator | None = None,
        prune_threshold: float = 1e-4,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
    ) -> HierarchicalPolicy:
        """Many options with random means a_o ~ N(mean, diag(spread²)) and covariance init_std² I,
        a uniform prior and gating Gaussians N(context_mean, context_std² I) (e.g. 15–30 options
        for tasks with several solutions; HiREPS removes the superfluous ones).
        """
        kw = {"dtype": dtype, "device": device}
        if not dtype.is_floating_point:
            raise TypeError(f"dtype must be a floating-point dtype, got {dtype}")
        if int(num_options) < 1:
            raise ValueError(f"num_options must be >= 1, got {num_options}")
        mean = torch.zeros(param_dim, **kw) if mean is None else torch.as_tensor(mean).to(**kw)
        if mean.shape != (int(param_dim),) or not bool(torch.isfinite(mean).all()):
            raise ValueError(
                f"mean must be finite with shape ({param_dim},), got {tuple(mean.shape)}"
            )
        spread = torch.as_tensor(spread).to(**kw)
        if spread.ndim > 1 or spread.numel() not in (1, int(param_dim)):
            raise ValueError(f"spread must be a scalar or have shape ({param_dim},)")
        if not bool((torch.isfinite(spread) & (spread >= 0)).all()):
            raise ValueError("spread must be finite and >= 0")
        z = torch.randn(int(num_options), int(param_dim), generator=generator, dtype=dtype)
        a = mean + z.to(mean.device) * spread
        options = [
            LinearGaussianPolicy(
                context_dim,
                param_dim,
                mean=a_o,
                init_std=init_std,
                covariance_estimate=covariance_estimate,
                entropy_loss_bound=entropy_loss_bound,
                **kw,
            )
            for a_o in a
        ]
        c_mean = (
            torch.zeros(context_dim, **kw)
            if context_mean is None
            else torch.as_tensor(context_mean).to(**kw)
        )
        if c_mean.shape != (int(context_dim),) or not bool(torch.isfinite(c_mean).all()):
            raise ValueError(
                f"context_mean must be finite with shape ({context_dim},), got "
                f"{tuple(c_mean.shape)}"
            )
        gating = GaussianGating(
            context_dim,
            int(num_options),
            means=c_mean.expand(int(num_options), context_dim),
            init_std=context_std,
            **kw,
        )
        return cls(
            context_dim,
            param_dim,
            gating=gating,
            options=options,
            prune_threshold=prune_threshold,
            covariance_estimate=covariance_estimate,
            entropy_loss_bound=entropy_loss_bound,
            **kw,
        )

    @property
    def num_options(self) -> int:
        return len(self.options)

    # -- densities -------------------------------------------------------------------------------
    def _contexts(self, contexts: torch.Tensor | int) -> torch.Tensor:
        ref = self.gating.means
        if isinstance(contexts, int):
            if self.context_dim != 0:
                raise ValueError("an integer batch size is only valid for context_dim = 0")
            return ref.new_zeros(contexts, 0)
        return self.gating._contexts(contexts)

    def option_means(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """a_o + A_o s for every option, `* x O x d_ω`."""
        s = self._contexts(contexts)
        return torch.stack([pol.mean(s) for pol in self.options], -2)

    def log_joint(self, contexts: torch.Tensor | int, params: torch.Tensor) -> torch.Tensor:
        """log π(o | s) + log π(ω | s, o), `* x O`."""
        s = self._contexts(contexts)
        if params.shape[-1] != self.param_dim:
            raise ValueError(f"params must have shape (..., {self.param_dim}), got {params.shape}")
        option_lp = torch.stack([pol.log_prob(s, params) for pol in self.options], -1)
        return self.gating.log_probs(s) + option_lp

    def log_prob(self, contexts: torch.Tensor | int, params: torch.Tensor) -> torch.Tensor:
        """log π(ω | s) = log Σ_o π(o | s) π(ω | s, o), `*`."""
        return torch.logsumexp(self.log_joint(contexts, params), -1)

    def log_responsibilities(
        self, contexts: torch.Tensor | int, params: torch.Tensor
    ) -> torch.Tensor:
        """log p̃(o | s, ω) = log π(o|s) π(ω|s,o) − log Σ_o' π(o'|s) π(ω|s,o') (Eq. 9), `* x O`."""
        joint = self.log_joint(contexts, params)
        norm = torch.logsumexp(joint, -1, keepdim=True)
        if not bool(torch.isfinite(norm).all()):
            raise ValueError(
                "params: a sample has density 0 (or NaN) under every option (non-finite, or "
                "beyond float's range from the options); its responsibilities are undefined"
            )
        return joint - norm

    def responsibilities(self, contexts: torch.Tensor | int, params: torch.Tensor) -> torch.Tensor:
        """p̃(o | s, ω), `* x O` (rows sum to 1)."""
        return torch.exp(self.log_responsibilities(contexts, params))

    def mean(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """Mixture mean Σ_o π(o | s) (a_o + A_o s), `* x d_ω`."""
        s = self._contexts(contexts)
        return (self.gating.probs(s)[..., None] * self.option_means(s)).sum(-2)

    def mode_params(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """Mean of the most probable option per context (greedy execution), `* x d_ω`."""
        s = self._contexts(contexts)
        best = self.gating.log_probs(s).argmax(-1)
        means = self.option_means(s)
        return torch.take_along_dim(means, best[..., None, None], -2).squeeze(-2)

    def sample(
        self, contexts: torch.Tensor | int, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """o ~ π(o | s), ω ~ π(ω | s, o) for contexts `n x d_s`; returns (ω `n x d_ω`, o `n`)."""
        s = self._contexts(contexts)
        options = self.gating.sample(s, generator=generator)
        params = s.new_empty(*s.shape[:-1], self.param_dim)
        for o, pol in enumerate(self.options):  # every row is drawn once, from its own option
            rows = options == o
            if rows.any():
                params[rows] = pol.sample(s[rows], generator=generator)
        return params, options

    # -- weighted maximum likelihood ---------------------------------------------------------------
    def fit(
        self,
        contexts: torch.Tensor | int,
        params: torch.Tensor,
        weights: torch.Tensor,
        fit_gating: bool = True,
    ) -> HierarchicalPolicy:
        """Weighted ML of gating and options from p(s_i, ω_i, o), then :meth:`prune`, in place.

        Option o is refitted with the weights ``weights[:, o]``. An option whose weight
        sits on a single sample (the unbiased covariance is undefined) keeps its parameters; its
        prior is updated like every other one.

        Args:
            contexts: `n x d_s` (or n for context-free policies).
            params: `n x d_ω`.
            weights: `n x O` non-negative weights, e.g. the HiREPS weights of Eq. 11.
            fit_gating: refit the gating (prior and context Gaussians); ``False`` keeps it
                and refits the options only.

        Returns:
            ``self``.
        """
        n = params.shape[0] if isinstance(params, torch.Tensor) and params.ndim == 2 else -1
        s = self._contexts(n if isinstance(contexts, int) else contexts)
        if n < 1 or s.shape[0] != n:
            raise ValueError("contexts and params must have matching shapes (n, ...), n >= 1")
        if not isinstance(weights, torch.Tensor) or weights.shape != (n, self.num_options):
            raise ValueError(f"weights must have shape ({n}, {self.num_options})")
        w = weights.to(s)
        if fit_gating:
            self.gating.fit(s, w)
        mass = w.sum(0)
        for o, pol in enumerate(self.options):
            w_o = w[:, o]
            if mass[o] <= 0:
                continue
            w_o = w_o / mass[o]
            if float((w_o**2).sum()) >= 1.0 - 1e-9:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NumericalWarning)  # handled just above
                pol.fit(s, params, w_o)
        self.prune()
        return self

    def prune(self, threshold: float | None = None) -> torch.Tensor:
        """Remove options with π(o) < threshold (default ``prune_threshold``); the most probable
        option always stays. Returns the indices of the kept options (into the old list)."""
        threshold = self.prune_threshold if threshold is None else float(threshold)
        if not 0.0 <= threshold < 1.0:
            raise ValueError(f"threshold must be in [0, 1), got {threshold}")
        prior = self.gating.prior
        keep = prior >= threshold
        keep[prior.argmax()] = True
        index = torch.nonzero(keep)[:, 0]
        if index.numel() < self.num_options:
            self.gating = self.gating.select(index)
            self.options = nn.ModuleList([self.options[int(i)] for i in index])
        return index

    # -- divergences ----------------------------------------------------------------------------
    def kl(
        self,
        other: HierarchicalPolicy,
        contexts: torch.Tensor | int,
        num_samples: int = 16,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Monte-Carlo estimate of the mean over contexts of KL(π_self(·|s) ‖ π_other(·|s))
        (mixtures have no closed form) with ``num_samples`` draws per context."""
        s = self._contexts(contexts)
        rep = s.repeat_interleave(int(num_samples), 0)
        omega, _ = self.sample(rep, generator=generator)
        return (self.log_prob(rep, omega) - other.log_prob(rep, omega)).mean()

    def entropy(
        self,
        contexts: torch.Tensor | int,
        num_samples: int = 16,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Monte-Carlo estimate of E_s[H(π(·|s))] over the given contexts."""
        s = self._contexts(contexts)
        rep = s.repeat_interleave(int(num_samples), 0)
        omega, _ = self.sample(rep, generator=generator)
        return -self.log_prob(rep, omega).mean()

    # -- persistence -----------------------------------------------------------------------------
    def load_state_dict(
        self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False
    ):
        """Like :meth:`torch.nn.Module.load_state_dict`, first resizing to the stored number of
        options (pruning changes it)."""
        num = state_dict["gating.log_prior"].shape[0]
        if num != self.num_options:
            ref = self.gating.means
            self.gating._resize(num)
            self.options = nn.ModuleList(
                [
                    LinearGaussianPolicy(
                        self.context_dim,
                        self.param_dim,
                        dtype=ref.dtype,
                        device=ref.device,
                        **self._option_kw,
                    )
                    for _ in range(num)
                ]
            )
        return super().load_state_dict(state_dict, strict=strict, assign=assign)
