"""Reductions over tall `N x F` matrices, in blocks of rows.

Torch reduces a tall row-major matrix along its rows several times slower than along a short
middle dimension, and BLAS parallelises a single (F x N)(N x F) product poorly along N, so these
work on whole 1024-row blocks (a view) plus the remaining rows.
"""

from __future__ import annotations

import torch

__all__ = ["column_range_of", "column_sums", "weighted_gram"]

_BLOCK = 1024  # rows per block
_MIN_BLOCKS = 8  # below this many blocks the plain reduction is as fast


def _blocks(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """`N x F` as whole blocks `B x 1024 x F` (a view) and the remaining rows; ``None`` when
    there are too few rows (or no columns) for blocking to pay."""
    if x.shape[0] < _MIN_BLOCKS * _BLOCK or x.shape[1] == 0:
        return None
    m = x.shape[0] // _BLOCK * _BLOCK
    return x[:m].view(m // _BLOCK, _BLOCK, x.shape[1]), x[m:]


def column_range_of(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Column minima and maxima of an `N x F` matrix (`F` each; NaN propagates)."""
    split = _blocks(x)
    if split is None:
        return torch.aminmax(x, dim=0)
    blocks, rest = split
    lo, hi = torch.aminmax(blocks, dim=1)
    lo, hi = lo.amin(0), hi.amax(0)
    if rest.shape[0]:
        lo, hi = torch.minimum(lo, rest.amin(0)), torch.maximum(hi, rest.amax(0))
    return lo, hi


def column_sums(x: torch.Tensor) -> torch.Tensor:
    """Column sums of an `N x F` matrix (`F`)."""
    split = _blocks(x)
    if split is None:
        return x.sum(0)
    blocks, rest = split
    return blocks.sum(1).sum(0) + rest.sum(0)


def weighted_gram(x: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Σ_i p_i x_i x_iᵀ of an `N x D` matrix and weights `N` (`D x D`)."""
    weighted = x * p[:, None]
    split = _blocks(x)
    if split is None:
        return x.T @ weighted
    blocks, rest = split
    weighted_blocks, weighted_rest = _blocks(weighted)
    return torch.bmm(blocks.transpose(1, 2), weighted_blocks).sum(0) + rest.T @ weighted_rest
