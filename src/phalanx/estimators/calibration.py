"""Online range calibration: a common range bias ``b`` and scale error ``e`` as two states.

Measurement model (metres)::

    z = (1 + e) * ||p_a - p_b|| + b + noise

``b`` models a common antenna delay, ``e`` a common clock-rate error. Both are static states
with priors ``N(0, sigma_range_bias_m^2)`` and ``N(0, sigma_range_scale^2)`` and no process
noise. Per-radio biases (the simulator's ``sigma_radio_bias_m``) project onto the common
terms; what remains per pair is left to the range noise and the robust weights.

:func:`calibrated_range` is the model with its Jacobian (tested against central
differences); :func:`calibrated_update_group` is the compiled per-member stacked update in
the EKF's state layout (calibration states at columns ``cal``, ``cal + 1``), with the same
gating / Huber / Tukey semantics as :func:`phalanx.estimators._ekf_kernels.ekf_update_group_at`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phalanx.estimators._ekf_kernels import _MIN_RANGE_M, _MIN_VARIANCE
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


@njit(cache=True)
def calibrated_update_group(  # noqa: PLR0913
    x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, x_lin, p  # noqa: N803
):
    """One member's stacked ranges under the calibrated model, linearized at the entry state.

    Same conventions as the EKF kernel: sequential scalar Joseph updates at one
    linearization point (equal to the stacked update), ``gate`` on the squared normalized
    innovation, ``huber_k`` / ``tukey_c`` robust thresholds (0: off). ``cal``: column of
    ``b`` (``e`` at ``cal + 1``). Returns ``(nis, dof, used, rejected)``.
    """
    for i in range(n):
        x_lin[i] = x[i]
    nis = 0.0
    dof = 0
    used = 0
    rejected = 0
    b0 = x_lin[cal]
    g = 1.0 + x_lin[cal + 1]
    for k in range(z.shape[0]):
        ca = col_a[k]
        cb = col_b[k]
        if ca < 0 or cb < 0 or ca >= n or cb >= n:
            rejected += 1
            continue
        dx = x_lin[ca] - x_lin[cb]
        dy = x_lin[ca + 1] - x_lin[cb + 1]
        d0 = math.sqrt(dx * dx + dy * dy)
        if d0 < _MIN_RANGE_M:
            rejected += 1
            continue
        ux = g * dx / d0
        uy = g * dy / d0
        predicted = (
            g * d0
            + b0
            + ux * ((x[ca] - x_lin[ca]) - (x[cb] - x_lin[cb]))
            + uy * ((x[ca + 1] - x_lin[ca + 1]) - (x[cb + 1] - x_lin[cb + 1]))
            + (x[cal] - x_lin[cal])
            + d0 * (x[cal + 1] - x_lin[cal + 1])
        )
        innovation = z[k] - predicted
        for i in range(n):
            p[i] = (
                ux * (P[i, ca] - P[i, cb])
                + uy * (P[i, ca + 1] - P[i, cb + 1])
                + P[i, cal]
                + d0 * P[i, cal + 1]
            )
        hph = ux * (p[ca] - p[cb]) + uy * (p[ca + 1] - p[cb + 1]) + p[cal] + d0 * p[cal + 1]
        s = hph + var_range
        if s <= _MIN_VARIANCE:
            used += 1
            continue
        nu2 = innovation * innovation / s
        if nu2 > gate or (tukey_c > 0.0 and nu2 >= tukey_c * tukey_c):
            rejected += 1
            continue
        nis += nu2
        dof += 1
        used += 1
        if huber_k > 0.0 and nu2 > huber_k * huber_k:
            s = hph + var_range * math.sqrt(nu2) / huber_k
        elif tukey_c > 0.0:
            w = 1.0 - nu2 / (tukey_c * tukey_c)
            s = hph + var_range / (w * w)
        for i in range(n):
            x[i] += p[i] / s * innovation
        for i in range(n):
            ki = p[i] / s
            for j in range(i, n):
                kj = p[j] / s
                v = P[i, j] - ki * p[j] - p[i] * kj + s * ki * kj
                P[i, j] = v
                P[j, i] = v
    x[2] = (x[2] + math.pi) % (2.0 * math.pi) - math.pi
    return nis, dof, used, rejected
