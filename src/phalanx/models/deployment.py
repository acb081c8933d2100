"""Node launch model of thesis §3.1.5.

A node launched from rover pose ``(x, y, theta)`` toward range ``rho`` and azimuth ``beta``
(relative to the heading) lands at ``p = (x, y) + rho (cos(theta+beta), sin(theta+beta))``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from phalanx.types import FloatArray

if TYPE_CHECKING:
    from phalanx.models.terrain import Terrain

LAUNCH_SAMPLES_PER_CELL = 4
"""Profile samples per grid spacing when a launch is traced over the terrain."""
BALLISTIC_REACH = 2.5
"""A ballistic shot is traced out to this many times its level-ground range (its arc is then
``1.5 rho tan(elevation)`` below the launch height: deeper than any pit of a scenario)."""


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


def terrain_landing_point(
    position_xy: FloatArray, bearing_rad: float, range_m: float, terrain: Terrain,
    mode: str = "along_ground", elevation_rad: float = math.pi / 4,
) -> FloatArray:
    """Horizontal landing point (2,) of a node launched from ``position_xy`` (2,) along the
    world bearing ``bearing_rad`` with launch range ``range_m`` over ``terrain``.

    ``mode``:

    - ``"along_ground"``: the node lands ``range_m`` from the launch point measured along
      the surface profile (the rover aims with its map, the range is a distance over the
      ground); on level ground this is :func:`landing_point`.
    - ``"ballistic"``: a drag-free shot at elevation ``elevation_rad`` whose level-ground
      range is ``range_m`` (speed ``sqrt(g rho / sin 2a)``) from the ground at the launch
      point; its arc ``z(s) = z0 + tan(a) s (1 - s/rho)`` (independent of ``g``) lands at
      the first horizontal distance ``s`` where it meets the terrain: short uphill, long
      downhill; on level ground at ``range_m``.

    The profile is sampled at :data:`LAUNCH_SAMPLES_PER_CELL` points per grid spacing and
    the crossing interpolated linearly between samples.
    """
    start = np.asarray(position_xy, dtype=float)[:2]
    if range_m <= 0.0:
        return start.copy()
    u = np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    reach = range_m if mode == "along_ground" else BALLISTIC_REACH * range_m
    s = np.linspace(0.0, reach, _profile_samples(range_m, reach, terrain))
    ground = terrain.height(start[None, :] + s[:, None] * u[None, :])
    if mode == "along_ground":
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(s), np.diff(ground)))])
        return start + float(np.interp(range_m, arc, s)) * u
    if mode != "ballistic":
        raise ValueError(f"launch mode '{mode}': expected 'along_ground' or 'ballistic'")
    tan_a = math.tan(elevation_rad)
    above = ground[0] + tan_a * s * (1.0 - s / range_m) - ground
    hit = np.flatnonzero(above[1:] <= 0.0)
    if hit.size == 0:
        return start + reach * u
    j = int(hit[0]) + 1
    return start + _arc_crossing(s[j - 1], s[j], above[j - 1], ground[j] - ground[j - 1],
                                 tan_a, range_m) * u


def terrain_landing_jacobians(
    position_xy: FloatArray, bearing_rad: float, range_m: float, terrain: Terrain,
    mode: str = "along_ground", elevation_rad: float = math.pi / 4,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`terrain_landing_point` and its analytic Jacobians.

    Returns the landing point ``L`` (2,), ``dL/d position_xy`` (2, 2), ``dL/d bearing_rad``
    (2,) and ``dL/d range_m`` (2,), exact for the sampled profile of
    :func:`terrain_landing_point`: with ``h_i`` the ground at the samples ``s_i`` (which
    scale with ``rho``) and ``g_i`` its gradient there, ``dh_i/dp = g_i``, ``dh_i/d bearing
    = s_i g_i . u_perp``, ``dh_i/d rho = (s_i / rho) g_i . u``, and ``L = p + s* u``.
    ``along_ground``: the arc length is the sum of ``hypot(ds, h_i - h_(i-1))`` and the
    reach ``s*`` interpolates it linearly in the segment where it passes ``rho``.
    ``ballistic``: ``s*`` is the root of the arc's height above the ground (linear between
    the crossing samples, the arc quadratic: :func:`_arc_crossing`), differentiated
    implicitly; a shot that meets no ground within the traced reach lands at its end. On
    level ground ``along_ground`` gives :func:`landing_jacobians`. Where the bilinear surface
    has a kink (a cell edge under a sample) it is the one-sided derivative.
    """
    start = np.asarray(position_xy, dtype=float)[:2]
    u = np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    u_perp = np.array([-u[1], u[0]])
    if range_m <= 0.0:
        return start.copy(), np.eye(2), np.zeros(2), u
    reach = range_m if mode == "along_ground" else BALLISTIC_REACH * range_m
    s = np.linspace(0.0, reach, _profile_samples(range_m, reach, terrain))
    pts = start[None, :] + s[:, None] * u[None, :]
    ground, grad = terrain.height(pts), terrain.gradient(pts)
    # derivatives of every sample's height w.r.t. (px, py, bearing, rho): (n, 4)
    d_ground = np.column_stack([grad, s * (grad @ u_perp), (grad @ u) * s / range_m])
    if mode == "along_ground":
        land_s, d_s = _along_ground_reach(s, ground, d_ground, range_m)
    elif mode == "ballistic":
        land_s, d_s = _ballistic_reach(s, ground, d_ground, range_m, math.tan(elevation_rad))
    else:
        raise ValueError(f"launch mode '{mode}': expected 'along_ground' or 'ballistic'")
    return (start + land_s * u, np.eye(2) + np.outer(u, d_s[:2]),
            land_s * u_perp + d_s[2] * u, d_s[3] * u)


