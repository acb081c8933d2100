"""The one exception family of phalanx; the CLI turns it into a clean message and exit code 2."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


class PhalanxError(Exception):
    """Base of every error phalanx raises on purpose (bad input, impossible request)."""


class ConfigError(PhalanxError):
    """A scenario, study or estimator configuration is invalid.

    The message names the file (when there is one), the field and what was expected.
    """


class DataError(PhalanxError):
    """A data file (real recording, pyfg file, stored results) cannot be read as asked."""


class SolverError(DataError):
    """An estimator's solver met a degenerate problem (a singular or indeterminate system).

    Raised by :func:`solver_errors` in place of the raw exception of GTSAM, NumPy or SciPy,
    with what was degenerate in words.
    """


def describe_solver_failure(exc: BaseException) -> str | None:
    """What was degenerate, for an exception a solver raises on a degenerate problem; None
    for any other exception (a bug stays a bug)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    name = type(exc).__name__
    module = type(exc).__module__ or ""
    if "Indeterminant linear system" in str(exc) or "IndeterminantLinearSystem" in name:
        return ("indeterminate linear system (GTSAM): some variable is not pinned down by the "
                "measurements, e.g. a node ranged from one place only or a pose without "
                f"odometry; {text}")
    if module.startswith("gtsam") or (isinstance(exc, RuntimeError) and "gtsam" in str(exc)):
        return f"GTSAM could not solve the problem: {text}"
    if name == "LinAlgError":
        return ("singular or not positive definite matrix: the geometry gives no information "
                f"on some state (coincident nodes, ranges from a single place); {text}")
    if isinstance(exc, FloatingPointError | OverflowError | ZeroDivisionError):
        return f"numbers out of range ({name}): {text}"
    if isinstance(exc, ValueError) and ("finite" in text or "NaN" in text or "nan" in text):
        return f"non-finite values in the solver (NaN or infinity from degenerate geometry): {text}"
    return None


@contextmanager
def solver_errors(what: str) -> Iterator[None]:
    """Turn a solver's exception on a degenerate problem into :class:`SolverError` naming
    ``what`` (e.g. ``"estimator 'isam2' on Plaza2_.mat"``); other exceptions pass."""
    try:
        yield
    except PhalanxError:
        raise
    except Exception as exc:
        reason = describe_solver_failure(exc)
        if reason is None:
            raise
        raise SolverError(f"{what}: {reason}") from exc
