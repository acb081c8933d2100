"""Node heights as estimated states (estimator option ``node_height = "state"``: nodes
``x, y, z``): the range model's Jacobians, the compiled kernel held to it, the launch
augmentation's height through the landing, noise-free recovery and the filter's
consistency over seeded terrain runs (docs/terrain.md "Node heights as states")."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.errors import ConfigError
from phalanx.estimators import _ekf_kernels as kern
from phalanx.estimators import estimator_class
from phalanx.estimators.base import Estimator, EstimatorSetup
from phalanx.estimators.ekf import ExtendedKalmanFilter, kernel_terrain
from phalanx.events import NodeAnchorized, NodeLaunched
from phalanx.metrics.consistency import chi2_mean_interval
from phalanx.models.angles import wrap_angle
from phalanx.models.ranging import lifted_range_jacobian, member_range_jacobian
from phalanx.models.terrain import rough
from phalanx.scenario import EstimatorConfig
from phalanx.scenario.model import NoiseConfig, TerrainConfig
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

TERRAIN = rough(np.random.default_rng(3), (-40.0, 40.0, -40.0, 40.0), 1.0, 2.0, 6.0)


def _central(fun, x0, eps=1e-6):
    x0 = np.asarray(x0, dtype=float)
    cols = []
    for i in range(x0.shape[0]):
        d = np.zeros_like(x0)
        d[i] = eps
        cols.append((np.asarray(fun(x0 + d)) - np.asarray(fun(x0 - d))) / (2 * eps))
    return np.array(cols).T


def test_member_range_jacobian_is_the_central_differences():
    """A map member (height ``h(x, y)``, gradient terms) and a member with a height state:
    the analytic Jacobians w.r.t. both ``x, y`` and the state's ``z`` against central
    differences; with both heights the map's it is ``lifted_range_jacobian``."""
    rng = np.random.default_rng(2)
    for _ in range(30):
        a, b = rng.uniform(-30, 30, 2) + 0.37, rng.uniform(-30, 30, 2) + 0.21
        zb, off = rng.normal(0, 3.0), rng.normal(0, 1.0)

        def rng_of(v, off=off):
            return member_range_jacobian(v[:2], TERRAIN.height(v[:2]), v[2:4], v[4], off)[0]

        d, ja, jza, jb, jzb = member_range_jacobian(
            a, TERRAIN.height(a), b, zb, off, grad_a=TERRAIN.gradient(a))
        num = _central(rng_of, np.r_[a, b, zb])
        np.testing.assert_allclose(np.r_[ja, jb, jzb], num, atol=1e-6)
        assert jza == 0.0  # the map member's height moves with its x, y only
        d2, ja2, _, jb2, _ = member_range_jacobian(
            a, TERRAIN.height(a), b, TERRAIN.height(b), off, TERRAIN.gradient(a),
            TERRAIN.gradient(b))
        dl, jla, jlb = lifted_range_jacobian(a, b, off, TERRAIN)
        np.testing.assert_allclose([d2, *ja2, *jb2], [dl, *jla, *jlb], rtol=1e-12)


def _random_state(rng, n_nodes, rover_size=5):
    """A random state with ``x, y, heading, scale`` then a calibration pair, then
    ``x, y, z`` per node."""
    n = rover_size + 3 * n_nodes
    x = np.zeros(n + 6)
    x[:n] = rng.normal(0.0, 10.0, n)
    x[2] = rng.uniform(-np.pi, np.pi)
    x[3] = 1.0
    a = rng.normal(size=(n, n))
    P = np.zeros((n + 6, n + 6))  # noqa: N806
    P[:n, :n] = a @ a.T / n + 0.1 * np.eye(n)
    return x, P, n


@pytest.mark.parametrize(("on_terrain", "calibrated", "first"),
                         [(True, False, False), (False, False, False), (True, True, False),
                          (True, False, True)])
