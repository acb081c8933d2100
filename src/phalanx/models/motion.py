"""Unicycle process model of thesis eq. (23), optionally with an odometry scale state.

Rover block of the state: ``[x_m, y_m, heading_rad]``, or ``[x_m, y_m, heading_rad, scale]``
when the odometry scale is estimated. The motion over one step of ``dt_s`` is
``x += dt v s cos(theta)``, ``y += dt v s sin(theta)``, ``theta += dt w``, with ``s = 1``
without the scale state. On terrain (:func:`ground_motion_step`) the odometry measures the
distance along the ground and the horizontal step is that times ``cos(pitch)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from phalanx.types import BoolArray, FloatArray

if TYPE_CHECKING:
    from phalanx.models.terrain import Terrain


def motion_step(
    rover: FloatArray, speed_mps: float, turn_rate_radps: float, dt_s: float,
    turn_scale: float = 1.0,
) -> FloatArray:
    """Apply one step to a rover block of size 3 or 4; returns a new array.

    ``turn_scale`` ``k`` scales the odometry's turn (``theta += dt k w``): the heading-scale
    error of wheel odometry or a gyro, estimated as a state where
    ``EstimatorSetup.sigma_turn_scale > 0``.
    """
    out = np.array(rover, dtype=float)
    scale = out[3] if out.shape[0] == 4 else 1.0
    dist = dt_s * speed_mps * scale
    out[0] += dist * np.cos(rover[2])
    out[1] += dist * np.sin(rover[2])
    out[2] += dt_s * turn_scale * turn_rate_radps
    return out


def motion_jacobians(
    rover: FloatArray, speed_mps: float, dt_s: float
) -> tuple[FloatArray, FloatArray]:
    """Jacobians of :func:`motion_step`: ``F`` (r, r) w.r.t. the rover block, ``G`` (r, 2)
    w.r.t. the additive speed and turn-rate noise (thesis eqs. 26, 29)."""
    r = rover.shape[0]
    scale = rover[3] if r == 4 else 1.0
    c, s = np.cos(rover[2]), np.sin(rover[2])
    jac_f = np.eye(r)
    jac_f[0, 2] = -dt_s * speed_mps * scale * s
    jac_f[1, 2] = dt_s * speed_mps * scale * c
    if r == 4:
        jac_f[0, 3] = dt_s * speed_mps * c
        jac_f[1, 3] = dt_s * speed_mps * s
    jac_g = np.zeros((r, 2))
    jac_g[0, 0] = dt_s * c
    jac_g[1, 0] = dt_s * s
    jac_g[2, 1] = dt_s
    return jac_f, jac_g


def integrate_poses(
    start_pose: FloatArray, speed_mps: FloatArray, turn_rate_radps: FloatArray, dt_s: FloatArray
) -> FloatArray:
    """Poses (K+1, 3) from a start pose (3,) and per-step inputs (K,), vectorized.

    Euler integration exactly as :func:`motion_step`: each step moves along the heading it
    starts with.
    """
    headings = start_pose[2] + np.concatenate([[0.0], np.cumsum(dt_s * turn_rate_radps)])
    dist = dt_s * speed_mps
    x = start_pose[0] + np.concatenate([[0.0], np.cumsum(dist * np.cos(headings[:-1]))])
    y = start_pose[1] + np.concatenate([[0.0], np.cumsum(dist * np.sin(headings[:-1]))])
    return np.column_stack([x, y, headings])


@dataclass(frozen=True)
class MotionNoise:
    """Odometry noise that scales with the motion (wheel odometry), on top of the white
    time-based sigmas of :class:`~phalanx.estimators.base.EstimatorSetup`.

    Over a step of distance ``d = |v| dt`` and turn ``a = |w| dt`` the distance error
    variance grows by ``q_distance^2 d`` and the heading error variance by
    ``q_heading^2 d + q_turn^2 a``: random walks in distance driven and angle turned, so a
    rover that does not move accumulates nothing. A step counts as a standstill (no
    motion-scaled noise) when ``|v| <= standstill_speed_mps`` and
    ``|w| <= standstill_turn_rate_radps``: the odometry says the wheels did not turn. The
    white sigmas of the setup run regardless (the gyro's turn-rate noise does; a smoother
    also needs a full-rank odometry factor).

    Attributes
    ----------
    q_distance_m_per_sqrt_m : distance random walk per metre driven (m/sqrt(m)).
    q_heading_rad_per_sqrt_m : heading random walk per metre driven (rad/sqrt(m)).
    q_turn_rad_per_sqrt_rad : heading random walk per radian turned (rad/sqrt(rad)).
    standstill_speed_mps, standstill_turn_rate_radps : odometry at or below both is a
        standstill. Zeros (the default) make only an exact zero reading a standstill.
    q_turn_still_rad_per_sqrt_s : turn-rate noise density at a standstill in place of the
        white turn-rate sigma (a recording whose stated per-step heading noise is a driving
        figure, while its standstill shows the gyro's own); ``None`` (default): the white
        sigma runs at a standstill too.
    """

    q_distance_m_per_sqrt_m: float = 0.0
    q_heading_rad_per_sqrt_m: float = 0.0
    q_turn_rad_per_sqrt_rad: float = 0.0
    standstill_speed_mps: float = 0.0
    standstill_turn_rate_radps: float = 0.0
    q_turn_still_rad_per_sqrt_s: float | None = None


def moving(speed_mps: FloatArray, turn_rate_radps: FloatArray, noise: MotionNoise) -> BoolArray:
    """True where the odometry says the rover moves (see :class:`MotionNoise`)."""
    return (np.abs(speed_mps) > noise.standstill_speed_mps) | (
        np.abs(turn_rate_radps) > noise.standstill_turn_rate_radps)


def input_variances(
    speed_mps: FloatArray | float,
    turn_rate_radps: FloatArray | float,
    dt_s: FloatArray | float,
    sigma_speed_mps: float,
    sigma_turn_rate_radps: float,
    noise: MotionNoise,
) -> tuple[FloatArray, FloatArray]:
    """Variances of the additive speed (m^2/s^2) and turn-rate (rad^2/s^2) noise of each step
    (the ``G`` inputs of :func:`motion_jacobians`), same shape as the inputs.

    ``var_speed = sigma_speed^2 + [moving] q_distance^2 |v| / dt``,
    ``var_turn = sigma_turn^2 + [moving] (q_heading^2 |v| + q_turn^2 |w|) / dt``: the
    white sigmas run whether the rover moves or not (the turn-rate one is the gyro's: zero
    for wheel odometry alone), except that ``noise.q_turn_still_rad_per_sqrt_s``, where set,
    replaces the turn-rate one at a standstill (``var_turn = q_still^2 / dt``); the motion
    terms stop with the wheels. Over a step the pose error then grows by ``dt^2 var``, i.e.
    ``q^2 d`` for the motion terms.
    """
    v = np.abs(np.asarray(speed_mps, dtype=float))
    w = np.abs(np.asarray(turn_rate_radps, dtype=float))
    dt = np.maximum(np.asarray(dt_s, dtype=float), 1e-12)
    on = moving(v, w, noise)
    var_v = sigma_speed_mps**2 + np.where(on, noise.q_distance_m_per_sqrt_m**2 * v / dt, 0.0)
    var_w = sigma_turn_rate_radps**2 + np.where(
        on, (noise.q_heading_rad_per_sqrt_m**2 * v + noise.q_turn_rad_per_sqrt_rad**2 * w) / dt,
        0.0)
    if noise.q_turn_still_rad_per_sqrt_s is not None:
        var_w = np.where(on, var_w, noise.q_turn_still_rad_per_sqrt_s**2 / dt)
    return var_v, var_w


def unicycle_step(
    pose: FloatArray, distance_m: FloatArray | float, turn_rad: FloatArray | float
) -> FloatArray:
    """Poses (>= 3, ...) after moving ``distance_m`` along the heading they start with, then
    turning by ``turn_rad`` (heading not wrapped); entries after the heading are kept.
    The state runs along the first axis, so (4, P) particles step at once (broadcasting)."""
    out = np.array(pose, dtype=float)
    out[0] += distance_m * np.cos(pose[2])
    out[1] += distance_m * np.sin(pose[2])
    out[2] += turn_rad
    return out


def track_residual_jacobians(
    pose_from: FloatArray, pose_to: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The unicycle step as two constraints between consecutive poses (..., 3): the motion
    along the starting heading ``u`` is the distance driven, across it zero,
    ``e = [u . dp - dist, u_perp . dp]`` with ``dp = p_to - p_from``.

    Returns (..., 2) residuals at ``dist = 0`` (``[u . dp, u_perp . dp]``), their Jacobians
    (..., 2, 3) w.r.t. ``pose_from`` and (..., 2, 2) w.r.t. the position of ``pose_to``
    (the derivative w.r.t. ``dist`` is ``[-1, 0]``).
    """
    pose_from = np.asarray(pose_from, dtype=float)
    c, s = np.cos(pose_from[..., 2]), np.sin(pose_from[..., 2])
    dp = np.asarray(pose_to, dtype=float)[..., :2] - pose_from[..., :2]
    along = dp[..., 0] * c + dp[..., 1] * s
    across = dp[..., 0] * -s + dp[..., 1] * c
    jac_to = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)
    jac_from = np.stack([np.stack([-c, -s, across], -1), np.stack([s, -c, -along], -1)], -2)
    return np.stack([along, across], -1), jac_from, jac_to


