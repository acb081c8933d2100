"""``ekf_batch`` on a team: the joint EKF online, the batch re-optimization over every
rover's poses, the hand-back of each rover's optimum into the filter."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from test_team import NOISE_FREE, _team_scenario, _with_passive_rover

from phalanx.estimators import make_estimator
from phalanx.estimators.factor_graph import node_key
from phalanx.events import NodeLaunched
from phalanx.scenario.model import EstimatorConfig
from phalanx.simulation.team import simulate_team_truth, team_setup

# every re-optimization trigger off: one batch at the end only
FINAL_ONLY = {"period_s": None, "burst_nis_per_dof": None}


def _run(scenario, seed: int, options: dict):
    truth, stream, told = simulate_team_truth(scenario, np.random.default_rng(seed))
    setup = replace(team_setup(scenario, truth, told), options=options)
    est = make_estimator("ekf_batch", setup)
    return est, est.run(stream), truth, stream, setup


def test_passive_second_rover_changes_nothing():
    """A second rover that never moves and never ranges (its own start prior, no cross
    terms) changes neither the first rover's filtered path nor the fed-back map: the numbers
    of the rover alone, to the solver's rounding (another elimination order), through two
    re-optimizations during the run and the final one; the second stays at its start."""
    sc = _team_scenario(1, legs_m=40.0)
    est, ref, _, stream, setup = _run(sc, 5, {"period_s": 30.0})
    two = replace(setup, initial_pose=np.array([setup.start_poses()[0], [5.0, 5.0, 1.0]]),
                  initial_cov=np.zeros((6, 6)))
    team_est = make_estimator("ekf_batch", two)
    team = team_est.run(_with_passive_rover(stream))
    assert team.extras["n_reoptimizations"] == ref.extras["n_reoptimizations"] >= 3
    np.testing.assert_allclose(team.team_pose[:, 0], ref.rover_pose, atol=1e-7)
    np.testing.assert_allclose(team.team_cov[:, 0], ref.rover_cov, atol=1e-8)
    np.testing.assert_allclose(team.final.node_xy, ref.final.node_xy, atol=1e-7)
    np.testing.assert_allclose(team.final.map_cov, ref.final.map_cov, atol=1e-8)
    np.testing.assert_allclose(team.nis, ref.nis, atol=1e-6)
    np.testing.assert_allclose(team.team_pose[:, 1], np.tile([5.0, 5.0, 1.0], (
        stream.n_steps + 1, 1)), atol=1e-6)
    np.testing.assert_allclose(team.extras["smoothed_rover_pose"],
                               ref.extras["smoothed_rover_pose"], atol=1e-7)
    smoothed = team.extras["smoothed_team_pose"]
    np.testing.assert_allclose(smoothed[:, 0][est.batch.keyframes],
                               ref.extras["smoothed_rover_pose"], atol=1e-7)
    np.testing.assert_allclose(smoothed[:, 1], np.tile([5.0, 5.0, 1.0], (
        stream.n_steps + 1, 1)), atol=1e-6)


def test_team_setup_of_one_is_the_single_rover_run():
    """The team setup of a one-rover team ((1, 3) start) on a single rover's stream gives
    the single-rover ``ekf_batch``'s numbers (one rover is a team of one)."""
    from test_estimators_extra import short_scenario

    from phalanx.simulation.run import estimator_setup
    from phalanx.simulation.truth import simulate_truth

    sc = short_scenario()
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    opts = {"period_s": 50.0}
    setup = replace(estimator_setup(sc, truth), options=opts)
    ref = make_estimator("ekf_batch", setup).run(stream)
    one = replace(setup, initial_pose=np.asarray(setup.initial_pose)[None])
    assert one.n_rovers == 1
    out = make_estimator("ekf_batch", one).run(stream)
    assert out.extras["n_reoptimizations"] == 4
    np.testing.assert_allclose(out.rover_pose, ref.rover_pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.rover_cov, ref.rover_cov, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.final.node_xy, ref.final.node_xy, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.final.map_cov, ref.final.map_cov, rtol=0, atol=1e-9)


def _told_noise(stream):
    """``stream`` with every value kept and nonzero sigmas told (ranges 5 cm, launches
    10 cm / 0.05 rad, anchors 5 cm): exact data that the estimator weighs as noisy (with
    the zero sigmas of noise-free data the batch's marginals are numerically indeterminate:
    GTSAM refuses them, and nothing would be fed back)."""
    deps = tuple(replace(d, sigma_range_m=0.1, sigma_azimuth_rad=0.05)
                 if isinstance(d, NodeLaunched) else d for d in stream.deployments)
    return replace(stream, sigma_range_m=0.05, range_sigma_m=None, deployments=deps,
                   anchorizations=tuple(replace(a, sigma_m=0.05)
                                        for a in stream.anchorizations))


