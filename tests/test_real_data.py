"""Real recordings: the motion-scaled odometry model at a standstill, honest uncertainty on
Plaza 2 (NEES against the ground truth), iSAM2's cost per step over a long drive, and the
pyfg time base under iSAM2."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import SHARED_DATA
from scipy.stats import chi2

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import (
    RealDataNoise,
    _construct,
    evaluate_recording,
    real_data_setup,
)
from phalanx.datasets.recording import (
    remove_turn_rate_bias,
    standstill_turn_rate_bias,
    standstill_turn_rate_noise,
    to_stream,
)
from phalanx.estimators import estimator_class, make_estimator
from phalanx.events import EventStream, Odometry

DATA = SHARED_DATA
PLAZA = DATA / "plaza2" / "Plaza2_.mat"
needs_plaza = pytest.mark.skipif(
    not PLAZA.exists(), reason=f"Plaza 2 data not found at {PLAZA} (shared data folder absent)"
)
STANDSTILL_STEPS = 160  # Plaza 2 stands still for its first ~17 s (168 odometry records)


@pytest.fixture(scope="module")
def plaza():
    if not PLAZA.exists():
        pytest.skip(f"Plaza 2 data not found at {PLAZA} (shared data folder absent)")
    return load_cmu(PLAZA)


def _heading_variance(name: str, setup, odometry: np.ndarray) -> np.ndarray:
    """(K+1,) heading variance of ``name`` over an odometry-only stream."""
    out = make_estimator(name, setup).run(EventStream(odometry=odometry))
    return out.rover_cov[:, 2, 2]


@pytest.mark.parametrize("name", ["ekf", "ukf", "isam2"])
def test_simulated_standstill_keeps_the_heading_covariance(plaza, name):
    """Zero odometry (a rover that stands) under the real-data model: the heading
    covariance grows only by the gyro's white noise measured at Plaza 2's standstill
    (``q^2 t``; with none, it stays at its start value to rounding); once the rover drives
    it grows by far more."""
    k = 100
    still = np.column_stack([0.1 * np.arange(1, k + 1), np.full(k, 0.1), np.zeros(k),
                             np.zeros(k)])
    none = real_data_setup(plaza, RealDataNoise(q_heading_white_rad_per_sqrt_s=0.0),
                           odometry_scale="inflate")
    var = _heading_variance(name, none, still)
    np.testing.assert_allclose(var, var[0], rtol=1e-9)
    setup = real_data_setup(plaza, odometry_scale="inflate")
    # a white sigma is a density over the recording's median period: per step q^2 dt^2 / dt_m
    q = standstill_turn_rate_noise(plaza.odometry)
    dt_m = float(np.median(plaza.odometry[:, 1]))
    var = _heading_variance(name, setup, still)
    np.testing.assert_allclose(var - var[0], q**2 * 0.01 / dt_m * np.arange(k + 1),
                               rtol=1e-6, atol=1e-15)
    drive = still.copy()
    drive[:, 2], drive[:, 3] = 2.0, 0.2
    assert _heading_variance(name, setup, drive)[-1] > 1.5 * var[0]


@needs_plaza
@pytest.mark.parametrize("name", ["ekf", "ukf", "isam2"])
def test_real_standstill_keeps_the_heading_covariance(plaza, name):
    """Plaza 2's own first 16 s (odometry jitter of up to 2 cm/s, the turn-rate bias
    removed): no heading random walk beyond the gyro's (here left out: tested above). The
    only growth left is the turn-scale state times the residual turn the odometry still
    reports (below 1e-6 relative)."""
    used = remove_turn_rate_bias(plaza, standstill_turn_rate_bias(plaza.odometry))
    setup = real_data_setup(used, RealDataNoise(q_heading_white_rad_per_sqrt_s=0.0),
                            odometry_scale="inflate")
    var = _heading_variance(name, setup, used.odometry[:STANDSTILL_STEPS])
    np.testing.assert_allclose(var, var[0], rtol=1e-6)


# Measured 2026-12-15: the position error on Plaza 2 in unknown mode lies inside the
# estimator's own 3-sigma ellipse (chi-square 2 dof, 99.73 %) at 99 % of the steps for the
# EKF, the UKF and iSAM2 (before the range sigma came from the standstill and the frame was
# pinned at the start: EKF 92 %, UKF 58 %); the test requires 97 %.
NEES_SHARE_REQUIRED = 0.97
# median single-range NIS over the chi-square(1) median, Plaza 2 unknown mode, measured
# 2026-12-15 with the range sigma from the drive (0.56 m)
NIS_MEDIAN_MEASURED = {"ekf": 1.08, "ukf": 0.95, "isam2": 0.51}


@needs_plaza
@pytest.mark.parametrize("name", ["ekf", "ukf", "isam2"])
def test_unknown_mode_error_inside_its_own_three_sigma(plaza, name):
    """Honest uncertainty on real data: the rover position error against RTK ground truth
    stays inside the estimator's own 3-sigma ellipse for most of the drive; the median NIS
    of single ranges against the chi-square(1) median (0.455) stays near its measured value
    (:data:`NIS_MEDIAN_MEASURED`), and the filters' inside 0.8-1.25: honest with the range
    sigma from the drive (with the standstill's, 1.55 EKF and 1.36 UKF)."""
    res = evaluate_recording(plaza, name, "unknown")
    err = res.output.rover_pose[:, :2] - plaza.true_poses[:, :2]
    cov = res.output.rover_cov[:, :2, :2]
    nees = np.einsum("ki,kij,kj->k", err, np.linalg.inv(cov), err)
    share = float(np.mean(nees < chi2.ppf(0.9973, 2)))
    assert share >= NEES_SHARE_REQUIRED, f"inside 3 sigma at {share:.1%} of the steps"
    assert res.inside_3sigma == pytest.approx(share)  # what `phalanx evaluate` prints
    single = res.output.nis[res.output.nis_dof == 1]
    ratio = float(np.median(single)) / chi2.median(1)
    assert abs(ratio / NIS_MEDIAN_MEASURED[name] - 1.0) < 0.15, f"median NIS {ratio:.2f}"
    if name != "isam2":  # a smoother's innovations come from relinearised estimates
        assert 0.8 < ratio < 1.25, f"median NIS {ratio:.2f} x the chi-square median"
    assert res.nis_median_ratio == pytest.approx(ratio)


@needs_plaza
def test_isam2_cost_per_step_does_not_grow_with_the_drive(plaza):
    """CPU time per step over the last quarter of Plaza 2 vs the first. A cost per step
    that grows with the run (the old shared scale variable: quadratic total) gives a ratio
    near 7; measured now: 1.2 (d7b1eab; 2.2 before the online step read the root marginal;
    figures in benchmarks/bench_plaza.py). Bound 2.5: a linear cost passes with room for a
    loaded machine, the quadratic one fails."""
    used = remove_turn_rate_bias(plaza, standstill_turn_rate_bias(plaza.odometry))
    stream = to_stream(used, "deployed", 1.0, np.random.default_rng(0))
    est, _ = _construct(estimator_class("isam2"), "isam2", used, None, {}, True)
    per_step = np.zeros(stream.n_steps + 1)
    step, t0 = 0, time.process_time()
    for event in stream:
        if isinstance(event, Odometry):
            est.rover_estimate()
            per_step[step] = time.process_time() - t0
            step, t0 = step + 1, time.process_time()
        est.process(event)
    quarters = np.array_split(per_step[1:], 4)
    ratio = quarters[3].mean() / quarters[0].mean()
    assert ratio < 2.5, f"last/first quarter time per step {ratio:.2f}"


def test_isam2_runs_on_a_pyfg_file_with_repeated_timestamps(tmp_path):
    """Zero-length steps merge into one step with the right dt; iSAM2 runs on the file in
    both modes without an indeterminate system."""
    from phalanx.io.pyfg import read_pyfg

    rng = np.random.default_rng(5)
    k = 240
    times = np.repeat(0.2 * np.arange(k // 2), 2)  # every time twice
    theta = np.cumsum(np.full(k, 0.03))
    xy = np.column_stack([np.cumsum(0.1 * np.cos(theta)), np.cumsum(0.1 * np.sin(theta))])
    beacons = np.array([[2.0, 6.0], [-3.0, 2.0], [5.0, -1.0]])
    lines = [f"VERTEX_SE2 {times[i]} A{i} {xy[i, 0]} {xy[i, 1]} {theta[i]}" for i in range(k)]
    lines += [f"VERTEX_XY L{j} {b[0]} {b[1]}" for j, b in enumerate(beacons)]
    lines += [f"EDGE_SE2 {times[i]} A{i - 1} A{i} 0.1 0 0.03 0.0001 0 0 0.0001 0 0.00001"
              for i in range(1, k)]
    for i in range(0, k, 3):
        j = i % 3
        r = np.linalg.norm(xy[i] - beacons[j]) + rng.normal(0, 0.05)
        lines.append(f"EDGE_RANGE {times[i]} A{i} L{j} {r} 0.0025")
    path = tmp_path / "repeated.pyfg"
    path.write_text("\n".join(lines) + "\n")
    rec = read_pyfg(path)
    np.testing.assert_allclose(rec.odometry[:, 1], 0.2)
    for mode in ("deployed", "unknown"):
        res = evaluate_recording(rec, "isam2", mode)
        assert np.isfinite(res.output.rover_pose).all()
        assert res.path_rmse_m < 1.0


@needs_plaza
def test_batch_in_unknown_mode_refuses_at_once(plaza):
    """An offline smoother cannot place unknown beacons: a ConfigError with the reason
    before any work, not minutes of running. CPU time, so that a loaded machine does not
    fail it (measured 0.28-0.58 s, the first call with its imports; the smoother's work would
    take minutes)."""
    from phalanx.errors import ConfigError

    start = time.process_time()
    with pytest.raises(ConfigError, match="offline smoother has no rover estimate"):
        evaluate_recording(plaza, "batch", "unknown")
    assert time.process_time() - start < 1.5
