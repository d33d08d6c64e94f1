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
_CHUNK = 8  # blocks weighted at a time by weighted_gram (8192 rows: in L2/L3 for the product)
_CHUNKED_NUMEL = 4_000_000  # from this size on weighted_gram works chunk by chunk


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
    """Σ_i p_i x_i x_iᵀ of an `N x D` matrix and weights `N` (`D x D`).

    Large matrices are weighted one chunk of blocks at a time into a reused buffer that stays in
    cache for the product, instead of into an `N x D` temporary (whose first touch alone, page
    faults included, costs as much as the product).
    """
    split = _blocks(x)
    if split is None:
        return x.T @ (x * p[:, None])
    blocks, rest = split
    n_blocks, rows, d = blocks.shape
    weights = p[: n_blocks * rows].view(n_blocks, rows, 1)
    gram = rest.T @ (rest * p[n_blocks * rows :, None])
    if x.numel() < _CHUNKED_NUMEL:
        return torch.bmm(blocks.transpose(1, 2), blocks * weights).sum(0) + gram
    buffer = x.new_empty(min(_CHUNK, n_blocks), rows, d)
    for start in range(0, n_blocks, _CHUNK):
        chunk = blocks[start : start + _CHUNK]
        weighted = torch.mul(chunk, weights[start : start + _CHUNK], out=buffer[: len(chunk)])
        gram += torch.bmm(chunk.transpose(1, 2), weighted).sum(0)
    return gram
