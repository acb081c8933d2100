"""Compiled error-covariance analysis of a (possibly mismatched) EKF along one drive.

Two covariances run side by side over one state layout ``[x, y, heading, scale, bias,
node slots...]`` (the filter's columns are a subset of the truth's):

* ``P``: what the filter believes, propagated with the filter's own model (its columns,
  its process noise, its augmentation);
* ``C``: the covariance of the filter's true error ``e = x_hat - x``, propagated with the
  truth model's Jacobian and noise (scale and gyro-bias columns always present), through the
  filter's own gains ``k = P h^T / (h P h^T + r)``. A truth state the filter does not carry
  (the gyro bias of the default EKF) is an error component that no gain ever corrects.

This is the classic error analysis of a mismatched Kalman filter: where the filter's model
equals the truth's, ``C == P``. The steps reuse the EKF's own compiled operations
(:mod:`phalanx.estimators._ekf_kernels`) on both matrices; only the update of ``C`` with a
gain it did not produce, and the bookkeeping of past rover errors ("clones") for the rover
RMSE, are new here.

Second order (``second_order=True``, the default of :func:`phalanx.plan.predict`): the EKF
linearizes at its own estimate, which is metres off right after a long launch. Expanding the
range at the truth, ``h(x_hat) = h(x) + H e + q`` with ``q = sqrt(d^2 + t^2) - d`` (``t``
the relative error across the line of sight, ``d`` the true distance; ``q ~ t^2 / (2 d)``,
the range's Hessian ``(I - u u^T) / d``, for small ``t``), so the true error obeys
``e+ = (I - k H) e - k q + k v``: since ``q >= 0`` the filter meets a *bias* it does not
know of (the ranges are always longer than its linearization expects). The analysis moves
the error mean by ``-k E q`` per range, ``E q`` for ``t ~ N(0, s2)`` (``s2`` read off ``C``
at the update) by Gauss-Hermite quadrature. The same expansion of the unicycle step (the
heading and scale errors enter the position through ``s cos(theta)``) and of the launch
(the azimuth noise shortens the mean landing by ``rho (1 - exp(-sigma_beta^2 / 2))``) moves
the mean. The mean is one more column of ``X`` (it is propagated by the same linear maps).

Left out, and why: the spread of ``q`` about its mean (an unmodelled range noise of the
true error). Its variance grows with ``s2^2 / d^2``, so fed back into ``C`` it grows ``C``
faster than the gains shrink it wherever ``t`` approaches ``d`` (the analysis then diverged
on study plans whose EKF does not; there the analysis' gains along the true line of sight
are wrong, while the real EKF turns its own with its estimate). For the same reason the
error's mean is not fed back into ``t``. Also neglected: the error along the line of sight
in ``q`` (third order), the cross-covariance of ``e`` with ``q`` and the gain's own
dependence on the estimate.

Terrain: the range rows come precomputed (the 3-D range model's Jacobian at the truth,
:func:`phalanx.models.ranging.lifted_range_jacobian`, and the true 3-D distance), the motion
step gets the map (``ekf_predict``'s ground step for both matrices, the truth's
ground-motion rows for the clones), a launch along the ground is the EKF's
(``ekf_add_launched_ground`` with the reach's derivatives at the true pose), and an NLOS
row's excess adds its variance to the truth's noise and its mean, pushed through the gain,
to one more bias source (the last).

Clones: ``X`` (cap, 2S) is the cross-covariance of the live error with the rover position
error at the S metric sample steps, ``Cl`` (2S, 2S) the covariance of those sampled errors,
so the rover RMSE (an average over sample times) gets the right correlation over time.
Column ``2S`` of ``X`` is the mean of the live error (zero to first order).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phalanx.estimators._ekf_kernels import (
    ekf_add_launched,
    ekf_add_launched_ground,
    ekf_anchorize,
    ekf_anchorize_height,
    ekf_append_height,
    ekf_predict,
    joseph_scalar_update,
)

POSE_SCALE_BIAS = 5  # columns before the first node slot
_MIN_VARIANCE = 1e-12


@njit(cache=True)
def _row_times(M, i, ca, cb, h, za, zb, hz):  # noqa: N803
    """``(h M)[i]`` for a range row ``h`` (``h[0:2]`` at columns ``ca``, ``h[2:4]`` at
    ``cb``) and, for the ends with a height state, ``hz[0]`` at column ``za`` and ``hz[1]``
    at ``zb`` (-1: none)."""
    v = h[0] * M[ca, i] + h[1] * M[ca + 1, i] + h[2] * M[cb, i] + h[3] * M[cb + 1, i]
    if za >= 0:
        v += hz[0] * M[za, i]
    if zb >= 0:
        v += hz[1] * M[zb, i]
    return v


@njit(cache=True)
def _row_dot(c, ca, cb, h, za, zb, hz):
    """``h c`` for the range row of :func:`_row_times` and a vector ``c``."""
    v = h[0] * c[ca] + h[1] * c[ca + 1] + h[2] * c[cb] + h[3] * c[cb + 1]
    if za >= 0:
        v += hz[0] * c[za]
    if zb >= 0:
        v += hz[1] * c[zb]
    return v


@njit(cache=True)
def _foreign_gain_update(C, X, n, n_cl, ca, cb, h, za, zb, hz, k, var):  # noqa: N803
    """``C <- (I - k h) C (I - k h)^T + k var k^T`` and ``X <- (I - k h) X`` for a range row
    ``h`` (:func:`_row_times`) and a gain ``k`` from another matrix."""
    c = np.empty(n)
    for i in range(n):
        c[i] = _row_times(C, i, ca, cb, h, za, zb, hz)
    hch = _row_dot(c, ca, cb, h, za, zb, hz)
    s = hch + var
    for i in range(n):
        ki = k[i]
        ci = c[i]
        for j in range(n):
            C[i, j] = C[i, j] - (ki * c[j] + ci * k[j]) + s * (ki * k[j])
    if n_cl:
        hx = np.empty(n_cl)
        for q in range(n_cl):
            hx[q] = _row_times(X, q, ca, cb, h, za, zb, hz)
        for i in range(n):
            if k[i] != 0.0:
                for q in range(n_cl):
                    X[i, q] -= k[i] * hx[q]


@njit(cache=True)
def _predict_clones(X, n_cl, f_rows):  # noqa: N803
    """``X <- F X``: ``f_rows`` (2, 5) the position rows of the truth's motion Jacobian
    (columns x, y, heading, scale, bias), the heading row is ``[0, 0, 1, 0, dt]``."""
    for q in range(n_cl):
        x0 = X[0, q]
        x1 = X[1, q]
        X[0, q] = f_rows[0, 0] * x0 + f_rows[0, 1] * x1 + f_rows[0, 2] * X[2, q] + \
            f_rows[0, 3] * X[3, q]
        X[1, q] = f_rows[1, 0] * x0 + f_rows[1, 1] * x1 + f_rows[1, 2] * X[2, q] + \
            f_rows[1, 3] * X[3, q]
        X[2, q] += f_rows[0, 4] * X[4, q]


@njit(cache=True)
def _motion_mean_drift(C, m2, m3, xc, speed, dt):  # noqa: N803
    """Second-order mean of the position error one unicycle step adds (before the step):
    ``dt v (s_hat cos(theta_hat) - s cos(theta))`` expanded to second order in the heading
    and scale errors (means ``m2``, ``m3``), at the truth ``xc``."""
    e_tt = C[2, 2] + m2 * m2
    e_ts = C[2, 3] + m2 * m3
    c = math.cos(xc[2])
    s = math.sin(xc[2])
    a = dt * speed
    return (a * (-xc[3] * c * 0.5 * e_tt - s * e_ts), a * (-xc[3] * s * 0.5 * e_tt + c * e_ts))


_GH_NODES, _GH_WEIGHTS = np.polynomial.hermite_e.hermegauss(12)
_GH_WEIGHTS = _GH_WEIGHTS / math.sqrt(2.0 * math.pi)  # expectations under N(0, 1)


@njit(cache=True)
def _range_second_order(C, ca, cb, ux, uy, d0):  # noqa: N803
    """``E q``, ``q = sqrt(d^2 + t^2) - d``: the part of the range a linearization at the truth
    misses when the relative error has ``t`` across the line of sight (``q ~ t^2 / (2 d)`` for
    small ``t``, ``q <= |t|`` always), for ``t ~ N(0, s2)`` with ``s2`` from ``C``, by
    12-point Gauss-Hermite quadrature; and end ``a``'s share of ``s2`` (its own across
    variance over the sum of both ends'), which attributes the bias to the error sources."""
    vx = -uy
    vy = ux
    own_a = vx * vx * C[ca, ca] + vy * vy * C[ca + 1, ca + 1] + 2.0 * vx * vy * C[ca, ca + 1]
    own_b = vx * vx * C[cb, cb] + vy * vy * C[cb + 1, cb + 1] + 2.0 * vx * vy * C[cb, cb + 1]
    cross = vx * vx * C[ca, cb] + vy * vy * C[ca + 1, cb + 1] + vx * vy * (
        C[ca, cb + 1] + C[ca + 1, cb])
    s2 = own_a + own_b - 2.0 * cross
    share_a = own_a / (own_a + own_b) if own_a + own_b > 0.0 else 0.5
    sd = math.sqrt(max(s2, 0.0))
    mean = 0.0
    for i in range(_GH_NODES.shape[0]):
        t = sd * _GH_NODES[i]
        mean += _GH_WEIGHTS[i] * t * t / (math.sqrt(d0 * d0 + t * t) + d0)  # no cancellation
    return mean, share_a