def test_range_kernel_with_height_states_is_the_stacked_update(on_terrain, calibrated, first):
    """``ekf_update_group`` with ``z_col`` = the stacked Joseph update with ``H`` from
    ``member_range_jacobian`` (rover: the map's height and gradient; nodes: their height
    column) on random states; with first estimates, node-node rows at ``x_first``."""
    terrain = TERRAIN if on_terrain else None
    extra = kernel_terrain(terrain) or (None, None)
    rng = np.random.default_rng(6)
    rover_size = 6 if calibrated else 4  # x, y, heading, scale (, b, e)
    cal = 4 if calibrated else -1
    for _ in range(20):
        x, P, n = _random_state(rng, 4, rover_size)  # noqa: N806
        x[:2] = rng.uniform(-20, 20, 2)
        if calibrated:
            x[cal], x[cal + 1] = rng.normal(0, 0.3), rng.normal(0, 0.01)
        col = [rover_size + 3 * j for j in range(4)]
        col_a = np.array([0, 0, col[2]], dtype=np.int64)
        col_b = np.array([col[0], col[1], col[3]], dtype=np.int64)
        dz_off = rng.normal(0.0, 1.0, 3)
        x_first = x + rng.normal(0, 0.5, x.shape[0]) if first else None
        x0, p0 = x[:n].copy(), P[:n, :n].copy()
        b0, e0 = (x0[cal], x0[cal + 1]) if calibrated else (0.0, 0.0)
        h, pred = np.zeros((3, n)), np.zeros(3)

        def height(v, c):
            if c >= rover_size:
                return v[c + 2], None
            if terrain is None:
                return 0.0, np.zeros(2)
            return TERRAIN.height(v[c:c + 2]), TERRAIN.gradient(v[c:c + 2])

        for i, (ca, cb) in enumerate(zip(col_a, col_b, strict=True)):
            za, ga = height(x0, ca)
            zb, gb = height(x0, cb)
            d, ja, jza, jb, jzb = member_range_jacobian(x0[ca:ca + 2], za, x0[cb:cb + 2], zb,
                                                        dz_off[i], ga, gb)
            if first and ca >= rover_size and cb >= rover_size:
                za, ga = height(x_first, ca)
                zb, gb = height(x_first, cb)
                _, ja, jza, jb, jzb = member_range_jacobian(
                    x_first[ca:ca + 2], za, x_first[cb:cb + 2], zb, dz_off[i], ga, gb)
            pred[i] = (1.0 + e0) * d + b0
            h[i, ca:ca + 2] += (1.0 + e0) * ja
            h[i, cb:cb + 2] += (1.0 + e0) * jb
            if ca >= rover_size:
                h[i, ca + 2] += (1.0 + e0) * jza
            h[i, cb + 2] += (1.0 + e0) * jzb
            if calibrated:
                h[i, cal:cal + 2] = [1.0, d]
        var = 0.04
        z = pred + rng.normal(0, 0.3, 3)
        s = h @ p0 @ h.T + var * np.eye(3)
        k = p0 @ h.T @ np.linalg.inv(s)
        nu = z - pred
        ikh = np.eye(n) - k @ h
        nis, dof, used, rejected = kern.ekf_update_group(
            x, P, n, col_a, col_b, z, var, np.inf, 0.0, 0.0, cal, np.empty_like(x),
            np.empty_like(x), dz_off, *extra, x_first, rover_size, rover_size)
        assert (dof, used, rejected) == (3, 3, 0)
        expected = x0 + k @ nu
        expected[2] = wrap_angle(expected[2])
        np.testing.assert_allclose(x[:n], expected, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P[:n, :n], ikh @ p0 @ ikh.T + var * k @ k.T, rtol=1e-9,
                                   atol=1e-9)
        assert nis == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-9)


def _setup(**kw):
    pose_cov = np.diag([0.3, 0.2, 0.01])
    pose_cov[0, 2] = pose_cov[2, 0] = 0.02
    base = dict(initial_pose=np.array([3.0, -2.0, 0.7]), initial_cov=pose_cov,
                sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01, terrain=TERRAIN,
                antenna_height_m=0.5)
    base.update(kw)
    return EstimatorSetup(**base)


