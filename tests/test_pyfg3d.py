"""3-D pyfg: reading VERTEX_SE3:QUAT / VERTEX_XYZ / EDGE_SE3:QUAT into a Recording, the 3-D
range model on it, and one-line errors for malformed 3-D records."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.errors import DataError
from phalanx.io.pyfg import _attitude, _quaternion, read_pyfg


def _n(value) -> str:
    return repr(float(value))


BEACONS = np.array([[6.0, 4.0, -1.0], [-3.0, 9.0, 2.5], [10.0, -6.0, 0.5], [2.0, 14.0, -2.0]])


def _climb(n: int = 40, dt: float = 1.0):
    """A vehicle driving a curve while climbing and descending: yaw, pitch and 3-D
    position per pose, the body-frame step along x and the relative rotations."""
    k = np.arange(n + 1)
    yaw = 0.3 + 0.04 * k
    pitch = 0.25 * np.sin(0.15 * k)
    step = 0.5
    pos = np.zeros((n + 1, 3))
    for i in range(1, n + 1):
        r = _attitude(yaw[i - 1], pitch[i - 1])
        pos[i] = pos[i - 1] + r @ np.array([step, 0.0, 0.0])
    times = dt * k
    return times, pos, yaw, pitch, step


def _file(tmp_path, noise=None, extra=(), rng=None):
    times, pos, yaw, pitch, step = _climb()
    cov = " ".join(["0.0001", *["0"] * 5, "0.0001", *["0"] * 4, "0.0001", *["0"] * 3,
                    "0.00001", "0", "0", "0.00001", "0", "0.00001"])
    lines = []
    for k in range(times.size):
        q = " ".join(map(_n, _quaternion(_attitude(yaw[k], pitch[k]))))
        lines.append(f"VERTEX_SE3:QUAT {_n(times[k])} A{k} {_n(pos[k, 0])} {_n(pos[k, 1])} "
                     f"{_n(pos[k, 2])} {q}")
    for j, b in enumerate(BEACONS):
        lines.append(f"VERTEX_XYZ L{j} {_n(b[0])} {_n(b[1])} {_n(b[2])}")
    lines.append("VERTEX_SE3:QUAT:PRIOR 0.0 A0 0 0 0 0 0 0 1 " + cov)
    for k in range(1, times.size):
        rel = _attitude(0.0, pitch[k - 1]).T @ _attitude(yaw[k] - yaw[k - 1], pitch[k])
        q = " ".join(map(_n, _quaternion(rel)))
        lines.append(f"EDGE_SE3:QUAT {_n(times[k])} A{k - 1} A{k} {_n(step)} 0 0 {q} {cov}")
    rng = rng or np.random.default_rng(0)
    for k in range(0, times.size, 2):
        for j, b in enumerate(BEACONS):
            r = float(np.linalg.norm(pos[k] - b)) + (0.0 if noise is None else
                                                     rng.normal(0, noise))
            lines.append(f"EDGE_RANGE {_n(times[k])} A{k} L{j} {_n(r)} 0.0004")
    lines += list(extra)
    f = tmp_path / "climb.pyfg"
    f.write_text("\n".join(lines) + "\n")
    return f, (times, pos, yaw, pitch)


def test_3d_pyfg_reads_heights_headings_and_the_planar_odometry(tmp_path):
    """Truth heading = the attitude's yaw, truth/known heights from the vertices / the
    integrated 3-D odometry, beacons' heights from VERTEX_XYZ; replaying the planar
    odometry gives the true horizontal path (the vehicle moves along its heading)."""
    f, (_, pos, yaw, _) = _file(tmp_path)
    rec = read_pyfg(f)
    assert rec.is_3d and rec.n_steps == 40
    np.testing.assert_allclose(rec.true_poses[:, 2], yaw, atol=1e-9)
    np.testing.assert_allclose(rec.true_z_m, pos[:, 2], atol=1e-12)
    np.testing.assert_allclose(rec.rover_z_m, pos[:, 2], atol=1e-9)
    np.testing.assert_allclose(rec.beacon_z_m, BEACONS[:, 2])
    np.testing.assert_allclose(rec.beacon_xy, BEACONS[:, :2])
    np.testing.assert_allclose(rec.dead_reckoning()[:, :2], pos[:, :2], atol=1e-9)
    assert rec.sigma_speed_mps == pytest.approx(0.01) and rec.sigma_range_m == pytest.approx(
        0.02)


def test_3d_ranges_are_the_lifted_model_of_the_known_heights(tmp_path):
    """Every range of the file equals ``lifted_range`` of the true horizontal positions with
    the recording's heights (no residual 2-D model error)."""
    from phalanx.models.ranging import lifted_range

    f, _ = _file(tmp_path)
    rec = read_pyfg(f)
    heights = rec.member_heights()
    steps = rec.range_steps()
    xy_rover = rec.true_poses[steps, :2]
    slot = {int(b): i for i, b in enumerate(rec.beacon_ids)}
    xy_beacon = rec.beacon_xy[[slot[int(b)] for b in rec.range_to]]
    pred = lifted_range(xy_rover, xy_beacon, heights.offsets(steps, rec.range_from,
                                                              rec.range_to))
    np.testing.assert_allclose(pred, rec.range_m, atol=1e-9)


