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

    The profile is sampled at :data:`LAUNCH_SAMPLES_PER_CELL` points per grid spacing.
    Along the ground the arc length is interpolated linearly between samples. Ballistic:
    the samples only bracket the first crossing, which is then solved on the bilinear
    surface itself (:func:`_ballistic_reach`), so the landing is a smooth function of the
    launch range and bearing although the sample count steps with the range (a crossing
    that the samples step over, the arc grazing a bump between two of them, is missed).
    """
    start = np.asarray(position_xy, dtype=float)[:2]
    if range_m <= 0.0:
        return start.copy()
    u = np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    if mode == "ballistic":
        return start + _ballistic_reach(start, u, range_m, terrain,
                                        math.tan(elevation_rad)) * u
    if mode != "along_ground":
        raise ValueError(f"launch mode '{mode}': expected 'along_ground' or 'ballistic'")
    s = np.linspace(0.0, range_m, _profile_samples(range_m, range_m, terrain))
    ground = terrain.height(start[None, :] + s[:, None] * u[None, :])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(s), np.diff(ground)))])
    return start + float(np.interp(range_m, arc, s)) * u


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
    ``ballistic``: ``s*`` is the root of the arc's height above the bilinear ground,
    ``F(s) = h(p) + T s (1 - s/rho) - h(p + s u)`` (``T = tan a``), differentiated
    implicitly: ``ds*/dq = -(dF/dq) / (dF/ds)`` (:func:`_ballistic_reach_derivatives`); a
    shot that meets no ground within the traced reach lands at its end. On level ground
    ``along_ground`` gives :func:`landing_jacobians`. Where the bilinear surface has a kink
    (a cell edge under a sample or under the landing) it is the one-sided derivative.
    """
    start = np.asarray(position_xy, dtype=float)[:2]
    u = np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    u_perp = np.array([-u[1], u[0]])
    if range_m <= 0.0:
        return start.copy(), np.eye(2), np.zeros(2), u
    if mode == "ballistic":
        tan_a = math.tan(elevation_rad)
        land_s = _ballistic_reach(start, u, range_m, terrain, tan_a)
        d_s = _ballistic_reach_derivatives(start, u, land_s, range_m, terrain, tan_a)
    elif mode == "along_ground":
        s = np.linspace(0.0, range_m, _profile_samples(range_m, range_m, terrain))
        pts = start[None, :] + s[:, None] * u[None, :]
        ground, grad = terrain.height(pts), terrain.gradient(pts)
        # derivatives of every sample's height w.r.t. (px, py, bearing, rho): (n, 4)
        d_ground = np.column_stack([grad, s * (grad @ u_perp), (grad @ u) * s / range_m])
        land_s, d_s = _along_ground_reach(s, ground, d_ground, range_m)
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


def _ballistic_reach(start: FloatArray, u: FloatArray, range_m: float, terrain: Terrain,
                     tan_a: float) -> float:
    """The ballistic reach ``s*`` (m) of :func:`terrain_landing_point`: the first sample
    ``s_j`` of the profile where the arc is at or below the ground brackets the crossing in
    ``(s_(j-1), s_j]``, where Newton's method on ``F(s)`` (the arc's height above the
    bilinear ground), safeguarded by bisection, solves it to rounding. A shot steeper
    ground than the arc meets at once lands at the launch point; one that meets no ground
    lands at the end of the traced reach (:data:`BALLISTIC_REACH`)."""
    reach = BALLISTIC_REACH * range_m
    s = np.linspace(0.0, reach, _profile_samples(range_m, reach, terrain))
    ground = terrain.height(start[None, :] + s[:, None] * u[None, :])
    above = ground[0] + tan_a * s * (1.0 - s / range_m) - ground
    hit = np.flatnonzero(above[1:] <= 0.0)
    if hit.size == 0:
        return float(reach)
    j = int(hit[0]) + 1
    if j == 1 and tan_a <= float(terrain.gradient(start) @ u):
        return 0.0
    lo, hi = float(s[j - 1]), float(s[j])
    at = lo + above[j - 1] / (above[j - 1] - above[j]) * (hi - lo)  # the linear crossing
    for _ in range(_ROOT_ITERATIONS):
        if not lo < at <= hi:
            at = 0.5 * (lo + hi)
        point = start + at * u
        f = ground[0] + tan_a * at * (1.0 - at / range_m) - float(terrain.height(point))
        if f > 0.0:
            lo = at
        else:
            hi = at
        slope = tan_a * (1.0 - 2.0 * at / range_m) - float(terrain.gradient(point) @ u)
        step = f / slope if slope < 0.0 else math.inf
        at -= step
        if abs(step) <= _ROOT_TOLERANCE_M and lo < at <= hi:
            return at
    return hi


