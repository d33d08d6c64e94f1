"""Deprecated location: this module moved to :mod:`torchreps.envs.sim.execution`."""

import warnings

from .sim.execution import *  # noqa: F403
from .sim.execution import __all__  # noqa: F401

warnings.warn(
    "torchreps.envs.execution moved to torchreps.envs.sim.execution; the old path goes away in "
    "the next release",
    DeprecationWarning,
    stacklevel=2,
)
