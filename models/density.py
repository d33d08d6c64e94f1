"""Context densities μ̂(s) fitted by maximum likelihood (GPREPS: Kupcsik et al., AAAI 2013)."""

from __future__ import annotations

import abc
import math
import warnings

import torch
from torch import Tensor, nn

from torchreps.warnings import NumericalWarning

from ._checks import as_tensor, check_finite, check_matrix

__all__ = ["ContextDensity", "GaussianContextDensity", "UniformBoxContextDensity"]


class ContextDensity(nn.Module, abc.ABC):
    """A density over contexts s ∈ R^{d_s}: ``fit`` by ML, then ``sample`` and ``log_prob``.

    Fitted parameters live in buffers, so they follow ``.to()`` and ``state_dict()``.

    Args:
        device: Device of the fitted parameters.
        dtype: Floating dtype of the fitted parameters.
    """

    def __init__(
        self, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float64
    ):
        super().__init__()
        self.register_buffer("_anchor", torch.zeros((), device=device, dtype=dtype))

    #: Names of the buffers set by ``fit`` (``None`` before).
    _fitted_buffers: tuple[str, ...] = ()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Let an unfitted density accept a fitted one's state_dict: allocate its buffers first.
        for name in self._fitted_buffers:
            if getattr(self, name) is None and prefix + name in state_dict:
                value = state_dict[prefix + name]
                setattr(
                    self,
                    name,
                    value.new_empty(
                        value.shape, dtype=self._anchor.dtype, device=self._anchor.device
                    ),
                )
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def dim(self) -> int:
        """Context dimension d_s (after ``fit``)."""
        self._require_fitted()
        return self._dim()

    def _prepare(self, S: Tensor, min_points: int) -> Tensor:
        S = check_matrix(
            as_tensor(S, "S", dtype=self._anchor.dtype, device=self._anchor.device), "S"
        )
        if S.shape[0] < min_points:
            raise ValueError(
                f"S has {S.shape[0]} context(s); {type(self).__name__} needs {min_points}"
            )
        check_finite(S, "S")
        return S

    def _check_query(self, S: Tensor) -> Tensor:
        self._require_fitted()
        S = as_tensor(S, "S", dtype=self._anchor.dtype, device=self._anchor.device)
        if S.dim() < 1 or S.shape[-1] != self.dim:
            raise ValueError(f"S must have shape (..., {self.dim}), got {tuple(S.shape)}")
        return S

    @staticmethod
    def _check_n(n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")

    @abc.abstractmethod
    def fit(self, S: Tensor) -> ContextDensity:
        """Maximum-likelihood fit to contexts ``S`` (`N x d_s`); returns ``self``."""

    @abc.abstractmethod
    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """Draws ``n`` contexts, `n x d_s`."""

    @abc.abstractmethod
    def log_prob(self, S: Tensor) -> Tensor:
        """log μ̂(s) for ``S`` of shape `... x d_s` → `...`."""

    @abc.abstractmethod
    def _dim(self) -> int: ...

    @abc.abstractmethod
    def _is_fitted(self) -> bool: ...

    def _require_fitted(self) -> None:
        if not self._is_fitted():
            raise RuntimeError(f"{type(self).__name__} is not fitted yet; call fit(S) first")


class GaussianContextDensity(ContextDensity):
    """μ̂(s) = N(s | m, Σ) with the ML estimates m = mean(s), Σ = (1/N) Σ_i (s_i − m)(s_i − m)ᵀ.

    Eigenvalues of Σ below ``min_variance`` (degenerate or too few contexts) are raised to it,
    with a :class:`torchreps.NumericalWarning`, so the Cholesky factor always exists.

    Args:
        min_variance: Eigenvalue floor of Σ in the data's units.
        device: Device of the fitted parameters.
        dtype: Floating dtype of the fitted parameters.
    """

    def __init__(
        self,
        *,
        min_variance: float = 1e-10,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__(device=device, dtype=dtype)
        if not min_variance > 0:
            raise ValueError(f"min_variance must be > 0, got {min_variance}")
        self.min_variance = float(min_variance)
        self._fitted_buffers = ("loc", "scale_tril")
        self.register_buffer("loc", None)  # m; shape [d_s]
        self.register_buffer("scale_tril", None)  # L with L Lᵀ = Σ; shape [d_s, d_s]

    def _dim(self) -> int:
        return self.loc.shape[-1]

    def _is_fitted(self) -> bool:
        return self.loc is not None

    @property
    def covariance_matrix(self) -> Tensor:
        """Σ, `d_s x d_s`."""
        self._require_fitted()
        return self.scale_tril @ self.scale_tril.mT

    @torch.no_grad()
    def fit(self, S: Tensor) -> GaussianContextDensity:
        """ML fit (needs N ≥ 1; N ≤ d_s gives a floored, degenerate-direction Σ)."""
        S = self._prepare(S, 1)
        loc = S.mean(dim=0)
        centred = S - loc
        cov = centred.mT @ centred / S.shape[0]
        evals, evecs = torch.linalg.eigh(cov)
        if bool((evals < self.min_variance).any()):
            warnings.warn(
                f"context covariance has {int((evals < self.min_variance).sum())} eigenvalue(s) "
                f"below min_variance={self.min_variance:g}; raised to the floor",
                NumericalWarning,
                stacklevel=2,
            )
            cov = (evecs * evals.clamp_min(self.min_variance)) @ evecs.mT
        self.loc = loc
        self.scale_tril = torch.linalg.cholesky(0.5 * (cov + cov.mT))
        return self

    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """s = m + L ε, ε ~ N(0, I); returns `n x d_s`."""
        self._require_fitted()
        self._check_n(n)
        eps = torch.randn(
            n, self.dim, generator=generator, dtype=self.loc.dtype, device=self.loc.device
        )
        return self.loc + eps @ self.scale_tril.mT

    def log_prob(self, S: Tensor) -> Tensor:
        """−½ d log 2π − Σ_j log L_jj − ½ ‖L⁻¹(s − m)‖²."""
        S = self._check_query(S)
        diff = (S - self.loc).unsqueeze(-1)
        tril = self.scale_tril.expand(*diff.shape[:-2], self.dim, self.dim)
        white = torch.linalg.solve_triangular(tril, diff, upper=False).squeeze(-1)
        half_logdet = self.scale_tril.diagonal().log().sum()
        return -0.5 * self.dim * math.log(2 * math.pi) - half_logdet - 0.5 * white.square().sum(-1)


class UniformBoxContextDensity(ContextDensity):
    """μ̂(s) = Π_j U(s_j | a_j, b_j) with the ML box a_j = min_i s_ij, b_j = max_i s_ij.

    The ML box is the data's bounding box, which underestimates the true support by about
    (b − a)/(N + 1) per side; ``margin`` widens each side by that fraction of the width
    (``margin = 1 / (N − 1)`` gives the unbiased support estimate). A side of zero width is
    widened to ``min_width`` with a :class:`torchreps.NumericalWarning`.

    Args:
        margin: Relative widening of each side.
        min_width: Smallest box width per dimension.
        device: Device of the fitted parameters.
        dtype: Floating dtype of the fitted parameters.
    """

    def __init__(
        self,
        *,
        margin: float = 0.0,
        min_width: float = 1e-12,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__(device=device, dtype=dtype)
        if not 0 <= margin < math.inf:
            raise ValueError(f"margin must be finite and >= 0, got {margin}")
        if not 0 < min_width < math.inf:
            raise ValueError(f"min_width must be finite and > 0, got {min_width}")
        self.margin = float(margin)
        self.min_width = float(min_width)
        self._fitted_buffers = ("low", "high")
        self.register_buffer("low", None)  # a; shape [d_s]
        self.register_buffer("high", None)  # b; shape [d_s]

    def _dim(self) -> int:
        return self.low.shape[-1]

    def _is_fitted(self) -> bool:
        return self.low is not None

    @torch.no_grad()
    def fit(self, S: Tensor) -> UniformBoxContextDensity:
        """ML fit (needs N ≥ 1)."""
        S = self._prepare(S, 1)
        low, high = S.min(dim=0).values, S.max(dim=0).values
        pad = self.margin * (high - low)
        low, high = low - pad, high + pad
        narrow = (high - low) < self.min_width
        if bool(narrow.any()):
            warnings.warn(
                f"{int(narrow.sum())} context dimension(s) have width below "
                f"min_width={self.min_width:g}; widened to it",
                NumericalWarning,
                stacklevel=2,
            )
            centre = 0.5 * (low + high)
            low = torch.where(narrow, centre - 0.5 * self.min_width, low)
            high = torch.where(narrow, centre + 0.5 * self.min_width, high)
        self.low, self.high = low, high
        return self

    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """s = a + (b − a) ⊙ u, u ~ U[0, 1)^{d_s}; returns `n x d_s`."""
        self._require_fitted()
        self._check_n(n)
        u = torch.rand(
            n, self.dim, generator=generator, dtype=self.low.dtype, device=self.low.device
        )
        return self.low + (self.high - self.low) * u

    def log_prob(self, S: Tensor) -> Tensor:
        """−Σ_j log(b_j − a_j) inside the box, −inf outside."""
        S = self._check_query(S)
        inside = ((S >= self.low) & (S <= self.high)).all(dim=-1)
        value = -(self.high - self.low).log().sum()
        return torch.where(inside, value, torch.full_like(value, -math.inf))
