"""Model Jacobians against central differences, and the compiled EKF kernels against a dense
NumPy implementation of the thesis equations."""

import numpy as np
import pytest
import reference_ekf as ref

from phalanx.estimators import _ekf_kernels as kern
from phalanx.models.deployment import landing_jacobians, landing_point
from phalanx.models.motion import motion_jacobians, motion_step
from phalanx.models.numerical import numerical_jacobian
from phalanx.models.ranging import range_between, range_jacobian


@pytest.mark.parametrize("rover", [np.array([1.0, -2.0, 0.7]), np.array([1.0, -2.0, 2.9, 1.04])])
def test_motion_jacobians_match_finite_differences(rover):
    """F and G of the unicycle step (with and without scale state) match central differences."""
    speed, turn, dt = 0.3, 0.05, 1.5
    jf, jg = motion_jacobians(rover, speed, dt)
    num_f = numerical_jacobian(lambda r: motion_step(r, speed, turn, dt), rover)
    np.testing.assert_allclose(jf, num_f, atol=1e-8)

    def with_noise(u):
        out = motion_step(rover, speed + u[0], turn + u[1], dt)
        if rover.shape[0] == 4:  # additive speed noise is not scaled by the scale state
            out[:2] -= dt * u[0] * (rover[3] - 1.0) * np.array([np.cos(rover[2]), np.sin(rover[2])])
        return out

    np.testing.assert_allclose(jg, numerical_jacobian(with_noise, np.zeros(2)), atol=1e-8)


def test_range_jacobian_matches_finite_differences():
    """d||a-b|| / d(a, b) is (u, -u)."""
    a, b = np.array([3.0, 4.0]), np.array([-1.0, 0.5])
    ja, jb = range_jacobian(a, b)
    num_a = numerical_jacobian(lambda p: range_between(p, b), a)[0]
    num_b = numerical_jacobian(lambda p: range_between(a, p), b)[0]
    np.testing.assert_allclose(ja, num_a, atol=1e-8)
    np.testing.assert_allclose(jb, num_b, atol=1e-8)


def test_landing_jacobians_match_finite_differences():
    """Augmentation Jacobians G_x (w.r.t. pose) and J_l (w.r.t. range, azimuth)."""
    pose = np.array([2.0, 1.0, 0.4])
    rho, beta = 20.0, -0.9
    gx, jl = landing_jacobians(pose, rho, beta)
    num_x = numerical_jacobian(lambda p: landing_point(p, rho, beta), pose)
    np.testing.assert_allclose(gx, num_x, atol=1e-6)
    num_l = numerical_jacobian(lambda q: landing_point(pose, q[0], q[1]), np.array([rho, beta]))
    np.testing.assert_allclose(jl, num_l, atol=1e-6)


def _random_state(rng, r, n_nodes):
    n = r + 2 * n_nodes
    x = rng.normal(0.0, 20.0, n)
    x[2] = 0.3
    if r == 4:
        x[3] = 1.03
    a = rng.normal(size=(n, n))
    P = a @ a.T * 0.05 + 0.01 * np.eye(n)
    return x, P


@pytest.mark.parametrize(("r", "bias"), [(3, False), (4, False), (3, True), (4, True)])
def test_compiled_predict_equals_dense_thesis_equations(r, bias):
    """P <- F P F^T + G Q G^T in O(n) equals the dense product, with and without the
    odometry-scale and gyro-bias states."""
    rng = np.random.default_rng(1)
    x, P = _random_state(rng, r + bias, 3)
    if bias:
        x[r] = 2e-4  # rad/s
    bias_col = r if bias else -1
    x_ref, P_ref = ref.predict(x, P, r, 0.2, -0.03, 1.0, 0.01**2, 0.002**2, bias_col, 1e-9)
    xk, Pk = x.copy(), P.copy()
    kern.ekf_predict(xk, Pk, x.shape[0], 0, 3 if r == 4 else -1, bias_col, 0.2, -0.03, 1.0,
                     0.01**2, 0.002**2, 1e-9)
    np.testing.assert_allclose(xk, x_ref, atol=1e-12)
    np.testing.assert_allclose(Pk, P_ref, atol=1e-12)
    np.testing.assert_array_equal(Pk, Pk.T)


