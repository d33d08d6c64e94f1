"""Named slices of a flat upper-level parameter vector ω (each task states its layout once)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

__all__ = ["ParamLayout"]


class ParamLayout:
    """Named contiguous slices of a flat upper-level parameter vector ω.

    Each task states its layout once, e.g. hockey
    ``ParamLayout([("goal", 7), ("goal_vel", 7), ("tau", 1)])`` (15 dimensions) or tetherball
    ``ParamLayout([("goal_1", 7), ("goal_vel_1", 7), ("wait", 1), ("goal_2", 7),
    ("goal_vel_2", 7)])`` (29 dimensions).

    Args:
        blocks: ``(name, size)`` pairs in order, or a mapping name -> size (insertion order).

    Attributes:
        names: Block names in order.
        sizes: Block sizes in order.
        dim: Total dimension ``d_ω``.
    """

    def __init__(self, blocks: Sequence[tuple[str, int]] | Mapping[str, int]):
        items = list(blocks.items()) if isinstance(blocks, Mapping) else list(blocks)
        if not items:
            raise ValueError("blocks: expected at least one (name, size) pair")
        self._slices: dict[str, slice] = {}
        start = 0
        for item in items:
            if len(item) != 2:
                raise ValueError(f"blocks: expected (name, size) pairs, got {item!r}")
            name, size = item
            if not isinstance(name, str) or not name.isidentifier():
                raise ValueError(f"blocks: name {name!r} must be a valid identifier")
            if name in self._slices:
                raise ValueError(f"blocks: duplicate name {name!r}")
            if not isinstance(size, int) or isinstance(size, bool) or size < 1:
                raise ValueError(f"blocks: size of {name!r} must be a positive int, got {size!r}")
            self._slices[name] = slice(start, start + size)
            start += size
        self.dim: int = start
        self.names: tuple[str, ...] = tuple(self._slices)
        self.sizes: tuple[int, ...] = tuple(s.stop - s.start for s in self._slices.values())

    def __len__(self) -> int:
        return self.dim

    def __contains__(self, name: object) -> bool:
        return name in self._slices

    def __getitem__(self, name: str) -> slice:
        """Return the slice of block ``name`` in ω."""
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"unknown block {name!r}; blocks are {self.names}") from None

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}={s}" for n, s in zip(self.names, self.sizes, strict=True))
        return f"ParamLayout({inner}; dim={self.dim})"

    def split(self, omega: Tensor) -> dict[str, Tensor]:
        """Split ``omega`` of shape `*B x d_ω` into views of shape `*B x size` per block."""
        omega = torch.as_tensor(omega)
        if omega.shape[-1:] != (self.dim,):
            raise ValueError(
                f"omega: expected last dimension {self.dim}, got shape {tuple(omega.shape)}"
            )
        return {name: omega[..., s] for name, s in self._slices.items()}

    def join(self, parts: Mapping[str, Tensor]) -> Tensor:
        """Inverse of :meth:`split`: concatenate blocks `*B x size` (broadcast) into `*B x d_ω`."""
        missing = set(self.names) - set(parts)
        extra = set(parts) - set(self.names)
        if missing or extra:
            raise ValueError(f"parts: missing blocks {sorted(missing)}, unknown {sorted(extra)}")
        tensors = [torch.as_tensor(parts[n]) for n in self.names]
        for n, t, size in zip(self.names, tensors, self.sizes, strict=True):
            if t.shape[-1:] != (size,):
                raise ValueError(f"parts[{n!r}]: expected last dimension {size}, got {t.shape}")
        batch = torch.broadcast_shapes(*(t.shape[:-1] for t in tensors))
        return torch.cat([t.expand(*batch, t.shape[-1]) for t in tensors], dim=-1)
