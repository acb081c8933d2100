"""Compiled kernels of the terrain model: the bilinear surface at a point (:func:`terrain_at`,
also used by the EKF kernels), line of sight pair by pair (stopping at the first blocked
sample) and the drive on terrain step by step.

:func:`terrain_at` inlines the surface of :class:`phalanx.models.terrain.Terrain` (clamped at
the grid's edge) for speed; ``tests/test_kernels_model.py`` holds it to ``Terrain``, and
``tests/test_terrain.py`` holds the loops to it (dense brute-force sampling with
``Terrain.height``; the drive against ``ground_motion_step`` repeated).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def terrain_at(grid, geo, px, py):
    """Height, gradient and twist ``(h, dh/dx, dh/dy, d2h/dxdy)`` of the bilinear terrain at
    ``(px, py)``: :class:`phalanx.models.terrain.Terrain`'s ``height``, ``gradient`` and
    ``hessian`` inlined (held to them by ``tests/test_kernels_model.py``). ``grid``
    (rows, cols) is ``Terrain.heights_m``, ``geo = (x0, y0, dx, dy)`` its origin and spacing.
    Outside the grid the edge value holds (derivatives across the edge 0).
    """
    rows = grid.shape[0]
    cols = grid.shape[1]
    u = (px - geo[0]) / geo[2]
    v = (py - geo[1]) / geo[3]
    inside_u = 0.0 <= u <= cols - 1.0
    inside_v = 0.0 <= v <= rows - 1.0
    u = min(max(u, 0.0), cols - 1.0)
    v = min(max(v, 0.0), rows - 1.0)
    j = min(int(math.floor(u)), cols - 2)
    i = min(int(math.floor(v)), rows - 2)
    fu = u - j
    fv = v - i
    h00 = grid[i, j]
    h01 = grid[i, j + 1]
    h10 = grid[i + 1, j]
    h11 = grid[i + 1, j + 1]
    h = (h00 * (1.0 - fu) * (1.0 - fv) + h01 * fu * (1.0 - fv)
         + h10 * (1.0 - fu) * fv + h11 * fu * fv)
    gx = ((h01 - h00) * (1.0 - fv) + (h11 - h10) * fv) / geo[2] if inside_u else 0.0
    gy = ((h10 - h00) * (1.0 - fu) + (h11 - h01) * fu) / geo[3] if inside_v else 0.0
    twist = (h11 - h10 - h01 + h00) / (geo[2] * geo[3]) if inside_u and inside_v else 0.0
    return h, gx, gy, twist


@njit(cache=True)
def line_of_sight_kernel(h, x0, y0, dx, dy, a, b, samples_per_m, clearance):
    """(N,) visibility of segments ``a[n] -> b[n]`` (N, 3): each sampled at
    ``samples_per_m`` points per metre of its horizontal track, ends excluded."""
    n = a.shape[0]
    geo = (x0, y0, dx, dy)
    out = np.ones(n, dtype=np.bool_)
    for p in range(n):
        ax, ay, az = a[p, 0], a[p, 1], a[p, 2]
        ex, ey, ez = b[p, 0] - ax, b[p, 1] - ay, b[p, 2] - az
        track = math.sqrt(ex * ex + ey * ey)
        m = max(1, int(math.ceil(track * samples_per_m)) - 1)
        for k in range(1, m + 1):
            t = k / (m + 1.0)
            ground = terrain_at(h, geo, ax + t * ex, ay + t * ey)[0]
            if az + t * ez - ground <= clearance:
                out[p] = False
                break
    return out


@njit(cache=True)
def ground_positions_kernel(h, x0, y0, dx, dy, start_x, start_y, cos_h, sin_h, dist):
    """(K+1, 2) positions of the drive on terrain: step ``k`` moves ``dist[k] cos(pitch)``
    along ``(cos_h[k], sin_h[k])``, the pitch from the gradient where the step starts."""
    geo = (x0, y0, dx, dy)
    k_steps = dist.shape[0]
    xy = np.empty((k_steps + 1, 2))
    xy[0, 0], xy[0, 1] = start_x, start_y
    for k in range(k_steps):
        x, y = xy[k, 0], xy[k, 1]
        _, gx, gy, _ = terrain_at(h, geo, x, y)
        slope = gx * cos_h[k] + gy * sin_h[k]
        step = dist[k] / math.sqrt(1.0 + slope * slope)
        xy[k + 1, 0] = x + step * cos_h[k]
        xy[k + 1, 1] = y + step * sin_h[k]
    return xy