def _along_ground_reach(s: FloatArray, ground: FloatArray, d_ground: FloatArray,
                        range_m: float) -> tuple[float, FloatArray]:
    """The along-ground reach ``s*`` and its derivatives (4,) w.r.t. (px, py, bearing, rho)
    from the samples ``s`` (n,), their heights and the heights' derivatives (n, 4)."""
    n = s.shape[0]
    ds = range_m / (n - 1)
    d_ds = np.array([0.0, 0.0, 0.0, 1.0 / (n - 1)])
    rise = np.diff(ground)
    seg = np.hypot(ds, rise)
    d_seg = (ds * d_ds[None, :] + rise[:, None] * np.diff(d_ground, axis=0)) / seg[:, None]
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    j = min(max(int(np.searchsorted(arc, range_m)), 1), n - 1)  # arc[j-1] < rho <= arc[j]
    t = (range_m - arc[j - 1]) / seg[j - 1]
    d_t = (np.array([0.0, 0.0, 0.0, 1.0]) - d_seg[: j - 1].sum(axis=0)
           - t * d_seg[j - 1]) / seg[j - 1]
    return (s[j - 1] + t * ds,
            np.array([0.0, 0.0, 0.0, s[j - 1] / range_m]) + ds * d_t + t * d_ds)


def _ballistic_reach(s: FloatArray, ground: FloatArray, d_ground: FloatArray, range_m: float,
                     tan_a: float) -> tuple[float, FloatArray]:
    """The ballistic reach ``s*`` of :func:`terrain_landing_point` and its derivatives (4,)
    w.r.t. (px, py, bearing, rho): the crossing ``t`` of ``F(t) = above0 + b t + a t^2``
    (:func:`_arc_crossing`) moves by ``-(d above0 + t db + t^2 da) / (b + 2 a t)``."""
    d_rho = np.array([0.0, 0.0, 0.0, 1.0])
    above = ground[0] + tan_a * s * (1.0 - s / range_m) - ground
    hit = np.flatnonzero(above[1:] <= 0.0)
    if hit.size == 0:
        return float(s[-1]), (s[-1] / range_m) * d_rho
    j = int(hit[0]) + 1
    s0, s1 = float(s[j - 1]), float(s[j])
    rise = ground[j] - ground[j - 1]
    land = _arc_crossing(s0, s1, above[j - 1], rise, tan_a, range_m)
    if land <= s0 or land >= s1:  # clipped to a sample: it moves with the samples
        return land, (land / range_m) * d_rho
    frac = s0 / range_m  # the samples scale with rho: s0 / rho is fixed
    k = rise / (s1 - s0)
    a, b, t = -tan_a / range_m, tan_a * (1.0 - 2.0 * frac) - k, land - s0
    d_above0 = (d_ground[0] - d_ground[j - 1]
                + tan_a * frac * (1.0 - frac) * d_rho)
    d_k = (d_ground[j] - d_ground[j - 1]) / (s1 - s0) - (k / range_m) * d_rho
    d_a = (tan_a / range_m**2) * d_rho
    d_t = -(d_above0 - t * d_k + t * t * d_a) / (b + 2.0 * a * t)
    return land, frac * d_rho + d_t


def _profile_samples(range_m: float, reach_m: float, terrain: Terrain) -> int:
    """Samples of a launch profile out to ``reach_m``: :data:`LAUNCH_SAMPLES_PER_CELL` per
    grid spacing, at least 100 over ``range_m``."""
    step = min(min(terrain.spacing_m) / LAUNCH_SAMPLES_PER_CELL, range_m / 100.0)
    return max(2, math.ceil(reach_m / step) + 1)


def _arc_crossing(s0: float, s1: float, above0: float, rise_m: float, tan_a: float,
                  range_m: float) -> float:
    """Where the arc meets the ground in ``[s0, s1]``, the ground linear between the samples
    (rising ``rise_m``) and the arc exactly quadratic: ``above(s0 + t) = above0 + (T (1 - 2
    s0/rho) - k) t - (T/rho) t^2 = 0``, ``k`` the ground slope; the root in the interval."""
    k = rise_m / (s1 - s0)
    a, b = -tan_a / range_m, tan_a * (1.0 - 2.0 * s0 / range_m) - k
    disc = math.sqrt(max(b * b - 4.0 * a * above0, 0.0))
    t = (-b - disc) / (2.0 * a)  # a < 0: the larger root, where the arc comes down
    return float(min(max(s0 + t, s0), s1))
