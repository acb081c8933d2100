"""Node launch model of thesis §3.1.5.

A node launched from rover pose ``(x, y, theta)`` toward range ``rho`` and azimuth ``beta``
(relative to the heading) lands at ``p = (x, y) + rho (cos(theta+beta), sin(theta+beta))``.
"""

from __future__ import annotations

import numpy as np

from phalanx.types import FloatArray


def landing_point(pose: FloatArray, range_m: float, azimuth_rad: float) -> FloatArray:
    """Landing point (2,) from a pose (at least 3 entries) and launch range/azimuth."""
    bearing = pose[2] + azimuth_rad
    return np.array([pose[0] + range_m * np.cos(bearing), pose[1] + range_m * np.sin(bearing)])


def landing_jacobians(
    pose: FloatArray, range_m: float, azimuth_rad: float
) -> tuple[FloatArray, FloatArray]:
    """``G_x`` (2, 3) w.r.t. the pose and ``J_l`` (2, 2) w.r.t. ``(rho, beta)``."""
    bearing = pose[2] + azimuth_rad
    c, s = np.cos(bearing), np.sin(bearing)
    jac_pose = np.array([[1.0, 0.0, -range_m * s], [0.0, 1.0, range_m * c]])
    jac_launch = np.array([[c, -range_m * s], [s, range_m * c]])
    return jac_pose, jac_launch


def launch_sigmas(
    range_m: float, range_fraction: float, sigma_azimuth_rad: float
) -> tuple[float, float]:
    """Launch accuracy: range std is a fraction of the target range; a drop has none."""
    if range_m == 0.0:
        return 0.0, 0.0
    return range_fraction * range_m, sigma_azimuth_rad


def sample_landing(
    rng: np.random.Generator,
    pose: FloatArray,
    range_m: float,
    azimuth_rad: float,
    sigma_range_m: float,
    sigma_azimuth_rad: float,
) -> FloatArray:
    """True landing: ``rho ~ N(range_m, sigma^2)`` (clipped at 0),
    ``beta ~ N(azimuth, sigma^2)``."""
    rho = max(0.0, rng.normal(range_m, sigma_range_m))
    beta = rng.normal(azimuth_rad, sigma_azimuth_rad)
    return landing_point(pose, rho, beta)
