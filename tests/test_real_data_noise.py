"""Honest real-data uncertainty: the range noise taken from a recording's own drive or
standstill, and
unknown mode's frame pinned at the start pose with the start pose's uncertainty composed
into the reported covariances afterwards (known answers on synthetic recordings)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from phalanx.datasets.evaluate import range_sigma, with_start_uncertainty
from phalanx.datasets.recording import (
    Recording,
    driving_range_spread,
    standstill_range_spread,
)
from phalanx.estimators.base import Estimate, EstimatorOutput
from phalanx.events import ROVER


def _recording(rng: np.random.Generator, sigma_m: float, still_steps: int,
               moving_steps: int = 50) -> Recording:
    """A rover standing still for ``still_steps`` 0.1 s records at the origin, then driving
    at 1 m/s along x; two beacons, one range to each every record, noise ``sigma_m``."""
    k = still_steps + moving_steps
    dt = 0.1
    speed = np.r_[np.zeros(still_steps), np.ones(moving_steps)]
    t = dt * np.arange(k + 1)
    x = np.r_[0.0, np.cumsum(speed * dt)]
    odometry = np.column_stack([t[1:], np.full(k, dt), speed, np.zeros(k)])
    beacons = np.array([[10.0, 5.0], [-4.0, 12.0]])
    r_t = np.repeat(t[1:] - 0.05, 2)
    r_to = np.tile([0, 1], k)
    true = np.linalg.norm(beacons[r_to] - np.column_stack([np.repeat(x[1:], 2),
                                                            np.zeros(2 * k)]), axis=1)
    return Recording(
        name="synthetic", source="synthetic", times_s=t, odometry=odometry,
        start_pose=np.zeros(3), true_poses=None, beacon_ids=np.array([0, 1]),
        beacon_xy=beacons, range_t_s=r_t, range_from=np.full(2 * k, ROVER),
        range_to=r_to, range_m=true + rng.normal(0.0, sigma_m, 2 * k), sigma_range_m=0.3)


# spread function, still / moving records, ranges it should rest on, groups (pairs)
SPREADS = {"standstill": (standstill_range_spread, 100, 50, 200, "n_groups"),
           "driving": (driving_range_spread, 50, 300, 250, "n_pairs")}


@pytest.mark.parametrize("kind", sorted(SPREADS))
@pytest.mark.parametrize("sigma_m", [0.1, 0.45, 1.0])
def test_spread_recovers_the_range_noise(kind, sigma_m):
    """Over 20 seeds the estimate's median is within 5 % of the true noise and every
    estimate within 25 %: the standstill spread from 2 x 100 still ranges (the moving part
    not used), the driving spread (local quadratics, 1 m/s past two beacons) from the first
    250 of 2 x 300 driving ranges (the standstill before not used)."""
    spread, still, moving, n, groups = SPREADS[kind]
    est = [spread(_recording(np.random.default_rng(s), sigma_m, still, moving))
           for s in range(20)]
    ratio = np.array([e.sigma_m for e in est]) / sigma_m
    assert all(e.n_ranges == n and getattr(e, groups) == 2 for e in est)
    assert abs(np.median(ratio) - 1.0) < 0.05
    assert np.all(np.abs(ratio - 1.0) < 0.25)


def test_standstill_spread_needs_a_standstill_and_ignores_outliers():
    rng = np.random.default_rng(1)
    assert math.isnan(standstill_range_spread(_recording(rng, 0.3, 0)).sigma_m)
    assert math.isnan(standstill_range_spread(_recording(rng, 0.3, 8)).sigma_m)  # 16 < 20
    rec = _recording(rng, 0.3, 100)
    z = rec.range_m.copy()
    z[:200:10] += 15.0  # 10 % non-line-of-sight outliers at the standstill
    spread = standstill_range_spread(replace(rec, range_m=z)).sigma_m
    assert 0.3 <= spread < 0.4  # a plain standard deviation would be about 4.5 m


def test_driving_spread_needs_driving_and_ignores_outliers():
    rng = np.random.default_rng(3)
    assert math.isnan(driving_range_spread(_recording(rng, 0.3, 100, 0)).sigma_m)
    assert math.isnan(driving_range_spread(_recording(rng, 0.3, 100, 20)).sigma_m)  # < 50
    rec = _recording(rng, 0.3, 0, 300)
    z = rec.range_m.copy()
    z[rng.choice(z.size, 60, replace=False)] += 15.0  # 10 % non-line-of-sight outliers
    spread = driving_range_spread(replace(rec, range_m=z)).sigma_m
    # each outlier down-weighted in its windows (measured 0.39 m; unweighted windows give
    # 0.60 m here, a plain standard deviation about 4.5 m)
    assert 0.3 <= spread < 0.45


def test_range_sigma_order_stated_then_driving_then_standstill_then_loader():
    rec = _recording(np.random.default_rng(2), 0.5, 100, 100)
    sigma, source = range_sigma(rec)
    assert abs(sigma - 0.5) < 0.1 and "while driving" in source
    assert range_sigma(replace(rec, sigma_range_stated=True)) == (0.3, "stated by the file")
    still = _recording(np.random.default_rng(2), 0.5, 100, 20)  # too little driving
    sigma, source = range_sigma(still)
    assert abs(sigma - 0.5) < 0.1 and "standstill" in source
    moving = _recording(np.random.default_rng(2), 0.5, 0, 20)
    assert range_sigma(moving)[0] == 0.3 and "loader" in range_sigma(moving)[1]


def test_loader_sigma_only_below_fifty_driving_ranges_without_a_standstill():
    """The CMU radios' 0.46 m (the loader's value, measured on Plaza 2 alone) is used exactly
    where a recording has no standstill and fewer than ``DRIVING_RANGES_MIN`` = 50 driving
    ranges that qualify (moving, no dropout in the 5-range window); at 50 its own spread."""
    from phalanx.datasets.recording import DRIVING_RANGES_MIN

    assert DRIVING_RANGES_MIN == 50
    short = _recording(np.random.default_rng(2), 0.5, 0, 28)  # 2 pairs x (28 - 4) = 48
    assert driving_range_spread(short).n_ranges == 0
    assert range_sigma(short) == (0.3, "the loader's value for its radios (no stretch with "
                                  "enough ranges to measure it on)")
    enough = _recording(np.random.default_rng(2), 0.5, 0, 29)  # 50
    assert driving_range_spread(enough).n_ranges == 50
    assert "while driving" in range_sigma(enough)[1]


def test_start_uncertainty_composes_lever_arm_and_heading():
    """A point 10 m east of the start gains the start's position variance plus
    (10 m x heading sigma)^2 across the line of sight; the heading gains the start's; the
    two beacons' covariance is correlated by the common rotation."""
    start = np.array([1.0, 2.0, 0.3])
    s_xy, s_th = 0.05, math.radians(2.0)
    start_cov = np.diag([s_xy**2, s_xy**2, s_th**2])
    pose = np.array([[11.0, 2.0, 0.0], [1.0, 2.0, 0.0]])
    cov = np.repeat(np.diag([0.01, 0.01, 1e-4])[None], 2, axis=0)
    nodes = np.array([[11.0, 2.0], [1.0, -8.0]])
    final = Estimate(pose[0], cov[0], (0, 1), nodes, 0.04 * np.eye(4))
    out = EstimatorOutput(times_s=np.zeros(2), rover_pose=pose, rover_cov=cov, final=final,
                          nis=np.zeros(0), nis_dof=np.zeros(0), n_ranges_used=0,
                          n_ranges_rejected=0, extras={})
    got = with_start_uncertainty(out, start, start_cov)
    lever = 10.0 * s_th
    np.testing.assert_allclose(got.rover_cov[0], np.array(
        [[0.01 + s_xy**2, 0.0, 0.0],
         [0.0, 0.01 + s_xy**2 + lever**2, 10.0 * s_th**2],
         [0.0, 10.0 * s_th**2, 1e-4 + s_th**2]]), atol=1e-15)
    np.testing.assert_allclose(got.rover_cov[1], cov[1] + start_cov, atol=1e-15)
    m = got.final.map_cov
    np.testing.assert_allclose(np.diag(m), 0.04 + s_xy**2 + np.array([0, lever**2, lever**2, 0]))
    # beacon 0 moves north (+y) and beacon 1 east (+x) under the same rotation
    assert m[1, 2] == pytest.approx(s_xy**0 * 10.0 * 10.0 * s_th**2)
    assert np.all(np.linalg.eigvalsh(m) > 0.0)


