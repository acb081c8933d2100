"""The joint team smoothers (``isam2``, ``batch``): one factor graph for every rover, the
shared nodes and the rover-to-rover ranges. The rover-to-rover range factor against central
differences; a passive second rover changes nothing; the joint smoothers track a simulated
team as the joint EKF does; rover order on TIERS changes nothing but labels."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("gtsam", reason="the smoothers need the optional extra phalanx[gtsam]")

from test_team import (  # noqa: E402
    _single_run,
    _team_scenario,
    _with_passive_rover,
)

from phalanx.estimators import make_estimator  # noqa: E402
from phalanx.estimators.factor_graph import pose_pose_range_error  # noqa: E402
from phalanx.models.numerical import numerical_jacobian  # noqa: E402
from phalanx.simulation.team import simulate_team  # noqa: E402


def _retract(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """GTSAM's Pose2 retraction ``p * Expmap(delta)`` (body-frame tangent)."""
    import gtsam

    p = gtsam.Pose2(*pose).compose(gtsam.Pose2.Expmap(delta))
    return np.array([p.x(), p.y(), p.theta()])


@pytest.mark.parametrize("seed", range(4))
def test_rover_to_rover_range_factor_matches_central_differences(seed):
    """Residual and Jacobians (both Pose2 tangents, the calibration) of the range between
    two rovers' points through their dead-reckoned offsets."""
    rng = np.random.default_rng(seed)
    pose_a = np.array([*rng.normal(0.0, 10.0, 2), rng.uniform(-np.pi, np.pi)])
    pose_b = np.array([*rng.normal(0.0, 10.0, 2), rng.uniform(-np.pi, np.pi)])
    off_a, off_b = rng.normal(0.0, 2.0, 2), rng.normal(0.0, 2.0, 2)
    cal = np.array([rng.normal(0.0, 0.3), rng.normal(0.0, 0.02)])
    z = 7.5
    e, h_a, h_b, h_c = pose_pose_range_error(pose_a, off_a, pose_b, off_b, cal, z)
    world_a = pose_a[:2] + np.array([[np.cos(pose_a[2]), -np.sin(pose_a[2])],
                                     [np.sin(pose_a[2]), np.cos(pose_a[2])]]) @ off_a
    world_b = pose_b[:2] + np.array([[np.cos(pose_b[2]), -np.sin(pose_b[2])],
                                     [np.sin(pose_b[2]), np.cos(pose_b[2])]]) @ off_b
    assert e[0] == pytest.approx((1 + cal[1]) * np.linalg.norm(world_a - world_b) + cal[0] - z)

    def res(pa, pb, c):
        return pose_pose_range_error(pa, off_a, pb, off_b, c, z)[0]

    np.testing.assert_allclose(
        h_a, numerical_jacobian(lambda d: res(_retract(pose_a, d), pose_b, cal), np.zeros(3)),
        atol=1e-7)
    np.testing.assert_allclose(
        h_b, numerical_jacobian(lambda d: res(pose_a, _retract(pose_b, d), cal), np.zeros(3)),
        atol=1e-7)
    np.testing.assert_allclose(h_c, numerical_jacobian(lambda c: res(pose_a, pose_b, c), cal),
                               atol=1e-7)


