"""Input validation shared by the models (private)."""

from __future__ import annotations

import torch
from torch import Tensor


def as_tensor(value, name: str, *, dtype: torch.dtype, device: torch.device | None) -> Tensor:
    """Converts array-likes to a ``dtype`` tensor on ``device``; the caller's data is untouched.

    Args:
        value: A tensor, NumPy array or nested sequence.
        name: Argument name used in error messages.
        dtype: Target floating dtype.
        device: Target device (``None`` keeps a tensor's device, CPU otherwise).

    Returns:
        A tensor (a copy whenever a conversion happens; never the caller's storage mutated later).

    Raises:
        TypeError: If ``value`` cannot be converted to a numeric tensor.
    """
    try:
        tensor = torch.as_tensor(value)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(
            f"{name} must be a tensor or array of numbers, got {type(value)!r}"
        ) from err
    if tensor.is_complex() or tensor.dtype == torch.bool:
        raise TypeError(f"{name} must be real-valued, got dtype {tensor.dtype}")
    return tensor.to(device=device if device is not None else tensor.device, dtype=dtype)


def check_finite(tensor: Tensor, name: str) -> None:
    """Raises ``ValueError`` naming ``name`` if ``tensor`` holds NaN or inf."""
    if not bool(torch.isfinite(tensor).all()):
        n_bad = int((~torch.isfinite(tensor)).sum())
        raise ValueError(f"{name} contains {n_bad} non-finite value(s) (NaN or inf)")


def check_matrix(tensor: Tensor, name: str, *, columns: int | None = None) -> Tensor:
    """Checks that ``tensor`` is ``N x columns`` (a 1-D tensor is read as one column).

    Args:
        tensor: Candidate data matrix.
        name: Argument name used in error messages.
        columns: Required number of columns, or ``None`` for any.

    Returns:
        The tensor viewed as 2-D, `N x columns`.
    """
    if tensor.dim() == 1:
        tensor = tensor.unsqueeze(-1)
    if tensor.dim() != 2:
        raise ValueError(f"{name} must be 2-D (N x d), got shape {tuple(tensor.shape)}")
    if columns is not None and tensor.shape[-1] != columns:
        raise ValueError(f"{name} must have {columns} column(s), got shape {tuple(tensor.shape)}")
    return tensor