def test_start_uncertainty_reaches_the_3d_node_covariance_but_not_the_heights():
    """With node heights as states the joint x, y, z covariance gains the same horizontal
    terms as the horizontal map covariance, and nothing in the height rows."""
    start = np.array([0.0, 0.0, 0.0])
    start_cov = np.diag([0.02**2, 0.03**2, math.radians(1.5) ** 2])
    nodes = np.array([[12.0, -3.0], [-4.0, 9.0]])
    cov_3d = 0.05 * np.eye(6) + 0.01 * np.ones((6, 6))
    flat = [0, 1, 3, 4]
    final = Estimate(np.zeros(3), 0.01 * np.eye(3), (0, 1), nodes, cov_3d[np.ix_(flat, flat)],
                     node_z_m=np.array([1.0, -2.0]), node_cov_3d=cov_3d)
    out = EstimatorOutput(times_s=np.zeros(1), rover_pose=np.zeros((1, 3)),
                          rover_cov=0.01 * np.eye(3)[None], final=final, nis=np.zeros(0),
                          nis_dof=np.zeros(0), n_ranges_used=0, n_ranges_rejected=0, extras={})
    got = with_start_uncertainty(out, start, start_cov).final
    added = got.node_cov_3d - cov_3d
    np.testing.assert_allclose(added[np.ix_(flat, flat)], got.map_cov - final.map_cov,
                               atol=1e-15)
    np.testing.assert_array_equal(added[[2, 5], :], 0.0)
    np.testing.assert_array_equal(added[:, [2, 5]], 0.0)
    assert np.all(np.linalg.eigvalsh(got.node_cov_3d) > 0.0)


