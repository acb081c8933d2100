"""Ground truth, the event stream, and the EKF run end to end."""

import math

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.estimators import EstimatorSetup
from phalanx.estimators.base import Estimator
from phalanx.estimators.ekf import ExtendedKalmanFilter
from phalanx.events import ROVER, NodeLaunched, Odometry, Ranges
from phalanx.models.deployment import sample_landing
from phalanx.scenario import EstimatorConfig, NoiseConfig, RangingConfig
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

NOISE_FREE = NoiseConfig(
    sigma_range_m=0.0, sigma_odometry_scale=0.0, sigma_speed_mps=0.0, gyro_drift_dph=0.0,
    gyro_arw_deg_per_sqrt_h=0.0, sigma_launch_range_fraction=0.0, sigma_launch_azimuth_deg=0.0,
    sigma_anchor_m=0.0,
)


@pytest.mark.parametrize("filter_sigmas", [None, (0.01, 1e-3)])
def test_noise_free_estimate_equals_truth(filter_sigmas):
    """With every noise source off, the EKF estimate equals the truth over the whole run,
    also when the filter assumes process noise (so every range really updates the state)."""
    est = EstimatorConfig()
    if filter_sigmas is not None:
        est = EstimatorConfig(sigma_speed_mps=filter_sigmas[0],
                              sigma_turn_rate_radps=filter_sigmas[1])
    res = simulate(small_scenario(noise=NOISE_FREE, estimator=est), seed=5)
    np.testing.assert_allclose(res.output.rover_pose, res.truth.rover_poses, atol=1e-9)
    np.testing.assert_allclose(res.output.final.node_xy, res.truth.node_xy, atol=1e-9)
    assert res.metrics.n_ranges_used > 1000
    if filter_sigmas is not None:
        assert res.output.rover_cov[-1, 0, 0] > 0.0


def test_same_seed_same_numbers_different_seed_different():
    """Reproducible from the seed alone; another seed gives another run."""
    sc = small_scenario()
    a, b, c = simulate(sc, seed=11), simulate(sc, seed=11), simulate(sc, seed=12)
    np.testing.assert_array_equal(a.truth.rover_poses, b.truth.rover_poses)
    np.testing.assert_array_equal(a.output.rover_pose, b.output.rover_pose)
    assert a.metrics == b.metrics
    assert not np.allclose(a.truth.rover_poses, c.truth.rover_poses)
    assert a.metrics.node_rmse_m != c.metrics.node_rmse_m


@pytest.mark.parametrize("options", [
    {}, {"gyro_bias_state": True}, {"calibrate_range": True, "tukey_c": 4.0, "gate_sigma": 5.0},
])
def test_compiled_run_equals_event_by_event_loop(options):
    """EKF.run (one compiled loop) gives the same output as feeding events one by one."""
    sc = small_scenario(nodes=[*small_scenario().nodes[:3]],
                        estimator=EstimatorConfig(options=options))
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = estimator_setup(sc, truth)
    fast = ExtendedKalmanFilter(setup).run(stream)
    slow = Estimator.run(ExtendedKalmanFilter(setup), stream)
    np.testing.assert_allclose(fast.rover_pose, slow.rover_pose, atol=1e-12)
    np.testing.assert_allclose(fast.final.map_cov, slow.final.map_cov, atol=1e-12)
    np.testing.assert_allclose(fast.nis, slow.nis, atol=1e-10)
    assert fast.n_ranges_used == slow.n_ranges_used


def test_stream_order_and_ranges_follow_the_model():
    """Odometry opens each step; ranges only between deployed members within comm range,
    never to oneself; 'all' ranges each connected pair in both directions."""
    sc = small_scenario()
    truth, stream = simulate_truth(sc, np.random.default_rng(0))
    events = list(stream)
    assert sum(isinstance(e, Odometry) for e in events) == stream.n_steps
    deployed: set[int] = set()
    for e in events:
        if isinstance(e, NodeLaunched):
            deployed.add(e.node)
        if isinstance(e, Ranges):
            assert e.member == ROVER or e.member in deployed
            assert set(e.others.tolist()) <= deployed | {ROVER}
            assert e.member not in e.others
    step = stream.range_step
    pos = np.concatenate([truth.rover_poses[:, None, :2], np.broadcast_to(
        truth.node_xy, (truth.times_s.size, *truth.node_xy.shape))], axis=1)
    ia = np.where(stream.range_member == ROVER, 0, stream.range_member + 1)
    ib = np.where(stream.range_other == ROVER, 0, stream.range_other + 1)
    true_d = np.linalg.norm(pos[step, ia] - pos[step, ib], axis=1)
    assert true_d.max() <= sc.ranging.comm_range_m
    resid = stream.range_m - true_d
    assert abs(resid.std() - sc.noise.sigma_range_m) < 0.01
    pairs = set(zip(step.tolist(), ia.tolist(), ib.tolist(), strict=True))
    assert all((s, b, a) in pairs for s, a, b in pairs)