@njit(cache=True)
def _source(col, node_width):
    """Error source of a range end: 0 the rover (columns 0, 1), 1 + i node slot i (of
    ``node_width`` columns)."""
    return 0 if col < POSE_SCALE_BIAS else 1 + (col - POSE_SCALE_BIAS) // node_width


@njit(cache=True)
def _map_height_error(C, X, n, n_x, z, gx, gy):  # noqa: N803
    """The true error of a height state the filter took from the map at its estimated
    ``x, y`` (columns ``z - 2``, ``z - 1``): the truth's node sits on the same map, so the
    error is ``g`` (the map's gradient at the truth) times the horizontal error, with no
    error of its own (the filter's ``sigma_node_height_m`` is its assumption, not the
    simulator's); its rows of ``C`` (size ``n``) and of ``X``."""
    for j in range(n):
        if j != z:
            v = gx * C[z - 2, j] + gy * C[z - 1, j]
            C[z, j] = v
            C[j, z] = v
    C[z, z] = gx * C[z, z - 2] + gy * C[z, z - 1]
    for q in range(n_x):
        X[z, q] = gx * X[z - 2, q] + gy * X[z - 1, q]


@njit(cache=True)
def flat_motion_rows(xc, speed, dt):  # noqa: N803
    """The position rows (2, 5) of the flat unicycle's Jacobian at the truth ``xc`` (x, y,
    heading, scale) over the columns x, y, heading, scale, bias, and in ``[0, 4]`` the heading
    row's bias entry ``dt`` (:func:`phalanx.models.motion.motion_jacobians`; a test holds
    this copy to it)."""
    rows = np.zeros((2, 5))
    c = math.cos(xc[2])
    s = math.sin(xc[2])
    rows[0, 0] = 1.0
    rows[1, 1] = 1.0
    rows[0, 2] = -dt * speed * xc[3] * s
    rows[1, 2] = dt * speed * xc[3] * c
    rows[0, 3] = dt * speed * c
    rows[1, 3] = dt * speed * s
    rows[0, 4] = dt
    return rows


