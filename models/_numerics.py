"""Linear-algebra settings for exact GP solves and translation of library warnings (private)."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator

import gpytorch
from gpytorch.utils.warnings import GPInputWarning
from linear_operator.utils.warnings import NumericalWarning as _LinopNumericalWarning

from torchreps.warnings import NumericalWarning


@contextlib.contextmanager
def exact_solves(
    *,
    cholesky_max_tries: int,
    context: str,
    stacklevel: int = 4,
    report: bool = True,
) -> Iterator[None]:
    """Forces Cholesky solves and re-emits jitter warnings as :class:`torchreps.NumericalWarning`.

    Inside the block any GPyTorch solve is an exact Cholesky factorisation (never CG/Lanczos,
    which GPyTorch would use above 800 rows). When a factorisation fails, ``linear_operator``
    retries with diagonal jitter growing tenfold per try (1e-8 in float64, 1e-6 in float32), up
    to ``cholesky_max_tries`` times. Those warnings, and GPyTorch's negative-variance warnings,
    are collected and re-emitted once as the package's typed warning so that callers can filter
    or escalate them. The "input matches the stored training data" hint is dropped: predicting
    at training inputs is legitimate here. Other warnings pass through unchanged.

    Args:
        cholesky_max_tries: Number of jitter escalations before giving up.
        context: What was being computed, for the warning message (e.g. ``"fit"``).
        stacklevel: Stack level for the re-emitted warning.
        report: Re-emit the numerical warnings (``False`` drops them, e.g. for line-search
            trial points whose conditioning says nothing about the final model).
    """
    with (
        warnings.catch_warnings(record=True) as caught,
        gpytorch.settings.max_cholesky_size(2**62),
        gpytorch.settings.cholesky_max_tries(cholesky_max_tries),
    ):
        warnings.simplefilter("always")
        yield
    numerical = [w for w in caught if issubclass(w.category, _LinopNumericalWarning)]
    for w in caught:
        if issubclass(w.category, (_LinopNumericalWarning, GPInputWarning)):
            continue
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    if numerical and report:
        messages = sorted({str(w.message) for w in numerical})
        warnings.warn(
            f"ill-conditioned kernel matrix during {context}: {len(numerical)} numerical "
            f"warning(s) from the GP solver, e.g. {messages[-1]!r}",
            NumericalWarning,
            stacklevel=stacklevel,
        )