def test_compiled_predict_with_turn_scale_follows_the_model():
    """With a turn-scale column the compiled step moves the state as ``motion_step`` with
    ``turn_scale`` does, and its covariance is ``F P F^T + G Q G^T`` with ``F`` the
    finite-difference Jacobian of that model function (the kernel inlines the model)."""
    rng = np.random.default_rng(4)
    r = 5  # x, y, heading, odometry scale, turn scale
    x, P = _random_state(rng, r, 2)
    x[3], x[4] = 1.02, 0.985
    v, w, dt, var_v, var_w = 0.4, 0.07, 0.5, 0.01**2, 0.002**2

    def step(state):
        out = state.copy()
        out[:4] = motion_step(state[:4], v, w, dt, turn_scale=state[4])
        return out

    jac_f = numerical_jacobian(step, x)
    jac_g = np.zeros((x.shape[0], 2))
    jac_g[:3] = motion_jacobians(x[:4], v, dt)[1][:3]
    p_ref = jac_f @ P @ jac_f.T + jac_g @ np.diag([var_v, var_w]) @ jac_g.T
    xk, Pk = x.copy(), P.copy()
    kern.ekf_predict(xk, Pk, x.shape[0], 0, 3, -1, v, w, dt, var_v, var_w, 0.0, 4)
    np.testing.assert_allclose(xk, step(x), atol=1e-12)
    np.testing.assert_allclose(Pk, p_ref, atol=1e-8)
    np.testing.assert_array_equal(Pk, Pk.T)


def test_motion_noise_stops_at_a_standstill():
    """Motion-scaled variances: zero where the odometry says the rover stands still, the
    gyro's white turn-rate noise regardless; per step ``q^2 d`` for the motion terms."""
    from phalanx.models.motion import MotionNoise, input_variances

    noise = MotionNoise(0.03, 0.003, 0.02, standstill_speed_mps=0.05,
                        standstill_turn_rate_radps=0.02)
    v = np.array([0.0, 0.01, 2.0, 0.0])
    w = np.array([0.0, -0.01, 0.1, 0.5])
    dt = np.full(4, 0.1)
    var_v, var_w = input_variances(v, w, dt, 0.0, 0.0, noise)
    np.testing.assert_array_equal(var_v[:2], 0.0)
    np.testing.assert_array_equal(var_w[:2], 0.0)
    np.testing.assert_allclose(var_v[2] * dt[2] ** 2, 0.03**2 * 0.2)
    np.testing.assert_allclose(var_w[2] * dt[2] ** 2, 0.003**2 * 0.2 + 0.02**2 * 0.01)
    np.testing.assert_allclose(var_w[3] * dt[3] ** 2, 0.02**2 * 0.05)  # a turn on the spot
    _, var_w_gyro = input_variances(v, w, dt, 0.0, 1e-3, noise)
    np.testing.assert_allclose(var_w_gyro[:2], 1e-6)


@pytest.mark.parametrize("full", [True, False])
def test_compiled_augmentation_equals_dense(full):
    """Launch augmentation: standard (full cross-covariance) and thesis eq. (37) forms."""
    rng = np.random.default_rng(2)
    x, P = _random_state(rng, 4, 2)
    n = x.shape[0]
    x_ref, P_ref = ref.augment(x, P, 25.0, 0.6, 2.5**2, np.radians(5) ** 2, full=full)
    xk = np.zeros(n + 2)
    Pk = np.zeros((n + 2, n + 2))
    xk[:n], Pk[:n, :n] = x, P
    assert kern.ekf_add_launched(xk, Pk, n, 0, 25.0, 0.6, 2.5**2, np.radians(5) ** 2, full) == n + 2
    np.testing.assert_allclose(xk, x_ref, atol=1e-12)
    np.testing.assert_allclose(Pk, P_ref, atol=1e-10)


