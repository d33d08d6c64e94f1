"""Context features φ(s) of the value function V(s) = θᵀφ(s) of contextual REPS (seed paper, Eq. 4).

Every feature map is a callable ``phi(contexts) -> features`` (`n x d_s` → `n x F`); maps that
depend on data (radial basis functions centred at sample points) are refitted with :meth:`fit`
on the current sample set before use. :func:`make_features` builds one from a name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

import torch

__all__ = [
    "CallableFeatures",
    "CenteredQuadratic",
    "ConstantFeatures",
    "FeatureMap",
    "LinearFeatures",
    "QuadraticFeatures",
    "RBFFeatures",
    "make_features",
]


def _check_contexts(contexts: torch.Tensor) -> torch.Tensor:
    if not isinstance(contexts, torch.Tensor) or contexts.ndim != 2:
        shape = tuple(contexts.shape) if isinstance(contexts, torch.Tensor) else type(contexts)
        raise ValueError(f"contexts must be a tensor of shape (n, context_dim), got {shape}")
    return contexts


class FeatureMap(ABC):
    """Base class: ``__call__`` maps `n x d_s` contexts to `n x F` features."""

    def fit(self, contexts: torch.Tensor) -> FeatureMap:
        """Adapt data-dependent parts (e.g. RBF centres) to ``contexts``; returns ``self``."""
        return self

    @abstractmethod
    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        """Features of ``contexts``, `n x F`."""


class ConstantFeatures(FeatureMap):
    """φ(s) = [1]: the value function is a constant (episodic REPS in contextual form)."""

    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        contexts = _check_contexts(contexts)
        return contexts.new_ones(contexts.shape[0], 1)


class LinearFeatures(FeatureMap):
    """φ(s) = [1, s_1, …, s_d]."""

    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        contexts = _check_contexts(contexts)
        return torch.cat([contexts.new_ones(contexts.shape[0], 1), contexts], 1)


class QuadraticFeatures(FeatureMap):
    """φ(s) = [1, s, s_i s_j for i ≤ j] (constant, linear and quadratic terms with cross terms)."""

    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        contexts = _check_contexts(contexts)
        i, j = torch.triu_indices(contexts.shape[1], contexts.shape[1], device=contexts.device)
        quad = contexts[:, i] * contexts[:, j]
        return torch.cat([contexts.new_ones(contexts.shape[0], 1), contexts, quad], 1)


class CenteredQuadratic:
    """ψ(s) = [z, z_i z_j for i ≤ j], z = (s − center) / scale, batched over `* x d_s`.

    Context features of a policy mean a + A ψ(s) (``LinearGaussianPolicy(context_features=…)``),
    without a constant (a is the offset): a mean quadratic in the context, with cross terms.

    Args:
        center, scale: `d_s` (scale > 0), e.g. the middle and half-width of the context box.
    """

    def __init__(self, center: torch.Tensor, scale: torch.Tensor) -> None:
        self.center = torch.as_tensor(center, dtype=torch.float64)
        self.scale = torch.as_tensor(scale, dtype=torch.float64)
        if self.center.ndim != 1 or self.scale.shape != self.center.shape:
            raise ValueError("center and scale must be vectors of the same length")
        if not (self.scale > 0).all():
            raise ValueError(f"scale must be > 0, got {self.scale.tolist()}")

    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        z = (contexts - self.center.to(contexts)) / self.scale.to(contexts)
        i, j = torch.triu_indices(z.shape[-1], z.shape[-1], device=z.device)
        return torch.cat([z, z[..., i] * z[..., j]], -1)


class RBFFeatures(FeatureMap):
    """Gaussian radial basis functions centred at sample contexts.

    φ_j(s) = exp(−‖s − c_j‖² / (2 h²)), plus a constant feature. :meth:`fit` takes the centres
    c_j from the given contexts (all of them, or ``n_centers`` drawn without replacement) and,
    unless ``bandwidth`` is given, sets h to the median pairwise distance between the centres.

    Args:
        n_centers: number of centres (``None``: every sample is a centre).
        bandwidth: fixed h > 0 (``None``: median heuristic).
        seed: seed of the centre subset.
    """

    def __init__(
        self, n_centers: int | None = None, bandwidth: float | None = None, seed: int = 0
    ) -> None:
        if n_centers is not None and int(n_centers) < 1:
            raise ValueError(f"n_centers must be >= 1 or None, got {n_centers}")
        if bandwidth is not None and not float(bandwidth) > 0:
            raise ValueError(f"bandwidth must be > 0 or None, got {bandwidth}")
        self.n_centers = None if n_centers is None else int(n_centers)
        self.fixed_bandwidth = None if bandwidth is None else float(bandwidth)
        self.seed = seed
        self.centers: torch.Tensor | None = None
        self.bandwidth: float | None = self.fixed_bandwidth

    def fit(self, contexts: torch.Tensor) -> RBFFeatures:
        contexts = _check_contexts(contexts)
        centers = contexts
        if self.n_centers is not None and self.n_centers < contexts.shape[0]:
            g = torch.Generator().manual_seed(self.seed)
            idx = torch.randperm(contexts.shape[0], generator=g)[: self.n_centers]
            centers = contexts[idx.to(contexts.device)]
        self.centers = centers.detach().clone()
        if self.fixed_bandwidth is None:
            dist = torch.cdist(self.centers, self.centers)
            off = dist[~torch.eye(len(dist), dtype=torch.bool, device=dist.device)]
            median = float(off.median()) if off.numel() else 1.0
            self.bandwidth = median if median > 0 else 1.0
        return self

    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        contexts = _check_contexts(contexts)
        if self.centers is None:
            raise RuntimeError("RBFFeatures must be fitted (call .fit(contexts)) before use")
        sq = torch.cdist(contexts, self.centers.to(contexts)) ** 2
        rbf = torch.exp(-sq / (2.0 * self.bandwidth**2))
        return torch.cat([contexts.new_ones(contexts.shape[0], 1), rbf], 1)


class CallableFeatures(FeatureMap):
    """Wraps a user function ``fn(contexts) -> features`` (`n x d_s` → `n x F`)."""

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        if not callable(fn):
            raise TypeError(f"features must be a name or a callable, got {type(fn).__name__}")
        self.fn = fn

    def __call__(self, contexts: torch.Tensor) -> torch.Tensor:
        out = self.fn(_check_contexts(contexts))
        if not isinstance(out, torch.Tensor) or out.ndim != 2 or out.shape[0] != len(contexts):
            raise ValueError(
                f"feature callable must return shape (n, F) with n = {len(contexts)}, got "
                f"{tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__}"
            )
        return out


_NAMED = {
    "constant": ConstantFeatures,
    "linear": LinearFeatures,
    "quadratic": QuadraticFeatures,
    "rbf": RBFFeatures,
}


def make_features(spec: str | FeatureMap | Callable[[torch.Tensor], torch.Tensor]) -> FeatureMap:
    """Feature map from a name (``constant``, ``linear``, ``quadratic``, ``rbf``), a
    :class:`FeatureMap`, or a callable."""
    if isinstance(spec, FeatureMap):
        return spec
    if isinstance(spec, str):
        if spec not in _NAMED:
            raise ValueError(f"unknown features {spec!r}; valid names: {', '.join(_NAMED)}")
        return _NAMED[spec]()
    return CallableFeatures(spec)