@pytest.mark.parametrize("mode", ["along_ground", "ballistic"])
def test_launch_with_height_state_chains_the_landing(mode):
    """The launch of a node with a height state: ``x, y`` exactly as the map filter's
    launch (its mean, covariance and cross-covariance), ``z = h(L)`` with the Jacobian
    ``grad h(L) dL`` chained through the landing's analytic Jacobians (themselves held to
    central differences in tests/test_terrain_ekf.py) plus ``sigma_node_height_m^2``."""
    from phalanx.models.deployment import terrain_landing_jacobians, terrain_landing_point

    setup = _setup(launch_mode=mode, launch_elevation_rad=np.radians(35.0))
    event = NodeLaunched(0.0, 4, 30.0, 0.4, 3.0, np.radians(5.0))
    flat_ekf = ExtendedKalmanFilter(setup)
    flat_ekf.add_launched_node(event)
    ekf = ExtendedKalmanFilter(replace(setup, options={"node_height": "state",
                                                       "sigma_node_height_m": 0.3}))
    n0, x0, p0 = ekf.state.n, ekf.state.mean.copy(), ekf.state.cov.copy()
    ekf.add_launched_node(event)
    st, ref = ekf.state, flat_ekf.state
    assert st.n == n0 + 3
    xy = slice(n0, n0 + 2)
    np.testing.assert_allclose(st.x[xy], ref.x[xy], atol=1e-6)
    np.testing.assert_allclose(st.P[xy, xy], ref.P[xy, xy], rtol=1e-5)
    np.testing.assert_allclose(st.P[xy, :n0], ref.P[xy, :n0], rtol=1e-5, atol=1e-9)

    def land_z(v):  # the landing's height as a function of (x, y, heading, rho, beta)
        land = terrain_landing_point(v[:2], v[2] + v[4], v[3], TERRAIN, mode,
                                     np.radians(35.0))
        return TERRAIN.height(land)

    rho = event.range_m
    land, j_xy, j_bearing, j_range = terrain_landing_jacobians(
        x0[:2], x0[2] + 0.4, rho, TERRAIN, mode, np.radians(35.0))
    grad = TERRAIN.gradient(land)
    g_pose = np.r_[grad @ j_xy, grad @ j_bearing]
    g_launch = np.r_[grad @ j_range, grad @ j_bearing]
    assert st.x[n0 + 2] == pytest.approx(land_z(np.r_[x0[:3], rho, 0.4]), abs=1e-12)
    np.testing.assert_allclose(st.P[n0 + 2, :3], g_pose @ p0[:3, :3], rtol=1e-9)
    expected = (g_pose @ p0[:3, :3] @ g_pose
                + g_launch @ np.diag([3.0**2, np.radians(5.0) ** 2]) @ g_launch + 0.09)
    assert st.P[n0 + 2, n0 + 2] == pytest.approx(expected, rel=1e-9)
    assert st.is_positive_definite()


@pytest.mark.parametrize(("mode", "node_height"), [
    ("along_ground", "map"), ("ballistic", "map"), ("along_ground", "state")])
def test_ukf_sigma_point_launch_on_terrain_is_the_landing_linearization(mode, node_height):
    """The UKF's sigma-point launch over the map (each sigma point's own landing, the
    pose's effect on the landing included) agrees with the EKF's analytic linearization
    where the uncertainty is small enough for it to hold (1 cm, 1 mrad): mean, the new
    block and its cross-covariance with the pose."""
    from phalanx.estimators.ukf import UnscentedKalmanFilter

    pose_cov = np.diag([1e-4, 1e-4, 1e-6])
    setup = _setup(initial_cov=pose_cov, launch_mode=mode,
                   launch_elevation_rad=np.radians(35.0),
                   options={"node_height": node_height})
    event = NodeLaunched(0.0, 4, 30.0, 0.4, 0.01, 1e-3)
    ekf, ukf = ExtendedKalmanFilter(setup), UnscentedKalmanFilter(setup)
    n0 = ekf.state.n
    for f in (ekf, ukf):
        f.add_launched_node(event)
    e, u = ekf.state, ukf.state
    new = slice(n0, e.n)
    assert u.n == e.n
    np.testing.assert_allclose(u.x[new], e.x[new], atol=1e-3)
    # within 5 % of the block's scale: the sampled profile has kinks where it crosses the
    # map's cell edges, where the analytic derivative is one-sided
    scale = 0.05 * np.max(np.abs(e.P[new, new]))
    np.testing.assert_allclose(u.P[new, new], e.P[new, new], rtol=0.05, atol=scale)
    np.testing.assert_allclose(u.P[new, :3], e.P[new, :3], rtol=0.05, atol=scale)


