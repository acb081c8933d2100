"""Variants of Plaza 2 (a longer standstill, a dropped beacon, a later start) built by
phalanx.datasets.variants, and the EKF's figures on them held near their measured values
(benchmarks/bench_plaza_variants.py measures every estimator on every variant)."""

from __future__ import annotations

import numpy as np
import pytest
from test_real_data import PLAZA, needs_plaza

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import evaluate_recording
from phalanx.datasets.recording import STANDSTILL_SPEED_MPS
from phalanx.datasets.variants import drop_beacon, later_start, longer_standstill
from phalanx.errors import ConfigError

pytestmark = needs_plaza


@pytest.fixture(scope="module")
def plaza():
    return load_cmu(PLAZA)


def test_longer_standstill_inserts_still_records(plaza):
    rec = longer_standstill(plaza, 24.0)
    extra = rec.n_steps - plaza.n_steps
    shift = rec.times_s[extra] - plaza.times_s[0]
    assert 24.0 <= shift < 24.0 + 0.2
    still = rec.odometry[:extra]
    assert np.abs(still[:, 2]).max() <= STANDSTILL_SPEED_MPS  # the copied records stand still
    np.testing.assert_allclose(rec.times_s[extra + 1:], plaza.times_s[1:] + shift)
    np.testing.assert_array_equal(rec.true_poses[:extra + 1], np.repeat(plaza.true_poses[:1],
                                                                         extra + 1, axis=0))
    moved = plaza.range_t_s > plaza.times_s[0]
    np.testing.assert_allclose(rec.range_t_s[moved], plaza.range_t_s[moved] + shift)
    # every range still attaches to the same odometry record it did
    np.testing.assert_array_equal(rec.range_steps()[moved] - extra, plaza.range_steps()[moved])


def test_drop_beacon_removes_its_ranges(plaza):
    b = int(plaza.beacon_ids[0])
    rec = drop_beacon(plaza, b)
    assert b not in rec.beacon_ids and len(rec.beacon_ids) == len(plaza.beacon_ids) - 1
    assert not ((rec.range_from == b) | (rec.range_to == b)).any()
    assert rec.n_ranges == plaza.n_ranges - int(((plaza.range_from == b)
                                                 | (plaza.range_to == b)).sum())
    with pytest.raises(ConfigError, match="no beacon 99"):
        drop_beacon(plaza, 99)


def test_later_start_starts_at_the_truth(plaza):
    rec = later_start(plaza, 60.0)
    k = plaza.n_steps - rec.n_steps
    np.testing.assert_array_equal(rec.start_pose, plaza.true_poses[k])
    assert rec.times_s[0] >= plaza.times_s[0] + 60.0
    assert (rec.range_t_s > rec.times_s[0]).all()
    with pytest.raises(ConfigError, match="outside the recording"):
        later_start(plaza, 1e6)


# measured on 2026-12-15 (benchmarks/bench_plaza_variants.py; range sigma from the
# recording's own drive, unknown mode pinned at the start pose, a turn-rate bias state where
# no standstill calibrates it, nodes placed together), bounds about 10 % above: beacon RMSE,
# path RMSE [m]. The start 30 s in is where the honest range sigma matters most (EKF
# 3.74 / 3.21 m with the standstill's 0.46 m). EKF unknown rows with the held linearization of
# placed beacons (before: standstill 0.77 / 0.83, without beacon 0 0.63 / 0.76, start at 30 s
# 1.75 / 1.77, start at 120 s 0.46 / 0.65).
MEASURED = {
    ("ekf", "standstill", "deployed"): (0.63, 0.70),
    ("ekf", "standstill", "unknown"): (0.64, 0.73),
    ("ekf", "without beacon 0", "deployed"): (0.35, 0.42),
    ("ekf", "without beacon 0", "unknown"): (0.54, 0.69),
    ("ekf", "start at 30 s", "unknown"): (0.70, 1.00),
    ("ekf", "start at 120 s", "deployed"): (0.70, 0.84),
    ("ekf", "start at 120 s", "unknown"): (0.51, 0.64),
    ("ukf", "standstill", "unknown"): (0.66, 0.75),
    ("ukf", "without beacon 0", "unknown"): (0.60, 0.73),
    ("ukf", "start at 120 s", "unknown"): (0.65, 0.71),
}


@pytest.mark.parametrize("estimator, variant, mode", list(MEASURED))
def test_filters_on_variants_near_measured(plaza, estimator, variant, mode):
    rec = {"standstill": lambda: longer_standstill(plaza, 24.0),
           "without beacon 0": lambda: drop_beacon(plaza, 0),
           "start at 30 s": lambda: later_start(plaza, 30.0),
           "start at 120 s": lambda: later_start(plaza, 120.0)}[variant]()
    res = evaluate_recording(rec, estimator, mode)
    beacon, path = MEASURED[(estimator, variant, mode)]
    assert res.beacon_rmse_m <= 1.1 * beacon + 0.02
    assert res.path_rmse_m <= 1.1 * path + 0.02
    assert res.path_rmse_m < res.dead_reckoning_rmse_m


def test_held_linearization_stops_the_walk_on_a_start_while_driving(plaza):
    """Started 30 s into the drive, the EKF walked its first beacon along the range circle
    (1.75 / 1.77 m); linearizing the placed beacons at their fits until the filter knows
    them as well as the fits did (the default) gives 0.70 / 1.00 m; without it the old
    figures come back."""
    rec = later_start(plaza, 30.0)
    off = evaluate_recording(rec, "ekf", "unknown", init_options={"hold_linearization": False})
    assert off.beacon_rmse_m == pytest.approx(1.75, abs=0.05)
    assert off.path_rmse_m == pytest.approx(1.77, abs=0.05)
    on = evaluate_recording(rec, "ekf", "unknown")
    assert on.beacon_rmse_m < 0.8 and on.path_rmse_m < 1.1


def test_time_based_noise_is_the_model_before_0eb121c(plaza):
    """``RealDataNoise.time_based()`` is white speed and heading noise, no motion scaling,
    no turn scale; with it (and the loader's range sigma of then, 0.3 m) the EKF gives the
    deployed figure it gave before (0.41 m)."""
    from phalanx.datasets.evaluate import RealDataNoise, real_data_setup

    setup = real_data_setup(plaza, RealDataNoise.time_based())
    dt = float(np.median(plaza.odometry[:, 1]))
    assert setup.sigma_speed_mps == pytest.approx(0.03 / np.sqrt(dt))
    assert setup.sigma_turn_rate_radps == pytest.approx(0.015 / np.sqrt(dt))
    assert setup.sigma_turn_scale == 0.0 and setup.motion_noise.q_heading_rad_per_sqrt_m == 0.0
    res = evaluate_recording(plaza, "ekf", "deployed", noise=RealDataNoise.time_based(),
                             sigma_range_m=0.3)
    assert res.beacon_rmse_m == pytest.approx(0.41, abs=0.02)
