"""Online range calibration: a common range bias ``b`` and scale error ``e`` as two states.

Measurement model (metres)::

    z = (1 + e) * ||p_a - p_b|| + b + noise

``b`` models a common antenna delay, ``e`` a common clock-rate error. Both are static states
with priors ``N(0, sigma_range_bias_m^2)`` and ``N(0, sigma_range_scale^2)`` and no process
noise. Per-radio biases (the simulator's ``sigma_radio_bias_m``) project onto the common
terms; what remains per pair is left to the range noise and the robust weights.

:func:`calibrated_range` (= :func:`phalanx.models.ranging.calibrated_range_jacobian`) is the
model with its Jacobian (tested against central differences). The EKF applies it in its one
compiled range update,
:func:`phalanx.estimators._ekf_kernels.ekf_update_group` with ``cal`` = the column of ``b``
(``e`` at ``cal + 1``), so calibration, gating and robust weights share one code path.
"""

from __future__ import annotations

from phalanx.models.ranging import calibrated_range_jacobian as calibrated_range

__all__ = ["calibrated_range"]
