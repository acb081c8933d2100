"""Range measurement model (thesis eqs. 24-25, 30)."""

from __future__ import annotations

import numpy as np

from phalanx.types import FloatArray


def range_between(p_a: FloatArray, p_b: FloatArray) -> FloatArray:
    """Euclidean distance; inputs (..., 2)."""
    return np.linalg.norm(np.asarray(p_a) - np.asarray(p_b), axis=-1)


def range_jacobian(p_a: FloatArray, p_b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``d||p_a - p_b||/dp_a`` and ``/dp_b`` (each (2,)): the unit vector and its negative."""
    diff = np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float)
    u = diff / np.linalg.norm(diff)
    return u, -u
