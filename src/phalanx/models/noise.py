"""Noise models: what the world does (truth) and what a white-noise filter should assume.

Gyro model (documented assumption, docs/model.md). The thesis gives the drift as "1-2 deg/h
... a Gaussian distribution with a time-dependent increasing variance"; both readings are
offered (``NoiseConfig.gyro_drift_model``). The true turn rate is ``w_true = w + b_k + n_k``:

* ``"bias_walk"`` (default): a bias ``b_0 ~ N(0, d^2)`` that random-walks,
  ``b_{k+1} = b_k + N(0, d^2 dt / 3600 s)`` (its std grows by ``d = gyro_drift_dph`` per
  hour), and white rate noise ``n_k ~ N(0, a^2 / dt)`` with the angle random walk ``a``.
  Heading error variance ``d^2 t^2 + d^2 t^3 / (3 * 3600 s) + a^2 t``.
* ``"heading_walk"``: no bias (``b_k = 0``); the drift is a heading random walk
  ``h = gyro_heading_walk_deg_per_sqrt_h``, white like the angle random walk, so
  ``n_k ~ N(0, (h^2 + a^2) / dt)``. Heading error variance ``(h^2 + a^2) t``.
"""

from __future__ import annotations

import math
from typing import Literal, Protocol

SECONDS_PER_HOUR = 3600.0


class NoiseConfig(Protocol):
    """The truth-side noise settings these functions read (a
    :class:`phalanx.scenario.NoiseConfig` is one; the model layer does not import it)."""

    gyro_drift_model: Literal["bias_walk", "heading_walk"]
    gyro_drift_dph: float
    gyro_arw_deg_per_sqrt_h: float
    gyro_heading_walk_deg_per_sqrt_h: float
    sigma_speed_mps: float
    sigma_odometry_scale: float


class EstimatorConfig(Protocol):
    """The filter-side settings :func:`filter_sigmas` reads (a
    :class:`phalanx.scenario.EstimatorConfig` is one)."""

    sigma_speed_mps: float | None
    sigma_turn_rate_radps: float | None
    odometry_scale: Literal["state", "inflate"]


def _deg_per_sqrt_h(value: float) -> float:
    """A random-walk coefficient in deg/sqrt(h) as rad/sqrt(s)."""
    return math.radians(value) / math.sqrt(SECONDS_PER_HOUR)


def gyro_drift_radps(noise: NoiseConfig) -> float:
    """Bias std in rad/s: initial std and growth per hour (0 under ``heading_walk``)."""
    if noise.gyro_drift_model != "bias_walk":
        return 0.0
    return math.radians(noise.gyro_drift_dph) / SECONDS_PER_HOUR


def gyro_white_rad_per_sqrt_s(noise: NoiseConfig) -> float:
    """White rate noise in rad/sqrt(s): the angle random walk, plus the heading random walk
    of the drift under ``heading_walk`` (independent, so their variances add)."""
    arw = _deg_per_sqrt_h(noise.gyro_arw_deg_per_sqrt_h)
    if noise.gyro_drift_model != "heading_walk":
        return arw
    return math.hypot(arw, _deg_per_sqrt_h(noise.gyro_heading_walk_deg_per_sqrt_h))


def heading_error_variance(noise: NoiseConfig, t_s: float) -> float:
    """Variance (rad^2) of the gyro-integrated heading error after ``t_s`` seconds."""
    drift = gyro_drift_radps(noise)
    white = gyro_white_rad_per_sqrt_s(noise)
    return drift**2 * t_s**2 + drift**2 * t_s**3 / (3.0 * SECONDS_PER_HOUR) + white**2 * t_s


def filter_sigmas(
    noise: NoiseConfig,
    estimator: EstimatorConfig,
    n_steps: int,
    dt_s: float,
    speed_mps: float,
) -> tuple[float, float]:
    """White process-noise sigmas ``(sigma_speed_mps, sigma_turn_rate_radps)`` for a filter.

    Explicit values in ``estimator`` win. Otherwise they are matched to the truth model so
    that the filter's variance at the end of the drive equals the true one and exceeds it
    before (a white ``Q`` cannot represent a correlated error exactly; conservative is the
    safe side): the turn-rate sigma covers the gyro bias, and with
    ``odometry_scale = "inflate"`` the speed sigma also covers the per-run scale error.
    """
    duration_s = max(n_steps * dt_s, dt_s)
    sigma_v = estimator.sigma_speed_mps
    if sigma_v is None:
        var_v = noise.sigma_speed_mps**2
        if estimator.odometry_scale == "inflate":
            var_v += (noise.sigma_odometry_scale * speed_mps) ** 2 * max(n_steps, 1)
        sigma_v = math.sqrt(var_v)
    sigma_w = estimator.sigma_turn_rate_radps
    if sigma_w is None:
        var_end = heading_error_variance(noise, duration_s)
        sigma_w = math.sqrt(var_end / (max(n_steps, 1) * dt_s**2))
    return sigma_v, sigma_w


def gyro_state_sigmas(noise: NoiseConfig, dt_s: float) -> tuple[float, float, float]:
    """The exact gyro model per step for a filter with a bias state: white rate std
    ``white / sqrt(dt)``, initial bias std ``drift``, bias walk std ``drift sqrt(dt / 1 h)``
    (both 0 under ``heading_walk``, whose exact model is white)."""
    drift = gyro_drift_radps(noise)
    return (
        gyro_white_rad_per_sqrt_s(noise) / math.sqrt(dt_s),
        drift,
        drift * math.sqrt(dt_s / SECONDS_PER_HOUR),
    )