@pytest.mark.parametrize("name", ["isam2", "batch"])
def test_passive_second_rover_changes_nothing(name):
    """A second rover that never moves and never ranges is a separate part of the graph:
    the first rover's path, the map and its covariance are those of the rover alone (to the
    solver's rounding: another elimination order), the second stays at its start."""
    from phalanx.simulation.team import simulate_team_truth, team_setup

    sc = _team_scenario(1, legs_m=40.0)
    truth, stream, told = simulate_team_truth(sc, np.random.default_rng(5))
    setup = replace(team_setup(sc, truth, told), options={"pose_every": 3})
    two = replace(setup, initial_pose=np.array([setup.start_poses()[0], [5.0, 5.0, 1.0]]),
                  initial_cov=np.zeros((6, 6)))
    ref = make_estimator(name, setup).run(stream)
    team = make_estimator(name, two).run(_with_passive_rover(stream))
    np.testing.assert_allclose(team.rover_pose, ref.rover_pose, atol=1e-7)
    np.testing.assert_allclose(team.team_pose[:, 0], ref.rover_pose, atol=1e-7)
    np.testing.assert_allclose(team.team_cov[:, 0], ref.rover_cov, atol=1e-8)
    np.testing.assert_allclose(team.final.node_xy, ref.final.node_xy, atol=1e-7)
    np.testing.assert_allclose(team.final.map_cov, ref.final.map_cov, atol=1e-8)
    np.testing.assert_allclose(team.team_pose[:, 1], np.tile([5.0, 5.0, 1.0], (
        stream.n_steps + 1, 1)), atol=1e-5)
    assert team.n_ranges_used == ref.n_ranges_used > 100


def test_joint_smoothers_track_the_team_as_the_joint_ekf():
    """Over 12 seeded runs of a three-rover team ranging each other, the joint ``isam2``
    (online) and ``batch`` (smoothed) paths and maps are as accurate as the joint EKF's
    (median within 25 %, the smoothed batch paths better), every rover-to-rover range is
    used, and the online iSAM2 covariance is consistent (mean final-pose NEES per rover
    below 3 x its 3 dof: the EKF's linearization, not a tuned bound)."""
    from phalanx.metrics.consistency import nees, pose_error

    sc = _team_scenario(3, legs_m=20.0)
    runs = 12
    rover, node, final_nees = {}, {}, []
    for name in ("ekf", "isam2", "batch"):
        rover[name], node[name] = [], []
        for seed in range(runs):
            res = simulate_team(sc, seed=seed, estimator=name)
            rover[name].append(res.metrics.pooled_rover_rmse_m)
            node[name].append(res.metrics.node_rmse_m)
            assert res.output.n_ranges_used == res.stream.range_m.shape[0]
            if name == "isam2":
                assert res.output.extras["smoothed_team_pose"].shape == res.output.team_pose.shape
                for r in range(3):
                    pose, cov = res.output.rover_track(r)
                    final_nees.append(nees(pose_error(res.truth.rover_poses(r)[-1], pose[-1]),
                                           cov[-1]))
    ekf_rover, ekf_node = np.median(rover["ekf"]), np.median(node["ekf"])
    for name in ("isam2", "batch"):
        assert np.median(rover[name]) < 1.25 * ekf_rover, (name, rover)
        assert np.median(node[name]) < 1.25 * ekf_node, (name, node)
    assert np.median(rover["batch"]) < ekf_rover
    assert np.mean(final_nees) < 9.0


def test_start_cross_covariance_is_refused():
    """The smoothers put one prior on each rover's start: a joint start covariance with
    cross terms is a clear error, not a silently dropped correlation."""
    from phalanx.errors import ConfigError
    from phalanx.simulation.run import estimator_setup

    run = _single_run()
    setup = estimator_setup(run.scenario, run.truth)
    cov = np.eye(6) * 0.1
    cov[0, 3] = cov[3, 0] = 0.05
    team = replace(setup, initial_pose=np.array([setup.initial_pose, [5.0, 5.0, 1.0]]),
                   initial_cov=cov)
    with pytest.raises(ConfigError, match="block-diagonal"):
        make_estimator("isam2", team)


def test_isam2_handle_is_the_solvers_own_linearization_point():
    """The handle the smoother keeps on iSAM2's linearization point is iSAM2's own
    ``Values`` (it holds every variable the solver took in after it was taken, at the
    start): a copy would stay empty, and every Python factor called from inside iSAM2 would
    copy the whole ``Values`` again (an update's cost then grows with the run)."""
    from phalanx.simulation.team import simulate_team_truth, team_setup

    sc = _team_scenario(2, legs_m=10.0)
    truth, stream, told = simulate_team_truth(sc, np.random.default_rng(2))
    est = make_estimator("isam2", team_setup(sc, truth, told))
    est.run(stream)
    solved = est.isam.calculateEstimate().size()
    assert solved > 20 and est._theta.size() == solved


