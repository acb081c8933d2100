"""Statistical consistency of the EKF over seeded runs (NEES against chi-square bounds).

The default filter carries the gyro model it runs against (EKF option ``gyro_bias_state``,
on by default: the bias of the default ``bias_walk`` truth is a state). On the built-in
``baseline`` scenario (8 nodes off a 100 m drive, 1006 steps, no anchors; 300 runs, seeds
0-299) it measured: final rover-pose NEES 3.00 for 3 dof (95 % interval of the mean of 300
runs [2.73, 3.28]), time-averaged rover NEES 3.11, final map NEES 16.46 for 16 dof
([15.37, 16.65]), NIS per dof 1.000.

The thesis' white turn-rate model (``gyro_bias_state = false``: a white noise whose variance
over the drive equals the heading variance at its end) is conservative on the same runs:
rover NEES 1.90 (final), 1.66 (time-averaged), map 15.41. The thesis' launch augmentation
(eq. 37, no cross-covariance, no heading term) with an inflated white odometry noise is
grossly overconfident (map NEES in the hundreds of thousands on the small scenario).

Under the ``heading_walk`` gyro reading (white, so the filter's model is exact without a
bias state) the EKF is slightly overconfident on the same runs: rover 3.43, map 17.26
(iterated updates do not change it: 3.42 / 17.31), the known EKF-SLAM inconsistency in the
unobservable map rotation, which grows with the heading uncertainty (0.8 deg at the end of
the drive, against 0.44 deg under ``bias_walk``). docs/model.md.
"""

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.metrics.consistency import chi2_mean_interval, nees, pose_error
from phalanx.metrics.errors import sample_steps
from phalanx.scenario import EstimatorConfig, load_scenario
from phalanx.simulation.run import simulate

RUNS = 300
SMALL_RUNS = 200


def _baseline_nees(options: dict | None = None) -> dict[str, float]:
    """Mean NEES over ``RUNS`` seeded runs of the built-in baseline scenario: rover pose at
    the last step and averaged over the metric sample steps (step 0, exact, left out), the
    final map; and NIS per dof."""
    sc = load_scenario("baseline")
    sc = sc.model_copy(update={"estimator": EstimatorConfig(options=options or {})})
    final, averaged, nodes, nis = [], [], [], []
    for seed in range(RUNS):
        res = simulate(sc, seed=seed)
        truth, out = res.truth, res.output
        idx = sample_steps(truth.times_s.shape[0] - 1, sc.metrics.rover_samples)[1:]
        err = pose_error(truth.rover_poses[idx], out.rover_pose[idx])
        step_nees = nees(err, out.rover_cov[idx])
        final.append(float(step_nees[-1]))
        averaged.append(float(np.mean(step_nees)))
        nodes.append(res.metrics.map_nees)
        nis.append(res.metrics.nis_per_dof)
    assert res.metrics.map_nees_dof == 16
    return {"final": float(np.mean(final)), "averaged": float(np.mean(averaged)),
            "map": float(np.mean(nodes)), "nis": float(np.mean(nis))}


def _inside(value: float, bounds: tuple[float, float], what: str) -> None:
    lo, hi = bounds
    assert lo <= value <= hi, f"{what} {value:.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_default_filter_is_consistent_on_the_baseline_scenario():
    """Rover-pose and map NEES of the default EKF inside both 95 % chi-square bounds.

    The final-step means are exactly chi-square(dof * RUNS) / RUNS under consistency. The
    time average of one run's per-step NEES has the mean 3 and at most the variance of one
    step's, so the interval of the final step bounds it too (conservatively)."""
    got = _baseline_nees()
    rover_bounds = chi2_mean_interval(3, RUNS)
    _inside(got["final"], rover_bounds, "final rover NEES")
    _inside(got["averaged"], rover_bounds, "time-averaged rover NEES")
    _inside(got["map"], chi2_mean_interval(16, RUNS), "map NEES")
    assert 0.98 <= got["nis"] <= 1.02


def test_white_turn_rate_model_is_conservative_on_the_baseline_scenario():
    """The thesis' white gyro model (no bias state) covers the bias only at the end of the
    drive: the rover NEES falls below its lower bound (why the default carries the bias)."""
    got = _baseline_nees({"gyro_bias_state": False})
    lo, _ = chi2_mean_interval(3, RUNS)
    assert got["averaged"] < lo and got["final"] < lo, got
    _, hi_map = chi2_mean_interval(16, RUNS)
    assert got["map"] <= hi_map, got


def _small_nees(augmentation: str, odometry_scale: str, options: dict | None = None) -> float:
    sc = small_scenario(estimator=EstimatorConfig(
        augmentation=augmentation, odometry_scale=odometry_scale, options=options or {}))
    nodes = [simulate(sc, seed=seed).metrics.map_nees for seed in range(SMALL_RUNS)]
    return float(np.mean(nodes))


@pytest.mark.parametrize("odometry_scale", ["inflate"])
def test_thesis_augmentation_is_overconfident(odometry_scale):
    """Thesis eq. (37) drops the heading term and cross-covariances: with a white odometry
    model its map NEES is far above the 95 % bound (this is expected and documented)."""
    nodes = _small_nees("thesis", odometry_scale)
    assert nodes > 10 * chi2_mean_interval(10, SMALL_RUNS)[1]


def test_named_thesis_filter_model_is_the_thesis_configuration():
    """``ekf_thesis`` runs the EKF with eq. 37, inflated odometry and the white gyro model:
    the same numbers as spelling those settings out."""
    base = small_scenario()
    spelled = small_scenario(estimator=EstimatorConfig(
        augmentation="thesis", odometry_scale="inflate", options={"gyro_bias_state": False}))
    for seed in range(3):
        named = simulate(base, seed=seed, estimator="ekf_thesis")
        explicit = simulate(spelled, seed=seed)
        assert named.estimator == "ekf_thesis"
        np.testing.assert_array_equal(named.output.final.node_xy, explicit.output.final.node_xy)
        assert named.metrics.map_nees == explicit.metrics.map_nees