def test_anchor_fixes_all_three_coordinates():
    """An anchor fix of a node with a height state sets ``x, y`` and ``z = h(x, y)``,
    uncorrelated with the rest."""
    ekf = ExtendedKalmanFilter(_setup(options={"node_height": "state"}))
    ekf.add_launched_node(NodeLaunched(0.0, 1, 20.0, 0.3, 2.0, 0.05))
    ekf.anchorize(NodeAnchorized(0.0, 1, np.array([10.0, 5.0]), 0.05))
    col = ekf.state.column(1)
    np.testing.assert_allclose(ekf.state.x[col:col + 3],
                               [10.0, 5.0, TERRAIN.height(np.array([10.0, 5.0]))])
    assert np.all(ekf.state.P[col:col + 3, :col] == 0.0)
    est = ekf.estimate()
    assert est.node_z_m is not None and est.node_cov_3d is not None
    assert est.node_cov_3d.shape == (3, 3) and est.map_cov.shape == (2, 2)


def test_node_height_state_is_refused_where_it_cannot_work():
    """Flat ground without heights (nothing to estimate) and estimators without the
    option: one ConfigError each."""
    with pytest.raises(ConfigError, match="node_height = 'state' needs 3-D ranges"):
        ExtendedKalmanFilter(_setup(terrain=None, options={"node_height": "state"}))
    for name in ("isam2", "rbpf", "ekf_batch", "mhekf", "ukf"):
        with pytest.raises(ConfigError, match="node_height"):
            estimator_class(name)(_setup(terrain=None, options={"node_height": "state"}))


NOISE_FREE = NoiseConfig(
    sigma_range_m=0.0, sigma_odometry_scale=0.0, sigma_speed_mps=0.0, gyro_drift_dph=0.0,
    gyro_arw_deg_per_sqrt_h=0.0, sigma_launch_range_fraction=0.0, sigma_launch_azimuth_deg=0.0,
    sigma_anchor_m=0.0)


def _rough_small(**overrides):
    return small_scenario(terrain=TerrainConfig(kind="rough", antenna_height_m=0.5),
                          **overrides)


@pytest.mark.parametrize("name", ["ekf", "ukf", "batch", "isam2",
                                  pytest.param("ekf_batch", marks=pytest.mark.heavy)])
def test_noise_free_run_with_height_states_recovers_the_truth(name):
    """Exact data on rough terrain, the estimator assuming small noise: final map (heights
    included) and path equal the truth to the millimetre; the estimate carries the joint
    ``x, y, z`` covariance node by node and its horizontal part (the smoothers:
    ``Point3`` nodes, tests/test_node_height_smoothers.py)."""
    # ekf_batch: the final re-optimization only (each periodic one costs a batch solve)
    hybrid = {"period_s": None, "burst_nis_per_dof": None} if name == "ekf_batch" else {}
    est = EstimatorConfig(name=name, sigma_speed_mps=0.001, sigma_turn_rate_radps=1e-4,
                          options={"node_height": "state", "sigma_node_height_m": 0.01,
                                   **hybrid})
    sc = _rough_small(noise=NOISE_FREE, estimator=est)
    truth, stream = simulate_truth(sc, np.random.default_rng(5))
    stream = replace(stream, sigma_range_m=0.01, deployments=[
        replace(d, sigma_range_m=0.01, sigma_azimuth_rad=0.001) for d in stream.deployments])
    setup = replace(estimator_setup(sc, truth), sigma_odometry_scale=0.001)
    out = estimator_class(name)(setup).run(stream)
    order = np.array(out.final.node_ids)
    assert np.ptp(truth.node_z_m) > 1.0  # the heights differ: there is something to get
    np.testing.assert_allclose(out.final.node_xy, truth.node_xy[order], atol=2e-3)
    np.testing.assert_allclose(out.final.node_z_m, truth.node_z_m[order], atol=2e-3)
    np.testing.assert_allclose(out.rover_pose[:, :2], truth.rover_poses[:, :2], atol=2e-3)
    n = len(order)
    assert out.final.node_cov_3d.shape == (3 * n, 3 * n)
    np.testing.assert_allclose(out.final.map_cov[:2, :2], out.final.node_cov_3d[:2, :2])


