"""The compiled EKF kernels inline the model for speed; these tests hold them to the model
functions of :mod:`phalanx.models` on random states."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from phalanx.estimators import _ekf_kernels as kern
from phalanx.models.angles import wrap_angle
from phalanx.models.deployment import landing_jacobians, landing_point
from phalanx.models.motion import motion_jacobians, motion_step
from phalanx.models.ranging import calibrated_range_jacobian

N_TRIALS = 25


def _random_state(rng, sigma_scale, sigma_bias, calibration, n_nodes):
    """A random state (x, P) in the EKF's layout: pose, scale, bias, calibration, nodes."""
    scale_col = 3 if sigma_scale is not None else -1
    bias_col = 3 + (scale_col >= 0) if sigma_bias is not None else -1
    motion = 3 + (scale_col >= 0) + (bias_col >= 0)
    cal = motion if calibration is not None else -1
    rover_size = motion + (2 if calibration is not None else 0)
    n = rover_size + 2 * n_nodes
    cap = n + 4
    x = np.zeros(cap)
    x[:n] = rng.normal(0.0, 10.0, n)
    x[2] = rng.uniform(-np.pi, np.pi)
    if scale_col >= 0:
        x[scale_col] = 1.0 + rng.normal(0.0, 0.05)
    if bias_col >= 0:
        x[bias_col] = rng.normal(0.0, 1e-3)
    a = rng.normal(size=(n, n))
    P = np.zeros((cap, cap))  # noqa: N806
    P[:n, :n] = a @ a.T / n + 0.1 * np.eye(n)
    return SimpleNamespace(x=x, P=P, n=n, scale_col=scale_col, bias_col=bias_col,
                           calibration_col=cal, column=lambda j: rover_size + 2 * j,
                           x_lin=np.empty(cap), p=np.empty(cap))


