"""Compiled EKF operations on a preallocated state ``x`` (cap,) and covariance ``P`` (cap, cap).

The live state is ``x[:n]``, ``P[:n, :n]``. Columns: one motion block per rover (rover ``i``
at ``base = i m``: ``x, y, heading``, then the odometry scale and the gyro bias when
estimated; ``m`` the motion block size), then calibration states if any (team block size
``r``), node slot ``c`` at ``r + 2c``. A single rover is the team of one (``base = 0``).
Everything outside the live block stays zero.

Why compiled, and why scalar by scalar: one range row touches only four state entries, so
``P h`` costs O(n) and the covariance update O(n^2); a Python loop over members and ranges
costs more than that arithmetic. The thesis' per-member stacked update is reproduced exactly
(up to rounding) by processing the member's ranges one at a time *at the linearization point
of the member's first range* (sequential processing of a linear measurement with diagonal
``R`` equals the batch update), and the NIS of the stack is the sum of the sequential
scalar ones. Each scalar covariance update is the Joseph form
``(I - k h) P (I - k h)^T + k r k^T``, expanded as ``P - k p^T - p k^T + s k k^T`` with
``p = P h^T``, written symmetrically.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phalanx.models._terrain_kernels import terrain_at  # the one compiled terrain lookup

_MIN_RANGE_M = 1e-9
_MIN_VARIANCE = 1e-12  # m^2: an innovation std below 1 micrometre carries no information


@njit(cache=True)
def ground_reach(grid, geo, px, py, bearing, range_m, samples_per_cell):
    """Horizontal reach (m) of a launch ``range_m`` along the ground from ``(px, py)`` toward
    ``bearing`` and its derivatives w.r.t. ``px``, ``py``, ``bearing`` and ``range_m``:
    :func:`phalanx.models.deployment.terrain_landing_point` (``along_ground``) and
    ``terrain_landing_jacobians`` inlined, with their sampling (``samples_per_cell`` per
    grid spacing, at least 100 over the range) and the linear interpolation of the arc
    length; held to them by ``tests/test_kernels_model.py``. Returns ``(reach, d_px, d_py,
    d_bearing, d_range)``."""
    if range_m <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 1.0
    c = math.cos(bearing)
    s = math.sin(bearing)
    step = min(min(geo[2], geo[3]) / samples_per_cell, range_m / 100.0)
    n = max(2, int(math.ceil(range_m / step)) + 1)
    ds = range_m / (n - 1)
    d_ds = 1.0 / (n - 1)
    arc = 0.0
    d_arc = np.zeros(4)  # d arc / d (px, py, bearing, range)
    h_prev, gx, gy, _ = terrain_at(grid, geo, px, py)
    dh_prev = np.array([gx, gy, 0.0, 0.0])
    dh = np.empty(4)
    d_seg = np.empty(4)
    for k in range(1, n):
        sk = k * ds if k < n - 1 else range_m
        h, gx, gy, _ = terrain_at(grid, geo, px + sk * c, py + sk * s)
        dh[0] = gx
        dh[1] = gy
        dh[2] = k * ds * (gy * c - gx * s)
        dh[3] = (gx * c + gy * s) * k * d_ds
        s_prev = (k - 1) * ds
        rise = h - h_prev
        seg = math.hypot(sk - s_prev, rise)
        for i in range(4):
            d_seg[i] = rise * (dh[i] - dh_prev[i]) / seg if seg > 0.0 else 0.0
        d_seg[3] += ds * d_ds / seg if seg > 0.0 else 0.0
        if arc + seg >= range_m:
            if seg <= 0.0:
                return s_prev, 0.0, 0.0, 0.0, (k - 1) * d_ds
            t = (range_m - arc) / seg
            out = np.empty(4)
            for i in range(4):
                d_t = ((1.0 if i == 3 else 0.0) - d_arc[i] - t * d_seg[i]) / seg
                out[i] = ds * d_t
            out[3] += (k - 1) * d_ds + t * d_ds
            return s_prev + t * (sk - s_prev), out[0], out[1], out[2], out[3]
        arc += seg
        for i in range(4):
            d_arc[i] += d_seg[i]
            dh_prev[i] = dh[i]
        h_prev = h
    return range_m, 0.0, 0.0, 0.0, 1.0


@njit(cache=True)
def ekf_predict(  # noqa: PLR0913
    x, P, n, base, scale_col, bias_col, speed, turn_rate, dt, var_speed, var_turn,  # noqa: N803
    var_bias_walk, turn_col=-1, tgrid=None, tgeo=None,
):
    """Unicycle step of the rover whose ``x, y, heading`` sit at ``base..base+2``, with
    ``P = F P F^T + G diag(var) G^T`` in O(n).

    ``scale_col``: column of that rover's odometry scale ``s`` (-1: none, ``s = 1``);
    ``bias_col``: column of its gyro bias ``b`` (-1: none), which random-walks with variance
    ``var_bias_walk`` per step; ``turn_col``: column of its turn scale ``k`` (-1: none,
    ``k = 1``). The heading moves by ``dt (k w + b)``
    (:func:`phalanx.models.motion.motion_step`).

    On terrain (``tgrid``, ``tgeo`` of :func:`terrain_at`; ``None``: flat, compiled without
    it) the speed is along the ground and the horizontal step is ``cos(pitch)`` of it
    (:func:`phalanx.models.motion.ground_motion_step` and ``ground_motion_jacobians``
    inlined): ``F`` gains the pitch's derivatives w.r.t. position and heading.
    """
    i0 = base
    i1 = base + 1
    i2 = base + 2
    c = math.cos(x[i2])
    s = math.sin(x[i2])
    has_scale = scale_col >= 0
    has_bias = bias_col >= 0
    has_turn = turn_col >= 0
    turn_scale = x[turn_col] if has_turn else 1.0
    dk = dt * turn_rate
    scale = x[scale_col] if has_scale else 1.0
    bias = x[bias_col] if has_bias else 0.0
    a0 = -dt * speed * scale * s
    a1 = dt * speed * scale * c
    b0 = dt * speed * c
    b1 = dt * speed * s
    cos_pitch = 1.0
    e00 = e01 = e10 = e11 = 0.0
    if tgrid is not None:
        # ground_cos_pitch: tan(pitch) = grad h . u, its derivatives through the twist
        _, gx, gy, twist = terrain_at(tgrid, tgeo, x[i0], x[i1])
        slope = gx * c + gy * s
        cos_pitch = 1.0 / math.sqrt(1.0 + slope * slope)
        dcos = -slope * cos_pitch * cos_pitch * cos_pitch
        dcos_dx = dcos * twist * s
        dcos_dy = dcos * twist * c
        dcos_dheading = dcos * (gy * c - gx * s)
        dist = dt * speed * scale
        a0 = dist * (c * dcos_dheading - s * cos_pitch)
        a1 = dist * (s * dcos_dheading + c * cos_pitch)
        b0 *= cos_pitch
        b1 *= cos_pitch
        e00 = dist * c * dcos_dx
        e01 = dist * c * dcos_dy
        e10 = dist * s * dcos_dx
        e11 = dist * s * dcos_dy
    # F P: rows 0 and 1 read the old row 2, so row 2 (which reads the bias row) goes last.
    for j in range(n):
        r0 = P[i0, j]
        r1 = P[i1, j]
        P[i0, j] += a0 * P[i2, j] + (b0 * P[scale_col, j] if has_scale else 0.0)
        P[i1, j] += a1 * P[i2, j] + (b1 * P[scale_col, j] if has_scale else 0.0)
        if tgrid is not None:
            P[i0, j] += e00 * r0 + e01 * r1
            P[i1, j] += e10 * r0 + e11 * r1
        if has_bias:
            P[i2, j] += dt * P[bias_col, j]
        if has_turn:
            P[i2, j] += dk * P[turn_col, j]
    # (F P) F^T: the same order over columns.
    for i in range(n):
        c0 = P[i, i0]
        c1 = P[i, i1]
        P[i, i0] += a0 * P[i, i2] + (b0 * P[i, scale_col] if has_scale else 0.0)
        P[i, i1] += a1 * P[i, i2] + (b1 * P[i, scale_col] if has_scale else 0.0)
        if tgrid is not None:
            P[i, i0] += e00 * c0 + e01 * c1
            P[i, i1] += e10 * c0 + e11 * c1
        if has_bias:
            P[i, i2] += dt * P[i, bias_col]
        if has_turn:
            P[i, i2] += dk * P[i, turn_col]
    for j in range(n):
        if j < i0 or j > i2:
            P[i0, j] = P[j, i0]
            P[i1, j] = P[j, i1]
            P[i2, j] = P[j, i2]
    P[i0, i2] = P[i2, i0]
    P[i1, i2] = P[i2, i1]
    q = dt * dt * var_speed
    if tgrid is not None:  # G's speed column is dt s cos(pitch) u
        q *= (scale * cos_pitch) ** 2
    P[i0, i0] += q * c * c
    P[i0, i1] += q * c * s
    P[i1, i0] = P[i0, i1]
    P[i1, i1] += q * s * s
    P[i2, i2] += dt * dt * var_turn
    if has_bias:
        P[bias_col, bias_col] += var_bias_walk
    x[i0] += dt * speed * scale * cos_pitch * c
    x[i1] += dt * speed * scale * cos_pitch * s
    x[i2] = (x[i2] + dt * (turn_scale * turn_rate + bias) + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def ekf_add_launched(x, P, n, base, range_m, azimuth, var_range, var_azimuth, full):  # noqa: N803
    """Append a node launched from the rover at ``base``; returns the new state size ``n + 2``.

    ``full``: ``P_new = G_x P G_x^T + J_l P_l J_l^T`` with cross-covariance ``G_x P``;
    otherwise thesis eq. (37): rover position block plus ``J_l P_l J_l^T``, no cross terms.
    """
    i0 = base
    i1 = base + 1
    i2 = base + 2
    bc = math.cos(x[i2] + azimuth)
    bs = math.sin(x[i2] + azimuth)
    g0 = -range_m * bs
    g1 = range_m * bc
    x[n] = x[i0] + range_m * bc
    x[n + 1] = x[i1] + range_m * bs
    rr = range_m * range_m * var_azimuth
    l00 = bc * bc * var_range + bs * bs * rr
    l01 = bc * bs * var_range - bs * bc * rr
    l11 = bs * bs * var_range + bc * bc * rr
    # G_x = [[1, 0, g0], [0, 1, g1]]: multiplying by exact ones and zeros keeps the flat
    # launch bit-identical to its own closed form
    return _append_launched_block(P, n, i0, i1, i2, 1.0, 0.0, g0, 0.0, 1.0, g1,
                                  l00, l01, l11, full)


@njit(cache=True)
def ekf_add_launched_ground(  # noqa: PLR0913
    x, P, n, base, reach, azimuth, d_px, d_py, d_bearing, d_range, var_range, var_azimuth,  # noqa: N803
    full,
):
    """:func:`ekf_add_launched` on terrain: the node lands ``reach`` (:func:`ground_reach`,
    with its derivatives ``d_*`` w.r.t. the rover's ``x``, ``y``, the bearing and the launch
    range) from the rover along ``heading + azimuth``. ``G_x`` (2, 3) and ``J_l`` (2, 2) are
    the analytic Jacobians of the landing point
    (:func:`phalanx.models.deployment.terrain_landing_jacobians`); ``full`` as there
    (otherwise the rover's position block plus ``J_l P_l J_l^T``). Returns ``n + 2``."""
    i0 = base
    i1 = base + 1
    i2 = base + 2
    bc = math.cos(x[i2] + azimuth)
    bs = math.sin(x[i2] + azimuth)
    # G_x rows over (x, y, heading); the heading enters through the bearing
    g00 = 1.0 + bc * d_px
    g01 = bc * d_py
    g02 = -reach * bs + bc * d_bearing
    g10 = bs * d_px
    g11 = 1.0 + bs * d_py
    g12 = reach * bc + bs * d_bearing
    # J_l columns over (range, azimuth): the azimuth column is G_x's heading column
    l00 = g02 * g02 * var_azimuth + bc * bc * d_range * d_range * var_range
    l01 = g02 * g12 * var_azimuth + bc * bs * d_range * d_range * var_range
    l11 = g12 * g12 * var_azimuth + bs * bs * d_range * d_range * var_range
    x[n] = x[i0] + reach * bc
    x[n + 1] = x[i1] + reach * bs
    return _append_launched_block(P, n, i0, i1, i2, g00, g01, g02, g10, g11, g12,
                                  l00, l01, l11, full)


@njit(cache=True)
def _append_launched_block(  # noqa: PLR0913
    P, n, i0, i1, i2, g00, g01, g02, g10, g11, g12, l00, l01, l11, full,  # noqa: N803
):
    """The covariance rows of a node appended at ``n``: ``G_x P`` (rows ``g``, over the
    rover's ``x, y, heading`` at ``i0..i2``) and ``G_x P G_x^T + L`` with ``L`` the launch
    noise block ``[[l00, l01], [l01, l11]]``; without ``full`` (thesis eq. 37) no cross
    terms and the rover's position block plus ``L``. Returns ``n + 2``."""
    if full:
        for j in range(n):
            P[n, j] = g00 * P[i0, j] + g01 * P[i1, j] + g02 * P[i2, j]
            P[n + 1, j] = g10 * P[i0, j] + g11 * P[i1, j] + g12 * P[i2, j]
            P[j, n] = P[n, j]
            P[j, n + 1] = P[n + 1, j]
        a00 = g00 * P[n, i0] + g01 * P[n, i1] + g02 * P[n, i2]
        a01 = g10 * P[n, i0] + g11 * P[n, i1] + g12 * P[n, i2]
        a11 = g10 * P[n + 1, i0] + g11 * P[n + 1, i1] + g12 * P[n + 1, i2]
    else:
        for j in range(n):
            P[n, j] = 0.0
            P[n + 1, j] = 0.0
            P[j, n] = 0.0
            P[j, n + 1] = 0.0
        a00 = P[i0, i0]
        a01 = P[i0, i1]
        a11 = P[i1, i1]
    P[n, n] = a00 + l00
    P[n, n + 1] = a01 + l01
    P[n + 1, n] = a01 + l01
    P[n + 1, n + 1] = a11 + l11
    return n + 2


@njit(cache=True)
def ekf_add_prior(x, P, n, px, py, cxx, cxy, cyy):  # noqa: N803
    """Append a node with an absolute prior, uncorrelated with the state; returns ``n + 2``."""
    x[n] = px
    x[n + 1] = py
    for j in range(n):
        P[n, j] = 0.0
        P[n + 1, j] = 0.0
        P[j, n] = 0.0
        P[j, n + 1] = 0.0
    P[n, n] = cxx
    P[n, n + 1] = cxy
    P[n + 1, n] = cxy
    P[n + 1, n + 1] = cyy
    return n + 2


@njit(cache=True)
def ekf_anchorize(x, P, n, col, px, py, var):  # noqa: N803
    """Replace a node's estimate by a fix; its correlations with the rest are removed."""
    x[col] = px
    x[col + 1] = py
    for j in range(n):
        P[col, j] = 0.0
        P[col + 1, j] = 0.0
        P[j, col] = 0.0
        P[j, col + 1] = 0.0
    P[col, col] = var
    P[col + 1, col + 1] = var


@njit(cache=True)
def ekf_append_height(x, P, n, tgrid, tgeo, var_height):  # noqa: N803
    """Append the height ``z = h(x, y)`` of the node whose ``x, y`` were just appended at
    ``n - 2, n - 1`` (node heights as states): its rows are ``g`` (the map's gradient at the
    node) times the node's ``x, y`` rows, its variance ``g C g^T + var_height`` with ``C``
    the node's position block: the linearization of ``z = h(L)`` chained through the
    landing (or the prior). Returns ``n + 1``.
    (:func:`phalanx.estimators.ekf.add_launched_node_3d` is the model's form; the tests
    hold the two together.)"""
    i0 = n - 2
    i1 = n - 1
    h, gx, gy, _ = terrain_at(tgrid, tgeo, x[i0], x[i1])
    x[n] = h
    for j in range(n):
        P[n, j] = gx * P[i0, j] + gy * P[i1, j]
        P[j, n] = P[n, j]
    P[n, n] = gx * P[n, i0] + gy * P[n, i1] + var_height
    return n + 1


@njit(cache=True)
def ekf_anchorize_height(x, P, n, col, tgrid, tgeo, var, var_height):  # noqa: N803
    """Node heights as states: after :func:`ekf_anchorize` of the node at ``col``, its
    height ``h(x, y)`` at the fix, ``var g g^T`` with the fix's ``x, y`` and ``var +
    var_height`` more of its own, uncorrelated with the rest."""
    h, gx, gy, _ = terrain_at(tgrid, tgeo, x[col], x[col + 1])
    z = col + 2
    x[z] = h
    for j in range(n):
        P[z, j] = 0.0
        P[j, z] = 0.0
    P[col, z] = P[z, col] = var * gx
    P[col + 1, z] = P[z, col + 1] = var * gy
    P[z, z] = var * (gx * gx + gy * gy) + var + var_height


@njit(cache=True)
def ekf_update_group(  # noqa: PLR0913
    x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, x_lin, p,  # noqa: N803
    dz_off=None, tgrid=None, tgeo=None, x_first=None, first_col=0, z_col=-1,
):
    """One member's stacked ranges, linearized at the state on entry.

    ``col_a``, ``col_b``: (m,) state columns of the two members of each range (-1 unknown);
    ``gate``: reject a range whose squared normalized innovation exceeds it (``inf``: never);
    ``huber_k``: Huber threshold on the normalized innovation (0: plain Gaussian);
    ``tukey_c``: Tukey biweight threshold (0: off; refused beyond it); ``cal``: column of the
    range calibration states ``b``, ``e`` (-1: none), for the model
    ``z = (1 + e) ||p_a - p_b|| + b`` (:mod:`phalanx.estimators.calibration`). Returns
    ``(nis, dof, used, rejected)``.

    3-D (:func:`phalanx.models.ranging.lifted_range`): ``dz_off`` (m,) the known height
    difference of each range's two antennas above the terrain (``None``: the flat 2-D model,
    compiled without any of this); ``tgrid`` (rows, cols) and ``tgeo`` ``(x0, y0, res)`` the
    terrain of :func:`terrain_at` (``None``: no terrain, heights are the offsets alone).
    The state stays horizontal: antennas at ``z = h(x, y) + a``.

    First-estimate Jacobians (``x_first`` (cap,), ``None``: off): a range between two
    nodes (both columns ``>= first_col``) takes its Jacobian row at the nodes' first
    estimates ``x_first`` (:func:`_pair_row`) and its predicted value at the current state.
    Two static nodes observe only their separation; relinearized at estimates that move
    (through the rover's ranges) the row turns, and repeated ranges of the pair then add
    information across the separation that the pair never measured: the filter grows
    overconfident and can diverge (docs/terrain.md "EKF divergence"). A fixed row keeps
    that pair's information along one direction (Huang, Mourikis & Roumeliotis 2008).

    Node heights as states (``z_col >= 0``, with ``dz_off``): a member whose column is at
    least ``z_col`` (a node) has its height at column ``+ 2`` (``x, y, z``) instead of the
    map's ground at its ``x, y``; the row gains ``dz / d`` there and loses that member's
    terrain-gradient terms (:func:`phalanx.models.ranging.member_range_jacobian` inlined).
    ``-1``: every height the map's (compiled and run as before).
    """
    for i in range(n):
        x_lin[i] = x[i]
    return ekf_update_group_at(
        x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, x_lin, p,
        dz_off, tgrid, tgeo, x_first, first_col, z_col,
    )


@njit(cache=True)
def ekf_update_group_at(  # noqa: PLR0913
    x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, x_lin, p,  # noqa: N803
    dz_off=None, tgrid=None, tgeo=None, x_first=None, first_col=0, z_col=-1,
):
    """:func:`ekf_update_group` linearized at a given ``x_lin`` (n,) instead of the entry state.

    The measurement is ``h(x_lin) + H(x_lin) (x - x_lin)``, so ``x_lin`` = entry state is the
    plain EKF and ``x_lin`` = the previous iterate is one Gauss-Newton step of the iterated
    EKF.
    """
    nis, dof, used, rejected, _ = ekf_update_group_loglik_at(
        x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, math.inf, x_lin, p,
        dz_off, tgrid, tgeo, x_first, first_col, z_col,
    )
    return nis, dof, used, rejected


@njit(cache=True)
def ekf_update_group_loglik(  # noqa: PLR0913
    x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, nu2_cap, x_lin, p  # noqa: N803
):
    """:func:`ekf_update_group` that also returns the group's innovation log-likelihood
    (fifth value), for weighting hypotheses (:mod:`phalanx.estimators.mhekf`).

    The log-likelihood is ``-0.5 sum(min(nu_k^2, nu2_cap) + log(2 pi s_k))`` over the
    sequential scalar innovations actually applied, which for a linear measurement equals
    the stacked ``log N(nu; 0, S)``; ``nu2_cap`` (``inf``: plain Gaussian) bounds what one
    range (an outlier) can take away from a hypothesis. A range refused by the gate or the
    Tukey weight is not applied but still counts (capped the same way), so that a wrong
    hypothesis cannot gain weight by refusing the ranges it cannot explain.
    """
    for i in range(n):
        x_lin[i] = x[i]
    return ekf_update_group_loglik_at(
        x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, nu2_cap, x_lin, p
    )


@njit(cache=True)
def ekf_update_group_loglik_at(  # noqa: PLR0913
    x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, nu2_cap, x_lin, p,  # noqa: N803
    dz_off=None, tgrid=None, tgeo=None, x_first=None, first_col=0, z_col=-1,
):
    """The one implementation behind :func:`ekf_update_group_at` and
    :func:`ekf_update_group_loglik`."""
    loglik = 0.0
    nis = 0.0
    dof = 0
    used = 0
    rejected = 0
    calibrated = cal >= 0
    bias = x_lin[cal] if calibrated else 0.0
    gain = 1.0 + x_lin[cal + 1] if calibrated else 1.0
    for k in range(z.shape[0]):
        ca = col_a[k]
        cb = col_b[k]
        if ca < 0 or cb < 0 or ca >= n or cb >= n:
            rejected += 1
            continue
        dx = x_lin[ca] - x_lin[cb]
        dy = x_lin[ca + 1] - x_lin[cb + 1]
        za = zb = -1
        wa = wb = 0.0
        if dz_off is None:
            d0 = math.sqrt(dx * dx + dy * dy)
        else:
            # member_range_jacobian inlined: dz = z(a) - z(b) + offset, z the map's ground
            # (gradient terms) or a height state (column + 2 of a node past z_col)
            za = ca + 2 if 0 <= z_col <= ca else -1
            zb = cb + 2 if 0 <= z_col <= cb else -1
            dz = dz_off[k]
            gax = gay = gbx = gby = 0.0
            ha = hb = 0.0
            if za >= 0:
                ha = x_lin[za]
            elif tgrid is not None:
                ha, gax, gay, _ = terrain_at(tgrid, tgeo, x_lin[ca], x_lin[ca + 1])
            if zb >= 0:
                hb = x_lin[zb]
            elif tgrid is not None:
                hb, gbx, gby, _ = terrain_at(tgrid, tgeo, x_lin[cb], x_lin[cb + 1])
            dz += ha - hb
            d0 = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d0 < _MIN_RANGE_M:
            rejected += 1
            continue
        if dz_off is None:  # the row is [u, -u]
            ux = gain * dx / d0
            uy = gain * dy / d0
            vx = -ux
            vy = -uy
        else:  # moving a member uphill raises its antenna: the gradient terms
            ux = gain * (dx + dz * gax) / d0
            uy = gain * (dy + dz * gay) / d0
            vx = -gain * (dx + dz * gbx) / d0
            vy = -gain * (dy + dz * gby) / d0
            if za >= 0:
                wa = gain * dz / d0
            if zb >= 0:
                wb = -gain * dz / d0
        if x_first is not None and ca >= first_col and cb >= first_col:
            if za >= 0 or zb >= 0:
                ux, uy, vx, vy, wa, wb = _pair_row_z(
                    x_first[ca], x_first[ca + 1], x_first[cb], x_first[cb + 1],
                    x_first[za] if za >= 0 else 0.0, za >= 0,
                    x_first[zb] if zb >= 0 else 0.0, zb >= 0,
                    dz_off[k], tgrid, tgeo, gain)
            else:
                ux, uy, vx, vy = _pair_row(
                    x_first[ca], x_first[ca + 1], x_first[cb], x_first[cb + 1],
                    0.0 if dz_off is None else dz_off[k], tgrid, tgeo, gain)
        if dz_off is None:
            predicted = (
                gain * d0
                + bias
                + ux * ((x[ca] - x_lin[ca]) - (x[cb] - x_lin[cb]))
                + uy * ((x[ca + 1] - x_lin[ca + 1]) - (x[cb + 1] - x_lin[cb + 1]))
            )
        else:
            predicted = (
                gain * d0
                + bias
                + ux * (x[ca] - x_lin[ca]) + vx * (x[cb] - x_lin[cb])
                + uy * (x[ca + 1] - x_lin[ca + 1]) + vy * (x[cb + 1] - x_lin[cb + 1])
            )
        if za >= 0:
            predicted += wa * (x[za] - x_lin[za])
        if zb >= 0:
            predicted += wb * (x[zb] - x_lin[zb])
        if calibrated:
            predicted += (x[cal] - x_lin[cal]) + d0 * (x[cal + 1] - x_lin[cal + 1])
        innovation = z[k] - predicted
        for i in range(n):  # P h^T from rows (P is symmetric): contiguous reads
            if dz_off is None:
                p[i] = ux * (P[ca, i] - P[cb, i]) + uy * (P[ca + 1, i] - P[cb + 1, i])
            else:
                p[i] = ux * P[ca, i] + vx * P[cb, i] + uy * P[ca + 1, i] + vy * P[cb + 1, i]
                if za >= 0:
                    p[i] += wa * P[za, i]
                if zb >= 0:
                    p[i] += wb * P[zb, i]
            if calibrated:
                p[i] += P[cal, i] + d0 * P[cal + 1, i]
        if dz_off is None:
            hph = ux * (p[ca] - p[cb]) + uy * (p[ca + 1] - p[cb + 1])
        else:
            hph = ux * p[ca] + vx * p[cb] + uy * p[ca + 1] + vy * p[cb + 1]
            if za >= 0:
                hph += wa * p[za]
            if zb >= 0:
                hph += wb * p[zb]
        if calibrated:
            hph += p[cal] + d0 * p[cal + 1]
        s = hph + var_range
        if s <= _MIN_VARIANCE:
            # Nothing uncertain along this row (noise-free data): the update is a no-op.
            used += 1
            continue
        nu2 = innovation * innovation / s
        if nu2 > gate or (tukey_c > 0.0 and nu2 >= tukey_c * tukey_c):
            # refused, yet it still tells against this linearization point: a hypothesis
            # must not gain weight by refusing what it cannot explain
            loglik -= 0.5 * (min(nu2, nu2_cap) + math.log(2.0 * math.pi * s))
            rejected += 1
            continue
        nis += nu2
        dof += 1
        used += 1
        loglik -= 0.5 * (min(nu2, nu2_cap) + math.log(2.0 * math.pi * s))
        if huber_k > 0.0 and nu2 > huber_k * huber_k:
            s = hph + var_range * math.sqrt(nu2) / huber_k
        elif tukey_c > 0.0:
            w = 1.0 - nu2 / (tukey_c * tukey_c)
            s = hph + var_range / (w * w)
        joseph_scalar_update(x, P, n, p, s, innovation)
    x[2] = (x[2] + math.pi) % (2.0 * math.pi) - math.pi
    return nis, dof, used, rejected, loglik


@njit(cache=True)
def _pair_row(xa, ya, xb, yb, dz_off, tgrid, tgeo, gain):
    """The range row ``(ux, uy, vx, vy)`` (w.r.t. member a's and member b's ``x, y``) of
    :func:`phalanx.models.ranging.lifted_range_jacobian` at the given positions, times
    ``gain``; ``dz_off`` the antennas' known height difference (0 flat), ``tgrid``
    ``None`` without a terrain (then ``v = -u``). Zero where the members coincide."""
    dx = xa - xb
    dy = ya - yb
    dz = dz_off
    gax = gay = gbx = gby = 0.0
    if tgrid is not None:
        ha, gax, gay, _ = terrain_at(tgrid, tgeo, xa, ya)
        hb, gbx, gby, _ = terrain_at(tgrid, tgeo, xb, yb)
        dz += ha - hb
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d < _MIN_RANGE_M:
        return 0.0, 0.0, 0.0, 0.0
    return (gain * (dx + dz * gax) / d, gain * (dy + dz * gay) / d,
            -gain * (dx + dz * gbx) / d, -gain * (dy + dz * gby) / d)


@njit(cache=True)
def _pair_row_z(xa, ya, xb, yb, za, a_has_z, zb, b_has_z, dz_off, tgrid, tgeo, gain):
    """:func:`_pair_row` with node heights as states: ``(ux, uy, vx, vy, wa, wb)``, ``wa``
    and ``wb`` w.r.t. the heights ``za``, ``zb`` of the members that have one (``*_has_z``;
    the others' heights the map's, with its gradient terms):
    :func:`phalanx.models.ranging.member_range_jacobian` times ``gain``."""
    dx = xa - xb
    dy = ya - yb
    gax = gay = gbx = gby = 0.0
    ha = za
    hb = zb
    if not a_has_z:
        ha = 0.0
        if tgrid is not None:
            ha, gax, gay, _ = terrain_at(tgrid, tgeo, xa, ya)
    if not b_has_z:
        hb = 0.0
        if tgrid is not None:
            hb, gbx, gby, _ = terrain_at(tgrid, tgeo, xb, yb)
    dz = dz_off + (ha - hb)
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d < _MIN_RANGE_M:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return (gain * (dx + dz * gax) / d, gain * (dy + dz * gay) / d,
            -gain * (dx + dz * gbx) / d, -gain * (dy + dz * gby) / d,
            gain * dz / d if a_has_z else 0.0, -gain * dz / d if b_has_z else 0.0)


@njit(cache=True)
def joseph_scalar_update(x, P, n, p, s, innovation):  # noqa: N803
    """Apply one scalar measurement: ``x += k y`` and the Joseph form
    ``P <- (I - k h) P (I - k h)^T + k r k^T`` with ``p = P h^T``, ``s = h P h^T + r``,
    ``k = p / s``, expanded as ``P - (k p^T + p k^T) + s k k^T``.

    Every entry is computed from the same operands in the same order as its mirror, so a
    symmetric ``P`` stays exactly symmetric; the full rows are updated (contiguous, SIMD)
    rather than one triangle.
    """
    inv_s = 1.0 / s
    for i in range(n):
        x[i] += p[i] * inv_s * innovation
    for i in range(n):
        pi = p[i]
        ki = pi * inv_s
        for j in range(n):
            kj = p[j] * inv_s
            P[i, j] = P[i, j] - (ki * p[j] + pi * kj) + s * (ki * kj)


@njit(cache=True)
def ekf_iterated_update_group(  # noqa: PLR0913
    x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, iterations,  # noqa: N803
    x_lin, p, x0, P0, dz_off=None, tgrid=None, tgeo=None, x_first=None, first_col=0,  # noqa: N803
    z_col=-1,
):
    """Iterated EKF (Gauss-Newton) update of one member's stacked ranges.

    Iteration 1 is :func:`ekf_update_group`; each further one restarts from the prior
    ``(x, P)`` on entry, linearized at the previous iterate. ``x0`` (cap,) and ``P0``
    (cap, cap) are scratch; ``dz_off``, ``tgrid``, ``tgeo``, ``x_first``, ``first_col`` as
    in :func:`ekf_update_group`.
    Returns the NIS and dof of the first pass (the innovation at the prior) and the
    used/rejected counts of the last.
    """
    for i in range(n):
        x0[i] = x[i]
        x_lin[i] = x[i]
        for j in range(n):
            P0[i, j] = P[i, j]
    nis, dof, used, rejected = ekf_update_group_at(
        x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, x_lin, p,
        dz_off, tgrid, tgeo, x_first, first_col, z_col,
    )
    for _ in range(1, iterations):
        for i in range(n):
            x_lin[i] = x[i]
            x[i] = x0[i]
            for j in range(n):
                P[i, j] = P0[i, j]
        _, _, used, rejected = ekf_update_group_at(
            x, P, n, col_a, col_b, z, var_range, gate, huber_k, tukey_c, cal, x_lin, p,
            dz_off, tgrid, tgeo, x_first, first_col, z_col,
        )
    return nis, dof, used, rejected


@njit(cache=True)
def ekf_run(  # noqa: PLR0913
    x, P, n, motion_size, scale_off, bias_off, turn_off, odometry, odo_rover, odo_var,  # noqa: N803
    n_rovers,
    dep_step, dep_kind, dep_par, dep_rover, full,
    grp_step, grp_start, grp_stop, grp_var, col_a, col_b, z, gate, huber_k, tukey_c, cal,
    anc_step, anc_col, anc_xy, anc_var, dz_off=None, tgrid=None, tgeo=None,
    launch_samples=4.0, x_first=None, first_col=0, node_width=2, var_height=0.0, z_col=-1,
):
    """A whole stream; see :mod:`phalanx.events` for the order within a step.

    ``grp_var`` (G,): the range variance of each group. Rover ``i``'s motion block starts
    at ``i * motion_size``; its scale, gyro bias and turn scale sit at ``scale_off``,
    ``bias_off`` and ``turn_off`` inside it (-1: not estimated). ``odo_rover`` (K,) is the
    rover each odometry row moves and ``odo_var`` (K, 3) the speed, turn-rate and bias-walk
    variances of each row (motion-scaled: :func:`phalanx.models.motion.input_variances`);
    ``n_rovers`` the team size. ``dep_kind`` 0: launched by rover ``dep_rover``,
    ``dep_par`` = (range, azimuth, var_range, var_azimuth, 0); 1: prior, ``dep_par`` =
    (x, y, cxx, cxy, cyy). Returns every rover's trajectory (K+1, R, 3), its covariance
    (K+1, R, 3, 3), per-group NIS and dof (G,), the final size ``n`` and the counts of
    ranges used and rejected. ``dz_off`` (R,), ``tgrid``, ``tgeo``: the 3-D range model of
    :func:`ekf_update_group` (``None``: flat), the ground motion of :func:`ekf_predict`
    and launches along the ground (:func:`ground_reach`, ``launch_samples`` per cell).
    ``x_first`` (cap,), ``first_col``: first-estimate Jacobians of node-node ranges
    (:func:`ekf_update_group`; ``None``: off); a node's first estimate is its mean when it
    enters the state, reset by an anchor fix. ``node_width`` 3 (node heights as states, on
    terrain only): every node gets its height ``z = h(x, y)`` after its ``x, y``
    (:func:`ekf_append_height`, ``var_height`` added), ranges take it from the state
    (``z_col`` of :func:`ekf_update_group`), an anchor fix sets it
    (:func:`ekf_anchorize_height`); ``z_col`` the first node column (:func:`ekf_update_group`).
    """
    k_steps = odometry.shape[0]
    traj = np.zeros((k_steps + 1, n_rovers, 3))
    traj_cov = np.zeros((k_steps + 1, n_rovers, 3, 3))
    n_groups = grp_step.shape[0]
    nis = np.zeros(n_groups)
    dof = np.zeros(n_groups)
    x_lin = np.empty(x.shape[0])
    p = np.empty(x.shape[0])
    di = 0
    gi = 0
    ai = 0
    used = 0
    rejected = 0
    for step in range(k_steps + 1):
        if step > 0:
            o = odometry[step - 1]
            r = odo_rover[step - 1]
            base = r * motion_size
            ekf_predict(
                x, P, n, base, base + scale_off if scale_off >= 0 else -1,
                base + bias_off if bias_off >= 0 else -1, o[2], o[3], o[1],
                odo_var[step - 1, 0], odo_var[step - 1, 1], odo_var[step - 1, 2],
                base + turn_off if turn_off >= 0 else -1, tgrid, tgeo,
            )
        while di < dep_step.shape[0] and dep_step[di] == step:
            q = dep_par[di]
            if dep_kind[di] == 0:
                base = dep_rover[di] * motion_size
                if tgrid is not None and q[0] > 0.0:
                    # on terrain: the launch lands its range along the ground (the map)
                    reach, d_px, d_py, d_b, d_r = ground_reach(
                        tgrid, tgeo, x[base], x[base + 1], x[base + 2] + q[1], q[0],
                        launch_samples)
                    n = ekf_add_launched_ground(x, P, n, base, reach, q[1], d_px, d_py, d_b,
                                                d_r, q[2], q[3], full)
                else:
                    n = ekf_add_launched(x, P, n, base, q[0], q[1], q[2], q[3], full)
            else:
                n = ekf_add_prior(x, P, n, q[0], q[1], q[2], q[3], q[4])
            if tgrid is not None:  # (a flat compile prunes the branch on the type)
                if node_width == 3:
                    n = ekf_append_height(x, P, n, tgrid, tgeo, var_height)
            if x_first is not None:
                for i in range(n - node_width, n):
                    x_first[i] = x[i]
            di += 1
        while gi < n_groups and grp_step[gi] == step:
            lo = grp_start[gi]
            hi = grp_stop[gi]
            if dz_off is None:
                g_nis, g_dof, g_used, g_rej = ekf_update_group(
                    x, P, n, col_a[lo:hi], col_b[lo:hi], z[lo:hi], grp_var[gi], gate, huber_k,
                    tukey_c, cal, x_lin, p, None, None, None, x_first, first_col,
                )
            else:
                g_nis, g_dof, g_used, g_rej = ekf_update_group(
                    x, P, n, col_a[lo:hi], col_b[lo:hi], z[lo:hi], grp_var[gi], gate, huber_k,
                    tukey_c, cal, x_lin, p, dz_off[lo:hi], tgrid, tgeo, x_first, first_col,
                    z_col,
                )
            nis[gi] = g_nis
            dof[gi] = g_dof
            used += g_used
            rejected += g_rej
            gi += 1
        while ai < anc_step.shape[0] and anc_step[ai] == step:
            ekf_anchorize(x, P, n, anc_col[ai], anc_xy[ai, 0], anc_xy[ai, 1], anc_var[ai])
            if tgrid is not None:
                if node_width == 3:
                    ekf_anchorize_height(x, P, n, anc_col[ai], tgrid, tgeo, anc_var[ai],
                                         var_height)
            if x_first is not None:
                for i in range(anc_col[ai], anc_col[ai] + node_width):
                    x_first[i] = x[i]
            ai += 1
        for r in range(n_rovers):
            base = r * motion_size
            # an update wraps rover 0's heading only; the others are wrapped here
            if x[base + 2] >= math.pi or x[base + 2] < -math.pi:
                x[base + 2] = (x[base + 2] + math.pi) % (2.0 * math.pi) - math.pi
            for i in range(3):
                traj[step, r, i] = x[base + i]
                for j in range(3):
                    traj_cov[step, r, i, j] = P[base + i, base + j]
    return traj, traj_cov, nis, dof, n, used, rejected
