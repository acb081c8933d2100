"""Compiled loops of the terrain model: line of sight pair by pair (stopping at the first
blocked sample) and the drive on terrain step by step.

They inline the bilinear surface of :class:`phalanx.models.terrain.Terrain` (clamped at the
grid's edge) for speed; ``tests/test_terrain.py`` holds them to it (dense brute-force
sampling with ``Terrain.height``; the drive against ``ground_motion_step`` repeated).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _cell(x, y, x0, y0, dx, dy, rows, cols):
    """Cell indices, fractions and in-grid flags of one point (clamped, as ``Terrain``)."""
    u = (x - x0) / dx
    v = (y - y0) / dy
    inside_u = 0.0 <= u <= cols - 1
    inside_v = 0.0 <= v <= rows - 1
    u = min(max(u, 0.0), cols - 1.0)
    v = min(max(v, 0.0), rows - 1.0)
    j = min(int(math.floor(u)), cols - 2)
    i = min(int(math.floor(v)), rows - 2)
    return i, j, u - j, v - i, inside_u, inside_v


@njit(cache=True)
def _height(h, x, y, x0, y0, dx, dy):
    rows, cols = h.shape
    i, j, fu, fv, _, _ = _cell(x, y, x0, y0, dx, dy, rows, cols)
    return (h[i, j] * (1.0 - fu) * (1.0 - fv) + h[i, j + 1] * fu * (1.0 - fv)
            + h[i + 1, j] * (1.0 - fu) * fv + h[i + 1, j + 1] * fu * fv)


@njit(cache=True)
def line_of_sight_kernel(h, x0, y0, dx, dy, a, b, samples_per_m, clearance):
    """(N,) visibility of segments ``a[n] -> b[n]`` (N, 3): each sampled at
    ``samples_per_m`` points per metre of its horizontal track, ends excluded."""
    n = a.shape[0]
    out = np.ones(n, dtype=np.bool_)
    for p in range(n):
        ax, ay, az = a[p, 0], a[p, 1], a[p, 2]
        ex, ey, ez = b[p, 0] - ax, b[p, 1] - ay, b[p, 2] - az
        track = math.sqrt(ex * ex + ey * ey)
        m = max(1, int(math.ceil(track * samples_per_m)) - 1)
        for k in range(1, m + 1):
            t = k / (m + 1.0)
            if az + t * ez - _height(h, ax + t * ex, ay + t * ey, x0, y0, dx, dy) <= clearance:
                out[p] = False
                break
    return out


@njit(cache=True)
def ground_positions_kernel(h, x0, y0, dx, dy, start_x, start_y, cos_h, sin_h, dist):
    """(K+1, 2) positions of the drive on terrain: step ``k`` moves ``dist[k] cos(pitch)``
    along ``(cos_h[k], sin_h[k])``, the pitch from the gradient where the step starts."""
    rows, cols = h.shape
    k_steps = dist.shape[0]
    xy = np.empty((k_steps + 1, 2))
    xy[0, 0], xy[0, 1] = start_x, start_y
    for k in range(k_steps):
        x, y = xy[k, 0], xy[k, 1]
        i, j, fu, fv, inside_u, inside_v = _cell(x, y, x0, y0, dx, dy, rows, cols)
        gx = 0.0
        gy = 0.0
        if inside_u:
            gx = ((h[i, j + 1] - h[i, j]) * (1.0 - fv) + (h[i + 1, j + 1] - h[i + 1, j]) * fv) / dx
        if inside_v:
            gy = ((h[i + 1, j] - h[i, j]) * (1.0 - fu) + (h[i + 1, j + 1] - h[i, j + 1]) * fu) / dy
        slope = gx * cos_h[k] + gy * sin_h[k]
        step = dist[k] / math.sqrt(1.0 + slope * slope)
        xy[k + 1, 0] = x + step * cos_h[k]
        xy[k + 1, 1] = y + step * sin_h[k]
    return xy
