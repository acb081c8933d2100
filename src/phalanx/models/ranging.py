"""Range measurement model (thesis eqs. 24-25, 30), with the common calibration terms.

Positions are (..., d) arrays with ``d = 2`` (flat world) or ``d = 3``; every function
broadcasts over the leading axes. The calibrated model (range bias ``b`` in metres, scale
error ``e``, :mod:`phalanx.estimators.calibration`) is ``z = (1 + e) ||p_a - p_b|| + b``.
"""

from __future__ import annotations

import numpy as np

from phalanx.types import FloatArray


def range_between(p_a: FloatArray, p_b: FloatArray) -> FloatArray:
    """Euclidean distance ``||p_a - p_b||`` (...,) of positions (..., d)."""
    diff = np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float)
    if diff.shape[-1] == 2:
        return np.hypot(diff[..., 0], diff[..., 1])
    return np.sqrt(np.sum(diff * diff, axis=-1))


def range_jacobian(p_a: FloatArray, p_b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``d||p_a - p_b||/dp_a`` and ``/dp_b`` (each (..., d)): the unit vector and its
    negative; zero where the points coincide (no direction: the subgradient 0)."""
    diff = np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float)
    dist = np.asarray(range_between(p_a, p_b))[..., None]
    u = np.divide(diff, dist, out=np.zeros_like(diff), where=dist > 0.0)
    return u, -u


def calibrated_range(distance_m: FloatArray, bias_m: FloatArray, scale_error: FloatArray
                     ) -> FloatArray:
    """``(1 + e) d + b`` from the true distance ``d`` (broadcasting)."""
    return (1.0 + scale_error) * distance_m + bias_m


def calibrated_range_jacobian(
    p_a: FloatArray, p_b: FloatArray, bias_m: float, scale_error: float
) -> tuple[float, FloatArray]:
    """Predicted calibrated range between ``p_a``, ``p_b`` (d,) and its Jacobian (2d + 2,)
    w.r.t. ``[p_a, p_b, b, e]``."""
    d = float(range_between(p_a, p_b))
    u, _ = range_jacobian(p_a, p_b)
    g = 1.0 + scale_error
    return float(calibrated_range(d, bias_m, scale_error)), np.concatenate(
        [g * u, -g * u, [1.0, d]])