@pytest.mark.parametrize("layout", [(None, None), (0.05, None), (0.05, 1e-3), (None, 1e-3)])
def test_predict_kernel_is_the_motion_model(layout):
    """``ekf_predict`` = ``motion_step`` and ``F P F^T + G Q G^T`` from ``motion_jacobians``
    (the gyro bias entering as ``theta += dt b`` and walking)."""
    rng = np.random.default_rng(1)
    for _ in range(N_TRIALS):
        st = _random_state(rng, *layout, None, 3)
        n, sc, bc = st.n, st.scale_col, st.bias_col
        v, w, dt = rng.uniform(0, 1), rng.normal(0, 0.1), rng.uniform(0.1, 2)
        var_v, var_w, var_b = rng.uniform(1e-4, 1e-2, 3) * [1, 1, bc >= 0]
        x0, p0 = st.x[:n].copy(), st.P[:n, :n].copy()
        rover = x0[[0, 1, 2] + ([sc] if sc >= 0 else [])]
        bias = x0[bc] if bc >= 0 else 0.0
        expected = motion_step(rover, v, w + bias, dt)
        jac_f, jac_g = motion_jacobians(rover, v, dt)
        cols = [0, 1, 2] + ([sc] if sc >= 0 else [])
        f = np.eye(n)
        f[np.ix_(cols, cols)] = jac_f
        g = np.zeros((n, 2))
        g[cols] = jac_g
        if bc >= 0:
            f[2, bc] = dt
        q = g @ np.diag([var_v, var_w]) @ g.T
        if bc >= 0:
            q[bc, bc] += var_b
        kern.ekf_predict(st.x, st.P, n, 0, sc, bc, v, w, dt, var_v, var_w, var_b)
        np.testing.assert_allclose(st.x[:2], expected[:2], rtol=0, atol=1e-12)
        assert abs(wrap_angle(st.x[2] - expected[2])) < 1e-12
        np.testing.assert_allclose(st.P[:n, :n], f @ p0 @ f.T + q, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("full", [True, False])
def test_launch_kernel_is_the_landing_model(full):
    """``ekf_add_launched`` = ``landing_point`` with ``P_new = G_x P G_x^T + J_l P_l J_l^T``
    and cross-covariance ``G_x P`` (``landing_jacobians``); thesis eq. (37) without them."""
    rng = np.random.default_rng(2)
    for _ in range(N_TRIALS):
        st = _random_state(rng, 0.05, None, None, 2)
        n = st.n
        x0, p0 = st.x[:n].copy(), st.P[:n, :n].copy()
        rho, beta = rng.uniform(0, 40), rng.uniform(-np.pi, np.pi)
        var_r, var_b = rng.uniform(0.1, 4), rng.uniform(1e-4, 1e-2)
        n_new = kern.ekf_add_launched(st.x, st.P, n, 0, rho, beta, var_r, var_b, full)
        jac_pose, jac_launch = landing_jacobians(x0[:3], rho, beta)
        launch = jac_launch @ np.diag([var_r, var_b]) @ jac_launch.T
        cross = jac_pose @ p0[:3, :] if full else np.zeros((2, n))
        block = (cross[:, :3] @ jac_pose.T if full else p0[:2, :2]) + launch
        assert n_new == n + 2
        np.testing.assert_allclose(st.x[n:n_new], landing_point(x0[:3], rho, beta), atol=1e-12)
        np.testing.assert_allclose(st.P[n:n_new, :n], cross, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(st.P[:n, n:n_new], cross.T, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(st.P[n:n_new, n:n_new], block, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("calibrated", [False, True])
def test_range_kernel_is_the_stacked_update_of_the_range_model(calibrated):
    """``ekf_update_group`` = the thesis' stacked Joseph update of one member's ranges with
    ``H`` from the range model's Jacobian at the entry state, and the stack's NIS."""
    rng = np.random.default_rng(3)
    for _ in range(N_TRIALS):
        st = _random_state(rng, 0.05, None, (0.5, 0.01) if calibrated else None, 4)
        n, cal = st.n, st.calibration_col
        if calibrated:
            st.x[cal], st.x[cal + 1] = rng.normal(0, 0.3), rng.normal(0, 0.01)
        others = np.array([0, 1, 3])
        col_a = np.zeros(3, dtype=np.int64)
        col_b = np.array([st.column(int(o)) for o in others], dtype=np.int64)
        x0, p0 = st.x[:n].copy(), st.P[:n, :n].copy()
        h = np.zeros((3, n))
        pred = np.zeros(3)
        for i, cb in enumerate(col_b):
            b0, e0 = (x0[cal], x0[cal + 1]) if calibrated else (0.0, 0.0)
            pred[i], jac = calibrated_range_jacobian(x0[0:2], x0[cb:cb + 2], b0, e0)
            h[i, 0:2], h[i, cb:cb + 2] = jac[:2], jac[2:4]
            if calibrated:
                h[i, cal:cal + 2] = jac[4:]
        var = 0.04
        z = pred + rng.normal(0, 0.3, 3)
        s = h @ p0 @ h.T + var * np.eye(3)
        k = p0 @ h.T @ np.linalg.inv(s)
        nu = z - pred
        ikh = np.eye(n) - k @ h
        nis, dof, used, rejected = kern.ekf_update_group(
            st.x, st.P, n, col_a, col_b, z, var, np.inf, 0.0, 0.0, cal, st.x_lin, st.p)
        assert (dof, used, rejected) == (3, 3, 0)
        expected_x = x0 + k @ nu
        expected_x[2] = wrap_angle(expected_x[2])
        np.testing.assert_allclose(st.x[:n], expected_x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(st.P[:n, :n], ikh @ p0 @ ikh.T + var * k @ k.T, rtol=1e-9,
                                   atol=1e-9)
        assert nis == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-9)


# --- 3-D: the terrain, the ground motion step and the lifted range model -------------------

def _rough_terrain(seed=7):
    from phalanx.models.terrain import rough

    return rough(np.random.default_rng(seed), (-40.0, 40.0, -35.0, 45.0), 2.0, 2.0, 6.0)


def test_terrain_kernel_is_the_terrain_model():
    """``terrain_at`` = ``Terrain.height``, ``gradient`` and the twist of ``hessian``, inside
    the grid and off it (where the edge value holds)."""
    from phalanx.estimators.ekf import kernel_terrain

    terrain = _rough_terrain()
    grid, geo = kernel_terrain(terrain)
    pts = np.random.default_rng(4).uniform(-50.0, 55.0, size=(400, 2))
    got = np.array([kern.terrain_at(grid, geo, px, py) for px, py in pts])
    np.testing.assert_allclose(got[:, 0], terrain.height(pts), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 1:3], terrain.gradient(pts), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 3], terrain.hessian(pts)[:, 0, 1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("with_scale", [False, True])
def test_ground_predict_kernel_is_the_ground_motion_model(with_scale):
    """``ekf_predict`` on terrain = ``ground_motion_step`` and ``F P F^T + G Q G^T`` from
    ``ground_motion_jacobians`` (the pitch's derivatives w.r.t. position and heading)."""
    from phalanx.estimators.ekf import kernel_terrain
    from phalanx.models.motion import ground_motion_jacobians, ground_motion_step

    terrain = _rough_terrain()
    tgrid, tgeo = kernel_terrain(terrain)
    rng = np.random.default_rng(5)
    for _ in range(N_TRIALS):
        st = _random_state(rng, 0.05 if with_scale else None, None, None, 3)
        n, sc = st.n, st.scale_col
        v, w, dt = rng.uniform(0, 1), rng.normal(0, 0.1), rng.uniform(0.1, 2)
        var_v, var_w = rng.uniform(1e-4, 1e-2, 2)
        x0, p0 = st.x[:n].copy(), st.P[:n, :n].copy()
        cols = [0, 1, 2] + ([sc] if sc >= 0 else [])
        expected = ground_motion_step(x0[cols], v, w, dt, terrain)
        jac_f, jac_g = ground_motion_jacobians(x0[cols], v, dt, terrain)
        f = np.eye(n)
        f[np.ix_(cols, cols)] = jac_f
        g = np.zeros((n, 2))
        g[cols] = jac_g
        q = g @ np.diag([var_v, var_w]) @ g.T
        kern.ekf_predict(st.x, st.P, n, 0, sc, -1, v, w, dt, var_v, var_w, 0.0, -1,
                         tgrid, tgeo)
        np.testing.assert_allclose(st.x[:2], expected[:2], rtol=0, atol=1e-12)
        assert abs(wrap_angle(st.x[2] - expected[2])) < 1e-12
        np.testing.assert_allclose(st.P[:n, :n], f @ p0 @ f.T + q, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize(("on_terrain", "calibrated"), [(True, False), (False, False),
                                                       (True, True)])
def test_range_kernel_3d_is_the_stacked_update_of_the_lifted_model(on_terrain, calibrated):
    """``ekf_update_group`` with heights = the stacked Joseph update with ``H`` from
    ``lifted_range_jacobian`` (terrain-gradient terms, known antenna offsets) at the entry
    state, and the stack's NIS."""
    from phalanx.estimators.ekf import kernel_terrain
    from phalanx.models.ranging import lifted_range_jacobian

    terrain = _rough_terrain() if on_terrain else None
    extra = kernel_terrain(terrain)
    rng = np.random.default_rng(6)
    for _ in range(N_TRIALS):
        st = _random_state(rng, 0.05, None, (0.5, 0.01) if calibrated else None, 4)
        n, cal = st.n, st.calibration_col
        if calibrated:
            st.x[cal], st.x[cal + 1] = rng.normal(0, 0.3), rng.normal(0, 0.01)
        b0, e0 = (st.x[cal], st.x[cal + 1]) if calibrated else (0.0, 0.0)
        col_a = np.array([0, 0, st.column(2)], dtype=np.int64)
        col_b = np.array([st.column(0), st.column(1), st.column(3)], dtype=np.int64)
        dz_off = rng.normal(0.0, 3.0, 3)
        x0, p0 = st.x[:n].copy(), st.P[:n, :n].copy()
        h = np.zeros((3, n))
        pred = np.zeros(3)
        for i, (ca, cb) in enumerate(zip(col_a, col_b, strict=True)):
            d, ja, jb = lifted_range_jacobian(x0[ca:ca + 2], x0[cb:cb + 2], dz_off[i], terrain)
            pred[i] = (1.0 + e0) * d + b0
            h[i, ca:ca + 2] += (1.0 + e0) * ja
            h[i, cb:cb + 2] += (1.0 + e0) * jb
            if calibrated:
                h[i, cal:cal + 2] = [1.0, d]
        var = 0.04
        z = pred + rng.normal(0, 0.3, 3)
        s = h @ p0 @ h.T + var * np.eye(3)
        k = p0 @ h.T @ np.linalg.inv(s)
        nu = z - pred
        ikh = np.eye(n) - k @ h
        nis, dof, used, rejected = kern.ekf_update_group(
            st.x, st.P, n, col_a, col_b, z, var, np.inf, 0.0, 0.0, cal, st.x_lin, st.p,
            dz_off, *extra)
        assert (dof, used, rejected) == (3, 3, 0)
        expected_x = x0 + k @ nu
        expected_x[2] = wrap_angle(expected_x[2])
        np.testing.assert_allclose(st.x[:n], expected_x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(st.P[:n, :n], ikh @ p0 @ ikh.T + var * k @ k.T, rtol=1e-9,
                                   atol=1e-9)
        assert nis == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-9)


def test_ground_reach_kernel_is_the_along_ground_landing():
    """``ground_reach`` = the horizontal distance to ``terrain_landing_point`` (along the
    ground) on a rough terrain, for random starts, bearings and ranges."""
    from phalanx.estimators.ekf import kernel_terrain
    from phalanx.models.deployment import LAUNCH_SAMPLES_PER_CELL, terrain_landing_point

    terrain = _rough_terrain()
    grid, geo = kernel_terrain(terrain)
    rng = np.random.default_rng(8)
    for _ in range(40):
        start = rng.uniform(-30.0, 30.0, 2)
        bearing, rho = rng.uniform(-np.pi, np.pi), rng.uniform(0.5, 40.0)
        land = terrain_landing_point(start, bearing, rho, terrain)
        got = kern.ground_reach(grid, geo, start[0], start[1], bearing, rho,
                                float(LAUNCH_SAMPLES_PER_CELL))
        assert got[0] == pytest.approx(float(np.hypot(*(land - start))), abs=1e-9)


def test_ground_launch_kernels_are_the_landing_jacobians():
    """``ground_reach``'s derivatives and ``ekf_add_launched_ground`` = the landing point
    and ``G_x P G_x^T + J_l P_l J_l^T`` (with the cross-covariance ``G_x P``; thesis mode:
    the position block, no cross terms) from ``terrain_landing_jacobians`` on a rough
    terrain, for random states, launches and both augmentations."""
    from phalanx.estimators.ekf import kernel_terrain
    from phalanx.models.deployment import LAUNCH_SAMPLES_PER_CELL, terrain_landing_jacobians

    terrain = _rough_terrain()
    grid, geo = kernel_terrain(terrain)
    rng = np.random.default_rng(9)
    for trial in range(N_TRIALS):
        full = bool(trial % 2)
        st = _random_state(rng, 0.05, None, None, 2)
        n = st.n
        st.x[:2] = rng.uniform(-20.0, 20.0, 2)
        rho, beta = rng.uniform(2.0, 30.0), rng.uniform(-np.pi, np.pi)
        var_r, var_b = (0.1 * rho) ** 2, np.radians(5.0) ** 2
        x0, p0 = st.x[:n].copy(), st.P[:n, :n].copy()
        land, j_pos, j_bearing, j_range = terrain_landing_jacobians(
            x0[:2], x0[2] + beta, rho, terrain)
        reach, *d_reach = kern.ground_reach(grid, geo, x0[0], x0[1], x0[2] + beta, rho,
                                            float(LAUNCH_SAMPLES_PER_CELL))
        assert kern.ekf_add_launched_ground(st.x, st.P, n, 0, reach, beta, *d_reach, var_r,
                                            var_b, full) == n + 2
        g = np.zeros((2, n))
        g[:, :2], g[:, 2] = j_pos, j_bearing
        jac_l = np.column_stack([j_range, j_bearing])
        launch = jac_l @ np.diag([var_r, var_b]) @ jac_l.T
        np.testing.assert_allclose(st.x[n:n + 2], land, rtol=0, atol=1e-9)
        block = g @ p0 @ g.T if full else p0[:2, :2]
        np.testing.assert_allclose(st.P[n:n + 2, n:n + 2], block + launch, rtol=1e-9,
                                   atol=1e-9)
        cross = g @ p0 if full else np.zeros((2, n))
        np.testing.assert_allclose(st.P[n:n + 2, :n], cross, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(st.P[:n, n:n + 2], st.P[n:n + 2, :n].T)
