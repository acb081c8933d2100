"""Real data: the CMU loader on Plaza 2, the text pair, pyfg interchange, node initialisation,
and estimator accuracy bounds on Plaza 2 (bounds set from measured values with margin)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.io
from conftest import SHARED_DATA

from phalanx.datasets import (
    dead_reckoning_mismatch_m,
    load_cmu,
    load_recording,
    to_stream,
)
from phalanx.datasets.evaluate import evaluate_recording
from phalanx.datasets.recording import Recording
from phalanx.errors import DataError
from phalanx.estimators import available_estimators
from phalanx.estimators.initialization import InitOptions, multilaterate
from phalanx.events import ROVER
from phalanx.models.motion import integrate_poses

DATA = SHARED_DATA
PLAZA = DATA / "plaza2" / "Plaza2_.mat"
needs_plaza = pytest.mark.skipif(
    not PLAZA.exists(),
    reason=f"Plaza 2 data not found at {PLAZA} (no shared/data beside the checkout; set "
    "PHALANX_DATA to the data folder)",
)


@pytest.fixture(scope="module")
def plaza():
    return load_cmu(PLAZA)


# --- loader --------------------------------------------------------------------------------
@needs_plaza
def test_plaza_record_counts_and_ids(plaza):
    """4091 GT rows (K+1 step times), 4090 DR records, 1816 ranges, beacons {0, 1, 5, 6}."""
    raw = scipy.io.loadmat(PLAZA)
    assert raw["GT"].shape[0] == 4091
    assert plaza.true_poses is not None and plaza.true_poses.shape == (4091, 3)
    assert plaza.n_steps == 4090
    assert plaza.n_ranges == 1816
    assert set(plaza.beacon_ids.tolist()) == {0, 1, 5, 6}
    assert np.all(np.diff(plaza.times_s) > 0)
    assert np.all(np.diff(plaza.range_t_s) >= 0)
    assert np.all(plaza.range_from == ROVER)
    assert set(plaza.range_to.tolist()) == {0, 1, 5, 6}


@needs_plaza
def test_plaza_heading_convention_and_replay(plaza):
    """The GT heading column points backwards; replaying DR from pi + GT heading gives DRp."""
    raw = scipy.io.loadmat(PLAZA)
    gt0 = raw["GT"][0, 3]
    assert math.isclose(plaza.start_pose[2], (math.pi + gt0 + math.pi) % (2 * math.pi) - math.pi,
                        abs_tol=1e-9)
    assert any("reversed" in n for n in plaza.notes)
    assert dead_reckoning_mismatch_m(plaza) < 0.5


@needs_plaza
def test_plaza_odometry_heading_is_systematic(plaza):
    """Plaza 2's odometry heading against the direction its RTK positions move: a turn scale
    (measured 1.0138) and a turn-rate bias (0.00692 rad/s), and what is left stays flat as
    the window grows (0.93 deg RMS over 20 s windows, 1.28 deg over 300 s), far below the
    model's heading random walks over 300 s (9.6 deg): docs/datasets.md, "What the
    remaining misses are"."""
    from phalanx.datasets.recording import odometry_heading_errors

    short, long = (odometry_heading_errors(plaza, w) for w in (20.0, 300.0))
    assert abs(short.turn_scale - 1.0138) < 5e-4 and abs(short.bias_radps - 0.00692) < 1e-4
    assert math.degrees(long.residual_median_rad) < 1.45
    assert long.residual_median_rad < 1.6 * short.residual_median_rad
    assert long.model_walk_median_rad > 6.0 * long.residual_median_rad