@pytest.mark.parametrize("rovers", [2, 3])
def test_noise_free_team_recovers_the_truth(rovers):
    """Every noise off, rover-to-rover ranges exact (the estimator told nonzero sigmas),
    five re-optimizations during the run: each rover's filtered path, each rover's pose
    fed back last and every node equal the truth (a rover's optimum handed to another's
    columns would not)."""
    sc = _team_scenario(rovers, noise=NOISE_FREE, team={"sigma_rover_range_m": 0.0})
    truth, stream, told = simulate_team_truth(sc, np.random.default_rng(2))
    setup = replace(team_setup(sc, truth, told), options={"period_s": 20.0},
                    sigma_speed_mps=0.01, sigma_turn_rate_radps=1e-3, rover_sigmas=())
    est = make_estimator("ekf_batch", setup)
    out = est.run(_told_noise(stream))
    assert out.extras["n_reoptimizations"] == 5 and out.extras["n_failed_reoptimizations"] == 0
    for r in range(rovers):
        steps = truth.rover_steps[r]
        np.testing.assert_allclose(out.rover_track(r)[0][steps], truth.rover_poses(r),
                                   atol=1e-9)
    np.testing.assert_allclose(est.team_estimate()[0], truth.team_poses[-1], atol=1e-9)
    np.testing.assert_allclose(out.final.node_xy, truth.node_xy[list(out.final.node_ids)],
                               atol=1e-9)
    assert np.sum((stream.range_member < 0) & (stream.range_other < 0)) > 0


def test_final_is_the_team_batch_optimum_fed_back_per_rover():
    """With one batch at the end, the team ``ekf_batch``'s final map and every rover's
    final pose and covariance are the team ``batch``'s with one pose per step and the same
    states (the same graph from other initial values: equal to LM's stopping rule, a
    relative error decrease of 1e-5; measured at most 2e-5 m over seeds 0-5); each rover's
    pose in the filter after the hand-back is its last keyframe in the batch solution."""
    sc = _team_scenario(3, legs_m=20.0)
    est, out, truth, stream, setup = _run(sc, 4, FINAL_ONLY)
    assert out.extras["n_reoptimizations"] == 1
    batch = make_estimator("batch", replace(setup, options={
        "pose_every": 1, "keyframe_s": 0.0, "gyro_bias_state": est.layout.with_bias}))
    ref = batch.run(stream)
    assert batch.graph.size() == est.batch.graph.size()
    np.testing.assert_allclose(out.final.node_xy, ref.final.node_xy, rtol=0, atol=1e-4)
    scale = np.abs(ref.final.map_cov).max()
    np.testing.assert_allclose(out.final.map_cov, ref.final.map_cov, rtol=0, atol=1e-5 * scale)
    pose, cov = est.team_estimate()
    np.testing.assert_allclose(pose, ref.team_pose[-1], rtol=0, atol=1e-4)
    np.testing.assert_allclose(cov, ref.team_cov[-1], rtol=0,
                               atol=1e-5 * np.abs(ref.team_cov[-1]).max())
    res = est.batch.result
    for r, chain in enumerate(est.batch.chains):
        kf = res.atPose2(chain.kf_key)
        np.testing.assert_allclose(pose[r], [kf.x(), kf.y(), kf.theta()], atol=1e-12)
    nodes = np.array([res.atPoint2(node_key(j)) for j in out.final.node_ids])
    np.testing.assert_allclose(out.final.node_xy, nodes, atol=1e-12)
    # the smoothed paths are the batch's (its team_pose is the smoothed one)
    np.testing.assert_allclose(out.extras["smoothed_team_pose"], ref.team_pose, rtol=0,
                               atol=1e-4)
    # the hand-back moved the filter: the joint EKF alone ends elsewhere
    ekf = make_estimator("ekf", replace(setup, options={})).run(stream)
    assert np.abs(ekf.final.node_xy - out.final.node_xy).max() > 1e-3


def _reoptimized_team():
    """A small two-rover team ranging each other, ``ekf_batch`` re-optimizing every 20 s."""
    sc = _team_scenario(2, legs_m=20.0)
    return sc.model_copy(update={"estimator": EstimatorConfig(name="ekf_batch",
                                                              options={"period_s": 20.0})})


def test_team_nees_within_chi_square_bounds():
    """Over 60 seeded runs of a two-rover team ranging each other, re-optimized every 20 s,
    the mean NEES of each rover's final pose (3 dof) and of the map lie inside their
    two-sided 99 % chi-square intervals."""
    from team_checks import assert_team_nees_in_bounds

    assert_team_nees_in_bounds(_reoptimized_team(), runs=60)


@pytest.mark.heavy
def test_team_nees_over_300_runs():
    """The same over 300 seeded runs (narrower intervals; about 20 s)."""
    from team_checks import assert_team_nees_in_bounds

    assert_team_nees_in_bounds(_reoptimized_team(), runs=300)


def test_simulate_team_with_ekf_batch_reports_every_rover(tmp_path, capsys):
    """``phalanx simulate team --estimator ekf_batch`` runs the team jointly."""
    from phalanx.cli import main

    assert main(["simulate", "team", "--estimator", "ekf_batch", "--seed", "1",
                 "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "joint ekf_batch" in text
    pooled = float(re.search(r"rover RMSE\s+([0-9.]+) m\s+\(pooled\)", text).group(1))
    rovers = [float(re.search(rf"{name}\s+([0-9.]+) m\s+([0-9.]+) m", text).group(1))
              for name in ("south", "north")]
    # measured 0.076 m pooled (0.083 / 0.070 m) against dead reckoning 0.76 / 0.74 m
    assert pooled < 0.12 and max(rovers) < 0.12
