"""Sum-of-Gaussians initialisation of a node whose direction from the rover is unknown.

A node known only to lie at range ``R`` (std ``sigma_R``) from the rover, in any direction,
is approximated by ``M`` Gaussians evenly spaced on that ring (MRPT's RO-SLAM beacon
initialisation): ``M = ceil(2 pi R / d)`` modes for a mode spacing ``d`` (at least 3 unless
``max_modes`` is smaller, at most ``max_modes``, the spacing widening when capped). Each
mode is placed by the launch model (:mod:`phalanx.models.deployment`) from the rover pose
with range ``R`` and the mode's azimuth: radial variance ``sigma_R^2``, tangential std
``dtheta R / 3``, i.e. azimuth variance ``(dtheta / 3)^2`` with ``dtheta = 2 pi / M``.
A launch whose azimuth is known only roughly (std ``sigma_beta``) is the same construction
over the arc ``beta +- 3 sigma_beta`` with prior weights ``N(beta_k; beta, sigma_beta^2)``.

Both :mod:`phalanx.estimators.mhekf` (one EKF hypothesis per mode) and
:mod:`phalanx.estimators.rbpf` (modes per particle) use these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phalanx.types import FloatArray

MIN_RING_MODES = 3


@dataclass(frozen=True)
class ModeSet:
    """Azimuths (M,) relative to the rover heading (rad), their log prior weights (M,,
    normalized), and the azimuth variance of each mode (rad^2)."""

    azimuth_rad: FloatArray
    log_weight: FloatArray
    var_azimuth_rad2: float

    @property
    def size(self) -> int:
        return int(self.azimuth_rad.shape[0])


def ring_modes(radius_m: float, spacing_m: float, max_modes: int) -> ModeSet:
    """Evenly spaced modes on the whole ring of ``radius_m`` (equal weights)."""
    m = math.ceil(2.0 * math.pi * max(radius_m, 0.0) / spacing_m)
    m = min(max_modes, max(MIN_RING_MODES, m))
    dtheta = 2.0 * math.pi / m
    azimuths = dtheta * np.arange(m)
    return ModeSet(azimuths, np.full(m, -math.log(m)), (dtheta / 3.0) ** 2)


def arc_modes(
    azimuth_rad: float, sigma_azimuth_rad: float, radius_m: float, spacing_m: float,
    max_modes: int,
) -> ModeSet:
    """Modes over ``azimuth +- 3 sigma`` (the whole ring when that covers it), weighted by
    the Gaussian launch prior."""
    if 6.0 * sigma_azimuth_rad >= 2.0 * math.pi:
        ring = ring_modes(radius_m, spacing_m, max_modes)
        offsets = np.angle(np.exp(1j * ring.azimuth_rad))  # around the target direction
        logw = -0.5 * (offsets / sigma_azimuth_rad) ** 2
        return ModeSet(azimuth_rad + ring.azimuth_rad, logw - _logsumexp(logw),
                       ring.var_azimuth_rad2)
    width = 6.0 * sigma_azimuth_rad
    m = math.ceil(width * max(radius_m, 0.0) / spacing_m) + 1
    m = min(max(max_modes, 2), max(MIN_RING_MODES, m))
    offsets = np.linspace(-0.5 * width, 0.5 * width, m)
    dtheta = width / (m - 1)
    logw = -0.5 * (offsets / sigma_azimuth_rad) ** 2
    return ModeSet(azimuth_rad + offsets, logw - _logsumexp(logw), (dtheta / 3.0) ** 2)


def _logsumexp(a: FloatArray) -> float:
    top = float(np.max(a))
    return top + math.log(float(np.sum(np.exp(a - top))))


def normalize_log_weights(logw: FloatArray) -> FloatArray:
    """``logw`` shifted so that ``sum(exp(logw)) = 1``."""
    return logw - _logsumexp(logw)