@needs_plaza
def test_text_pair_matches_mat(plaza):
    """NAME_DR.txt + NAME_TD.txt carry the same odometry and ranges, but no ground truth."""
    pair = load_cmu(DATA / "plaza2" / "Plaza2_DR.txt")
    assert pair.true_poses is None
    assert any("no ground truth" in n for n in pair.notes)
    np.testing.assert_allclose(pair.odometry[1:], plaza.odometry[1:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pair.range_m, plaza.range_m)
    np.testing.assert_array_equal(pair.range_to, plaza.range_to)
    same = load_recording(DATA / "plaza2" / "Plaza2_TD.txt")
    np.testing.assert_array_equal(same.range_m, pair.range_m)


@needs_plaza
def test_stream_time_base_and_priors(plaza):
    """A range attaches to the step whose interval (t[k-1], t[k]] holds it; deployed priors
    are the survey plus seeded noise, unknown priors are None."""
    s = to_stream(plaza, "deployed", 1.0, np.random.default_rng(5))
    t = s.times_s
    k = s.range_step
    assert np.all(t[k] >= s.range_t_s)
    assert np.all((k == 0) | (t[np.maximum(k - 1, 0)] < s.range_t_s))
    again = to_stream(plaza, "deployed", 1.0, np.random.default_rng(5))
    other = to_stream(plaza, "deployed", 1.0, np.random.default_rng(6))
    p = np.array([d.position_m for d in s.deployments])
    np.testing.assert_array_equal(p, np.array([d.position_m for d in again.deployments]))
    assert not np.allclose(p, np.array([d.position_m for d in other.deployments]))
    assert 0.2 < np.abs(p - plaza.beacon_xy).max() < 5.0
    unknown = to_stream(plaza, "unknown")
    assert all(d.position_m is None for d in unknown.deployments)


def test_bad_mat_files(tmp_path):
    """Missing matrix, wrong columns and non-increasing DR times each name the file."""
    dr = np.column_stack([np.arange(1.0, 11.0), np.full(10, 0.1), np.zeros(10)])
    td = np.array([[1.5, 2, 0, 10.0], [2.5, 2, 0, 10.1]])
    f1 = tmp_path / "no_td.mat"
    scipy.io.savemat(f1, {"DR": dr})
    with pytest.raises(DataError, match=r"no_td\.mat.*TD"):
        load_cmu(f1)
    f2 = tmp_path / "cols.mat"
    scipy.io.savemat(f2, {"DR": dr[:, :2], "TD": td})
    with pytest.raises(DataError, match=r"cols\.mat: DR must have 3 columns"):
        load_cmu(f2)
    bad = dr.copy()
    bad[4, 0] = bad[3, 0]
    f3 = tmp_path / "order.mat"
    scipy.io.savemat(f3, {"DR": bad, "TD": td})
    with pytest.raises(DataError, match=r"order\.mat: DR times must increase \(row 5"):
        load_cmu(f3)
    (tmp_path / "lonely_DR.txt").write_text("1 0.1 0\n2 0.1 0\n")
    with pytest.raises(DataError, match="lonely_TD.txt is missing"):
        load_cmu(tmp_path / "lonely_DR.txt")


# --- pyfg ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_run():
    import phalanx

    return phalanx.simulate(phalanx.load_scenario("anchored"), seed=4)


def _range_key(steps, members, others, values):
    return sorted(
        (int(k), min(int(a), int(b)), max(int(a), int(b)), float(v))
        for k, a, b, v in zip(steps, members, others, values, strict=True)
    )


def test_pyfg_round_trip(small_run, tmp_path):
    """Writing a simulation and reading it back gives the same poses, odometry and ranges."""
    from phalanx.io.pyfg import read_pyfg, write_pyfg

    path = write_pyfg(small_run, tmp_path / "run.pyfg")
    rec = read_pyfg(path)
    s = small_run.stream
    np.testing.assert_array_equal(rec.times_s, s.times_s)
    np.testing.assert_allclose(rec.odometry, s.odometry, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(rec.true_poses, small_run.truth.rover_poses)
    np.testing.assert_array_equal(rec.beacon_xy, small_run.truth.node_xy[rec.beacon_ids])
    back = to_stream(rec, "unknown")
    assert _range_key(back.range_step, back.range_member, back.range_other, back.range_m) == \
        _range_key(s.range_step, s.range_member, s.range_other, s.range_m)
    assert math.isclose(rec.sigma_range_m, s.sigma_range_m, rel_tol=1e-12)


@pytest.mark.parametrize(
    ("line", "message", "line_no"),
    [
        ("VERTEX_SE3:QUAT 0 A2 0 0 0 0 0 0 1", "3-D record in a 2-D file", 4),
        ("VERTEX_XYZ L9 1 2 3", "3-D record in a 2-D file", 4),
        ("EDGE_SE3:QUAT 0 A0 A1 1 0 0 0 0 0 1", "3-D record in a 2-D file", 4),
        ("EDGE_SE3_XYZ 1.0 A1 L0 1 2 3 1 0 0 1 0 1", "pose-landmark measurements", 4),
        ("EDGE_SE2 1.0 A0 B1 1 0 0 1 0 0 1 0 1", "not between consecutive poses of one", 4),
        ("EDGE_SE2 1.0 A0 A1 1 0 0 1 0 0 1 0 1", "second odometry edge", 5),
        ("EDGE_SE2 1.0 A1 A0 1 0 0 1 0 0 1 0 1", "not between consecutive", 4),
        ("EDGE_RANGE 1.0 A0 A1 3.0 0.1", "two poses of one robot", 4),
        ("FOO 1 2", "unknown record type", 4),
    ],
)
def test_pyfg_unsupported_records_name_the_line(tmp_path, line, message, line_no):
    """Each unsupported record is refused with its line number, never read wrongly."""
    good = [
        "VERTEX_SE2 0.0 A0 0 0 0",
        "VERTEX_SE2 1.0 A1 1 0 0",
        "VERTEX_XY L0 5 5",
        "EDGE_SE2 1.0 A0 A1 1 0 0 0.01 0 0 0.01 0 0.001",
        "EDGE_RANGE 1.0 A1 L0 6.4 0.04",
    ]
    lines = good[:3] + [line] + good[3:]
    f = tmp_path / "bad.pyfg"
    f.write_text("\n".join(lines) + "\n")
    from phalanx.io.pyfg import read_pyfg

    with pytest.raises(DataError, match=rf"bad\.pyfg:{line_no}: .*{message}"):
        read_pyfg(f)
    f.write_text("\n".join(good) + "\n")
    rec = read_pyfg(f)
    assert rec.n_steps == 1 and rec.range_to.tolist() == [0]


def test_pyfg_repeated_timestamps_give_the_true_dt(tmp_path):
    """Poses that repeat a time are one instant: their edges merge into one step, every other
    step keeps its own dt (no nominal 1 s for the file), and ranges attach by time."""
    from phalanx.io.pyfg import read_pyfg

    times = [0.0, 0.1, 0.1, 0.2, 0.35, 0.35, 0.35, 0.5]
    lines = [f"VERTEX_SE2 {t} A{k} {0.1 * k} 0 0" for k, t in enumerate(times)]
    lines.append("VERTEX_XY L0 5 5")
    lines += [f"EDGE_SE2 {times[k]} A{k - 1} A{k} 0.1 0 0.01 0.0004 0 0 0.0004 0 0.0001"
              for k in range(1, len(times))]
    lines += ["EDGE_RANGE 0.1 A1 L0 6.0 0.04", "EDGE_RANGE 0.35 A5 L0 6.1 0.04"]
    f = tmp_path / "rep.pyfg"
    f.write_text("\n".join(lines) + "\n")
    rec = read_pyfg(f)
    np.testing.assert_allclose(rec.times_s, [0.0, 0.1, 0.2, 0.35, 0.5])
    np.testing.assert_allclose(rec.odometry[:, 1], [0.1, 0.1, 0.15, 0.15])
    # merged steps carry the whole motion: 2 edges, then 1, then 3, then 1
    np.testing.assert_allclose(rec.odometry[:, 1] * rec.odometry[:, 3], [0.02, 0.01, 0.03, 0.01])
    np.testing.assert_allclose(rec.dead_reckoning()[-1, 2], 0.07)
    np.testing.assert_allclose(rec.true_poses[:, 0], [0.0, 0.2, 0.3, 0.6, 0.7])
    assert rec.range_steps().tolist() == [1, 3]
    assert any("share their time" in n for n in rec.notes)
    # covariances from the file: per-step std sqrt(0.0004) = 0.02 m over 0.1 s -> 0.2 m/s
    # (the median over the steps; the merged ones add their edges' variances)
    assert rec.sigma_speed_mps == pytest.approx(np.median(np.sqrt([0.0008, 0.0004, 0.0012,
                                                                   0.0004]) /
                                                          np.array([0.1, 0.1, 0.15, 0.15])))
    lines[2] = "VERTEX_SE2 0.05 A2 0.2 0 0"  # earlier than A1
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="A2 is earlier than pose A1"):
        read_pyfg(f)


# --- initialisation ------------------------------------------------------------------------
def test_multilateration_robust_and_calibrated():
    """Outliers (25 % positive NLOS) and a 5 % range scale error: the fit lands within 0.3 m
    and recovers the scale."""
    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 80)
    anchors = np.column_stack([40 * t, 25 * np.sin(3 * t)])
    node = np.array([18.0, 30.0])
    d = np.linalg.norm(anchors - node, axis=1)
    z = 1.05 * d + 0.2 + rng.normal(0, 0.2, d.size)
    bad = rng.random(d.size) < 0.25
    z[bad] += rng.uniform(3, 15, bad.sum())
    fit = multilaterate(anchors, z, np.full(d.size, 0.2))
    assert fit is not None
    assert np.linalg.norm(fit.position_m - node) < 0.3
    assert abs(fit.calibration[0] - 0.05) < 0.01
    assert fit.ambiguous_margin > InitOptions().flip_margin
    assert (~fit.inliers[bad]).mean() > 0.8