def test_standstill_turn_rate_noise_is_the_gyro_white_noise():
    """A turn rate of bias 0.007 rad/s plus white noise of density 3e-4 rad/sqrt(s) at 10 Hz
    for 20 s, then driving: the density comes back within 15 %, the bias does not enter."""
    from phalanx.datasets.recording import standstill_turn_rate_noise

    rng = np.random.default_rng(3)
    dt, density = 0.1, 3e-4
    k_still, k_drive = 200, 100
    w = -0.007 + rng.normal(0.0, density / math.sqrt(dt), k_still + k_drive)
    speed = np.r_[np.zeros(k_still), np.ones(k_drive)]
    odometry = np.column_stack([dt * np.arange(1, k_still + k_drive + 1),
                                np.full(k_still + k_drive, dt), speed, w])
    assert standstill_turn_rate_noise(odometry) == pytest.approx(density, rel=0.15)
    assert math.isnan(standstill_turn_rate_noise(odometry[k_still:]))  # no standstill


def test_stated_heading_noise_gives_way_to_the_gyro_at_a_standstill():
    """With ``q_turn_still_rad_per_sqrt_s`` the white turn-rate variance is replaced at a
    standstill only; without it the white sigma runs at a standstill too."""
    from phalanx.models.motion import MotionNoise, input_variances

    speed = np.array([0.0, 1.0, 0.0])
    turn = np.array([0.001, 0.0, 0.5])  # still, driving, turning in place
    base = MotionNoise(standstill_speed_mps=0.05, standstill_turn_rate_radps=0.02)
    _, var_w = input_variances(speed, turn, 0.1, 0.2, 0.1, base)
    np.testing.assert_allclose(var_w, 0.01)
    _, var_w = input_variances(speed, turn, 0.1, 0.2, 0.1,
                               replace(base, q_turn_still_rad_per_sqrt_s=3e-4))
    np.testing.assert_allclose(var_w, [9e-8 / 0.1, 0.01, 0.01])
