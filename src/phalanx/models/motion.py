"""Unicycle process model of thesis eq. (23), optionally with an odometry scale state.

Rover block of the state: ``[x_m, y_m, heading_rad]``, or ``[x_m, y_m, heading_rad, scale]``
when the odometry scale is estimated. The motion over one step of ``dt_s`` is
``x += dt v s cos(theta)``, ``y += dt v s sin(theta)``, ``theta += dt w``, with ``s = 1``
without the scale state.
"""

from __future__ import annotations

import numpy as np

from phalanx.types import FloatArray


def motion_step(
    rover: FloatArray, speed_mps: float, turn_rate_radps: float, dt_s: float
) -> FloatArray:
    """Apply one step to a rover block of size 3 or 4; returns a new array."""
    out = np.array(rover, dtype=float)
    scale = out[3] if out.shape[0] == 4 else 1.0
    dist = dt_s * speed_mps * scale
    out[0] += dist * np.cos(rover[2])
    out[1] += dist * np.sin(rover[2])
    out[2] += dt_s * turn_rate_radps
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