def test_multilateration_reports_flip_ambiguity():
    """Collinear anchors leave the mirror image as good as the truth: the margin is small."""
    anchors = np.column_stack([np.linspace(0, 40, 50), np.zeros(50)])
    node = np.array([15.0, 12.0])
    z = np.linalg.norm(anchors - node, axis=1)
    fit = multilaterate(anchors, z, np.full(50, 0.2))
    assert fit is not None
    assert fit.ambiguous_margin < InitOptions().flip_margin
    assert min(np.linalg.norm(fit.position_m - node),
               np.linalg.norm(fit.position_m - node * [1, -1])) < 0.2


def _two_beacon_drive(seed: int = 0) -> Recording:
    """A rover on a 20 m circle at 2 m/s ranging two beacons every 0.1 s (sigma 0.1 m)."""
    rng = np.random.default_rng(seed)
    k, dt = 600, 0.1
    speed, turn = np.full(k, 2.0), np.full(k, 0.1)
    t = np.arange(k + 1) * dt
    start = np.zeros(3)
    poses = integrate_poses(start, speed, turn, np.full(k, dt))
    beacons = np.array([[5.0, 15.0], [20.0, 5.0]])
    steps = np.repeat(np.arange(1, k + 1), 2)
    to = np.tile([0, 1], k)
    z = np.linalg.norm(poses[steps, :2] - beacons[to], axis=1) + rng.normal(0, 0.1, 2 * k)
    return Recording(
        name="two", source="synthetic", times_s=t,
        odometry=np.column_stack([t[1:], np.full(k, dt), speed, turn]), start_pose=start,
        true_poses=poses, beacon_ids=np.array([0, 1]), beacon_xy=beacons,
        range_t_s=t[steps] - 0.01, range_from=np.full(2 * k, ROVER), range_to=to,
        range_m=z, sigma_range_m=0.1, sigma_range_stated=True)