def ground_cos_pitch(
    terrain: Terrain, xy: FloatArray, heading_rad: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``cos(pitch)`` (...,) of a rover at ``xy`` (..., 2) heading ``heading_rad`` (...,) on
    ``terrain``, with its derivatives w.r.t. ``xy`` (..., 2) and the heading (...,).

    The pitch is the slope along the heading, ``tan(pitch) = grad h . u(heading)``, so
    ``cos(pitch) = 1 / sqrt(1 + (grad h . u)^2)``: the horizontal share of a step along the
    ground. Its derivative w.r.t. position uses the surface's second derivatives
    (:meth:`~phalanx.models.terrain.Terrain.hessian`).
    """
    heading = np.asarray(heading_rad, dtype=float)
    u = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    u_perp = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
    grad = terrain.gradient(xy)
    slope = np.sum(grad * u, axis=-1)
    cos_pitch = 1.0 / np.sqrt(1.0 + slope * slope)
    dcos_dslope = -slope * cos_pitch**3
    dslope_dxy = np.einsum("...ij,...j->...i", terrain.hessian(xy), u)
    return (cos_pitch, dcos_dslope[..., None] * dslope_dxy,
            dcos_dslope * np.sum(grad * u_perp, axis=-1))


def ground_motion_step(
    rover: FloatArray, speed_mps: float, turn_rate_radps: float, dt_s: float,
    terrain: Terrain, turn_scale: float = 1.0,
) -> FloatArray:
    """:func:`motion_step` on terrain: the odometry's speed is along the ground, so the
    horizontal step is ``dt v s cos(pitch)`` with the pitch along the heading at the start of
    the step (:func:`ground_cos_pitch`); the heading moves as on flat ground. The rover block
    stays horizontal, ``[x_m, y_m, heading_rad(, scale)]``."""
    out = np.array(rover, dtype=float)
    scale = out[3] if out.shape[0] == 4 else 1.0
    cos_pitch, _, _ = ground_cos_pitch(terrain, out[:2], out[2])
    dist = dt_s * speed_mps * scale * float(cos_pitch)
    out[0] += dist * np.cos(rover[2])
    out[1] += dist * np.sin(rover[2])
    out[2] += dt_s * turn_scale * turn_rate_radps
    return out


def ground_motion_jacobians(
    rover: FloatArray, speed_mps: float, dt_s: float, terrain: Terrain
) -> tuple[FloatArray, FloatArray]:
    """Jacobians of :func:`ground_motion_step`: ``F`` (r, r) w.r.t. the rover block and
    ``G`` (r, 2) w.r.t. the additive (along-ground) speed and turn-rate noise."""
    r = rover.shape[0]
    scale = rover[3] if r == 4 else 1.0
    c, s = np.cos(rover[2]), np.sin(rover[2])
    cos_pitch, dcos_dxy, dcos_dheading = ground_cos_pitch(terrain, rover[:2], rover[2])
    dist = dt_s * speed_mps * scale
    jac_f = np.eye(r)
    jac_f[0, :2] += dist * c * dcos_dxy
    jac_f[1, :2] += dist * s * dcos_dxy
    jac_f[0, 2] = dist * (c * dcos_dheading - s * cos_pitch)
    jac_f[1, 2] = dist * (s * dcos_dheading + c * cos_pitch)
    if r == 4:
        jac_f[0, 3] = dt_s * speed_mps * cos_pitch * c
        jac_f[1, 3] = dt_s * speed_mps * cos_pitch * s
    jac_g = np.zeros((r, 2))
    jac_g[0, 0] = dt_s * scale * cos_pitch * c
    jac_g[1, 0] = dt_s * scale * cos_pitch * s
    jac_g[2, 1] = dt_s
    return jac_f, jac_g


def integrate_ground_poses(
    start_pose: FloatArray, speed_mps: FloatArray, turn_rate_radps: FloatArray,
    dt_s: FloatArray, terrain: Terrain,
) -> FloatArray:
    """Poses (K+1, 3) of a rover driving on ``terrain`` with along-ground speeds (K,):
    :func:`ground_motion_step` step after step (the headings do not depend on the terrain
    and are integrated at once; the positions one step at a time in a compiled loop, each
    step's pitch taken where it starts; ``tests/test_terrain.py`` holds it to the step)."""
    from phalanx.models._terrain_kernels import ground_positions_kernel  # numba: on use

    headings = start_pose[2] + np.concatenate([[0.0], np.cumsum(dt_s * turn_rate_radps)])
    dist = np.asarray(dt_s * speed_mps, dtype=float) * np.ones(len(headings) - 1)
    xy = ground_positions_kernel(
        terrain.heights_m, *terrain.origin_xy_m, *terrain.spacing_m, float(start_pose[0]),
        float(start_pose[1]), np.cos(headings[:-1]), np.sin(headings[:-1]), dist)
    return np.column_stack([xy, headings])


def ground_track_residual_jacobians(
    pose_from: FloatArray, pose_to: FloatArray, distance_m: FloatArray, terrain: Terrain
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`ground_motion_step` as two constraints between consecutive poses (..., 3), as
    :func:`track_residual_jacobians` is :func:`motion_step`'s: the horizontal motion along
    the starting heading ``u`` is the along-ground distance ``distance_m`` (...,) times
    ``cos(pitch)`` there (:func:`ground_cos_pitch`), across it zero,
    ``e = [u . dp - dist cos(pitch), u_perp . dp]``.

    Returns the (..., 2) residuals, their Jacobians (..., 2, 3) w.r.t. ``pose_from`` (the
    pitch's dependence on the position and heading included) and (..., 2, 2) w.r.t. the
    position of ``pose_to``, and (..., 2) w.r.t. ``distance_m`` (``[-cos(pitch), 0]``). On
    level ground this is :func:`track_residual_jacobians` with the distance subtracted.
    """
    pose_from = np.asarray(pose_from, dtype=float)
    dist = np.asarray(distance_m, dtype=float)
    res, jac_from, jac_to = track_residual_jacobians(pose_from, pose_to)
    cos_pitch, dcos_dxy, dcos_dheading = ground_cos_pitch(terrain, pose_from[..., :2],
                                                          pose_from[..., 2])
    res = res.copy()
    res[..., 0] -= dist * cos_pitch
    jac_from = jac_from.copy()
    jac_from[..., 0, :2] -= dist[..., None] * dcos_dxy
    jac_from[..., 0, 2] -= dist * dcos_dheading
    jac_dist = np.stack([-cos_pitch, np.zeros_like(cos_pitch)], axis=-1)
    return res, jac_from, jac_to, jac_dist
