"""The shared Gaussian state: its layout, and the augment / update / fix / marginalize
operations against their textbook definitions; the Kalman estimators hold one."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.estimators.base import Estimator, EstimatorSetup
from phalanx.estimators.ekf import ExtendedKalmanFilter
from phalanx.estimators.hybrid import HybridEkfBatch
from phalanx.estimators.state import GaussianState, StateLayout
from phalanx.estimators.ukf import UnscentedKalmanFilter


def _setup(**kw) -> EstimatorSetup:
    base = dict(initial_pose=np.array([1.0, 2.0, 0.3]), initial_cov=np.diag([0.1, 0.2, 0.01]),
                sigma_speed_mps=0.01, sigma_turn_rate_radps=0.001)
    return EstimatorSetup(**(base | kw))


def _random_state(rng, n_nodes=3, **kw) -> GaussianState:
    st = GaussianState(StateLayout(**kw), _setup(), capacity_nodes=1)
    for node in range(n_nodes):
        st.new_slot(10 + node)
        st.augment(rng.normal(0, 5, 2), None, np.eye(2))
    a = rng.normal(size=(st.n, st.n))
    st.assign(rng.normal(0, 3, st.n), a @ a.T / st.n + 0.1 * np.eye(st.n))
    return st


@pytest.mark.parametrize("kw, size", [
    (dict(), 4), (dict(with_scale=False), 3), (dict(with_bias=True, with_turn=True), 6),
    (dict(n_rovers=2, with_bias=True, with_calibration=True), 12)])
def test_layout_columns(kw, size):
    lay = StateLayout(**kw)
    assert lay.rover_size == size
    cols = [c for r in range(lay.n_rovers)
            for c in (*range(lay.rover_columns(r)[0], lay.rover_columns(r)[0] + 3),
                      *lay.motion_params(r))]
    if lay.with_calibration:
        cols += [lay.calibration_col, lay.calibration_col + 1]
    assert sorted(cols) == list(range(size))  # every column once, nothing left over
    assert lay.headings == tuple(r * lay.motion_size + 2 for r in range(lay.n_rovers))


def test_prior_from_setup():
    setup = _setup(sigma_odometry_scale=0.05, sigma_gyro_bias_radps=1e-3, sigma_turn_scale=0.02)
    lay = StateLayout.for_setup(setup, gyro_bias_state=True, calibrate_range=True)
    st = GaussianState(lay, setup, sigma_range_bias_m=0.4, sigma_range_scale=0.02)
    np.testing.assert_array_equal(st.mean[:3], setup.initial_pose)
    np.testing.assert_array_equal(st.cov[:3, :3], setup.initial_cov)
    assert st.x[lay.scale_col] == 1.0 and st.x[lay.turn_col] == 1.0
    np.testing.assert_allclose(np.diag(st.cov)[3:], [0.05**2, 1e-6, 0.02**2, 0.16, 4e-4])


def test_augment_grows_and_keeps_the_joint():
    rng = np.random.default_rng(0)
    st = _random_state(rng, n_nodes=0)
    n = st.n
    before_x, before_p = st.mean.copy(), st.cov.copy()
    cross = rng.normal(size=(2, n)) * 0.01
    block = np.array([[2.0, 0.3], [0.3, 1.0]])
    for node in range(20):  # past the initial room: the arrays grow
        st.new_slot(node)
        st.augment(np.array([node, -node], float), cross if node == 0 else None, block)
    assert st.n == n + 40 and st.capacity >= st.n
    np.testing.assert_array_equal(st.mean[:n], before_x)
    np.testing.assert_array_equal(st.cov[:n, :n], before_p)
    np.testing.assert_array_equal(st.cov[n : n + 2, :n], cross)
    np.testing.assert_array_equal(st.cov[:n, n : n + 2], cross.T)
    assert st.column(5) == n + 10 and st.node_ids == tuple(range(20))
    assert st.is_positive_definite()
    with pytest.raises(ValueError, match="deployed twice"):
        st.new_slot(3)


def test_linear_update_is_the_joseph_form():
    rng = np.random.default_rng(1)
    st = _random_state(rng)
    n = st.n
    x0, p0 = st.mean.copy(), st.cov.copy()
    h = rng.normal(size=(2, n))
    r = np.diag([0.3, 0.2])
    nu = rng.normal(size=2)
    st.linear_update(h, nu, r)
    k = p0 @ h.T @ np.linalg.inv(h @ p0 @ h.T + r)
    expected_x = x0 + k @ nu
    expected_x[2] = (expected_x[2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(st.mean, expected_x, atol=1e-12)
    np.testing.assert_allclose(st.cov, (np.eye(n) - k @ h) @ p0, atol=1e-12)  # = Joseph
    np.testing.assert_array_equal(st.cov, st.cov.T)
    assert st.is_positive_definite()


def test_correct_matches_linear_update_for_a_linear_measurement():
    rng = np.random.default_rng(2)
    a, b = _random_state(rng), None
    b = GaussianState(a.layout, _setup(), capacity_nodes=a.capacity)
    b.assign(a.mean.copy(), a.cov.copy())
    b.slots = dict(a.slots)
    h = rng.normal(size=(1, a.n))
    s = h @ a.cov @ h.T + 0.5
    gain = a.cov @ h.T / s
    nu = np.array([0.7])
    a.correct(gain, nu, s)
    b.linear_update(h, nu, np.array([[0.5]]))
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-12)


def test_fix_decorrelates():
    rng = np.random.default_rng(3)
    st = _random_state(rng)
    col = st.column(11)
    st.fix(col, np.array([4.0, 5.0]), 0.01)
    np.testing.assert_array_equal(st.mean[col : col + 2], [4.0, 5.0])
    cov = st.cov
    np.testing.assert_array_equal(cov[col : col + 2, col : col + 2], 0.01 * np.eye(2))
    others = np.r_[0:col, col + 2 : st.n]
    assert not cov[np.ix_([col, col + 1], others)].any()
    assert st.is_positive_definite()


def test_marginalize_node_is_the_marginal():
    rng = np.random.default_rng(4)
    st = _random_state(rng, n_nodes=3)
    col = st.column(11)
    keep = np.r_[0:col, col + 2 : st.n]
    want_x, want_p = st.mean[keep].copy(), st.cov[np.ix_(keep, keep)].copy()
    last = st.column(12)
    st.marginalize_node(11)
    np.testing.assert_array_equal(st.mean, want_x)
    np.testing.assert_array_equal(st.cov, want_p)
    assert st.node_ids == (10, 12) and st.column(12) == last - 2 and st.column(11) == -1
    with pytest.raises(ValueError, match="not in the state"):
        st.marginalize_node(11)


@pytest.mark.parametrize("cls", [UnscentedKalmanFilter, HybridEkfBatch])
def test_kalman_estimators_compose_not_inherit(cls):
    """The UKF and ekf_batch hold a Gaussian state; neither derives from the EKF, so none
    can fall into the EKF's compiled path by forgetting an override."""
    assert not issubclass(cls, ExtendedKalmanFilter)
    assert cls.run is Estimator.run
    est = cls(_setup())
    assert isinstance(est.state, GaussianState)