def test_dropout_removes_the_requested_fraction():
    """A 30 % dropout keeps about 70 % of the in-range ranges (binomial 5-sigma band)."""
    full = simulate_truth(small_scenario(), np.random.default_rng(0))[1]
    sc = small_scenario(ranging=RangingConfig(dropout_probability=0.3))
    kept = simulate_truth(sc, np.random.default_rng(0))[1]
    n = full.range_m.size
    band = 5 * math.sqrt(n * 0.3 * 0.7)
    assert abs(kept.range_m.size - 0.7 * n) < band


def test_pairs_once_and_rover_only():
    """'once' ranges each pair in one direction; 'rover' only from the rover to nodes."""
    both = simulate_truth(small_scenario(), np.random.default_rng(0))[1]
    once = simulate_truth(small_scenario(ranging=RangingConfig(pairs="once")),
                          np.random.default_rng(0))[1]
    rover = simulate_truth(small_scenario(ranging=RangingConfig(pairs="rover")),
                           np.random.default_rng(0))[1]
    assert once.range_m.size * 2 == both.range_m.size
    assert np.all(rover.range_member == ROVER) and np.all(rover.range_other >= 0)


def test_deployment_sampler_matches_launch_parameters():
    """Landings: mean and covariance of (rho, beta) recovered from 20 000 draws."""
    rng = np.random.default_rng(7)
    pose = np.array([3.0, -1.0, 0.5])
    rho_t, beta_t, s_rho, s_beta = 25.0, 0.8, 2.5, np.radians(5.0)
    pts = np.array([sample_landing(rng, pose, rho_t, beta_t, s_rho, s_beta) for _ in range(20000)])
    d = pts - pose[:2]
    rho = np.linalg.norm(d, axis=1)
    beta = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
    n = rho.size
    assert abs(rho.mean() - rho_t) < 5 * s_rho / math.sqrt(n)
    assert abs(beta.mean() - beta_t) < 5 * s_beta / math.sqrt(n)
    assert abs(rho.std() / s_rho - 1) < 0.05
    assert abs(beta.std() / s_beta - 1) < 0.05
    assert abs(np.corrcoef(rho, beta)[0, 1]) < 0.05


def test_dead_reckoning_error_matches_five_percent_odometry_model():
    """0 nodes, straight 100 m: final along-track error std is 5 % of the distance (the
    per-run scale), within the sampling error of 400 runs; the EKF's own sigma agrees."""
    sc = small_scenario(nodes=[], rover=small_scenario().rover.model_copy(
        update={"waypoints_m": [(100.0, 0.0)]}))
    along, sigma = [], []
    for seed in range(400):
        res = simulate(sc, seed=seed)
        along.append(res.truth.rover_poses[-1, 0] - 100.0)
        sigma.append(math.sqrt(res.output.rover_cov[-1, 0, 0]))
    expected = math.hypot(0.05 * 100.0, 0.005 * math.sqrt(1000))
    got = float(np.std(along))
    assert abs(got / expected - 1.0) < 4.0 / math.sqrt(2 * 400)
    assert abs(np.mean(sigma) / expected - 1.0) < 0.01
    assert abs(np.mean(along)) < 4 * expected / math.sqrt(400)


def test_anchorization_replaces_estimate_and_excludes_from_metric():
    """An anchor is fixed near its true position and not counted in node RMSE."""
    base = small_scenario()
    nodes = [n.model_copy(update={"anchor": i == 1}) for i, n in enumerate(base.nodes)]
    res = simulate(small_scenario(nodes=nodes), seed=2)
    assert res.truth.anchorized.tolist() == [False, True, False, False, False]
    assert res.metrics.n_anchors == 1
    est = dict(zip(res.output.final.node_ids, res.output.final.node_xy, strict=True))
    assert np.linalg.norm(est[1] - res.truth.node_xy[1]) < 1.0
    err = np.linalg.norm(res.truth.node_xy - np.array([est[i] for i in range(5)]), axis=1)
    np.testing.assert_allclose(res.metrics.node_rmse_m, np.sqrt(np.mean(err[[0, 2, 3, 4]] ** 2)))


def test_estimator_setup_rejects_unknown_estimator():
    """An unknown estimator name is a ConfigError that lists the available ones."""
    from phalanx.errors import ConfigError

    with pytest.raises(ConfigError, match="available: .*ekf"):
        simulate(small_scenario(), seed=0, estimator="nope")


def test_ekf_without_prior_for_a_node_is_a_clear_error():
    """The EKF cannot initialise a node without a prior and says which estimator can."""
    from phalanx.errors import ConfigError
    from phalanx.events import NodePrior

    ekf = ExtendedKalmanFilter(EstimatorSetup(np.zeros(3), np.zeros((3, 3)), 0.01, 0.001))
    with pytest.raises(ConfigError, match="prior for node 4"):
        ekf.add_node_prior(NodePrior(0.0, 4, None, None))