@pytest.mark.parametrize("estimator", ["ekf", "ukf"])
def test_evaluate_3d_recording_beats_the_2d_model(tmp_path, estimator):
    """On a climbing drive the 3-D model (known heights) finds beacons and path to the
    start pose's 5 cm; the same data with the heights ignored (the flat model) are more
    than a metre off (measured: 0.06 m vs 1.5 m for both filters)."""
    from dataclasses import replace

    from phalanx.datasets.evaluate import evaluate_recording

    f, _ = _file(tmp_path, noise=0.02)
    rec = read_pyfg(f)
    res = evaluate_recording(rec, estimator, seed=1, robust=False, sigma_prior_m=0.1)
    flat = evaluate_recording(replace(rec, rover_z_m=None, beacon_z_m=None), estimator,
                              seed=1, robust=False, sigma_prior_m=0.1)
    assert res.beacon_rmse_m < 0.08 and res.path_rmse_m < 0.08
    assert flat.beacon_rmse_m > 10 * res.beacon_rmse_m
    with pytest.raises(Exception, match="3-D recording in unknown mode"):
        evaluate_recording(rec, estimator, mode="unknown")


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("VERTEX_SE3:QUAT 50 A50 0 0 0 0 0 1", "needs 10 fields, got 9"),
        ("VERTEX_SE3:QUAT 50 A50 0 0 0 0 0 0.5 0.5", "not a unit quaternion"),
        ("VERTEX_XYZ L9 1 2", "needs 5 fields"),
        ("VERTEX_XYZ A9 1 2 3", "landmark names start with L"),
        ("VERTEX_XY L9 1 2", "2-D record in a 3-D file"),
        ("EDGE_SE2 1.0 A0 A1 1 0 0 1 0 0 1 0 1", "2-D record in a 3-D file"),
        ("EDGE_SE3:QUAT 1 A0 A1 1 0 0 0 0 0 1", "needs 32 fields"),
        ("EDGE_SE3:QUAT 1 A40 A41 1 0 0 0 0 0 1 " + " ".join(["-1"] + ["0"] * 20),
         "variances"),
        ("EDGE_SE3:QUAT 1 A3 A9 1 0 0 0 0 0 1 " + " ".join(["1"] + ["0"] * 20),
         "not between consecutive poses"),
        ("VERTEX_SE3:QUAT 0 B0 0 0 0 0 0 0 1", "one pose record of robot B"),
        ("EDGE_SE3:QUAT 1 A40 A41 x 0 0 0 0 0 1 " + " ".join(["1"] + ["0"] * 20),
         "expected numbers"),
    ],
)
def test_malformed_3d_records_are_one_line_errors(tmp_path, line, message):
    """Each malformed 3-D record is refused naming the file (and its line)."""
    f, _ = _file(tmp_path, extra=[line])
    with pytest.raises(DataError, match=message) as err:
        read_pyfg(f)
    assert "climb.pyfg" in str(err.value) and "\n" not in str(err.value)


def test_attitude_quaternion_round_trip():
    """``_quaternion`` and the reader's rotation agree; the yaw of an attitude is its
    heading whatever the pitch."""
    from phalanx.io.pyfg import _rotation, _yaw

    for yaw, pitch in [(0.3, 0.2), (-2.9, -0.4), (math.pi / 2, 0.0)]:
        r = _attitude(yaw, pitch)
        np.testing.assert_allclose(_rotation("x", 0, list(_quaternion(r))), r, atol=1e-12)
        assert _yaw(r) == pytest.approx(yaw)


def test_terrain_run_exports_as_3d_pyfg_and_reads_back(tmp_path):
    """A terrain simulation written with ``write_pyfg`` is a 3-D file: its vertices are the
    antennas' true positions (every range the distance between its two vertices, up to the
    range noise), the heights read back, and the EKF on it (known heights, 3-D ranges) finds
    the path better than its dead reckoning."""
    from conftest import small_scenario

    from phalanx import simulate
    from phalanx.datasets.evaluate import evaluate_recording
    from phalanx.io.pyfg import write_pyfg
    from phalanx.scenario.model import TerrainConfig

    sc = small_scenario(terrain=TerrainConfig(kind="rough", seed=2, antenna_height_m=0.5))
    res = simulate(sc, seed=3)
    out = write_pyfg(res, tmp_path / "terrain.pyfg")
    text = out.read_text()
    assert "VERTEX_SE3:QUAT" in text and "VERTEX_XY " not in text
    rec = read_pyfg(out)
    truth = res.truth
    np.testing.assert_allclose(rec.true_z_m, truth.rover_z_m + 0.5, atol=1e-12)
    ids = rec.beacon_ids
    np.testing.assert_allclose(rec.beacon_z_m, truth.node_z_m[ids] + 0.5, atol=1e-12)
    rover = rec.range_from < 0  # rover-node ranges (node-node ones between two vertices too)
    steps = rec.range_steps()[rover]
    a = np.column_stack([rec.true_poses[steps, :2], rec.true_z_m[steps]])
    slot = {int(b): i for i, b in enumerate(ids)}
    j = np.array([slot[int(b)] for b in rec.range_to[rover]])
    b = np.column_stack([rec.beacon_xy[j], rec.beacon_z_m[j]])
    resid = rec.range_m[rover] - np.linalg.norm(a - b, axis=1)
    assert np.std(resid) < 2 * sc.noise.sigma_range_m
    ev = evaluate_recording(rec, "ekf", seed=0)
    assert ev.path_rmse_m < ev.dead_reckoning_rmse_m


def test_evaluate_reports_the_3d_path_error_of_a_3d_recording(tmp_path):
    """The 3-D path RMSE adds the known height's error: equal to the horizontal one when the
    integrated height is exact (noise-free edges), and in the summary only for 3-D files."""
    from phalanx.datasets.evaluate import evaluate_recording

    f, _ = _file(tmp_path, noise=0.02)
    res = evaluate_recording(read_pyfg(f), "ekf", seed=1, robust=False, sigma_prior_m=0.1)
    assert res.path_rmse_3d_m == pytest.approx(res.path_rmse_m, abs=1e-8)
    assert "path_rmse_3d_m" in res.summary()
