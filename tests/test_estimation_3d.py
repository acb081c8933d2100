"""Estimation on terrain: the horizontal state with heights from the map (``z = h(x, y)``),
the ground motion step, 3-D antenna ranges and launches along the ground, in every
estimator that has the 3-D model (EKF compiled and event by event, iterated EKF, UKF)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.errors import ConfigError
from phalanx.estimators import available_estimators, estimator_class
from phalanx.estimators.ekf import ExtendedKalmanFilter
from phalanx.metrics.consistency import chi2_mean_interval, nees, pose_error
from phalanx.scenario import EstimatorConfig
from phalanx.scenario.model import NoiseConfig, TerrainConfig
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

NOISE_FREE = NoiseConfig(
    sigma_range_m=0.0, sigma_odometry_scale=0.0, sigma_speed_mps=0.0, gyro_drift_dph=0.0,
    gyro_arw_deg_per_sqrt_h=0.0, sigma_launch_range_fraction=0.0, sigma_launch_azimuth_deg=0.0,
    sigma_anchor_m=0.0)


def _rough(**overrides):
    """The small scenario on seeded rough ground (the built-in ``rough`` kind), antennas
    0.5 m up; blocked links give no range."""
    return small_scenario(terrain=TerrainConfig(kind="rough", seed=2, antenna_height_m=0.5),
                          **overrides)


@pytest.mark.parametrize(("estimator", "options"), [("ekf", {}), ("ekf", {"iterations": 3})])
def test_noise_free_terrain_run_recovers_the_truth(estimator, options):
    """Every noise off, on rough terrain: the estimate (horizontal pose, node positions and
    the heights from the map) equals the truth; the filter assumes process noise, so the
    3-D ranges really update the state. (The simulator's compiled drive and the filter's
    ground step round differently: 1e-6 m over the drive.) Exact ranges (variance 0) and
    exact launches leave the covariance singular, and the plain EKF's Joseph updates round
    it slightly indefinite (eigenvalues down to -3e-10 with the landing's analytic Jacobian,
    -3e-12 without): a few steps then move by up to 1.4e-5 rad and 2.5e-6 m before the
    exact ranges pull them back (measured), hence its looser tolerance; the iterated EKF
    stays within 2e-10."""
    est = EstimatorConfig(sigma_speed_mps=0.01, sigma_turn_rate_radps=1e-3, options=options)
    res = simulate(_rough(noise=NOISE_FREE, estimator=est), seed=5, estimator=estimator)
    truth, out = res.truth, res.output
    atol = 3e-5 if options.get("iterations", 1) == 1 else 1e-6
    np.testing.assert_allclose(out.rover_pose, truth.rover_poses, atol=atol)
    order = np.array(out.final.node_ids)
    np.testing.assert_allclose(out.final.node_xy, truth.node_xy[order], atol=atol)
    np.testing.assert_allclose(out.rover_z_m, truth.rover_z_m, atol=atol)
    np.testing.assert_allclose(out.final.node_z_m, truth.node_z_m[order], atol=atol)
    assert res.metrics.n_ranges_used > 1000 and np.ptp(truth.rover_z_m) > 1.0


def test_ukf_agrees_with_the_ekf_on_terrain():
    """UKF and EKF on the same rough-terrain run (same 3-D models through different
    linearizations) end within a few centimetres of each other, both far better than dead
    reckoning."""
    sc = _rough()
    ekf, ukf = simulate(sc, seed=4, estimator="ekf"), simulate(sc, seed=4, estimator="ukf")
    np.testing.assert_allclose(ukf.output.final.node_xy, ekf.output.final.node_xy, atol=0.05)
    assert ukf.metrics.rover_rmse_m < 0.5 * ukf.metrics.dead_reckoning_rmse_m
    assert ukf.metrics.node_rmse_3d_m is not None


def test_compiled_terrain_run_equals_event_by_event_loop():
    """On terrain the compiled whole-stream EKF (ground motion, 3-D ranges, launches along
    the ground inlined) gives the event-by-event loop's numbers (the model functions)."""
    sc = _rough()
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = estimator_setup(sc, truth)
    compiled = ExtendedKalmanFilter(setup).run(stream)
    looped = ExtendedKalmanFilter(setup)
    for event in stream:
        looped.process(event)
    np.testing.assert_allclose(compiled.final.node_xy, looped.estimate().node_xy, atol=1e-9)
    np.testing.assert_allclose(compiled.final.map_cov, looped.estimate().map_cov, atol=1e-9)
    np.testing.assert_allclose(compiled.rover_pose[-1], looped.estimate().rover_pose,
                               atol=1e-9)


def test_estimators_without_the_3d_model_refuse_terrain():
    """An estimator without the 3-D range model refuses a terrain setup (one clear error)
    rather than running the flat model on 3-D ranges. Every registered estimator has the
    model now (mhekf and rbpf since issue 11; rbpf's sampled paths refuse it themselves,
    tests/test_mhekf_terrain.py), so a flat-only one is made here."""
    from phalanx.estimators.ukf import UnscentedKalmanFilter

    class FlatOnly(UnscentedKalmanFilter):
        supports_3d = False

    sc = _rough()
    truth, _ = simulate_truth(sc, np.random.default_rng(0))
    setup = estimator_setup(sc, truth)
    with pytest.raises(ConfigError, match="no 3-D range model") as refused:
        FlatOnly(setup)
    # the alternatives it names are the registry's estimators that have the model
    # (the message is written in the base layer, below the registry: this keeps it true)
    named = str(refused.value).rsplit("(", 1)[1].rstrip(")").split(", ")
    assert named == [n for n in available_estimators() if estimator_class(n).supports_3d]


RUNS = 200


def test_3d_ekf_is_consistent_on_rolling_terrain():
    """NEES of the default EKF on rolling terrain (1 m RMS heights over 15 m, 2 m of relief
    along the drive) over 200 seeded runs inside the 99 % chi-square bounds of the mean:
    rover pose (3 dof) at the last step, final map (10 dof).

    Measured (seeds 0-199): rover 3.28, map 10.76; the same scenario flat 3.28 / 10.66 and
    through the terrain code on a level map 3.30 / 10.67 (the small scenario's map NEES sits
    at the upper 95 % bound even flat). On the steeper default ``rough`` ground (1.5 m over
    8 m) the EKF is overconfident, rover 3.39 and map 11.39: its linearization of the
    slopes (docs/estimators.md)."""
    sc = small_scenario(terrain=TerrainConfig(
        kind="rough", seed=2, antenna_height_m=0.5,
        rough={"rms_height_m": 1.0, "correlation_length_m": 15.0}))
    rover, nodes, dof = [], [], 0
    for seed in range(RUNS):
        res = simulate(sc, seed=seed)
        truth, out = res.truth, res.output
        rover.append(float(nees(pose_error(truth.rover_poses[-1:], out.rover_pose[-1:]),
                                out.rover_cov[-1:])[0]))
        nodes.append(res.metrics.map_nees)
        dof = res.metrics.map_nees_dof
    assert np.ptp(truth.rover_z_m) > 1.5
    lo, hi = chi2_mean_interval(3, RUNS, 0.99)
    assert lo <= np.mean(rover) <= hi, np.mean(rover)
    lo, hi = chi2_mean_interval(dof, RUNS, 0.99)
    assert lo <= np.mean(nodes) <= hi, (np.mean(nodes), dof)
