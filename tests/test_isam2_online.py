"""iSAM2's online step without its per-update back-substitution: the joint marginal of the
variables an online step asks for (:class:`phalanx.estimators.factor_graph._RootMarginal`)
gives iSAM2's own estimate and marginals of them; the compiled covariance propagation
(:func:`phalanx.estimators.factor_graph._propagate_cov`) is the EKF's motion step written
with NumPy; the input variances computed for the whole stream at once are the per-step
ones, bit for bit.

Measured on the small scenario (seed 0, range calibration and the gyro bias as states, 222
updates): the marginal's mean within 8.6e-12 of iSAM2's estimate, its covariance within
1.6e-12 (relative) of ``jointMarginalCovariance``; the tests hold both to 1e-10."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import small_scenario

import phalanx.estimators.factor_graph as fg
from phalanx.models.motion import motion_jacobians
from phalanx.scenario import EstimatorConfig
from phalanx.simulation.run import simulate


def _run(monkeypatch, check, **options):
    """The small scenario through isam2 with ``check(estimator)`` after every update."""
    flush = fg.Isam2Smoother._flush

    def checked(self):
        flush(self)
        if self._root_keys:
            check(self)

    monkeypatch.setattr(fg.Isam2Smoother, "_flush", checked)
    sc = small_scenario(estimator=EstimatorConfig(name="isam2", options=options))
    return simulate(sc, seed=0)


def test_root_marginal_is_isam2s_estimate_and_marginal(monkeypatch):
    gaps: list[tuple[float, float]] = []

    def check(est: fg.Isam2Smoother) -> None:
        keys = est._root_keys
        root = est._root_marginal()
        own = est.isam.calculateEstimate()
        mean_gap = 0.0
        for key in keys:
            letter = chr(fg.gtsam.Symbol(key).chr())
            if letter == "x":
                got, want = fg._vec(est.pose_value(key)), fg._vec(own.atPose2(key))
            elif letter == "l":
                got, want = est.point_value(key), est._point(own, key)
            else:
                got = np.array([est.vector_value(key, i) for i in range(root.delta(key).size)])
                want = np.asarray(own.atVector(key))
            mean_gap = max(mean_gap, float(np.abs(got - want).max()))
        joint = est.isam.jointMarginalCovariance(keys).fullMatrix()
        gaps.append((mean_gap, float(np.abs(root.cov(keys) - joint).max() / np.abs(joint).max())))

    _run(monkeypatch, check, calibrate_range=True, gyro_bias_state=True)
    gaps_arr = np.array(gaps)
    assert len(gaps) > 10
    assert gaps_arr[:, 0].max() < 1e-10
    assert gaps_arr[:, 1].max() < 1e-10


def test_root_marginal_covers_the_online_variables(monkeypatch):
    """Every variable an online step asks for is read from the marginal: each rover's
    keyframe and odometry parameters, the calibration and every node in the solver."""
    seen: list[set[str]] = []

    def check(est: fg.Isam2Smoother) -> None:
        seen.append({chr(fg.gtsam.Symbol(k).chr()) for k in est._root_marginal().at})

    _run(monkeypatch, check, calibrate_range=True, gyro_bias_state=True)
    assert {"x", "l", "c", "b"} <= set.union(*seen)


def _numpy_step(cov, pose_f, pose_g, kinds, dt_s, w, var_v, var_w, var_lat, heading, var_walk):
    """The covariance step written with NumPy, as before it was compiled."""
    n = cov.shape[0]
    jac_f = np.eye(n)
    jac_f[:3, :3] = pose_f[:3, :3]
    jac_g = np.zeros((n, 2))
    jac_g[:3] = pose_g[:3]
    q = np.zeros((n, n))
    across = np.array([-math.sin(heading), math.cos(heading)])
    q[:2, :2] = var_lat * np.outer(across, across)
    for i, kind in enumerate(kinds):
        if kind == 0:
            jac_f[:3, 3 + i] = pose_f[:3, 3]
        elif kind == 1:
            jac_f[2, 3 + i] = dt_s
            q[3 + i, 3 + i] = var_walk
        else:
            jac_f[2, 3 + i] = dt_s * w
    return jac_f @ cov @ jac_f.T + jac_g @ np.diag([var_v, var_w]) @ jac_g.T + q


@pytest.mark.parametrize("kinds", [[], [0], [0, 2], [0, 1, 2], [1]])
def test_compiled_propagation_is_the_numpy_step(kinds):
    rng = np.random.default_rng(len(kinds))
    n = 3 + len(kinds)
    a = rng.normal(size=(n, n))
    cov = a @ a.T + n * np.eye(n)
    pose = np.array([1.0, -2.0, 0.7, 1.03])
    pose_f, pose_g = motion_jacobians(pose, 0.8, 0.25)
    args = (0.25, 0.3, 1e-3, 2e-4, 1e-6, pose[2], 3e-7)
    got = fg._propagate_cov(cov, pose_f, pose_g, np.array(kinds, dtype=np.int64), *args)
    want = _numpy_step(cov, pose_f, pose_g, kinds, *args)
    assert np.abs(got - want).max() < 1e-14 * np.abs(want).max()
    assert np.array_equal(got, got.T) or np.abs(got - got.T).max() < 1e-15 * np.abs(got).max()
    # the flat step with the model's Jacobians written out in the kernel: the same numbers
    flat = fg._propagate_flat(cov, pose[2], pose[3], 0.8, np.array(kinds, dtype=np.int64),
                              *args[:-2], args[-1])
    assert np.abs(flat - got).max() <= 1e-15 * np.abs(got).max()


def test_stream_variances_are_the_per_step_ones(monkeypatch):
    """The variances :meth:`FactorGraphEstimator.run` computes for the whole stream are
    those of :meth:`EstimatorSetup.input_variances` step by step, bit for bit, and the steps
    take them from there (no call per step)."""
    seen = {}
    run = fg.FactorGraphEstimator.run
    calls = []

    def kept(self, stream):
        seen["est"], seen["stream"] = self, stream
        variances = type(self.setup).input_variances

        def counted(setup, *args, **kwargs):
            calls.append(np.ndim(args[0]))
            return variances(setup, *args, **kwargs)

        monkeypatch.setattr(type(self.setup), "input_variances", counted)
        out = run(self, stream)
        monkeypatch.setattr(type(self.setup), "input_variances", variances)
        return out

    monkeypatch.setattr(fg.FactorGraphEstimator, "run", kept)
    simulate(small_scenario(estimator=EstimatorConfig(name="isam2")), seed=0)
    est, od = seen["est"], seen["stream"].odometry
    want = [tuple(float(x) for x in est.setup.input_variances(v, w, dt, est.with_bias, 0))
            for _, dt, v, w in od]
    assert od.shape[0] > 100
    assert [tuple(row) for row in est._variance_table[:, 4:].tolist()] == want
    assert calls == [1]  # the whole stream once, no step alone


def test_segment_covariance_step_is_the_matrix_form():
    """The keyframe segment's covariance step written in scalars equals ``F P F^T + G Q G^T
    + var_lat l l^T`` on random symmetric covariances and steps (to 1e-14) and stays
    symmetric."""
    from phalanx.estimators.factor_graph import _segment_cov_step

    rng = np.random.default_rng(4)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        cov = a @ a.T
        phi, dist, dt = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, 2.0), rng.uniform(0.1, 1.0)
        var_v, var_w, var_lat = rng.uniform(0.0, 1.0, 3)
        c, s = np.cos(phi), np.sin(phi)
        f = np.eye(3)
        f[0, 2], f[1, 2] = -dist * s, dist * c
        g = np.array([[dt * c, 0.0], [dt * s, 0.0], [0.0, dt]])
        lat = np.array([-s, c, 0.0])
        want = f @ cov @ f.T + g @ np.diag([var_v, var_w]) @ g.T + var_lat * np.outer(lat, lat)
        got = _segment_cov_step(cov, -dist * s, dist * c, c, s, var_v * dt**2, var_w * dt**2,
                                var_lat)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * max(1.0, abs(want).max()))
        np.testing.assert_array_equal(got, got.T)


def test_calibrated_range_error_in_scalars_is_the_model():
    """The calibrated pose-to-node range factor's error, written in scalars, is the model's
    :func:`~phalanx.models.ranging.calibrated_range_jacobian` at the antenna ``t + R o`` with
    its gradient carried through the pose, bit for bit, on random poses, offsets and
    calibrations (the antenna on the node included: no direction, a zero gradient)."""
    from phalanx.models.ranging import calibrated_range_jacobian

    rng = np.random.default_rng(7)
    for i in range(200):
        pose = rng.normal(0.0, 20.0, 3)
        offset = rng.normal(0.0, 2.0, 2)
        cal = rng.normal(0.0, [0.5, 0.05])
        c, s = math.cos(pose[2]), math.sin(pose[2])
        antenna = np.array([pose[0] + c * offset[0] - s * offset[1],
                            pose[1] + s * offset[0] + c * offset[1]])
        node = antenna.copy() if i == 0 else rng.normal(0.0, 20.0, 2)
        z = float(rng.uniform(0.0, 40.0))
        predicted, jac = calibrated_range_jacobian(antenna, node, cal[0], cal[1])
        rot = np.array([[c, -s], [s, c]])
        along = jac[:2] @ rot  # d range / d body-frame translation
        lever = rot @ np.array([-offset[1], offset[0]])  # d antenna / d heading
        e, h_pose, h_node, h_cal = fg.calibrated_pose_range_error(pose, node, cal, offset, z)
        assert e.tolist() == [predicted - z]
        np.testing.assert_allclose(h_pose[0], [*along, jac[:2] @ lever], rtol=0, atol=1e-13)
        assert h_node[0].tolist() == jac[2:4].tolist()
        assert h_cal[0].tolist() == jac[4:].tolist()
        assert h_pose.shape == (1, 3) and h_node.shape == (1, 2) and h_cal.shape == (1, 2)
        # the gate's predicted range between two positions: the same function
        diff = antenna - node
        got = fg._calibrated_range_scalars(float(diff[0]), float(diff[1]), cal[0], cal[1])
        assert list(got) == [predicted, *jac[:2].tolist(), jac[5]]


def _block_problem(rng):
    """A keyframe pose, two nodes, a calibration and five ranges from the pose (each through
    its own antenna offset), the third an outlier far beyond the Huber threshold."""
    pose = fg.pose_key(3)
    nodes = [fg.node_key(1), fg.node_key(4)]
    values = fg.gtsam.Values()
    values.insert(pose, fg.gtsam.Pose2(1.0, -2.0, 0.6))
    for key in nodes:
        values.insert(key, fg.gtsam.Point2(*rng.normal(0.0, 15.0, 2)))
    values.insert(fg.CALIBRATION_KEY, np.array([0.3, 0.05]))
    rows = []
    for i in range(5):
        offset = rng.normal(0.0, 1.0, 2)
        node = nodes[i % 2]
        e, *_ = fg.calibrated_pose_range_error(np.array([1.0, -2.0, 0.6]),
                                               values.atPoint2(node), values.atVector(
                                                   fg.CALIBRATION_KEY), offset, 0.0)
        z = float(e[0]) + float(rng.normal(0.0, 0.2)) + (30.0 if i == 2 else 0.0)
        rows.append(fg._RangeRow(node, z, *offset.tolist()))
    return pose, nodes, values, rows


def test_range_block_linearizes_as_the_per_range_factors():
    """One factor for a keyframe's calibrated ranges (:func:`_calibrated_range_block`) gives
    the same whitened, robustly weighted linear system and error as one factor per range
    (an outlier row weighted alone), and its Jacobian is the central differences of its
    error."""
    pose, nodes, values, rows = _block_problem(np.random.default_rng(11))
    est = fg.Isam2Smoother.__new__(fg.Isam2Smoother)  # only the noise models are needed
    est._noise_of, est._kernel, est._range_k = {}, "huber", 2.0
    block = fg._calibrated_range_block(est._range_noise(0.4, len(rows)), pose, rows)
    keys = [pose, *nodes, fg.CALIBRATION_KEY]
    assert list(block.keys()) == keys
    stacked = np.zeros((len(rows), 3 + 2 * len(nodes) + 2 + 1))
    cols = {pose: slice(0, 3), nodes[0]: slice(3, 5), nodes[1]: slice(5, 7),
            fg.CALIBRATION_KEY: slice(7, 9)}
    for i, row in enumerate(rows):
        single = fg._calibrated_range_factor(est._range_noise(0.4), [pose, row.node,
                                             fg.CALIBRATION_KEY], row.z,
                                             np.array([row.o_x, row.o_y]))
        a, b = single.linearize(values).jacobian()
        at = 0
        for key in single.keys():
            width = cols[key].stop - cols[key].start
            stacked[i, cols[key]] = a[0, at:at + width]
            at += width
        stacked[i, -1] = b[0]
    a, b = block.linearize(values).jacobian()
    np.testing.assert_allclose(np.column_stack([a, b]), stacked, rtol=0, atol=1e-12)
    whitened = np.abs(block.unwhitenedError(values) / 0.4)
    assert whitened[2] > 10.0 and np.all(np.delete(whitened, 2) < 2.0)
    np.testing.assert_allclose(np.abs(b) / whitened,  # Huber's sqrt weight, each row alone
                               np.where(whitened > 2.0, np.sqrt(2.0 / whitened), 1.0),
                               rtol=1e-12)
    # the error the damped final iterations compare: each range's robust loss, summed
    singles = [est._calibrated_range(pose, row, 0.4) for row in rows]
    assert block.error(values) == pytest.approx(sum(f.error(values) for f in singles),
                                                rel=1e-12)

    h = 1e-6
    unit = fg.gtsam.noiseModel.Unit.Create(len(rows))
    plain = fg._calibrated_range_block(unit, pose, rows)
    jac, _ = plain.linearize(values).jacobian()
    at = 0
    for key in keys:
        width = 3 if key == pose else 2
        for k in range(width):
            step = np.zeros(width)
            step[k] = h
            moved = []
            for sign in (1.0, -1.0):
                delta = fg.gtsam.VectorValues()
                delta.insert(key, sign * step)
                moved.append(plain.unwhitenedError(values.retract(delta)))
            np.testing.assert_allclose(jac[:, at + k], (moved[0] - moved[1]) / (2 * h),
                                       rtol=0, atol=1e-7)
        at += width


def test_range_blocks_give_the_per_range_factors_numbers(monkeypatch):
    """isam2 with each keyframe's calibrated ranges in one factor per update gives what one
    factor per range gave (small scenario, range calibration and Huber weights: online path,
    final map and its covariance within 1e-8; measured 7e-11, 580 blocks of 4.4 ranges)."""
    options = {"calibrate_range": True, "huber_k": 1.5}
    sc = small_scenario(estimator=EstimatorConfig(name="isam2", options=options))
    blocks = simulate(sc, seed=0)
    monkeypatch.setattr(fg.Isam2Smoother, "_add_calibrated_range",
                        fg.FactorGraphEstimator._add_calibrated_range)
    singles = simulate(sc, seed=0)
    for got, want in [(blocks.output.rover_pose, singles.output.rover_pose),
                      (blocks.output.final.node_xy, singles.output.final.node_xy),
                      (blocks.output.final.map_cov, singles.output.final.map_cov)]:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)
