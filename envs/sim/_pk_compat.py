"""The one place that works around pytorch-kinematics / MuJoCo incompatibilities.

pytorch-kinematics 0.10 maps MuJoCo joint types with a dict keyed by ``mujoco.mjtJoint``
members (``JOINT_TYPE_MAP[joint.type[0]]``). Since MuJoCo 3.3/4 the model returns joint types
as ``numpy.int32``, which hash like ints but do not find the enum keys, so building any chain
from MJCF fails with ``KeyError: np.int32(3)``. :func:`build_serial_chain` re-keys that map by
plain ints (idempotent, harmless once upstream is fixed) and builds the chain from a file.
"""

from __future__ import annotations

import pathlib

import pytorch_kinematics as pk
import pytorch_kinematics.mjcf as pk_mjcf
import torch

__all__ = ["build_serial_chain", "patch_joint_type_map"]


def patch_joint_type_map() -> dict:
    """Make ``pytorch_kinematics.mjcf.JOINT_TYPE_MAP`` accept integer joint types.

    Returns:
        The new module-level map, keyed by ``int``.
    """
    # Re-key by plain ints: ``np.int32(3)`` equals ``3`` (and so does ``mjtJoint(3)``), while
    # ``np.int32(3) == mjtJoint.mjJNT_HINGE`` is False, so adding int keys next to the enum keys
    # would not help (``setdefault(3)`` finds the enum key). Replacing the module global is
    # enough: ``_build_chain_recurse`` looks it up at call time.
    table = {int(key): value for key, value in pk_mjcf.JOINT_TYPE_MAP.items()}
    pk_mjcf.JOINT_TYPE_MAP = table
    return table


def build_serial_chain(
    path: pathlib.Path,
    end_frame: str,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> pk.SerialChain:
    """Serial chain from the MJCF file ``path`` (root: world body) to frame ``end_frame``.

    Args:
        path: MJCF file (without external assets).
        end_frame: name of the end body or site.
        dtype, device: of the chain's tensors.
    """
    patch_joint_type_map()
    chain = pk_mjcf.build_chain_from_mjcf(pathlib.Path(path).read_text())
    serial = pk.SerialChain(chain, end_frame)
    return serial.to(dtype=dtype, device="cpu" if device is None else device)