def _map_nees(name: str, runs: int) -> tuple[float, float, float]:
    """Mean final NEES over seeds ``0..runs-1`` of the small rough-terrain scenario (each
    run its own terrain), default options with height states: the horizontal map (every
    node's ``x, y`` jointly), the 3-D map (``x, y, z``) and the rover's pose."""
    sc = _rough_small(estimator=EstimatorConfig(name=name, options={"node_height": "state"}))
    flat, full, rovers = [], [], []
    for seed in range(runs):
        res = simulate(sc, seed=seed)
        f, tr = res.output.final, res.truth
        order = np.array(f.node_ids)
        err = np.column_stack([tr.node_xy[order] - f.node_xy,
                               tr.node_z_m[order] - f.node_z_m])
        full.append(err.ravel() @ np.linalg.solve(f.node_cov_3d, err.ravel()))
        flat.append(err[:, :2].ravel() @ np.linalg.solve(f.map_cov, err[:, :2].ravel()))
        e = tr.rover_poses[-1] - res.output.rover_pose[-1]
        e[2] = wrap_angle(e[2])
        rovers.append(e @ np.linalg.solve(res.output.rover_cov[-1], e))
    return float(np.mean(flat)), float(np.mean(full)), float(np.mean(rovers))


@pytest.mark.parametrize("runs", [12, pytest.param(300, marks=pytest.mark.heavy)])
def test_ekf_with_height_states_is_consistent_on_terrain(runs):
    """Final NEES of the EKF with height states over seeded rough-terrain runs: the rover
    (3 dof) inside the 95 % chi-square interval of its mean; the horizontal map (10 dof:
    five nodes) and the 3-D map (15 dof) not above their intervals (not overconfident) and
    at most 10 % below the horizontal one's lower end. They sit on the conservative side
    with the default ``sigma_node_height_m`` (0.2 m, for a real map's error: the
    simulator's map is exact): over 300 seeds 9.44 for 10 dof (interval [9.50, 10.51]);
    with 1 cm the heights turn overconfident (per-node height NEES mean 2.0, median 0.42
    over 30 seeds: the bilinear map's slope changes across its cells within a landing's
    uncertainty; docs/terrain.md)."""
    flat, full, rover = _map_nees("ekf", runs)
    lo, hi = chi2_mean_interval(10, runs)
    assert 0.9 * lo <= flat <= hi
    assert full <= chi2_mean_interval(15, runs)[1]
    lo, hi = chi2_mean_interval(3, runs)
    assert lo <= rover <= hi


LOOP_SCENARIO = Path(__file__).resolve().parents[1] / "docs" / "examples" / "rough_loop.toml"
"""The 3-D loop scenario of the node-height checks (shared with the other of test/benchmark)."""


@pytest.mark.parametrize("name", ["ekf", pytest.param("isam2", marks=pytest.mark.heavy)])
def test_3d_pyfg_in_unknown_mode_estimates_the_beacon_heights(tmp_path, name):
    """A 3-D simulation (a square loop on rough ground) written by ``phalanx export`` and
    read back as a 3-D pyfg recording without a map: in unknown mode with
    ``node_height = "state"`` every beacon is placed in 3-D (the delayed initialization's
    3-D fit, then the EKF, or iSAM2 with ``Point3`` beacons: 30 s, behind ``-m heavy``);
    seed 0 measured 0.16 m horizontal, 0.51 m 3-D with the EKF (heights 0.48 m RMSE
    against 0.83 m for every beacon at the rover's median height; they are weakly
    observed: the rover's height varies by 4 m), 0.15 m and 0.54 m with iSAM2. Without the
    option the mode is refused."""
    from phalanx.cli import main
    from phalanx.datasets.evaluate import evaluate_recording
    from phalanx.io.pyfg import read_pyfg

    scenario = LOOP_SCENARIO
    path = tmp_path / "loop.pyfg"
    assert main(["export", str(scenario), "--seed", "0", "--out", str(path)]) == 0
    rec = read_pyfg(path)
    assert rec.is_3d and rec.beacon_z_m is not None
    res = evaluate_recording(rec, name, mode="unknown", options={"node_height": "state"})
    assert res.output.extras["never_initialized"] == []
    assert res.beacon_rmse_m < 0.25
    assert res.beacon_rmse_3d_m < 0.7
    with pytest.raises(ConfigError, match="node_height=state"):
        evaluate_recording(rec, name, mode="unknown")


