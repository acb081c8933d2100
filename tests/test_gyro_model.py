"""The two readings of the thesis' gyro drift in the ground truth: the heading error of the
simulated rover over many seeded runs has the variance of its closed form
(:func:`phalanx.models.noise.heading_error_variance`).

The true heading minus the planned one is the integrated gyro error (the only heading
error of the truth), a zero-mean Gaussian; for ``M`` runs ``(M - 1) s^2 / sigma^2`` is then
chi-square with ``M - 1`` dof, which sets the tolerance. Each test also checks that the
other reading's form is rejected at the same times, so that the check can fail.
"""

import math

import numpy as np
import pytest
from scipy import stats

from phalanx.models.noise import heading_error_variance
from phalanx.scenario import NoiseConfig, RoverConfig, Scenario
from phalanx.scenario.model import Command
from phalanx.simulation.truth import simulate_truth

RUNS = 1000
DURATION_S = 10800.0
"""Three hours: the bias walk's t^3 term reaches the size of its t^2 term."""
TIMES_S = (600, 3600, 10800)
CONFIDENCE = 0.999
"""Per check (six checks per reading): a false alarm about once in 170 test runs, were the
draws not fixed by the seeds."""


def _heading_errors(noise: NoiseConfig) -> np.ndarray:
    """(RUNS, len(TIMES_S)) true minus planned heading of a straight drive, seeds 0.."""
    sc = Scenario(
        name="gyro",
        rover=RoverConfig(commands=[Command(speed_mps=0.1, duration_s=DURATION_S)]),
        noise=noise,
    )
    out = np.empty((RUNS, len(TIMES_S)))
    for seed in range(RUNS):
        truth, _ = simulate_truth(sc, np.random.default_rng(seed))
        err = truth.rover_poses[:, 2] - truth.planned_poses[:, 2]
        out[seed] = err[list(TIMES_S)]
    return out


def _chi2_ok(errors: np.ndarray, variance: float) -> bool:
    """Whether the sample variance of zero-mean ``errors`` fits ``variance``."""
    m = errors.shape[0]
    statistic = np.sum(errors**2) / variance  # known zero mean: chi-square(m)
    tail = (1.0 - CONFIDENCE) / 2.0
    return bool(stats.chi2.ppf(tail, m) <= statistic <= stats.chi2.ppf(1.0 - tail, m))


@pytest.mark.parametrize(
    ("reading", "wrong"),
    [
        # bias walk: d^2 t^2 + d^2 t^3 / (3 h) + a^2 t; without the t^3 term it must fail
        ("bias_walk", lambda n, t: heading_error_variance(n, t)
         - math.radians(n.gyro_drift_dph / 3600.0) ** 2 * t**3 / (3 * 3600.0)),
        # heading walk: (h^2 + a^2) t; a bias-walk growth of the same size must fail
        ("heading_walk", lambda n, t: heading_error_variance(
            n.model_copy(update={"gyro_drift_model": "bias_walk"}), t)),
    ],
)
def test_heading_variance_matches_closed_form(reading, wrong):
    noise = NoiseConfig(gyro_drift_model=reading)
    errors = _heading_errors(noise)
    assert abs(errors.mean(axis=0)).max() < 4 * errors.std(axis=0).max() / math.sqrt(RUNS)
    for j, t in enumerate(TIMES_S):
        assert _chi2_ok(errors[:, j], heading_error_variance(noise, t)), (reading, t)
    rejected = [not _chi2_ok(errors[:, j], wrong(noise, t)) for j, t in enumerate(TIMES_S)]
    assert rejected[-1], f"{reading}: the other form fits at {TIMES_S[-1]} s too"


def test_closed_forms_have_their_documented_shape():
    """bias walk: t^2 and t^3 terms (plus the small white part); heading walk: linear."""
    walk = NoiseConfig(gyro_drift_model="heading_walk", gyro_arw_deg_per_sqrt_h=0.0)
    per_s = math.radians(1.5) ** 2 / 3600.0
    for t in (1.0, 100.0, 1e4):
        assert heading_error_variance(walk, t) == pytest.approx(per_s * t, rel=1e-12)
    bias = NoiseConfig(gyro_arw_deg_per_sqrt_h=0.0)
    d = math.radians(1.5) / 3600.0
    for t in (1.0, 100.0, 1e4):
        expected = d**2 * t**2 + d**2 * t**3 / (3 * 3600.0)
        assert heading_error_variance(bias, t) == pytest.approx(expected, rel=1e-12)


def test_both_readings_draw_the_same_numbers():
    """A seed gives the same landings relative to the launch pose under either reading
    (paired studies): the gyro draws are the same count; only the gyro error differs."""
    from conftest import small_scenario

    a = small_scenario()
    b = small_scenario(noise=NoiseConfig(gyro_drift_model="heading_walk"))
    ta, _ = simulate_truth(a, np.random.default_rng(7))
    tb, _ = simulate_truth(b, np.random.default_rng(7))
    assert ta.odometry_scale == tb.odometry_scale
    assert not np.array_equal(ta.rover_poses, tb.rover_poses)
    np.testing.assert_allclose(_landing_polar(ta), _landing_polar(tb), atol=1e-9)
    assert np.all(tb.gyro_bias_radps == 0.0)


def _landing_polar(truth) -> np.ndarray:
    """(N, 2) range and bearing (relative to the heading) of each landing from its launch
    pose."""
    pose = truth.rover_poses[truth.launch_steps]
    d = truth.node_xy - pose[:, :2]
    bearing = np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2]
    return np.column_stack([np.hypot(d[:, 0], d[:, 1]), np.angle(np.exp(1j * bearing))])
