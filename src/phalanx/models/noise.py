"""Noise models: what the world does (truth) and what a white-noise filter should assume.

Gyro model (documented assumption, docs/model.md): the true turn rate is
``w_true = w + b_k + n_k`` with a bias ``b_0 ~ N(0, drift^2)`` that random-walks,
``b_{k+1} = b_k + N(0, drift^2 dt / 3600 s)`` (its std grows by ``drift`` per hour), and white
rate noise ``n_k ~ N(0, arw^2 / dt)``. Heading error variance then grows with time as
``drift^2 t^2 + drift^2 t^3 / (3 * 3600) + arw^2 t``.
"""

from __future__ import annotations

import math

from phalanx.scenario.model import EstimatorConfig, NoiseConfig

SECONDS_PER_HOUR = 3600.0


def gyro_drift_radps(noise: NoiseConfig) -> float:
    """Bias std in rad/s."""
    return math.radians(noise.gyro_drift_dph) / SECONDS_PER_HOUR


def gyro_arw_rad_per_sqrt_s(noise: NoiseConfig) -> float:
    """Angle random walk in rad/sqrt(s)."""
    return math.radians(noise.gyro_arw_deg_per_sqrt_h) / math.sqrt(SECONDS_PER_HOUR)


def heading_error_variance(noise: NoiseConfig, t_s: float) -> float:
    """Variance (rad^2) of the gyro-integrated heading error after ``t_s`` seconds."""
    drift = gyro_drift_radps(noise)
    arw = gyro_arw_rad_per_sqrt_s(noise)
    return drift**2 * t_s**2 + drift**2 * t_s**3 / (3.0 * SECONDS_PER_HOUR) + arw**2 * t_s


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
    ``arw / sqrt(dt)``, initial bias std ``drift``, bias walk std ``drift sqrt(dt / 1 h)``."""
    drift = gyro_drift_radps(noise)
    return (
        gyro_arw_rad_per_sqrt_s(noise) / math.sqrt(dt_s),
        drift,
        drift * math.sqrt(dt_s / SECONDS_PER_HOUR),
    )