_ROOT_ITERATIONS = 60
"""Newton/bisection steps of the ballistic crossing at most (bisection alone halves a
quarter-cell bracket to rounding in about 50)."""
_ROOT_TOLERANCE_M = 1e-9
"""The last Newton step of the ballistic crossing (m): the next one would be below 1e-15."""


def _ballistic_reach_derivatives(start: FloatArray, u: FloatArray, land_s: float,
                                 range_m: float, terrain: Terrain, tan_a: float) -> FloatArray:
    """Derivatives (4,) of :func:`_ballistic_reach` w.r.t. (px, py, bearing, rho): with
    ``g0``, ``gL`` the ground's gradient at the launch and the landing point, ``dF/dp =
    g0 - gL``, ``dF/d bearing = -s* gL . u_perp``, ``dF/d rho = T s*^2 / rho^2`` and
    ``dF/ds = T (1 - 2 s*/rho) - gL . u`` (negative where the arc comes down through the
    ground; floored at -1e-12 at a tangency, where the landing jumps)."""
    if land_s == 0.0:
        return np.zeros(4)
    reach = BALLISTIC_REACH * range_m
    if land_s >= reach:
        return np.array([0.0, 0.0, 0.0, BALLISTIC_REACH])
    g0, g_land = terrain.gradient(np.array([start, start + land_s * u]))
    d_f = np.array([*(g0 - g_land), -land_s * float(g_land @ np.array([-u[1], u[0]])),
                    tan_a * land_s**2 / range_m**2])
    d_f_ds = min(tan_a * (1.0 - 2.0 * land_s / range_m) - float(g_land @ u), -1e-12)
    return -d_f / d_f_ds


def _profile_samples(range_m: float, reach_m: float, terrain: Terrain) -> int:
    """Samples of a launch profile out to ``reach_m``: :data:`LAUNCH_SAMPLES_PER_CELL` per
    grid spacing, at least 100 over ``range_m``."""
    step = min(min(terrain.spacing_m) / LAUNCH_SAMPLES_PER_CELL, range_m / 100.0)
    return max(2, math.ceil(reach_m / step) + 1)


def terrain_launch_range(
    position_xy: FloatArray, landing_xy: FloatArray, terrain: Terrain,
    mode: str = "along_ground", elevation_rad: float = math.pi / 4,
) -> tuple[float, float]:
    """The launch read backwards on terrain: the world bearing (rad) and the launch range
    ``rho`` (m) whose :func:`terrain_landing_point` from ``position_xy`` (2,) is
    ``landing_xy`` (2,) (on level ground :func:`range_bearing`'s range).

    The landing lies on the ray of its bearing, so the bearing is exact; ``rho`` solves
    ``s*(rho) = |landing - position|`` by Newton's method on the reach's analytic derivative
    (:func:`terrain_landing_jacobians`), from the horizontal distance, to 1e-9 m or, where
    the reach steps with the profile's sample count (along the ground, sub-millimetre), to
    the closest of :data:`_INVERSE_ITERATIONS` iterates. A landing at the launch point
    gives ``rho = 0``.
    """
    start = np.asarray(position_xy, dtype=float)[:2]
    diff = np.asarray(landing_xy, dtype=float)[:2] - start
    reach = float(np.hypot(diff[0], diff[1]))
    bearing = float(np.arctan2(diff[1], diff[0]))
    if reach == 0.0:
        return bearing, 0.0
    u = diff / reach
    rho, best, best_miss = reach, reach, math.inf
    for _ in range(_INVERSE_ITERATIONS):
        land, _, _, d_rho = terrain_landing_jacobians(start, bearing, rho, terrain, mode,
                                                      elevation_rad)
        miss = float((land - start) @ u) - reach
        if abs(miss) < best_miss:
            best, best_miss = rho, abs(miss)
        slope = float(d_rho @ u)
        if best_miss <= _ROOT_TOLERANCE_M or slope <= 0.0:
            break
        rho = max(rho - miss / slope, 0.5 * rho)
    return bearing, best


_INVERSE_ITERATIONS = 20
"""Newton steps of :func:`terrain_launch_range` at most (it converges in 2-4 where the
reach is smooth in ``rho``)."""