def test_multilaterate_3d_recovers_a_point_from_anchors_of_known_height():
    """Noise-free 3-D ranges from anchors on a climbing curve: the 3-D fit gives the
    node's ``x, y, z`` to 2 mm (the weak priors on the height, around the anchors' median,
    and on the range calibration pull it by 1.3 mm at most here); the horizontal fit of the
    same ranges misses by more than 5 cm."""
    from phalanx.estimators.initialization import multilaterate, multilaterate_3d

    t = np.linspace(0.0, 3.0, 40)
    anchors = np.column_stack([12 * np.cos(t), 9 * np.sin(t)])
    anchor_z = 2.0 * np.sin(2 * t)
    node = np.array([3.0, 2.0, -1.5])
    ranges = np.sqrt(np.sum((anchors - node[:2]) ** 2, axis=1) + (anchor_z - node[2]) ** 2)
    sigma = np.full(t.shape, 0.01)
    out = multilaterate_3d(anchors, anchor_z, ranges, sigma)
    assert out is not None
    _, position, cov = out
    np.testing.assert_allclose(position, node, atol=2e-3)
    assert np.all(np.linalg.eigvalsh(cov) > 0.0)
    flat = multilaterate(anchors, ranges, sigma)
    assert flat is not None and np.linalg.norm(flat.position_m - node[:2]) > 0.05


@pytest.mark.parametrize("mode", ["along_ground", "ballistic"])
def test_smoother_launch_factor_jacobians_match_central_differences(mode):
    """The smoothers' launch over the map (``ground_launch_error``): the residual is the
    node minus the landing point, its pose Jacobian (GTSAM's Pose2 tangent: the landing's
    dependence on the pose, no longer neglected) and point Jacobian against central
    differences through ``Pose2.retract``."""
    import gtsam

    from phalanx.estimators.factor_graph import ground_launch_error

    pose = np.array([3.37, -2.21, 0.7])
    point = np.array([20.0, 18.0])
    args = (30.0, 0.4, TERRAIN, mode, np.radians(35.0))
    _, h_pose, h_point, _ = ground_launch_error(pose, point, *args)

    def at_pose(delta):
        p = gtsam.Pose2(*pose).retract(delta)
        return ground_launch_error(np.array([p.x(), p.y(), p.theta()]), point, *args)[0]

    np.testing.assert_allclose(h_pose, _central(at_pose, np.zeros(3), 1e-5), rtol=2e-2,
                               atol=2e-3)
    np.testing.assert_allclose(
        h_point, _central(lambda q: ground_launch_error(pose, q, *args)[0], point), atol=1e-8)


@pytest.mark.parametrize("name", ["ekf_fej", "ekf"])
def test_compiled_run_with_height_states_is_the_event_loop(name):
    """The compiled whole-stream loop with node heights as states (launches, drops,
    anchors, first-estimate Jacobians of the crater) equals the event-by-event handlers to
    1e-9: trajectory, covariances, final map with heights and NIS."""
    from phalanx.scenario import load_scenario

    sc = load_scenario("crater")
    sc = sc.model_copy(update={"estimator": sc.estimator.model_copy(
        update={"name": name, "options": {"node_height": "state"}})})
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = estimator_setup(sc, truth)
    cls = estimator_class(name)
    fast = cls(setup).run(stream)
    slow = Estimator.run(cls(setup), stream)
    for a, b in ((fast.rover_pose, slow.rover_pose), (fast.rover_cov, slow.rover_cov),
                 (fast.final.node_xy, slow.final.node_xy),
                 (fast.final.node_z_m, slow.final.node_z_m),
                 (fast.final.node_cov_3d, slow.final.node_cov_3d), (fast.nis, slow.nis)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    assert fast.final.node_cov_3d.shape[0] == 3 * len(fast.final.node_ids)
