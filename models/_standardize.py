"""Per-column affine standardisation z = (x − m) / s, kept in buffers (private)."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class Standardizer(nn.Module):
    """Affine map to zero mean and unit sample standard deviation per column.

    ``m`` is the column mean and ``s`` the column standard deviation (N − 1 normalisation). A
    column is constant, and keeps ``s = 1`` so that the map stays invertible, when its ``s`` is
    at most ``rel_tol`` of its largest magnitude (a relative test: columns of any scale, 1e-15 or
    1e15, are standardised alike; an absolute floor would leave tiny columns unscaled). ``s`` is
    computed on the column divided by its largest magnitude, so squares cannot underflow. Both
    live in buffers, so they follow ``.to()`` and ``state_dict()``.

    Args:
        dim: Number of columns d.
        rel_tol: Largest ``s / max|x|`` of a column treated as constant.
    """

    def __init__(self, dim: int, rel_tol: float = 1e-12) -> None:
        super().__init__()
        self.rel_tol = float(rel_tol)
        # m — column means; shape [d]
        self.register_buffer("loc", torch.zeros(dim, dtype=torch.float64))
        # s — column standard deviations; shape [d]
        self.register_buffer("scale", torch.ones(dim, dtype=torch.float64))

    @torch.no_grad()
    def fit(self, data: Tensor) -> Standardizer:
        """Sets ``m`` and ``s`` from ``data`` (`N x d`, N ≥ 2)."""
        self.loc = data.mean(dim=0).to(self.loc)
        magnitude = data.abs().amax(dim=0)
        unit = torch.where(magnitude > 0, magnitude, torch.ones_like(magnitude))
        scale = (data / unit).std(dim=0, correction=1) * unit
        informative = (scale > self.rel_tol * magnitude) & (scale > 0) & torch.isfinite(scale)
        self.scale = torch.where(informative, scale, torch.ones_like(scale)).to(self.scale)
        return self

    def transform(self, data: Tensor) -> Tensor:
        """Returns (x − m) / s for ``data`` of shape `... x d`."""
        return (data - self.loc) / self.scale

    def untransform(self, data: Tensor) -> Tensor:
        """Returns z · s + m for ``data`` of shape `... x d`."""
        return data * self.scale + self.loc

    def untransform_variance(self, variance: Tensor) -> Tensor:
        """Returns Var[z] · s² for ``variance`` of shape `... x d`."""
        return variance * self.scale.square()