def _lane_run(lag_s: float | None, stop_rover_1: bool = False):
    """Joint iSAM2 on a two-rover lane team (300 steps each, 12 nodes), plain or with a
    fixed lag; rover 1 optionally stops halfway while rover 0 drives on (it keeps being
    ranged)."""
    from phalanx.scenario.model import Scenario
    from phalanx.simulation.team import lane_team, simulate_team_truth, team_setup

    sc = lane_team(2, 300)
    if stop_rover_1:
        doc = sc.model_dump(exclude_unset=True)
        rover = doc["rovers"][1]
        rover["waypoints_m"] = [(30.0, rover["start_xy_m"][1])]
        for node in rover["nodes"]:
            node["launch_at_distance_m"] /= 2
        sc = Scenario.model_validate(doc)
    truth, stream, told = simulate_team_truth(sc, np.random.default_rng(1))
    # iSAM2's own final estimates (converge_final = false): the online paths and the
    # window's final, not the final Levenberg-Marquardt over the whole graph
    options = {"converge_final": False} | ({} if lag_s is None else {"fixed_lag_s": lag_s})
    est = make_estimator("isam2", replace(team_setup(sc, truth, told), options=options))
    return est, est.run(stream)


def test_fixed_lag_isam2_marginalizes_without_changing_the_online_estimate():
    """``fixed_lag_s``: the window stays bounded (all 1,216 variables of the plain run
    against at most 1.5 lags of keyframes), while the online paths and the map equal the
    plain iSAM2's (marginalizing at the linearization point iSAM2 keeps anyway is exact;
    measured 1e-12). With a lag longer than the run nothing leaves the window and the
    smoothed paths are the plain ones too, from fewer factors (each node pair's fused
    factor is replaced, not added to). A short lag (20 s) moves the online paths by
    millimetres (measured 4.7 mm) and its smoothed paths are every keyframe's estimate
    when it left the window, for every step."""
    plain_est, plain = _lane_run(None)
    whole_est, whole = _lane_run(1e4)
    np.testing.assert_allclose(whole.team_pose, plain.team_pose, atol=1e-9)
    np.testing.assert_allclose(whole.final.node_xy, plain.final.node_xy, atol=1e-9)
    np.testing.assert_allclose(whole.extras["smoothed_team_pose"],
                               plain.extras["smoothed_team_pose"], atol=1e-9)
    assert (whole_est.isam.getFactorsUnsafe().nrFactors()
            < plain_est.isam.getFactorsUnsafe().nrFactors() - 500)
    lag_est, lag = _lane_run(60.0)
    np.testing.assert_allclose(lag.team_pose, plain.team_pose, atol=1e-6)
    np.testing.assert_allclose(lag.final.node_xy, plain.final.node_xy, atol=1e-6)
    # 2 rovers x (pose + odometry scale) per 1 s keyframe over 1.5 lags, and 12 nodes
    assert plain_est._theta.size() > 1200 and lag_est._theta.size() <= 2 * 2 * 91 + 12
    short_est, short = _lane_run(20.0)
    assert 1e-4 < np.abs(short.team_pose - plain.team_pose).max() < 0.02
    smoothed = short.extras["smoothed_team_pose"]
    assert smoothed.shape == plain.team_pose.shape and np.all(np.isfinite(smoothed))
    assert short_est._theta.size() <= 2 * 2 * 31 + 12


