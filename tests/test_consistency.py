"""Statistical consistency of the EKF over 200 seeded runs (NEES against chi-square bounds).

Numbers (small scenario: 60 m drive, 5 nodes, no anchors; measured at commit time):
full augmentation with the odometry scale as a state gives mean final map NEES ~10.0 for 10
dof (95 % interval for the mean of 200 runs: [9.39, 10.63]) and mean final rover-pose NEES
~2.5 for 3 dof (interval [2.67, 3.35]): slightly *below*, i.e. conservative, by design: the
gyro bias is a correlated error that a white turn-rate noise can only cover by matching the
heading variance at the end of the drive and exceeding it before (docs/model.md). The
thesis-style augmentation (eq. 37, no cross-covariance, no heading term) with an inflated
white odometry noise instead of the scale state is grossly overconfident (map NEES in the
hundreds of thousands); with the scale state it happens to pass on this well-ranged scenario.

With the exact gyro model (EKF option ``gyro_bias_state``: the bias is a state) the white-noise
conservatism disappears; the plain EKF is then very slightly overconfident in the map (mean
map NEES 10.66 against the bound 10.63, the known EKF linearization effect of range-only
SLAM), and two Gauss-Newton iterations per member update (``iterations = 2``) bring both
inside: rover 3.16 in [2.67, 3.35], map 10.57 in [9.39, 10.63].
"""

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.metrics.consistency import chi2_mean_interval, nees, pose_error
from phalanx.scenario import EstimatorConfig
from phalanx.simulation.run import simulate

RUNS = 200


def _nees_over_runs(
    augmentation: str, odometry_scale: str, options: dict | None = None
) -> tuple[float, float, float]:
    sc = small_scenario(estimator=EstimatorConfig(
        augmentation=augmentation, odometry_scale=odometry_scale, options=options or {}))
    rover, nodes, nis = [], [], []
    for seed in range(RUNS):
        res = simulate(sc, seed=seed)
        err = pose_error(res.truth.rover_poses[-1], res.output.rover_pose[-1])
        rover.append(float(nees(err, res.output.rover_cov[-1])))
        nodes.append(res.metrics.map_nees)
        nis.append(res.metrics.nis_per_dof)
    assert res.metrics.map_nees_dof == 10
    return float(np.mean(rover)), float(np.mean(nodes)), float(np.mean(nis))


def test_full_augmentation_is_consistent():
    """Map NEES inside the 95 % interval; rover NEES conservative but not far off; NIS ~ 1."""
    rover, nodes, nis = _nees_over_runs("full", "state")
    lo_map, hi_map = chi2_mean_interval(10, RUNS)
    assert lo_map <= nodes <= hi_map, f"map NEES {nodes:.2f} outside [{lo_map:.2f}, {hi_map:.2f}]"
    lo, hi = chi2_mean_interval(3, RUNS)
    assert rover <= hi, f"rover NEES {rover:.2f} above {hi:.2f}: overconfident"
    assert rover >= 0.75 * 3, f"rover NEES {rover:.2f}: far more conservative than designed"
    assert 0.95 <= nis <= 1.05


def test_exact_gyro_model_iterated_ekf_is_consistent():
    """With the gyro bias as a state and an iterated update, rover-pose and map NEES are
    both inside their 95 % chi-square intervals."""
    rover, nodes, nis = _nees_over_runs("full", "state", {"gyro_bias_state": True,
                                                          "iterations": 2})
    lo_map, hi_map = chi2_mean_interval(10, RUNS)
    lo, hi = chi2_mean_interval(3, RUNS)
    assert lo_map <= nodes <= hi_map, f"map NEES {nodes:.2f} outside [{lo_map:.2f}, {hi_map:.2f}]"
    assert lo <= rover <= hi, f"rover NEES {rover:.2f} outside [{lo:.2f}, {hi:.2f}]"
    assert 0.95 <= nis <= 1.05


@pytest.mark.parametrize("odometry_scale", ["inflate"])
def test_thesis_augmentation_is_overconfident(odometry_scale):
    """Thesis eq. (37) drops the heading term and cross-covariances: with a white odometry
    model its map NEES is far above the 95 % bound (this is expected and documented)."""
    _, nodes, _ = _nees_over_runs("thesis", odometry_scale)
    assert nodes > 10 * chi2_mean_interval(10, RUNS)[1]
