"""Warning classes of the package.

Numerical trouble is never passed silently: solvers and models warn with one of these classes and
report ``converged=False`` (or the equivalent) in their result, so that callers can filter or
escalate with the standard :mod:`warnings` machinery, e.g.
``warnings.simplefilter("error", torchreps.NumericalWarning)``.
"""

__all__ = ["CheckpointWarning", "ConvergenceWarning", "NumericalWarning"]


class NumericalWarning(RuntimeWarning):
    """Something numerical went wrong (ill-conditioning, added jitter, non-finite values)."""


class ConvergenceWarning(NumericalWarning):
    """An iterative solver stopped before meeting its tolerance."""


class CheckpointWarning(UserWarning):
    """A damaged latest checkpoint was skipped and the run resumed from the one before it."""
