"""Validation of dual-solver inputs (user errors → ValueError naming the argument)."""

from __future__ import annotations

import math

import torch

__all__ = [
    "all_finite",
    "check_epsilon",
    "check_features",
    "check_returns",
    "log_sample_weights",
]


def all_finite(x: torch.Tensor) -> bool:
    """Whether every entry of ``x`` is finite, in one reduction without a boolean temporary: a
    finite sum means finite entries (NaN and ±inf propagate, inf − inf is NaN); a sum that is
    not finite is bad input or an overflow, which the elementwise test tells apart."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


def check_returns(returns: torch.Tensor, name: str = "returns") -> torch.Tensor:
    """Returns as a detached float64 vector (lists and tensors that require grad are accepted;
    the dual's solution is not differentiated through); rejects wrong rank, N = 0 and NaN/inf."""
    if not isinstance(returns, torch.Tensor):
        returns = torch.as_tensor(returns)
    returns = returns.detach()
    if returns.ndim != 1:
        raise ValueError(f"{name} must be a 1-D tensor of shape (N,), got {tuple(returns.shape)}")
    if returns.numel() == 0:
        raise ValueError(f"{name} is empty (N = 0); at least one sample is needed")
    returns = returns.to(torch.float64)
    if not all_finite(returns):
        bad = int((~torch.isfinite(returns)).sum())
        raise ValueError(f"{name} contains {bad} NaN/inf value(s); all returns must be finite")
    return returns


def check_epsilon(epsilon: float, name: str = "epsilon") -> float:
    epsilon = float(epsilon)
    if not math.isfinite(epsilon) or epsilon <= 0.0:
        raise ValueError(f"{name} must be a finite KL bound > 0, got {epsilon}")
    return epsilon


def check_max_iter(max_iter: int) -> int:
    """``max_iter`` as an int ≥ 1 (Newton's iteration limit)."""
    if isinstance(max_iter, bool) or int(max_iter) != max_iter or int(max_iter) < 1:
        raise ValueError(f"max_iter must be an int >= 1, got {max_iter!r}")
    return int(max_iter)


def check_features(features: torch.Tensor, n: int, name: str = "features") -> torch.Tensor:
    """Features as a detached float64 `N x F` matrix with N matching the returns; rejects
    NaN/inf."""
    if not isinstance(features, torch.Tensor):
        features = torch.as_tensor(features)
    features = features.detach()
    if features.ndim == 1:
        features = features[:, None]
    if features.ndim != 2:
        raise ValueError(f"{name} must have shape (N, F), got {tuple(features.shape)}")
    if features.shape[0] != n:
        raise ValueError(
            f"{name} has {features.shape[0]} rows but returns has {n} entries; they must match"
        )
    features = features.to(torch.float64)
    if not all_finite(features):
        raise ValueError(f"{name} contains NaN/inf values")
    return features


def log_sample_weights(
    sample_weights: torch.Tensor | None, n: int, device: torch.device, name: str = "sample_weights"
) -> torch.Tensor:
    """log q_i of the normalised sample weights (uniform 1/N when ``None``); −inf for q_i = 0."""
    if sample_weights is None:
        return torch.full((n,), -math.log(n), dtype=torch.float64, device=device)
    if not isinstance(sample_weights, torch.Tensor):
        sample_weights = torch.as_tensor(sample_weights)
    sample_weights = sample_weights.detach()
    if sample_weights.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {tuple(sample_weights.shape)}")
    q = sample_weights.to(device=device, dtype=torch.float64)
    if not torch.isfinite(q).all() or (q < 0).any():
        raise ValueError(f"{name} must be finite and non-negative")
    total = q.sum()
    if total <= 0:
        raise ValueError(f"{name} must have a positive sum")
    return torch.log(q / total)
