"""isam2 in unknown mode on a start while driving (issue 10): no initial standstill to measure
the turn-rate bias on, so the bias is a state (a constant with a prior: ``gyro_bias_state =
"auto"``). Without it isam2's whole solution came out rotated by about 3 degrees."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SHARED_DATA

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import evaluate_recording, real_data_setup
from phalanx.datasets.recording import standstill_turn_rate_bias
from phalanx.datasets.variants import later_start
from phalanx.estimators.factor_graph import constant_bias
from phalanx.simulation.run import estimator_setup
from phalanx.simulation.truth import simulate_truth

PLAZA = SHARED_DATA / "plaza2" / "Plaza2_.mat"


@pytest.fixture(scope="module")
def plaza():
    if not PLAZA.exists():
        pytest.skip(f"Plaza 2 data not found at {PLAZA} (shared data folder absent)")
    return load_cmu(PLAZA)


@pytest.fixture(scope="module")
def start_200(plaza):
    """isam2, unknown mode, Plaza 2 started 200 s into the drive (2-4 s)."""
    return evaluate_recording(later_start(plaza, 200.0), "isam2", "unknown")


def test_the_bias_is_a_state_only_where_it_is_a_constant(plaza, small):
    """The default carries the bias where the setup has a prior and no walk (a recording
    with no standstill), not for the simulator's walking bias (left to the white turn-rate
    noise matched to cover it, so simulated runs keep their numbers) nor a calibrated one."""
    assert constant_bias(real_data_setup(later_start(plaza, 200.0), bias_state=True))
    assert not constant_bias(real_data_setup(plaza))
    rng = np.random.default_rng(0)
    sim = estimator_setup(small, simulate_truth(small, rng)[0])
    assert sim.has_gyro_bias and not constant_bias(sim)


def test_the_bias_estimate_matches_the_standstill_of_the_whole_recording(plaza, start_200):
    """The later start's odometry keeps the raw turn-rate bias; the one Plaza 2's own initial
    standstill shows (-0.0069 rad/s, data the later start does not contain) is what isam2
    must find: measured +0.0060 rad/s (the bias state adds to the turn), 0.0009 off.
    Without the state there is no estimate at all."""
    standstill = standstill_turn_rate_bias(plaza.odometry)
    assert standstill == pytest.approx(-0.0069, abs=3e-4)
    bias = start_200.output.extras["gyro_bias_radps"]
    assert abs(bias + standstill) < 0.0015


def test_isam2_recovers_the_rotation_on_a_start_while_driving(start_200):
    """Measured: 0.45 m beacon / 0.63 m path RMSE, rotation +0.4 deg, 100 % of the steps
    inside the own 3 sigma. Before the bias state: 2.20 / 1.83 m and +3.1 deg."""
    assert start_200.beacon_rmse_m < 0.6
    assert start_200.path_rmse_m < 0.75
    assert abs(math.degrees(start_200.alignment_rotation_rad)) < 0.8
    assert start_200.inside_3sigma > 0.97
    assert start_200.path_rmse_m < start_200.dead_reckoning_rmse_m


@pytest.mark.heavy
def test_isam2_on_every_later_start_variant(plaza):
    """The seven later starts of benchmarks/bench_plaza_variants.py (about 20 s CPU): measured
    6 of 7 within 1 m beacon / 1.5 m path RMSE (the start 90 s in: 1.13 / 1.04 m), every
    rotation within 1.1 deg, 99-100 % inside the own 3 sigma. Before the bias state: 2 of
    7, rotations up to 3.1 deg, 93 % the lowest share."""
    starts_s = (30.0, 45.0, 60.0, 90.0, 120.0, 150.0, 200.0)  # the benchmark's STARTS_S
    runs = [evaluate_recording(later_start(plaza, s), "isam2", "unknown") for s in starts_s]
    within = sum(r.beacon_rmse_m <= 1.0 and r.path_rmse_m <= 1.5 for r in runs)
    assert within >= 6
    assert max(abs(math.degrees(r.alignment_rotation_rad)) for r in runs) < 1.5
    assert min(r.inside_3sigma for r in runs) > 0.97
    assert all(r.path_rmse_m < r.dead_reckoning_rmse_m for r in runs)
