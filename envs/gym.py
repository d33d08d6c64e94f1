"""Deprecated location: :class:`GymWrapper` moved to :mod:`torchreps.envs.wrappers`."""

import warnings

from .wrappers import Box, GymWrapper

__all__ = ["Box", "GymWrapper"]

warnings.warn(
    "torchreps.envs.gym moved to torchreps.envs.wrappers; the old path goes away in the next "
    "release",
    DeprecationWarning,
    stacklevel=2,
)
