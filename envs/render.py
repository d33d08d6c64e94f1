"""Deprecated location: this module moved to :mod:`torchreps.envs.sim.render`."""

import warnings

from .sim.render import *  # noqa: F403
from .sim.render import __all__  # noqa: F401

warnings.warn(
    "torchreps.envs.render moved to torchreps.envs.sim.render; the old path goes away in the next "
    "release",
    DeprecationWarning,
    stacklevel=2,
)