@njit(cache=True)
def error_analysis(  # noqa: PLR0913, PLR0912, PLR0915
    P, C, f_scale_col, f_bias_col, f_var, t_var, full,  # noqa: N803
    true_poses, true_scale, odometry, motion_rows,
    dep_step, dep_par, dep_ground, node_xy_slot,
    rng_step, rng_ca, rng_cb, rng_h, rng_d, rng_var, rng_var_true, rng_excess,
    anc_step, anc_col, anc_var,
    clone_steps, second_order, node_width=2, var_height=0.0, node_grad=None, rng_za=None,
    rng_zb=None, rng_hz=None, tgrid=None, tgeo=None,
):
    """Run both covariances over the drive.

    ``P``, ``C``: (cap, cap) initial covariances (zeros beyond the rover block); ``f_var``,
    ``t_var``: (3,) speed, turn-rate and bias-walk variances per step of the filter and of
    the truth; ``full``: the filter's augmentation; ``true_poses`` (K+1, 3), the
    linearization point; ``odometry`` (K, 4) the stream's odometry; ``motion_rows`` (K, 2,
    5) the truth's motion Jacobian rows per step on terrain (:func:`flat_motion_rows`;
    empty: flat); ``dep_par`` (D, 4) launch target range, azimuth and their variances,
    ``dep_ground`` (D, 5) a launch along the ground's reach and its derivatives w.r.t. the
    rover's x, y, the bearing and the range (:func:`~phalanx.estimators._ekf_kernels.
    ground_reach`; NaN: the flat launch), ``node_xy_slot`` (D, 2) the true landing of each
    slot; ranges as merged rows: state columns, the range's Jacobian at the truth ``rng_h``
    (R, 4) (w.r.t. end ``a``'s x, y, then end ``b``'s; 3-D on terrain), its true distance
    ``rng_d`` (R,), the filter's variance ``rng_var``, the truth's ``rng_var_true`` and mean
    excess ``rng_excess`` (an NLOS range's positive bias, :mod:`phalanx.simulation.truth`);
    anchors as state columns; ``second_order``: add the second-order terms (module
    docstring); ``tgrid``, ``tgeo``: the terrain of the motion step
    (:func:`~phalanx.estimators._ekf_kernels.ekf_predict`). Node heights as states
    (``node_width`` 3, on terrain): each node slot is ``x, y, z``; the filter appends and
    fixes heights as the EKF does (``ekf_append_height``, ``ekf_anchorize_height`` with
    ``var_height``), the truth's error by :func:`_map_height_error` with ``node_grad`` (D, 2)
    the map's gradient at each slot's true landing; a range row's height entries ``rng_hz``
    (R, 2) sit at columns ``rng_za``, ``rng_zb`` (R,) (-1: that end's height is the map's).
    Returns the true rover position covariance per step (K+1, 2, 2), the filter's (K+1, 2, 2),
    the clone covariance (2S, 2S), the clones' error mean by source (2S, 2 + D) and the final
    error mean by source (cap, 2 + D): source 0 the rover, 1 + i node slot i, the last the
    NLOS excess (a fixed bias, not a second-order one).
    """
    k_steps = odometry.shape[0]
    cap = P.shape[0]
    n_cl = 2 * clone_steps.shape[0]
    mc = n_cl  # X[:, mc + j]: the error mean from source j
    n_src = 2 + dep_step.shape[0]
    src_nlos = mc + n_src - 1
    n_x = n_cl + n_src
    X = np.zeros((cap, n_x))  # noqa: N806
    Cl = np.zeros((n_cl, n_cl))  # noqa: N806
    clone_mean = np.zeros((n_cl, n_src))
    true_cov = np.zeros((k_steps + 1, 2, 2))
    filt_cov = np.zeros((k_steps + 1, 2, 2))
    xf = np.zeros(cap)
    xc = np.zeros(cap)
    p = np.empty(cap)
    k = np.empty(cap)
    n = POSE_SCALE_BIAS
    di = 0
    ri = 0
    ai = 0
    qi = 0
    for step in range(k_steps + 1):
        if step > 0:
            o = odometry[step - 1]
            for xx in (xf, xc):
                xx[0] = true_poses[step - 1, 0]
                xx[1] = true_poses[step - 1, 1]
                xx[2] = true_poses[step - 1, 2]
                xx[3] = true_scale
                xx[4] = 0.0
            drift_x, drift_y = _motion_mean_drift(C, X[2, mc:].sum(), X[3, mc:].sum(), xc,
                                                  o[2], o[1])
            rows = motion_rows[step - 1] if motion_rows.shape[0] else \
                flat_motion_rows(xc, o[2], o[1])
            _predict_clones(X, n_x, rows)
            if second_order:
                X[0, mc] += drift_x
                X[1, mc] += drift_y
            ekf_predict(xf, P, n, 0, f_scale_col, f_bias_col, o[2], o[3], o[1],
                        f_var[0], f_var[1], f_var[2], -1, tgrid, tgeo)
            ekf_predict(xc, C, n, 0, 3, 4, o[2], o[3], o[1], t_var[0], t_var[1], t_var[2],
                        -1, tgrid, tgeo)
        for xx in (xf, xc):
            xx[0] = true_poses[step, 0]
            xx[1] = true_poses[step, 1]
            xx[2] = true_poses[step, 2]
        while di < dep_step.shape[0] and dep_step[di] == step:
            q = dep_par[di]
            gr = dep_ground[di]
            ground = not math.isnan(gr[0])
            rho = gr[0] if ground else q[0]
            bearing = true_poses[step, 2] + q[1]
            bc = math.cos(bearing)
            bs = math.sin(bearing)
            # the landing's Jacobian rows over (x, y, heading), as ekf_add_launched(_ground)
            g00, g01, g02 = 1.0, 0.0, -rho * bs
            g10, g11, g12 = 0.0, 1.0, rho * bc
            if ground:
                g00 += bc * gr[1]
                g01 = bc * gr[2]
                g02 += bc * gr[3]
                g10 = bs * gr[1]
                g11 += bs * gr[2]
                g12 += bs * gr[3]
            xy_col = n
            for i in range(n_x):
                X[n, i] = g00 * X[0, i] + g01 * X[1, i] + g02 * X[2, i]
                X[n + 1, i] = g10 * X[0, i] + g11 * X[1, i] + g12 * X[2, i]
            if second_order:  # exact Gaussian mean of the landing estimate's error, less
                m2 = X[2, mc:].sum()  # its linear part, from this node's own launch
                shrink_est = math.exp(-0.5 * C[2, 2])
                shrink_true = math.exp(-0.5 * q[3])
                X[n, mc + 1 + di] += rho * (math.cos(bearing + m2) * shrink_est
                                            - bc * shrink_true + bs * m2)
                X[n + 1, mc + 1 + di] += rho * (math.sin(bearing + m2) * shrink_est
                                                - bs * shrink_true - bc * m2)
            if ground:
                ekf_add_launched_ground(xf, P, n, 0, rho, q[1], gr[1], gr[2], gr[3], gr[4],
                                        q[2], q[3], full)
                n = ekf_add_launched_ground(xc, C, n, 0, rho, q[1], gr[1], gr[2], gr[3], gr[4],
                                            q[2], q[3], True)
            else:
                ekf_add_launched(xf, P, n, 0, q[0], q[1], q[2], q[3], full)
                n = ekf_add_launched(xc, C, n, 0, q[0], q[1], q[2], q[3], True)
            for xx in (xf, xc):
                xx[xy_col] = node_xy_slot[di, 0]
                xx[xy_col + 1] = node_xy_slot[di, 1]
            if tgrid is not None:  # (a flat compile prunes the branch on the type)
                if node_width == 3:
                    ekf_append_height(xf, P, n, tgrid, tgeo, var_height)
                    _map_height_error(C, X, n + 1, n_x, n, node_grad[di, 0], node_grad[di, 1])
                    n += 1
            di += 1
        while ri < rng_step.shape[0] and rng_step[ri] == step:
            ca = rng_ca[ri]
            cb = rng_cb[ri]
            h = rng_h[ri]
            d0 = rng_d[ri]
            var = rng_var[ri]
            var_true = rng_var_true[ri]
            excess = rng_excess[ri]
            za = -1 if rng_za is None else rng_za[ri]
            zb = -1 if rng_zb is None else rng_zb[ri]
            hz = h[:2] if rng_hz is None else rng_hz[ri]  # (unread where za, zb are -1)
            ri += 1
            if ca >= n or cb >= n or d0 < 1e-9:
                continue
            for i in range(n):
                p[i] = _row_times(P, i, ca, cb, h, za, zb, hz)
            s = _row_dot(p, ca, cb, h, za, zb, hz) + var
            if s <= _MIN_VARIANCE:
                continue
            for i in range(n):
                k[i] = p[i] / s
            q_mean, share_a = 0.0, 0.0
            if second_order:  # across the horizontal line of sight (h[0:2] lies along it)
                norm = math.sqrt(h[0] * h[0] + h[1] * h[1])
                if norm > 0.0:
                    q_mean, share_a = _range_second_order(C, ca, cb, h[0] / norm,
                                                          h[1] / norm, d0)
            _foreign_gain_update(C, X, n, n_x, ca, cb, h, za, zb, hz, k, var_true)
            src_a = mc + _source(ca, node_width)
            src_b = mc + _source(cb, node_width)
            for i in range(n):
                X[i, src_a] -= k[i] * q_mean * share_a
                X[i, src_b] -= k[i] * q_mean * (1.0 - share_a)
                X[i, src_nlos] += k[i] * excess  # a longer range pushes the estimates apart
            joseph_scalar_update(xf, P, n, p, s, 0.0)
        while ai < anc_step.shape[0] and anc_step[ai] == step:
            col = anc_col[ai]
            ekf_anchorize(xf, P, n, col, 0.0, 0.0, anc_var[ai])
            ekf_anchorize(xc, C, n, col, 0.0, 0.0, anc_var[ai])
            slot = (col - POSE_SCALE_BIAS) // node_width  # the fix moved x; linearize at
            for xx in (xf, xc):  # the truth
                xx[col] = node_xy_slot[slot, 0]
                xx[col + 1] = node_xy_slot[slot, 1]
            for i in range(n_x):
                X[col, i] = 0.0
                X[col + 1, i] = 0.0
            if tgrid is not None:
                if node_width == 3:  # the fix's height: the map's at the fixed x, y
                    ekf_anchorize_height(xf, P, n, col, tgrid, tgeo, anc_var[ai], var_height)
                    _map_height_error(C, X, n, n_x, col + 2, node_grad[slot, 0],
                                      node_grad[slot, 1])
            ai += 1
        for i in range(2):
            for j in range(2):
                true_cov[step, i, j] = C[i, j]
                filt_cov[step, i, j] = P[i, j]
        if qi < clone_steps.shape[0] and clone_steps[qi] == step:
            b = 2 * qi
            for i in range(2):
                for j in range(b):
                    Cl[b + i, j] = X[i, j]
                    Cl[j, b + i] = X[i, j]
                for j in range(2):
                    Cl[b + i, b + j] = C[i, j]
                for j in range(n_src):
                    clone_mean[b + i, j] = X[i, mc + j]
            for r in range(n):
                X[r, b] = C[r, 0]
                X[r, b + 1] = C[r, 1]
            qi += 1
    return true_cov, filt_cov, Cl, clone_mean, X[:, mc:].copy()
