"""Per-column affine standardisation z = (x − m) / s, kept in buffers (private)."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class Standardizer(nn.Module):
    """Affine map to zero mean and unit sample standard deviation per column.

    ``m`` is the column mean and ``s`` the column standard deviation (N − 1 normalisation); a
    column whose ``s`` falls below ``min_scale`` (e.g. a constant input) keeps ``s = 1`` so that
    the map stays invertible. Both live in buffers, so they follow ``.to()`` and ``state_dict()``.

    Args:
        dim: Number of columns d.
        min_scale: Smallest standard deviation treated as informative.
    """

    def __init__(self, dim: int, min_scale: float = 1e-12) -> None:
        super().__init__()
        self.min_scale = float(min_scale)
        # m — column means; shape [d]
        self.register_buffer("loc", torch.zeros(dim, dtype=torch.float64))
        # s — column standard deviations; shape [d]
        self.register_buffer("scale", torch.ones(dim, dtype=torch.float64))

    @torch.no_grad()
    def fit(self, data: Tensor) -> Standardizer:
        """Sets ``m`` and ``s`` from ``data`` (`N x d`, N ≥ 2)."""
        self.loc = data.mean(dim=0).to(self.loc)
        scale = data.std(dim=0, correction=1)
        self.scale = torch.where(scale > self.min_scale, scale, torch.ones_like(scale)).to(
            self.scale
        )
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
