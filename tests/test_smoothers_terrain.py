"""The GTSAM smoothers (``isam2``, ``batch``) and ``ekf_batch`` on terrain: the ground
odometry factor and the 3-D range factor (the model functions of
:mod:`phalanx.models.motion` and :mod:`phalanx.models.ranging`) against central
differences, noise-free runs recovering the truth, and the node error on a noisy terrain run
against the EKF's."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from conftest import small_scenario

from phalanx.estimators import estimator_class
from phalanx.estimators.factor_graph import (
    _body_point_jacobian,
    ground_odometry_error,
    lifted_range_error,
)
from phalanx.events import Odometry
from phalanx.models.terrain import rough
from phalanx.scenario import EstimatorConfig
from phalanx.scenario.model import NodePlan, NoiseConfig, RoverConfig, TerrainConfig
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

TERRAIN = rough(np.random.default_rng(1), (-20.0, 40.0, -20.0, 40.0))
# off the grid lines: the bilinear map's gradient jumps across them
POSE_A = np.array([3.37, 4.61, 0.4])
POSE_B = np.array([3.6, 4.8, 0.5])


def _central(fun, x0: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x0.size):
        d = np.zeros(x0.size)
        d[i] = eps
        cols.append((fun(x0 + d) - fun(x0 - d)) / (2.0 * eps))
    return np.array(cols).T


def _retract(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """GTSAM's Pose2 retraction (the factors' tangent)."""
    q = gtsam.Pose2(*pose).retract(delta)
    return np.array([q.x(), q.y(), q.theta()])


def test_ground_odometry_factor_jacobians_match_central_differences():
    """Three along-ground steps integrated from pose a (scale, bias, turn scale off their
    nominal values): the residual's Jacobians w.r.t. both Pose2 tangents and the three
    odometry parameters agree with central differences."""
    steps = tuple(Odometry(0.1 * i, 0.1, 0.5 + 0.1 * i, 0.05 * (-1) ** i) for i in range(3))
    par = np.array([1.02, 0.01, 0.98])

    def err(pa, pb, p):
        return ground_odometry_error(pa, pb, steps, TERRAIN, *p)[0]

    _, h_a, h_b, h_s, h_bias, h_turn = ground_odometry_error(POSE_A, POSE_B, steps, TERRAIN,
                                                             *par)
    zero = np.zeros(3)
    np.testing.assert_allclose(h_a, _central(lambda d: err(_retract(POSE_A, d), POSE_B, par),
                                             zero), atol=1e-7)
    np.testing.assert_allclose(h_b, _central(lambda d: err(POSE_A, _retract(POSE_B, d), par),
                                             zero), atol=1e-7)
    np.testing.assert_allclose(np.hstack([h_s, h_bias, h_turn]),
                               _central(lambda p: err(POSE_A, POSE_B, p), par), atol=1e-7)


def test_terrain_range_factor_jacobians_match_central_differences():
    """The 3-D range from a keyframe pose through its body offset to a node, calibrated,
    with an antenna offset: Jacobians w.r.t. the Pose2 tangent, the node and ``[b, e]``
    (the terrain-gradient terms included) agree with central differences."""
    offset, node, cal, dz = np.array([0.4, -0.1]), np.array([9.23, -3.71]), np.array(
        [0.1, 0.02]), 0.3

    def err(pose, point, c):
        q, j = _body_point_jacobian(pose, offset)
        return lifted_range_error(q, j, point, np.eye(2), c, dz, TERRAIN, 7.0)[0]

    q, j = _body_point_jacobian(POSE_A, offset)
    _, h_pose, h_node, h_cal = lifted_range_error(q, j, node, np.eye(2), cal, dz, TERRAIN, 7.0)
    np.testing.assert_allclose(h_pose, _central(lambda d: err(_retract(POSE_A, d), node, cal),
                                                np.zeros(3)), atol=1e-7)
    np.testing.assert_allclose(h_node, _central(lambda p: err(POSE_A, p, cal), node), atol=1e-7)
    np.testing.assert_allclose(h_cal, _central(lambda c: err(POSE_A, node, c), cal), atol=1e-7)


NOISE_FREE = NoiseConfig(
    sigma_range_m=0.0, sigma_odometry_scale=0.0, sigma_speed_mps=0.0, gyro_drift_dph=0.0,
    gyro_arw_deg_per_sqrt_h=0.0, sigma_launch_range_fraction=0.0, sigma_launch_azimuth_deg=0.0,
    sigma_anchor_m=0.0)


def _short(**overrides):
    """A 30 m drive with one bend and three nodes on seeded rough ground (antennas 0.5 m
    up): about 300 steps, small enough for a batch smoother in a test."""
    nodes = [NodePlan(launch_at_distance_m=3.0 + 10.0 * i, range_m=8.0,
                      azimuth_deg=90.0 if i % 2 == 0 else -90.0) for i in range(3)]
    return small_scenario(rover=RoverConfig(waypoints_m=[(18.0, 0.0), (18.0, 12.0)]),
                          nodes=nodes, terrain=TerrainConfig(kind="rough", seed=2,
                                                             antenna_height_m=0.5),
                          **overrides)


@pytest.mark.parametrize(("estimator", "options", "atol"), [
    ("batch", {}, 1e-9),
    # iSAM2 converged at the end: its ranges between keyframes keep the odometry scale
    # estimated when they came in (not the truth's 1), so its optimum is 2e-4 m off
    ("isam2", {"relinearize_position_m": 1e-3, "relinearize_threshold": 1e-3,
               "relinearize_skip": 1}, 3e-4),
    # the EKF online, the batch at the end (opt-in: the event-by-event EKF is the cost)
    pytest.param("ekf_batch", {}, 1e-4, marks=pytest.mark.heavy),
])
def test_noise_free_terrain_run_recovers_the_truth(estimator, options, atol):
    """Exact data on rough terrain (1.8 m of relief along the drive), the smoother assuming
    noise (5 cm ranges, 1 cm/s speed, launches 5 cm / 0.01 rad: GTSAM refuses the 1e-6
    sigmas of zero noise as indeterminate): the final map, the path and the heights from
    the map equal the truth."""
    est = EstimatorConfig(sigma_speed_mps=0.01, sigma_turn_rate_radps=1e-3, options=options)
    sc = _short(noise=NOISE_FREE, estimator=est)
    truth, stream = simulate_truth(sc, np.random.default_rng(5))
    stream = replace(stream, sigma_range_m=0.05, deployments=[
        replace(d, sigma_range_m=0.05, sigma_azimuth_rad=0.01) for d in stream.deployments])
    setup = replace(estimator_setup(sc, truth), sigma_odometry_scale=0.01)
    out = estimator_class(estimator)(setup).run(stream)
    order = np.array(out.final.node_ids)
    np.testing.assert_allclose(out.final.node_xy, truth.node_xy[order], atol=atol)
    np.testing.assert_allclose(out.final.node_z_m, truth.node_z_m[order], atol=atol)
    path = out.extras.get("smoothed_rover_pose", out.rover_pose)
    steps = out.extras.get("keyframe_steps", np.arange(truth.rover_poses.shape[0]))
    np.testing.assert_allclose(path, truth.rover_poses[steps], atol=atol)
    assert out.rover_z_m is not None and np.ptp(truth.rover_z_m) > 1.0


SEEDS = 20


@pytest.mark.heavy
def test_smoothers_node_error_on_terrain_is_no_worse_than_the_ekf():
    """Noisy runs on rough terrain, seeds 0-19 (the default noise): the mean final node
    RMSE of each smoother is within 10 % of the EKF's on the same seeds (opt-in: about
    3 minutes under load, the batch is the cost).

    Measured (main e483643, load ~4 on 2 cores, 2 s EKF / 13 s isam2 / 39 s batch for the
    20 runs): EKF 0.089 m (std 0.052), isam2 0.083 m (0.054), batch 0.077 m (0.052); the
    smoothers beat the EKF on 12 (isam2) and 14 (batch) of the 20
    seeds."""
    sc = _short()
    rmse = {name: [simulate(sc, seed=seed, estimator=name).metrics.node_rmse_m
                   for seed in range(SEEDS)] for name in ("ekf", "isam2", "batch")}
    ekf = np.mean(rmse["ekf"])
    for name in ("isam2", "batch"):
        assert np.mean(rmse[name]) <= 1.10 * ekf, (name, np.mean(rmse[name]), ekf)