def test_nodes_ready_together_are_placed_together():
    """Two beacons whose buffers fill at the same time are fitted against the same rover
    estimates and share one replay (placed one at a time: two replays, the second beacon
    half a second later, re-buffered against the first replay's estimates)."""
    result = evaluate_recording(_two_beacon_drive(), "ekf", "unknown")
    extras = result.output.extras
    at = extras["initialized_at_s"]
    assert at[0] == at[1]
    assert extras["replays"] == 1
    assert result.beacon_rmse_m < 0.15  # measured 0.10 m
    assert result.path_rmse_m < 0.3  # measured 0.21 m


def test_replay_keeps_options_given_to_the_constructor():
    """A wrapped EKF built with options passed to its constructor (not through
    ``setup.options``) keeps them through the replays that rebuild it."""
    from phalanx.datasets.evaluate import real_data_setup
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.estimators.initialization import DelayedInitialization

    rec = _two_beacon_drive()
    inner = ExtendedKalmanFilter(real_data_setup(rec, pin_start=True),
                                 options={"gate_sigma": 3.0, "huber_k": 1.5})
    assert inner.setup.options == {}
    wrapper = DelayedInitialization(inner)
    wrapper.run(to_stream(rec, "unknown"))
    assert wrapper.n_replays >= 1 and wrapper.inner is not inner
    assert (wrapper.inner.options.gate_sigma, wrapper.inner.options.huber_k) == (3.0, 1.5)


