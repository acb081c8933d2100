"""Online range calibration: a common range bias ``b`` and scale error ``e`` as two states.

Measurement model (metres)::

    z = (1 + e) * ||p_a - p_b|| + b + noise

``b`` models a common antenna delay, ``e`` a common clock-rate error. Both are static states
with priors ``N(0, sigma_range_bias_m^2)`` and ``N(0, sigma_range_scale^2)`` and no process
noise. Per-radio biases (the simulator's ``sigma_radio_bias_m``) project onto the common
terms; what remains per pair is left to the range noise and the robust weights.

:func:`calibrated_range` is the model with its Jacobian (tested against central
differences). The EKF applies it in its one compiled range update,
:func:`phalanx.estimators._ekf_kernels.ekf_update_group` with ``cal`` = the column of ``b``
(``e`` at ``cal + 1``), so calibration, gating and robust weights share one code path.
"""

from __future__ import annotations

import numpy as np

from phalanx.types import FloatArray


def calibrated_range(
    p_a: FloatArray, p_b: FloatArray, bias_m: float, scale_error: float
) -> tuple[float, FloatArray]:
    """Predicted range and its Jacobian.

    Parameters
    ----------
    p_a, p_b : (2,) positions (m).
    bias_m, scale_error : calibration states ``b`` (m) and ``e`` (unitless).

    Returns
    -------
    h : ``(1 + e) ||p_a - p_b|| + b``.
    jac : (6,) derivative w.r.t. ``[p_a (2), p_b (2), b, e]``.
    """
    diff = np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float)
    d = float(np.hypot(diff[0], diff[1]))
    u = diff / d
    h = (1.0 + scale_error) * d + bias_m
    jac = np.concatenate([(1.0 + scale_error) * u, -(1.0 + scale_error) * u, [1.0, d]])
    return h, jac
