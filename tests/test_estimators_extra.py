"""Estimators beyond the thesis EKF: iterated EKF, UKF, GTSAM smoothers, the EKF+batch
hybrid, robust weighting, online range calibration, the posterior CRB and ``compare``."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from phalanx.errors import ConfigError
from phalanx.estimators import EstimatorSetup, make_estimator
from phalanx.estimators._ekf_kernels import ekf_update_group
from phalanx.estimators.calibration import calibrated_range
from phalanx.events import ROVER, EventStream, NodePrior
from phalanx.models.motion import motion_jacobians, motion_step
from phalanx.models.numerical import numerical_jacobian
from phalanx.scenario import NodePlan, RoverConfig, Scenario
from phalanx.scenario.model import EstimatorConfig, NoiseConfig, RangingConfig
from phalanx.simulation.run import compute_metrics, estimator_setup
from phalanx.simulation.truth import simulate_truth

gtsam = pytest.importorskip("gtsam")

from phalanx.estimators.factor_graph import odometry_error, offset_error  # noqa: E402
from phalanx.estimators.ukf import MerweSigmaPoints, state_mean  # noqa: E402


def short_scenario(outliers: float = 0.0, **noise: float) -> Scenario:
    """A 35 m drive with one bend, four nodes launched 10 m off the path (185 steps)."""
    nodes = [
        NodePlan(launch_at_distance_m=2.0 + 9.0 * i, range_m=10.0,
                 azimuth_deg=80.0 if i % 2 == 0 else -80.0)
        for i in range(4)
    ]
    return Scenario(
        name="short",
        rover=RoverConfig(speed_mps=0.2, waypoints_m=[(20.0, 0.0), (20.0, 15.0)]),
        nodes=nodes,
        noise=NoiseConfig(range_outlier_probability=outliers, range_outlier_mean_m=3.0,
                          **noise),
    )


def node_errors(scenario: Scenario, specs: list[tuple[str, dict]], seeds: range) -> np.ndarray:
    """(len(specs), len(seeds)) final node RMSE of each estimator on the same runs."""
    out = np.zeros((len(specs), len(seeds)))
    for j, seed in enumerate(seeds):
        truth, stream = simulate_truth(scenario, np.random.default_rng(seed))
        for i, (name, options) in enumerate(specs):
            sc = scenario.model_copy(update={"estimator": scenario.estimator.model_copy(
                update={"name": name, "options": options})})
            result = make_estimator(name, estimator_setup(sc, truth)).run(stream)
            out[i, j] = compute_metrics(sc, truth, result).node_rmse_m
    return out


def _setup(initial_pose, initial_cov, sigma_v, sigma_w, options=None) -> EstimatorSetup:
    return EstimatorSetup(
        initial_pose=np.asarray(initial_pose, dtype=float),
        initial_cov=np.asarray(initial_cov, dtype=float),
        sigma_speed_mps=sigma_v,
        sigma_turn_rate_radps=sigma_w,
        sigma_odometry_scale=0.05,
        options=options or {},
    )


ALL = ["ekf", "ukf", "batch", "isam2", "ekf_batch"]


# --- linear-Gaussian special cases: all estimators agree ------------------------------------

def _dead_reckoning_reference(setup: EstimatorSetup, odo: np.ndarray, var_lat: float):
    """Dense linear propagation of the rover block (x, y, heading, scale) from the model's
    Jacobians, with an optional lateral white noise (the smoothers' full-rank stand-in)."""
    x = np.concatenate([setup.initial_pose, [1.0]])
    P = np.zeros((4, 4))  # noqa: N806
    P[:3, :3] = setup.initial_cov
    P[3, 3] = setup.sigma_odometry_scale**2
    q = np.diag([setup.sigma_speed_mps**2, setup.sigma_turn_rate_radps**2])
    for _, dt, v, w in odo:
        jf, jg = motion_jacobians(x, v, dt)
        lat = np.array([-math.sin(x[2]), math.cos(x[2]), 0.0, 0.0])
        P = jf @ P @ jf.T + jg @ q @ jg.T + var_lat * np.outer(lat, lat)  # noqa: N806
        x = motion_step(x, v, w, dt)
    return x, P


def test_known_heading_dead_reckoning_all_estimators_agree():
    """Known heading (1e-4 rad, tiny turn-rate noise), node priors and no ranges: the model is
    linear in (x, y, odometry scale) with additive Gaussian noise, so every estimator must
    reproduce the dense linear propagation of the model to rounding: the EKF and the UKF
    (exact for linear models up to a second-order heading term < 1e-9) without lateral
    noise, iSAM2, batch LM and the hybrid with their documented lateral stand-in
    (``lateral_sigma_m`` per step). Final pose mean and covariance in the world frame
    (heading 1.8 rad, so a body/world frame error would show), scale and map."""
    k = 30
    odo = np.column_stack([np.arange(1, k + 1), np.ones(k), np.full(k, 0.5), np.full(k, 0.05)])
    p0 = np.array([[0.3, 0.1], [0.1, 0.2]])
    stream = EventStream(
        odometry=odo.astype(float),
        deployments=(NodePrior(0.0, 0, np.array([5.0, 3.0]), p0),
                     NodePrior(0.0, 1, np.array([-2.0, 7.0]), 2.0 * p0)),
        deployment_steps=(0, 0),
    )
    setup = _setup([1.0, 2.0, 0.3], np.diag([0.01, 0.02, 1e-8]), 0.01, 1e-5)
    lateral = 1e-3
    x_ref, p_ref = _dead_reckoning_reference(setup, odo, 0.0)
    x_lat, p_lat = _dead_reckoning_reference(setup, odo, lateral**2)
    assert np.abs(p_lat - p_ref).max() > 1e-5  # the stand-in is visible at this tolerance
    map_cov = np.zeros((4, 4))
    map_cov[:2, :2], map_cov[2:, 2:] = p0, 2.0 * p0
    for name in ALL:
        opts = {"lateral_sigma_m": lateral, "min_step_heading_sigma_rad": 1e-6,
                "parameter_walk_per_sqrt_s": 1e-5}
        opts = {"smoother": opts} if name == "ekf_batch" else opts if name in (
            "batch", "isam2") else {}
        out = make_estimator(name, replace(setup, options=opts)).run(stream)
        # the hybrid's trajectory is its online EKF; its final map comes from the batch
        xr, pr = (x_ref, p_ref) if name in ("ekf", "ukf", "ekf_batch") else (x_lat, p_lat)
        np.testing.assert_allclose(out.rover_pose[-1], xr[:3], atol=1e-9, err_msg=name)
        # the smoothers' odometry scale is a chain of keyframe variables with a (here tiny)
        # random walk instead of one constant: equal to 1e-6
        cov_tol = 1e-9 if name in ("ekf", "ukf") else 1e-6
        np.testing.assert_allclose(out.rover_cov[-1], pr[:3, :3], atol=cov_tol, err_msg=name)
        np.testing.assert_allclose(out.final.node_xy, [[5.0, 3.0], [-2.0, 7.0]], atol=1e-9,
                                   err_msg=name)
        np.testing.assert_allclose(out.final.map_cov, map_cov, atol=1e-9, err_msg=name)
        assert out.extras["odometry_scale"] == pytest.approx(1.0, abs=1e-9)


def test_single_stacked_update_with_tiny_prior_all_estimators_agree():
    """One step of rover-node and node-node ranges on a state with a tiny prior (1e-3 m):
    linearization is exact to O(sigma^2 / d) ~ 1e-7 m, so the EKF, UKF and both smoothers
    (MAP) must agree on the posterior means to 1e-6 m and covariances to 1e-3 of their scale
    (1e-6 m^2); a wrong sign, noise level, frame rotation or missing node-node factor would
    show at 1e-4 m and 1e-7 m^2."""
    nodes = np.array([[10.0, 1.0], [3.0, 9.0], [-6.0, 4.0]])
    rover = np.array([0.5, -0.5, 0.7])
    prior = np.array([[1.0, 0.3], [0.3, 2.0]]) * 1e-6
    deps = tuple(NodePrior(0.0, j, nodes[j] + 1e-3 * np.array([1.0, -1.0]) * (j + 1), prior)
                 for j in range(3))
    members = [(ROVER, [0, 1, 2]), (0, [1, 2]), (1, [2])]
    rng = np.random.default_rng(0)
    rm, ro, rz = [], [], []
    for a, others in members:
        pa = rover[:2] if a == ROVER else nodes[a]
        for b in others:
            rm.append(a)
            ro.append(b)
            rz.append(np.linalg.norm(pa - nodes[b]) + rng.normal(0.0, 1e-3))
    n = len(rz)
    stream = EventStream(
        odometry=np.zeros((0, 4)), range_step=np.zeros(n, dtype=np.int64),
        range_member=np.array(rm), range_other=np.array(ro), range_t_s=np.zeros(n),
        range_m=np.array(rz), sigma_range_m=1e-3, deployments=deps,
        deployment_steps=(0, 0, 0),
    )
    setup = _setup(rover, np.diag([1e-6, 2e-6, 1e-6]), 0.01, 1e-3)
    outs = {n: make_estimator(n, setup).run(stream) for n in ["ekf", "ukf", "batch", "isam2"]}
    ref = outs["batch"]
    moved = np.abs(ref.final.node_xy - np.array([d.position_m for d in deps])).max()
    assert moved > 3e-4  # the update really moved the nodes
    for name, out in outs.items():
        np.testing.assert_allclose(out.final.node_xy, ref.final.node_xy, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(out.final.rover_pose, ref.final.rover_pose, atol=1e-6,
                                   err_msg=name)
        np.testing.assert_allclose(out.final.map_cov, ref.final.map_cov, rtol=1e-3,
                                   atol=1e-9, err_msg=name)
        np.testing.assert_allclose(out.final.rover_cov, ref.final.rover_cov, rtol=1e-3,
                                   atol=1e-9, err_msg=name)


def test_iterated_ekf_converges_to_the_map_of_one_stacked_update():
    """With a wide prior (2 m) the plain EKF update is off the MAP by centimetres; ten
    Gauss-Newton iterations (``iterations = 10``) reach the MAP of prior + ranges (solved by
    SciPy least squares) to 1e-6 m."""
    nodes = np.array([[8.0, 0.0], [0.0, 8.0], [-6.0, -5.0]])
    prior_mean = np.array([2.0, 1.5])
    sigma_p, sigma_r = 2.0, 0.05
    z = np.linalg.norm(nodes - np.array([0.3, -0.2]), axis=1)
    stream = EventStream(
        odometry=np.zeros((0, 4)), range_step=np.zeros(3, dtype=np.int64),
        range_member=np.full(3, ROVER), range_other=np.arange(3), range_t_s=np.zeros(3),
        range_m=z, sigma_range_m=sigma_r,
        deployments=tuple(NodePrior(0.0, j, nodes[j], 1e-12 * np.eye(2)) for j in range(3)),
        deployment_steps=(0, 0, 0),
    )
    setup = _setup([*prior_mean, 0.0], np.diag([sigma_p**2, sigma_p**2, 0.0]), 0.01, 1e-3)

    def residual(p):
        return np.concatenate([(p - prior_mean) / sigma_p,
                               (np.linalg.norm(nodes - p, axis=1) - z) / sigma_r])

    map_xy = least_squares(residual, prior_mean, xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    plain = make_estimator("ekf", setup).run(stream).rover_pose[-1, :2]
    iekf = make_estimator("ekf", replace(setup, options={"iterations": 10})).run(
        stream).rover_pose[-1, :2]
    assert np.linalg.norm(plain - map_xy) > 1e-2
    np.testing.assert_allclose(iekf, map_xy, atol=1e-6)


def test_ekf_iterations_one_is_the_plain_ekf_bit_for_bit():
    """``iterations = 1`` keeps the compiled plain EKF: identical arrays."""
    sc = short_scenario()
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = estimator_setup(sc, truth)
    a = make_estimator("ekf", setup).run(stream)
    b = make_estimator("ekf", replace(setup, options={"iterations": 1})).run(stream)
    np.testing.assert_array_equal(a.rover_pose, b.rover_pose)
    np.testing.assert_array_equal(a.final.map_cov, b.final.map_cov)


# --- Jacobians against central differences --------------------------------------------------

def _retract(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    p = gtsam.Pose2(*pose).retract(delta)
    return np.array([p.x(), p.y(), p.theta()])


def test_odometry_factor_jacobians_match_central_differences():
    """The custom odometry factor (poses in GTSAM's tangent, scale, gyro bias, turn scale)."""
    pa, pb = np.array([1.0, 2.0, 0.4]), np.array([1.7, 2.9, 0.55])
    seg_t, seg_phi, s, b, dt, k = np.array([1.1, 0.2]), 0.12, 1.03, 2e-3, 4.0, 0.98
    e, h_a, h_b, h_s, h_bias, h_turn = odometry_error(pa, pb, s, seg_t, seg_phi, b, dt, k)
    z3 = np.zeros(3)

    def err(pa=pa, pb=pb, s=s, b=b, k=k):
        return odometry_error(pa, pb, s, seg_t, seg_phi, b, dt, k)[0]

    np.testing.assert_allclose(
        h_a, numerical_jacobian(lambda d: err(pa=_retract(pa, d)), z3), atol=1e-7)
    np.testing.assert_allclose(
        h_b, numerical_jacobian(lambda d: err(pb=_retract(pb, d)), z3), atol=1e-7)
    np.testing.assert_allclose(
        h_s, numerical_jacobian(lambda v: err(s=v[0]), np.array([s])), atol=1e-7)
    np.testing.assert_allclose(
        h_bias, numerical_jacobian(lambda v: err(b=v[0]), np.array([b])), atol=1e-7)
    np.testing.assert_allclose(
        h_turn, numerical_jacobian(lambda v: err(k=v[0]), np.array([k])), atol=1e-7)


def test_drop_offset_factor_jacobians_match_central_differences():
    """The node-at-the-rover factor used for drops."""
    pose, point, off = np.array([1.0, -2.0, 2.5]), np.array([1.4, -1.1]), np.array([0.3, 0.1])
    _, h_pose, h_point = offset_error(pose, point, off)
    np.testing.assert_allclose(
        h_pose, numerical_jacobian(lambda d: offset_error(_retract(pose, d), point, off)[0],
                                   np.zeros(3)), atol=1e-7)
    np.testing.assert_allclose(
        h_point, numerical_jacobian(lambda p: offset_error(pose, p, off)[0], point), atol=1e-7)


def test_node_to_node_range_factor_jacobian_matches_central_differences():
    """GTSAM's Point2-Point2 ``RangeFactor2`` used for node-node ranges: its linearization
    (whitened, times sigma) against differences of its own error, and zero error at a
    consistent measurement."""
    a, b, sigma = np.array([1.0, 2.0]), np.array([4.0, -2.0]), 0.2
    noise = gtsam.noiseModel.Isotropic.Sigma(1, sigma)
    f = gtsam.RangeFactor2(1, 2, 5.0, noise)

    def err(v):
        vals = gtsam.Values()
        vals.insert(1, v[:2])
        vals.insert(2, v[2:])
        return f.unwhitenedError(vals)

    x = np.concatenate([a, b])
    assert abs(err(x)[0]) < 1e-12
    vals = gtsam.Values()
    vals.insert(1, a)
    vals.insert(2, b)
    jac = f.linearize(vals).jacobian()[0] * sigma
    np.testing.assert_allclose(jac, numerical_jacobian(err, x), atol=1e-7)


def test_calibrated_range_jacobian_matches_central_differences():
    """``z = (1 + e) ||p_a - p_b|| + b`` w.r.t. both positions, the bias and the scale."""
    v = np.array([1.0, 2.0, -3.0, 5.0, 0.2, 0.01])
    _, jac = calibrated_range(v[:2], v[2:4], v[4], v[5])
    np.testing.assert_allclose(
        jac, numerical_jacobian(lambda u: calibrated_range(u[:2], u[2:4], u[4], u[5])[0], v)[0],
        atol=1e-7)


def test_smoother_calibrated_range_factor_jacobians_match_central_differences():
    """The smoothers' calibrated range factors: pose (tangent, through a body offset) to
    point, and point to point, w.r.t. every argument including ``[b, e]``."""
    from phalanx.estimators.factor_graph import (
        calibrated_point_range_error,
        calibrated_pose_range_error,
    )

    pose, pt, cal = np.array([1.0, -2.0, 0.8]), np.array([7.0, 3.0]), np.array([0.2, 0.03])
    off, z = np.array([0.6, -0.2]), 8.0
    _, h_pose, h_pt, h_cal = calibrated_pose_range_error(pose, pt, cal, off, z)
    f = calibrated_pose_range_error
    np.testing.assert_allclose(
        h_pose, numerical_jacobian(lambda d: f(_retract(pose, d), pt, cal, off, z)[0],
                                   np.zeros(3)), atol=1e-7)
    np.testing.assert_allclose(
        h_pt, numerical_jacobian(lambda p: f(pose, p, cal, off, z)[0], pt), atol=1e-7)
    np.testing.assert_allclose(
        h_cal, numerical_jacobian(lambda c: f(pose, pt, c, off, z)[0], cal), atol=1e-7)
    g = calibrated_point_range_error
    a, b = np.array([1.0, 2.0]), np.array([-3.0, 5.0])
    _, h_a, h_b, h_c = g(a, b, cal, z)
    np.testing.assert_allclose(h_a, numerical_jacobian(lambda v: g(v, b, cal, z)[0], a),
                               atol=1e-7)
    np.testing.assert_allclose(h_b, numerical_jacobian(lambda v: g(a, v, cal, z)[0], b),
                               atol=1e-7)
    np.testing.assert_allclose(h_c, numerical_jacobian(lambda v: g(a, b, v, z)[0], cal),
                               atol=1e-7)


def test_calibrated_kernel_equals_dense_kalman_update():
    """One calibrated range through the compiled kernel equals ``x + K (z - h)``,
    ``P - K S K^T`` with the dense Jacobian of :func:`calibrated_range`."""
    rng = np.random.default_rng(1)
    n = 4 + 2 + 4  # rover (x, y, heading, scale), b, e, two nodes
    a = rng.normal(size=(n, n))
    P = a @ a.T * 0.05 + np.eye(n) * 0.1  # noqa: N806
    x = rng.normal(size=n)
    x[3], x[4], x[5] = 1.0, 0.2, 0.01
    x[6:8] = [6.0, 1.0]
    cal, col_b = 4, 8
    h, hj = calibrated_range(x[:2], x[col_b:col_b + 2], x[cal], x[cal + 1])
    hrow = np.zeros(n)
    hrow[[0, 1, col_b, col_b + 1, cal, cal + 1]] = hj
    z, var = h + 0.3, 0.04
    s = hrow @ P @ hrow + var
    k = P @ hrow / s
    x_ref, p_ref = x + k * (z - h), P - np.outer(k, k) * s
    x_ref[2] = (x_ref[2] + math.pi) % (2 * math.pi) - math.pi
    xk, pk = x.copy(), P.copy()
    nis, dof, used, rej = ekf_update_group(
        xk, pk, n, np.array([0]), np.array([col_b]), np.array([z]), var, np.inf, 0.0, 0.0, cal,
        np.empty(n), np.empty(n))
    assert (dof, used, rej) == (1, 1, 0)
    assert nis == pytest.approx((z - h) ** 2 / s)
    np.testing.assert_allclose(xk, x_ref, atol=1e-12)
    np.testing.assert_allclose(pk, p_ref, atol=1e-12)


# --- UKF pieces ------------------------------------------------------------------------------

def test_sigma_points_reproduce_mean_and_covariance_and_wrap_the_heading():
    """Merwe points: weights sum to 1, the weighted points give back (x, P); the heading is
    averaged on the circle (points at +-3.1 rad average to pi, not 0)."""
    rng = np.random.default_rng(2)
    a = rng.normal(size=(5, 5))
    P = a @ a.T  # noqa: N806
    x = rng.normal(size=5)
    sp = MerweSigmaPoints(5, 0.5, 2.0, 0.0)
    chi = sp.points(x, P)
    assert sp.wm.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(sp.wm @ chi, x, atol=1e-12)
    d = chi - x
    np.testing.assert_allclose((d.T * sp.wc) @ d, P, atol=1e-10)
    pts = np.zeros((2, 3))
    pts[:, 2] = [3.1, -3.1]
    assert abs(abs(state_mean(pts, np.array([0.5, 0.5]))[2]) - math.pi) < 1e-12


# --- nonlinear scenarios ---------------------------------------------------------------------

def test_smoothers_median_map_error_no_worse_than_ekf_on_nonlinear_launches():
    """Wide launch noise (30 % range, 20 deg azimuth) makes the EKF's launch linearization
    poor; over 8 seeded runs the smoothers' median final node RMSE is no worse than the
    EKF's (measured: EKF 0.26 m, batch / iSAM2 / hybrid 0.07 m)."""
    sc = short_scenario(sigma_launch_range_fraction=0.3, sigma_launch_azimuth_deg=20.0)
    err = node_errors(sc, [("ekf", {}), ("batch", {}), ("isam2", {}), ("ekf_batch", {})],
                      range(8))
    med = np.median(err, axis=1)
    assert med[1] <= med[0]
    assert med[2] <= med[0]
    assert med[3] <= med[0]


def test_robust_estimators_stay_bounded_with_nlos_outliers():
    """20 % of ranges carry a positive exponential NLOS excess (mean 3 m). Over 8 runs the
    plain EKF's median node RMSE exceeds 0.4 m (measured 0.67 m); Huber EKF, Tukey UKF,
    Tukey batch and Huber iSAM2 keep the median below 0.25 m and every run below 0.5 m
    (measured medians 0.08-0.19 m, worst run 0.36 m)."""
    sc = short_scenario(outliers=0.2)
    specs = [("ekf", {}), ("ekf", {"huber_k": 1.5}), ("ukf", {"tukey_c": 4.0}),
             ("batch", {"robust": "tukey"}), ("isam2", {"robust": "huber"})]
    err = node_errors(sc, specs, range(8))
    assert np.median(err[0]) > 0.4
    for row, spec in zip(err[1:], specs[1:], strict=True):
        assert np.median(row) < 0.25, spec
        assert row.max() < 0.5, spec


@pytest.mark.parametrize("name", ["ekf", "ukf", "batch"])
def test_range_calibration_states_converge_to_injected_bias_and_scale(name):
    """Ranges rescaled as ``(1 + 0.01) z + 0.3 m`` (odometry scale exact, so the range scale
    is observable): over 3 runs the estimated bias is within 0.05 m of 0.3 m and the scale
    error within 0.006 of 0.01, and for the filters within 3 of their own sigmas (measured:
    |db| <= 0.02 m, |de| <= 0.005)."""
    bias, scale = 0.3, 0.01
    sc = short_scenario(sigma_odometry_scale=0.0).model_copy(update={"estimator": EstimatorConfig(
        name=name, odometry_scale="inflate", options={"calibrate_range": True})})
    for seed in range(3):
        truth, stream = simulate_truth(sc, np.random.default_rng(seed))
        stream = replace(stream, range_m=(1.0 + scale) * stream.range_m + bias)
        x = make_estimator(name, estimator_setup(sc, truth)).run(stream).extras
        db, de = x["range_bias_m"] - bias, x["range_scale_error"] - scale
        assert abs(db) < 0.05 and abs(de) < 0.006, (seed, x)
        if name != "batch":
            assert abs(db) < 3 * x["range_bias_std_m"], (seed, x)
            assert abs(de) < 3 * x["range_scale_error_std"], (seed, x)


def test_hybrid_feeds_the_batch_optimum_back_into_the_filter():
    """``ekf_batch`` with a 50 s period re-optimizes 3 times during the 185 s drive and once at
    the end; after the last, the filter's node estimates are the batch optimum."""
    sc = short_scenario()
    truth, stream = simulate_truth(sc, np.random.default_rng(0))
    est = make_estimator("ekf_batch", replace(estimator_setup(sc, truth),
                                              options={"period_s": 50.0,
                                                       "burst_nis_per_dof": None}))
    out = est.run(stream)
    assert out.extras["n_reoptimizations"] == 4
    res = est.batch.result
    from phalanx.estimators.factor_graph import node_key

    batch_xy = np.array([res.atPoint2(node_key(j)) for j in out.final.node_ids])
    np.testing.assert_allclose(out.final.node_xy, batch_xy, atol=1e-12)


def test_smoother_without_node_prior_is_a_clear_error():
    """A node with no prior needs initialisation first: ConfigError, not a crash."""
    stream = EventStream(odometry=np.zeros((0, 4)),
                         deployments=(NodePrior(0.0, 0, None, None),), deployment_steps=(0,))
    setup = _setup([0.0, 0.0, 0.0], np.zeros((3, 3)), 0.01, 1e-3)
    with pytest.raises(ConfigError, match="prior"):
        make_estimator("batch", setup).run(stream)


# --- CRB ---------------------------------------------------------------------------------------

def test_crb_of_a_lone_launch_is_the_launch_covariance():
    """One node launched from the known start, no ranges: the bound is the launch model's
    covariance ``R(theta + beta) diag(sigma_rho^2, rho^2 sigma_beta^2) R^T`` at the truth."""
    from phalanx.metrics.crb import posterior_crb

    sc = Scenario(rover=RoverConfig(waypoints_m=[(5.0, 0.0)]),
                  nodes=[NodePlan(launch_at_s=0.0, range_m=12.0, azimuth_deg=60.0)],
                  ranging=RangingConfig(comm_range_m=0.01))
    truth, stream = simulate_truth(sc, np.random.default_rng(4))
    assert stream.range_m.size == 0
    dep = stream.deployments[0]
    diff = truth.node_xy[0] - truth.rover_poses[0, :2]
    rho, bearing = np.hypot(*diff), math.atan2(diff[1], diff[0])
    c, s = math.cos(bearing), math.sin(bearing)
    rot = np.array([[c, -s], [s, c]])
    expected = rot @ np.diag([dep.sigma_range_m**2, rho**2 * dep.sigma_azimuth_rad**2]) @ rot.T
    bound = posterior_crb(sc.noise, truth, stream)
    np.testing.assert_allclose(bound.node_cov[0], expected, rtol=1e-6)
    assert bound.node_rmse_bound_m == pytest.approx(math.sqrt(np.trace(expected)))


def test_crb_shrinks_with_ranges_and_is_below_the_smoother_error_on_average():
    """Ranges add information (the bound with them is smaller than without), and over 6 runs
    the batch smoother's mean squared node error is not below 0.8 x the bound (a bound well
    above the achieved error would be wrong)."""
    from phalanx.metrics.crb import posterior_crb

    sc = short_scenario()
    no_ranges = sc.model_copy(update={"ranging": RangingConfig(comm_range_m=0.01)})
    bounds, errs = [], []
    for seed in range(6):
        truth, stream = simulate_truth(sc, np.random.default_rng(seed))
        truth0, stream0 = simulate_truth(no_ranges, np.random.default_rng(seed))
        b = posterior_crb(sc.noise, truth, stream).node_rmse_bound_m
        assert b < posterior_crb(no_ranges.noise, truth0, stream0).node_rmse_bound_m
        out = make_estimator("batch", estimator_setup(sc, truth)).run(stream)
        bounds.append(b**2)
        errs.append(compute_metrics(sc, truth, out).node_rmse_m ** 2)
    assert np.mean(errs) >= 0.8 * np.mean(bounds)


# --- compare -----------------------------------------------------------------------------------

def test_compare_gives_every_estimator_the_same_truth_and_measurements():
    """Two specs of the same plain EKF see the same runs: identical metrics; the truth-only
    metric (dead reckoning) is identical across different estimators; and bad specs are
    ConfigErrors."""
    from phalanx.experiments.compare import compare, parse_estimator_specs

    sc = short_scenario()
    res = compare(sc, parse_estimator_specs("ekf,ekf(iterations=1),ukf", sc), runs=2, seed=5)
    assert res.labels == ["ekf", "ekf(iterations=1)", "ukf"]
    assert res.metrics["ekf"] == res.metrics["ekf(iterations=1)"]
    np.testing.assert_array_equal(res.values("ekf", "dead_reckoning_rmse_m"),
                                  res.values("ukf", "dead_reckoning_rmse_m"))
    assert not np.array_equal(res.values("ekf", "node_rmse_m"), res.values("ukf", "node_rmse_m"))
    rows = res.summary()
    assert rows[0]["node_rmse_m_p50"] == pytest.approx(np.median(res.values("ekf",
                                                                            "node_rmse_m")))
    with pytest.raises(ConfigError, match="unknown estimator"):
        parse_estimator_specs("ekf,nope", sc)
    with pytest.raises(ConfigError, match="key=value"):
        parse_estimator_specs("ekf(iterations)", sc)
    with pytest.raises(ConfigError, match="options"):
        compare(sc, parse_estimator_specs("ukf(iterations=3)", sc), runs=1)