def _biased_drive(seed: int = 0, bias_radps: float = 0.006) -> Recording:
    """A rover weaving at 1.5 m/s for 120 s, ranging three beacons (sigma 0.2 m), whose
    odometry reads its turn rate ``bias_radps`` low: its dead reckoning ends 16 m off."""
    rng = np.random.default_rng(seed)
    k, dt = 1200, 0.1
    speed = np.full(k, 1.5)
    turn = 0.35 * np.sin(np.arange(k) * dt / 4.0) + 0.05 * rng.standard_normal(k)
    t = np.arange(k + 1) * dt
    poses = integrate_poses(np.zeros(3), speed, turn, np.full(k, dt))
    beacons = np.array([[15.0, 25.0], [40.0, -5.0], [-10.0, 10.0]])
    steps = np.repeat(np.arange(1, k + 1, 2), 3)
    to = np.tile([0, 1, 2], steps.shape[0] // 3)
    z = (np.linalg.norm(poses[steps, :2] - beacons[to], axis=1)
         + rng.normal(0, 0.2, steps.shape[0]))
    return Recording(
        name="biased", source="synthetic", times_s=t,
        odometry=np.column_stack([t[1:], np.full(k, dt), speed, turn - bias_radps]),
        start_pose=np.zeros(3), true_poses=poses, beacon_ids=np.array([0, 1, 2]),
        beacon_xy=beacons, range_t_s=t[steps] - 0.01, range_from=np.full(steps.shape[0], ROVER),
        range_to=to, range_m=z, sigma_range_m=0.2, sigma_range_stated=True)


def test_path_fit_places_beacons_from_a_bent_dead_reckoning():
    """With ``fit_path`` the beacons' replay priors come from the joint fit with the
    dead-reckoned path's odometry errors: within 0.5 m of the truth (measured 0.06-0.42 m),
    where the beacons' own fits against the bent dead reckoning lie 0.7-1.9 m off."""
    from phalanx.datasets.evaluate import real_data_setup
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.estimators.initialization import DelayedInitialization

    rec = _biased_drive()
    errors = {}
    for fit_path in (False, True):
        setup = real_data_setup(rec, pin_start=True, bias_state=True,
                                options={"calibrate_range": True, "huber_k": 2.0})
        wrapper = DelayedInitialization(ExtendedKalmanFilter(setup), {"fit_path": fit_path})
        wrapper.run(to_stream(rec, "unknown"))
        errors[fit_path] = np.array([np.linalg.norm(wrapper._replay_priors[b].position_m
                                                    - rec.beacon_xy[b]) for b in range(3)])
    assert errors[True].max() < 0.5
    assert errors[False].max() > 1.4  # measured 1.9 m


# --- accuracy on Plaza 2 ---------------------------------------------------------------------
# Measured 2026-12-15 (seed 0, defaults of phalanx.datasets.evaluate: motion-scaled odometry
# noise, a turn-scale state, the range sigma from Plaza 2's own drive (0.56 m, the spread of
# its first 250 driving ranges about local quadratics), unknown mode with the frame pinned at
# the start pose and nodes placed together; beacon / path RMSE in m): deployed EKF
# 0.57 / 0.65, ekf_thesis 0.57 / 0.65, UKF 0.59 / 0.66, iSAM2 0.87 / 0.68 (0.74 before its
# final estimate converged), batch 0.83 / 0.98;
# unknown EKF 0.55 / 0.65 (0.69 / 0.74 before a placed beacon's ranges were linearized at
# its fit until determined), ekf_thesis the same, UKF 0.55 / 0.66, iSAM2 0.10 / 0.55 (0.18
# before).
# Deployed mhekf and rbpf 0.57 / 0.65 (one hypothesis: the EKF, Huber weights and gate
# included; rbpf 0.56 / 0.64 before they reached its Gaussian particles, sampled paths
# 0.46 / 0.64).
# With the standstill's 0.46 m before: EKF 0.60 / 0.66 and 0.26 / 0.51,
# UKF 0.61 / 0.67 and 0.65 / 0.67, iSAM2 0.80 / 0.73 and 0.11 / 0.52.
# Bounds: the measurement plus about 12 % and 0.04 m, so that a regression fails.
# ekf_fej = ekf on Plaza 2 (its beacons do not range each other, so no range is a
# node-node one).
DEPLOYED_BOUNDS = {"ekf": (0.68, 0.77), "ekf_thesis": (0.68, 0.77), "ukf": (0.7, 0.78),
                   "isam2": (0.98, 0.8), "batch": (0.97, 1.14), "ekf_fej": (0.68, 0.77),
                   "mhekf": (0.68, 0.77), "rbpf": (0.68, 0.77)}
UNKNOWN_BOUNDS = {"ekf": (0.66, 0.77), "ekf_thesis": (0.66, 0.77), "ukf": (0.66, 0.78),
                  "isam2": (0.24, 0.65), "ekf_fej": (0.66, 0.77)}
# Unknown mode of rbpf and mhekf: MULTIMODAL_UNKNOWN_BOUNDS below.
UNKNOWN_OPTIONS: dict[str, dict] = {}
DEPLOYED_OPTIONS: dict[str, dict] = {}
SLOW = {"ekf_batch"}  # 19 s CPU on Plaza 2: benchmarks/bench_smoother_parameters.py


@needs_plaza
@pytest.mark.parametrize("name", available_estimators())
def test_plaza_deployed_bounds(plaza, name):
    """Every estimator's beacon and path RMSE in deployed mode stay below its bound."""
    if name in SLOW:
        pytest.skip(f"{name} takes about 20 s CPU on Plaza 2, beyond the suite's budget "
                    "(benchmarks/bench_smoother_parameters.py --full-hybrid measures it)")
    result = evaluate_recording(plaza, name, "deployed", sigma_prior_m=1.0, seed=0,
                                options=DEPLOYED_OPTIONS.get(name))
    beacon_max, path_max = DEPLOYED_BOUNDS[name]
    assert result.beacon_rmse_m < beacon_max
    assert result.path_rmse_m < path_max
    assert result.path_rmse_m < 0.2 * result.dead_reckoning_rmse_m
    assert result.n_ranges_used > 0.9 * result.n_ranges


@needs_plaza
@pytest.mark.parametrize("name", sorted(UNKNOWN_BOUNDS))
def test_plaza_unknown_bounds(plaza, name):
    """Unknown mode: every beacon is initialised from ranges and errors stay bounded."""
    result = evaluate_recording(plaza, name, "unknown", options=UNKNOWN_OPTIONS.get(name))
    assert result.output.extras["never_initialized"] == []
    beacon_max, path_max = UNKNOWN_BOUNDS[name]
    assert result.beacon_rmse_m < beacon_max
    assert result.path_rmse_m < path_max
    # with the frame pinned at the start pose the solution is hardly rotated (measured:
    # EKF -0.95 deg, UKF -0.6 deg, iSAM2 -0.3 deg)
    assert abs(math.degrees(result.alignment_rotation_rad)) < 1.2
    assert abs(result.output.extras["range_scale_error"] - 0.07) < 0.02


# Unknown mode of the multi-modal estimators, measured 2026-12-15 (seed 0) with the range
# sigma from the drive (0.56 m): rbpf 1.23 / 1.34 m (Gaussian particles with the EKF's
# Huber weights and gate; 1.54 / 1.60 m without them; sampled paths 2.26 / 1.65 m), mhekf
# 1.49 / 1.36 m. Both depend on the
# range sigma more than its own uncertainty allows (mhekf 0.55 / 0.65 m at 0.436 m, the
# standstill sigma of the 0.02 m/s threshold, 2.15 / 1.88 m at 0.464 m, 1.89 / 1.69 m at
# 0.5 m; sampled rbpf 1.10 / 0.87, 2.23 / 1.72, 1.67 / 1.23 m), which is for issue 11.
# Bounds: +12 %.
MULTIMODAL_UNKNOWN_BOUNDS = {"rbpf": (1.38, 1.5), "mhekf": (1.7, 1.56)}


@needs_plaza
@pytest.mark.parametrize("name", ["rbpf", "mhekf"])
def test_plaza_unknown_multimodal_bounds(plaza, name):
    """rbpf and mhekf in unknown mode initialise every beacon from their rings; errors stay
    near their measured values, and rbpf finds the radios' range scale (about 7 % long)."""
    result = evaluate_recording(plaza, name, "unknown")
    assert result.output.extras["never_initialized"] == []
    beacon_max, path_max = MULTIMODAL_UNKNOWN_BOUNDS[name]
    assert result.beacon_rmse_m < beacon_max
    assert result.path_rmse_m < path_max
    if name == "rbpf":
        assert abs(result.output.extras["range_scale_error"] - 0.07) < 0.02


@needs_plaza
def test_evaluate_cli(tmp_path, capsys):
    """``phalanx evaluate`` prints the metrics and writes the figures; a bad file exits 2."""
    from phalanx.cli import main

    rc = main(["evaluate", str(PLAZA), "--estimator", "ekf", "--mode", "deployed",
               "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "beacon RMSE" in out and "dead reckoning" in out
    assert (tmp_path / "map.png").stat().st_size > 10_000
    assert (tmp_path / "error.png").exists()
    assert main(["evaluate", str(tmp_path / "missing.mat")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_export_from_run_folder_matches_scenario_export(tmp_path, capsys):
    """``phalanx export RUN_DIR`` rebuilds the stored run: the same file as exporting the
    scenario with the run's seed; a folder without summary.json exits 2."""
    from phalanx.cli import main

    run = tmp_path / "run"
    assert main(["simulate", "anchored", "--seed", "5", "--out", str(run), "--no-plots"]) == 0
    assert main(["export", str(run), "--out", str(tmp_path / "a.pyfg")]) == 0
    assert main(["export", "anchored", "--seed", "5", "--out", str(tmp_path / "b.pyfg")]) == 0
    a = (tmp_path / "a.pyfg").read_text()
    assert a == (tmp_path / "b.pyfg").read_text()
    assert a.count("VERTEX_XY") == 15
    assert main(["export", "anchored", "--seed", "6", "--out", str(tmp_path / "c.pyfg")]) == 0
    assert (tmp_path / "c.pyfg").read_text() != a
    capsys.readouterr()
    assert main(["export", str(tmp_path), "--out", str(tmp_path / "d.pyfg")]) == 2
    assert "not a stored run" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("convention", "to_column"),
    [
        ("as is", lambda h: h),
        ("reversed", lambda h: h + math.pi),
        ("compass", lambda h: math.pi / 2 - h),
    ],
)
def test_cmu_conventions_detected_on_a_synthetic_recording(small_run, tmp_path, convention,
                                                           to_column):
    """A CMU-layout file written from a simulation, with the GT heading column in another
    convention and other radio ids: the loader finds the convention, the start heading and
    the beacons, and replaying DR reproduces the ground truth."""
    truth, stream = small_run.truth, small_run.stream
    poses = truth.rover_poses
    t = stream.times_s + 100.0
    step = np.diff(poses[:, :2], axis=0)
    # signed: the simulated rover sometimes creeps backwards at its stops
    dist = step[:, 0] * np.cos(poses[:-1, 2]) + step[:, 1] * np.sin(poses[:-1, 2])
    dth = np.diff(poses[:, 2])
    gt = np.column_stack([t, poses[:, 0], poses[:, 1], to_column(poses[:, 2])])
    dr = np.column_stack([t[1:], dist, dth])
    ids = np.arange(truth.node_xy.shape[0]) + 10
    tl = np.column_stack([ids, truth.node_xy])
    rover = stream.range_member == ROVER
    td = np.column_stack([stream.range_t_s[rover] + 100.0, np.full(rover.sum(), 7),
                          stream.range_other[rover] + 10, stream.range_m[rover]])
    f = tmp_path / "synthetic.mat"
    scipy.io.savemat(f, {"GT": gt, "DR": dr, "TL": tl, "TD": td})
    rec = load_cmu(f)
    assert any(convention in n for n in rec.notes)
    assert math.isclose(rec.start_pose[2], poses[0, 2], abs_tol=1e-9)
    replay = rec.dead_reckoning()
    # the simulated truth moves along the start-of-step heading too: the replay is exact
    assert np.max(np.linalg.norm(replay[:, :2] - poses[:, :2], axis=1)) < 1e-6
    assert set(rec.beacon_ids.tolist()) == set(ids.tolist())
    assert np.all(rec.range_from == ROVER)


CORA = PLAZA.parent / "plaza2_cora.pyfg"
# Measured 2026-12-15 on the pyfg version of Plaza 2, unknown mode (its stated odometry
# covariances; at its standstill the gyro's own turn-rate noise; nodes placed together;
# beacon / path RMSE in m): EKF 1.86 / 1.03 (2.12 / 1.46 before the held linearization of
# placed beacons, docs/datasets.md "Starts while driving"; 2.84 / 1.95 with nodes placed one
# at a time and the standstill at 0.02 m/s; 5.89 / 4.34 with the stated heading noise
# running at the standstill), UKF 1.73 / 1.12, iSAM2 1.00 / 0.93. Bounds about 12 % above.
PYFG_UNKNOWN_BOUNDS = {"ekf": (2.1, 1.16), "ukf": (1.95, 1.27), "isam2": (1.13, 1.05)}


@pytest.mark.skipif(not CORA.exists(), reason=f"{CORA} not found (shared data absent)")
@pytest.mark.parametrize("name", sorted(PYFG_UNKNOWN_BOUNDS))
def test_plaza_pyfg_unknown_bounds(name):
    from phalanx.io.pyfg import read_pyfg

    result = evaluate_recording(read_pyfg(CORA), name, "unknown")
    beacon_max, path_max = PYFG_UNKNOWN_BOUNDS[name]
    assert result.sigma_range_source == "stated by the file"
    assert result.beacon_rmse_m < beacon_max
    assert result.path_rmse_m < path_max


def _weaving_truth(seed: int, turn_scale: float, bias_radps: float, walk_rad_per_sqrt_s: float
                   ) -> Recording:
    """A rover weaving at 2 m/s for 300 s whose odometry reads the true turn as
    ``(true - bias) / turn_scale`` plus a heading random walk of ``walk_rad_per_sqrt_s``;
    ground truth positions only (the heading column NaN)."""
    rng = np.random.default_rng(seed)
    k, dt = 3000, 0.1
    speed = np.full(k, 2.0)
    turn = 0.3 * np.sin(np.arange(k) * dt / 6.0) + 0.03 * rng.standard_normal(k)
    poses = integrate_poses(np.zeros(3), speed, turn, np.full(k, dt))
    poses[:, :2] += rng.normal(0.0, 0.01, (k + 1, 2))  # RTK-grade position noise
    poses[:, 2] = np.nan
    read = (turn - bias_radps) / turn_scale + walk_rad_per_sqrt_s / math.sqrt(dt) * (
        rng.standard_normal(k))
    t = np.arange(k + 1) * dt
    return Recording(
        name="weaving", source="synthetic", times_s=t,
        odometry=np.column_stack([t[1:], np.full(k, dt), speed, read]), start_pose=np.zeros(3),
        true_poses=poses, beacon_ids=np.zeros(0, np.int64), beacon_xy=np.zeros((0, 2)),
        range_t_s=np.zeros(0), range_from=np.zeros(0, np.int64), range_to=np.zeros(0, np.int64),
        range_m=np.zeros(0), sigma_range_m=0.2, sigma_range_stated=True)


def test_odometry_heading_errors_split_systematic_from_random():
    """A known turn scale and bias are recovered from the positions alone (measured within
    8e-5 and 1.4e-6 rad/s over seeds 0-3), and the residual tells a random walk from none:
    with none it is the chords' noise and stays flat from 20 s to 200 s windows (ratio
    0.99-1.01, 0.39 deg), with a walk of 0.005 rad/sqrt(s) it grows (ratio 1.9-2.8)."""
    from phalanx.datasets.recording import odometry_heading_errors

    flat = [odometry_heading_errors(_weaving_truth(0, 1.02, 0.007, 0.0), w) for w in (20, 200)]
    walk = [odometry_heading_errors(_weaving_truth(0, 1.02, 0.007, 0.005), w)
            for w in (20, 200)]
    assert abs(flat[0].turn_scale - 1.02) < 3e-4 and abs(flat[0].bias_radps - 0.007) < 1e-5
    assert flat[1].residual_median_rad < 1.15 * flat[0].residual_median_rad
    assert walk[1].residual_median_rad > 1.8 * walk[0].residual_median_rad
    with pytest.raises(ValueError, match="shorter than a window"):
        odometry_heading_errors(_weaving_truth(0, 1.0, 0.0, 0.0), 400.0)