def test_auto_lag_is_twice_the_time_to_drive_one_node_distance():
    """``fixed_lag_s = "auto"``: nodes launched 10 m aside at 0.2 m/s give a lag of
    2 x 50 s, and the online paths and the map are the plain iSAM2's (measured 2e-12) with
    half its variables in the window, where a fixed 30 s lag, shorter than the time to
    localize a node, moves them (this seed: 4.7 mm; seed 5: 0.27 m, node RMSE 0.084
    against 0.045 m, while "auto" stays at 2e-12 there too)."""
    plain = _lane_run(None)[1]
    est, auto = _lane_run("auto")
    assert est.lag_s() == pytest.approx(100.0, rel=0.02)
    np.testing.assert_allclose(auto.team_pose, plain.team_pose, atol=1e-6)
    np.testing.assert_allclose(auto.final.node_xy, plain.final.node_xy, atol=1e-6)
    assert est._theta.size() <= 2 * 2 * 151 + 12
    short = _lane_run(30.0)[1]
    assert np.abs(short.team_pose - plain.team_pose).max() > 1e-3


def test_fixed_lag_keeps_a_stopped_rovers_keyframe():
    """A rover that stops halfway keeps its last keyframe in the window (others still range
    it) and the run equals the plain iSAM2's."""
    plain = _lane_run(None, stop_rover_1=True)[1]
    est, lag = _lane_run(20.0, stop_rover_1=True)
    assert est.isam.valueExists(est.chains[1].kf_key)
    assert est.chains[1].kf_step < est.chains[0].kf_step - 100
    np.testing.assert_allclose(lag.team_pose, plain.team_pose, atol=1e-6)


@pytest.mark.parametrize("calibrate", [False, True])
def test_rover_node_range_between_keyframes_uses_the_scaled_segment(calibrate):
    """A rover-node range between keyframes (``pose_every = 3``) ties the node to the
    keyframe through the segment under the current odometry scale, as the rover-rover and
    the calibrated ranges do (it used the nominal segment): at the current values its
    residual is ``||t_kf + R_kf s T - p|| - z``, here with the scale estimate set to 1.1."""
    import gtsam

    from phalanx.estimators.factor_graph import node_key
    from phalanx.events import Odometry
    from phalanx.simulation.run import estimator_setup

    run = _single_run()
    options = {"pose_every": 3, "calibrate_range": calibrate}
    est = make_estimator("isam2", replace(estimator_setup(run.scenario, run.truth),
                                          options=options))
    for event in run.stream:
        est.process(event)
        if isinstance(event, Odometry) and est.nodes and est.segment.steps == 2:
            break
    est.scale_value = lambda rover=0: 1.1
    node, z = est.nodes[0], 7.0
    est._add_range_blocks()  # isam2 holds calibrated ranges until its next update
    est._add_rover_range(node, z, 0.2)
    est._add_range_blocks()  # this one alone: its own factor
    factor = est.new_factors.at(est.new_factors.size() - 1)
    values = gtsam.Values()
    kf = est.pose_value(est.kf_key)
    values.insert(est.kf_key, kf)
    p = np.asarray(kf.transformFrom(gtsam.Point2(6.0, 0.0)))  # ahead: along the segment
    values.insert(node_key(node), p)
    if calibrate:
        from phalanx.estimators.factor_graph import CALIBRATION_KEY

        values.insert(CALIBRATION_KEY, np.zeros(2))
    def residual(scale: float) -> float:
        at = kf.transformFrom(gtsam.Point2(*(scale * est.segment.t)))
        return float(np.linalg.norm(np.asarray(at) - p) - z)

    assert abs(float(factor.unwhitenedError(values)[0]) - residual(1.1)) < 1e-9
    assert abs(residual(1.1) - residual(1.0)) > 0.015  # the nominal segment: 2 cm short


def test_batch_refuses_a_fixed_lag():
    """``fixed_lag_s`` is iSAM2's: the batch refuses it in one line instead of ignoring it."""
    from phalanx.errors import ConfigError
    from phalanx.simulation.run import estimator_setup

    run = _single_run()
    setup = replace(estimator_setup(run.scenario, run.truth), options={"fixed_lag_s": 30.0})
    with pytest.raises(ConfigError, match="fixed_lag_s is an isam2 option"):
        make_estimator("batch", setup)
