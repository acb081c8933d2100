"""The one numerical-Jacobian helper; every analytic Jacobian is tested against it."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from phalanx.types import FloatArray


def numerical_jacobian(
    fn: Callable[[FloatArray], FloatArray], x: FloatArray, step: float = 1e-6
) -> FloatArray:
    """Central-difference Jacobian of ``fn`` at ``x`` (n,): shape (m, n) for an (m,) output."""
    x = np.asarray(x, dtype=float)
    f0 = np.atleast_1d(fn(x))
    jac = np.zeros((f0.shape[0], x.shape[0]))
    for i in range(x.shape[0]):
        dx = np.zeros_like(x)
        dx[i] = step
        jac[:, i] = (np.atleast_1d(fn(x + dx)) - np.atleast_1d(fn(x - dx))) / (2.0 * step)
    return jac
