"""A deliberately plain, dense NumPy EKF written straight from the thesis equations.

Used only by the tests, as an independent reference for the compiled kernels: full ``F`` and
``G`` matrices, the stacked measurement vector of one member with a dense ``H``, the batch
gain and the Joseph-form covariance update.
"""

from __future__ import annotations

import numpy as np

from phalanx.models.deployment import landing_jacobians, landing_point
from phalanx.models.motion import motion_jacobians, motion_step


def predict(x, P, r, speed, turn, dt, var_v, var_w, bias_col=-1, var_b=0.0):
    """``r`` = 3 or 4 (scale state); an optional gyro bias state at ``bias_col``."""
    n = x.shape[0]
    bias = x[bias_col] if bias_col >= 0 else 0.0
    jf, jg = motion_jacobians(x[:r], speed, dt)
    F = np.eye(n)
    F[:r, :r] = jf
    G = np.zeros((n, 2))
    G[:r] = jg
    Q = G @ np.diag([var_v, var_w]) @ G.T
    if bias_col >= 0:
        F[2, bias_col] = dt  # theta += dt (w + b)
        Q[bias_col, bias_col] += var_b
    x_new = x.copy()
    x_new[:r] = motion_step(x[:r], speed, turn + bias, dt)
    x_new[2] = (x_new[2] + np.pi) % (2 * np.pi) - np.pi
    return x_new, F @ P @ F.T + Q


def update_member(x, P, col_a, cols_b, z, var_r):
    n = x.shape[0]
    m = len(cols_b)
    H = np.zeros((m, n))
    h = np.zeros(m)
    for k, cb in enumerate(cols_b):
        d = x[col_a : col_a + 2] - x[cb : cb + 2]
        h[k] = np.linalg.norm(d)
        u = d / h[k]
        H[k, col_a : col_a + 2] += u
        H[k, cb : cb + 2] -= u
    R = var_r * np.eye(m)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    y = z - h
    IKH = np.eye(n) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    x_new = x + K @ y
    x_new[2] = (x_new[2] + np.pi) % (2 * np.pi) - np.pi
    return x_new, P_new, float(y @ np.linalg.solve(S, y))


def augment(x, P, rho, beta, var_rho, var_beta, full=True):
    n = x.shape[0]
    gx3, jl = landing_jacobians(x[:3], rho, beta)
    gx = np.zeros((2, n))
    gx[:, :3] = gx3
    pl = np.diag([var_rho, var_beta])
    x_new = np.concatenate([x, landing_point(x[:3], rho, beta)])
    P_new = np.zeros((n + 2, n + 2))
    P_new[:n, :n] = P
    if full:
        P_new[n:, n:] = gx @ P @ gx.T + jl @ pl @ jl.T
        P_new[n:, :n] = gx @ P
        P_new[:n, n:] = (gx @ P).T
    else:
        P_new[n:, n:] = P[:2, :2] + jl @ pl @ jl.T
    return x_new, P_new