def test_compiled_member_update_equals_stacked_joseph_update():
    """Sequential scalar updates at one linearization point reproduce the thesis' stacked
    per-member update (gain, Joseph covariance and NIS) to rounding."""
    rng = np.random.default_rng(3)
    r = 4
    x, P = _random_state(rng, r, 4)
    col_a = r + 2  # node slot 1 measures to the rover and the other nodes
    cols_b = np.array([0, r, r + 4, r + 6])
    true_d = np.array([np.linalg.norm(x[col_a:col_a + 2] - x[c:c + 2]) for c in cols_b])
    z = true_d + rng.normal(0.0, 0.3, 4)
    x_ref, P_ref, nis_ref = ref.update_member(x, P, col_a, cols_b, z, 0.2**2)
    xk, Pk = x.copy(), P.copy()
    n = x.shape[0]
    nis, dof, used, rej = kern.ekf_update_group(
        xk, Pk, n, np.full(4, col_a), cols_b, z, 0.2**2, np.inf, 0.0, 0.0, -1, np.empty(n),
        np.empty(n)
    )
    assert (dof, used, rej) == (4, 4, 0)
    np.testing.assert_allclose(xk, x_ref, atol=1e-9)
    np.testing.assert_allclose(Pk, P_ref, atol=1e-9)
    np.testing.assert_allclose(nis, nis_ref, rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(Pk) > 0)


def test_gate_rejects_outlier_and_keeps_state():
    """A range 50 sigma off is refused by a 5-sigma gate and leaves the state untouched."""
    rng = np.random.default_rng(4)
    x, P = _random_state(rng, 3, 1)
    n = x.shape[0]
    d = np.linalg.norm(x[:2] - x[3:5])
    s = 0.2**2 + 0.0
    z = np.array([d + 50.0 * np.sqrt(P[0, 0] + P[3, 3] + s + 10)])
    xk, Pk = x.copy(), P.copy()
    nis, dof, used, rej = kern.ekf_update_group(
        xk, Pk, n, np.array([0]), np.array([3]), z, 0.2**2, 25.0, 0.0, 0.0, -1, np.empty(n),
        np.empty(n)
    )
    assert (dof, used, rej) == (0, 0, 1)
    np.testing.assert_array_equal(Pk, P)
    np.testing.assert_array_equal(xk[:2], x[:2])


def test_range_bearing_jacobians_match_finite_differences():
    """The launch model read backwards (CRB, smoothers): analytic = central differences."""
    from phalanx.models.deployment import range_bearing, range_bearing_jacobians

    rng = np.random.default_rng(5)
    for _ in range(10):
        pose = np.array([*rng.normal(0, 5, 2), rng.uniform(-3, 3)])
        point = pose[:2] + rng.normal(0, 10, 2)
        jac_pose, jac_point = range_bearing_jacobians(pose, point)
        np.testing.assert_allclose(
            jac_pose, numerical_jacobian(lambda p, q=point: range_bearing(p, q), pose), atol=1e-6)
        np.testing.assert_allclose(
            jac_point, numerical_jacobian(lambda q, p=pose: range_bearing(p, q), point), atol=1e-6)
        rho, beta = range_bearing(pose, point)
        np.testing.assert_allclose(landing_point(pose, rho, beta), point, atol=1e-9)


def test_track_residual_jacobians_match_finite_differences():
    """The unicycle step as along/across constraints: zero across-track for a model step,
    analytic Jacobians = central differences."""
    from phalanx.models.motion import track_residual_jacobians

    rng = np.random.default_rng(6)
    for _ in range(10):
        a = np.array([*rng.normal(0, 5, 2), rng.uniform(-3, 3)])
        b = motion_step(a, 0.3, 0.05, 2.0)
        res, jac_from, jac_to = track_residual_jacobians(a, b)
        np.testing.assert_allclose(res, [0.6, 0.0], atol=1e-12)
        b = b + rng.normal(0, 0.2, 3)
        _, jac_from, jac_to = track_residual_jacobians(a, b)
        np.testing.assert_allclose(
            jac_from, numerical_jacobian(lambda p, b=b: track_residual_jacobians(p, b)[0], a),
            atol=1e-6)
        np.testing.assert_allclose(
            jac_to, numerical_jacobian(
                lambda q, a=a, b=b: track_residual_jacobians(a, np.r_[q, b[2]])[0], b[:2]),
            atol=1e-6)


