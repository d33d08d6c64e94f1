"""Deprecated location: this module moved to :mod:`torchreps.envs.sim.arm`."""

import warnings

from .sim.arm import *  # noqa: F403
from .sim.arm import __all__  # noqa: F401

warnings.warn(
    "torchreps.envs.arm moved to torchreps.envs.sim.arm; the old path goes away in the next "
    "release",
    DeprecationWarning,
    stacklevel=2,
)
