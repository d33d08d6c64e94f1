"""Files the project writes: atomic, tagged with their format and checked by a SHA-256 digest.

A file is one header line and the ``torch.save`` payload::

    TORCHREPS {"format": "torchreps.checkpoint/1", "sha256": "…", "size": 12345}\\n<payload>

:func:`save` writes to a temporary file in the same folder, flushes it to disk and renames it
over the target (POSIX ``rename`` is atomic), keeping the file it replaces as ``<name>.prev``;
:func:`load` checks the header, the size and the digest before unpickling anything, and raises
one :class:`FileFormatError` naming the file and what is wrong with it: truncated, empty,
random or bit-flipped files, and files of another format, never load silently.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["FileFormatError", "load", "previous", "save"]

_MAGIC = b"TORCHREPS "


class FileFormatError(ValueError):
    """A file that is not what it should be (damaged, truncated, or of another format)."""


def previous(path: str | Path) -> Path:
    """Where :func:`save` keeps the file it replaced."""
    path = Path(path)
    return path.with_name(path.name + ".prev")


def save(path: str | Path, obj: Any, format: str) -> None:
    """``torch.save(obj)`` to ``path`` atomically, with a header naming ``format`` and the
    payload's SHA-256; an existing file is kept as :func:`previous` (``path.prev``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    payload = buffer.getvalue()
    header = {"format": format, "sha256": hashlib.sha256(payload).hexdigest(), "size": len(payload)}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(_MAGIC + json.dumps(header).encode() + b"\n")
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            os.replace(path, previous(path))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load(
    path: str | Path,
    format: str,
    map_location: Any = "cpu",
    weights_only: bool = False,
) -> Any:
    """The object :func:`save` wrote to ``path`` in ``format``.

    Args:
        path: the file.
        format: the format tag it must carry (e.g. ``"torchreps.checkpoint/1"``).
        map_location: as for ``torch.load``.
        weights_only: as for ``torch.load`` (``True`` for files of tensors and plain data).

    Raises:
        FileNotFoundError: if there is no file.
        FileFormatError: if the file is not a torchreps file of ``format``, or its payload does
            not match its digest (damaged or truncated).
    """
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(_MAGIC) or b"\n" not in data:
        raise FileFormatError(f"{path}: not a torchreps file (no header)")
    line, payload = data[len(_MAGIC) :].split(b"\n", 1)
    try:
        header = json.loads(line)
        found, digest, size = header["format"], header["sha256"], int(header["size"])
    except (ValueError, KeyError, TypeError):
        raise FileFormatError(f"{path}: damaged header") from None
    if found != format:
        raise FileFormatError(f"{path}: holds {found!r}, expected {format!r}")
    if len(payload) != size:
        raise FileFormatError(f"{path}: truncated ({len(payload)} of {size} bytes)")
    if hashlib.sha256(payload).hexdigest() != digest:
        raise FileFormatError(f"{path}: damaged (its SHA-256 does not match its header)")
    return torch.load(io.BytesIO(payload), map_location=map_location, weights_only=weights_only)
