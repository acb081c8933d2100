"""Node launch model of thesis §3.1.5.

A node launched from rover pose ``(x, y, theta)`` toward range ``rho`` and azimuth ``beta``
(relative to the heading) lands at ``p = (x, y) + rho (cos(theta+beta), sin(theta+beta))``.
"""

from __future__ import annotations

import numpy as np

from phalanx.types import FloatArray


def landing_point(
    pose: FloatArray, range_m: FloatArray | float, azimuth_rad: FloatArray | float
) -> FloatArray:
    """Landing point (2, ...) from a pose (at least 3 entries along the first axis, e.g.
    (3,) or (3, P) for P particles) and launch range/azimuth (broadcasting)."""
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


def range_bearing(pose: FloatArray, point: FloatArray) -> FloatArray:
    """The launch model read backwards: range and azimuth ``(rho, beta)`` (2,) of ``point``
    (2,) seen from ``pose`` (3,), ``beta`` relative to the heading (not wrapped)."""
    diff = np.asarray(point, dtype=float) - np.asarray(pose[:2], dtype=float)
    return np.array([np.hypot(diff[0], diff[1]), np.arctan2(diff[1], diff[0]) - pose[2]])


def range_bearing_jacobians(pose: FloatArray, point: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Jacobians of :func:`range_bearing`: (2, 3) w.r.t. the pose and (2, 2) w.r.t. the
    point (rows: range, bearing)."""
    diff = np.asarray(point, dtype=float) - np.asarray(pose[:2], dtype=float)
    d = float(np.hypot(diff[0], diff[1]))
    u = diff / d
    g = np.array([-diff[1], diff[0]]) / d**2
    jac_point = np.array([u, g])
    jac_pose = np.array([[-u[0], -u[1], 0.0], [-g[0], -g[1], -1.0]])
    return jac_pose, jac_point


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