def test_vectorized_model_functions_equal_the_scalar_ones():
    """Sigma points and particles call the same functions on stacks: same numbers."""
    from phalanx.models.motion import unicycle_step

    rng = np.random.default_rng(7)
    poses = rng.normal(0, 3, (6, 3))
    dist, turn = rng.uniform(0, 1, 6), rng.normal(0, 0.1, 6)
    stacked = unicycle_step(poses.T, dist, turn)
    for i in range(6):
        np.testing.assert_array_equal(stacked[:, i], unicycle_step(poses[i], dist[i], turn[i]))
        np.testing.assert_array_equal(landing_point(poses.T, dist, turn)[:, i],
                                      landing_point(poses[i], dist[i], turn[i]))
    u, _ = range_jacobian(poses[:, :2], np.zeros(2))
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0)
    u0, _ = range_jacobian(np.ones(2), np.ones(2))
    np.testing.assert_array_equal(u0, 0.0)
    np.testing.assert_allclose(range_between(poses[:, :2], 0.0), np.hypot(*poses[:, :2].T))


def test_lifted_range_jacobian_is_the_central_difference_on_terrain():
    """``lifted_range_jacobian`` (with the terrain-gradient terms and a known antenna offset)
    equals central differences of ``lifted_range`` at random points of a rough terrain."""
    from phalanx.models.numerical import numerical_jacobian
    from phalanx.models.ranging import lifted_range, lifted_range_jacobian
    from phalanx.models.terrain import rough

    terrain = rough(np.random.default_rng(3), (-30.0, 30.0, -30.0, 30.0), 1.5, 2.0, 6.0)
    rng = np.random.default_rng(4)
    for _ in range(50):
        a, b = rng.uniform(-28.0, 28.0, (2, 2))
        dz = rng.normal(0.0, 2.0)
        d, ja, jb = lifted_range_jacobian(a, b, dz, terrain)
        assert d == pytest.approx(float(lifted_range(a, b, dz, terrain)), abs=1e-12)
        num = numerical_jacobian(lambda p, dz=dz: lifted_range(p[:2], p[2:], dz, terrain),
                                 np.concatenate([a, b]), step=1e-7)
        np.testing.assert_allclose(np.concatenate([ja, jb]), num[0], atol=1e-6)


def test_lifted_range_is_the_3d_distance_between_antennas():
    """Without a terrain, the lifted range is the Euclidean 3-D distance of the members
    lifted to their heights; with one, to the ground heights plus the offsets."""
    from phalanx.models.ranging import MemberHeights, lifted_range, range_between
    from phalanx.models.terrain import rough

    rng = np.random.default_rng(5)
    a, b = rng.normal(0, 10, (2, 7, 2))
    za, zb = rng.normal(0, 3, (2, 7))
    expected = range_between(np.column_stack([a, za]), np.column_stack([b, zb]))
    np.testing.assert_allclose(lifted_range(a, b, za - zb), expected, atol=1e-12)
    terrain = rough(rng, (-40.0, 40.0, -40.0, 40.0), 2.0, 2.0, 6.0)
    lifted = range_between(terrain.surface_point(a, 1.5), terrain.surface_point(b, 0.5))
    np.testing.assert_allclose(lifted_range(a, b, 1.0, terrain), lifted, atol=1e-12)
    heights = MemberHeights(rover_m=np.array([0.0, 2.0]), node_m={4: 1.0}, default_node_m=-1.0)
    np.testing.assert_allclose(heights.offsets([1, 1, 0], [-1, 4, 5], [4, 5, -1]),
                               [1.0, 2.0, -1.0])
