"""A node placed from a fit is linearized at the fit until the filter knows it as well as the
fit did (:meth:`phalanx.estimators.ekf.ExtendedKalmanFilter.hold_linearization`, used by the
delayed initialization's replay)."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.estimators.base import EstimatorSetup
from phalanx.estimators.ekf import ExtendedKalmanFilter
from phalanx.events import ROVER, NodePrior
from phalanx.events import Ranges as RangesEvent

NODE = 7
ROVER_XY = np.array([0.0, 0.0])
PRIOR_XY = np.array([14.0, 9.0])  # where the filter believes the node is
FIT_XY = np.array([17.0, 4.0])  # where the fit put it
SIGMA_R = 0.5


def _setup() -> EstimatorSetup:
    return EstimatorSetup(initial_pose=np.array([*ROVER_XY, 0.3]),
                          initial_cov=np.diag([0.04, 0.04, 0.01]),
                          sigma_speed_mps=0.01, sigma_turn_rate_radps=0.001,
                          odometry_scale="inflate")


def _ekf(**options) -> ExtendedKalmanFilter:
    ekf = ExtendedKalmanFilter(_setup(), options={"gyro_bias_state": False, **options})
    ekf.add_node_prior(NodePrior(0.0, NODE, PRIOR_XY, 25.0 * np.eye(2)))
    return ekf


def _range(ekf: ExtendedKalmanFilter, z: float) -> None:
    ekf.update_ranges(RangesEvent(0.0, ROVER, np.array([NODE]), np.array([z]), SIGMA_R))


def _linear_update(x, P, col, at_xy, z, at=None):  # noqa: N803
    """The Kalman update of one rover-node range linearized with the node at ``at_xy`` and
    the rest at ``at`` (default: the estimate ``x``) (numpy, independent of the kernels)."""
    x_lin = (x if at is None else at).copy()
    x_lin[col:col + 2] = at_xy
    diff = x_lin[:2] - x_lin[col:col + 2]
    d = np.linalg.norm(diff)
    h = np.zeros(x.shape[0])
    h[:2], h[col:col + 2] = diff / d, -diff / d
    predicted = d + h @ (x - x_lin)
    s = h @ P @ h + SIGMA_R**2
    k = P @ h / s
    return x + k * (z - predicted), P - np.outer(k, k) * s


def test_held_node_is_linearized_at_the_fit_and_released_when_determined():
    held, plain = _ekf(), _ekf()
    col = held.state.column(NODE)
    n = held.state.n
    held.hold_linearization(NODE, FIT_XY, release_std_m=1.0)
    z = float(np.linalg.norm(FIT_XY - ROVER_XY)) + 0.3
    x0, p0 = held.state.x[:n].copy(), held.state.P[:n, :n].copy()
    want_x, want_p = _linear_update(x0, p0, col, FIT_XY, z)
    _range(held, z)
    _range(plain, z)
    np.testing.assert_allclose(held.state.x[:n], want_x, atol=1e-9)
    np.testing.assert_allclose(held.state.P[:n, :n], want_p, atol=1e-9)
    # the plain EKF linearizes at its estimate: a different update (the test has teeth)
    assert np.linalg.norm(plain.state.x[:n] - want_x) > 0.5
    # still held: one range leaves the node's std far above 1 m
    assert held._held
    # ranges from many directions determine it; then it is released and the next update is
    # the plain EKF's at the current estimate
    for angle in np.linspace(0.0, np.pi, 12):
        held.state.x[:2] = FIT_XY + 15.0 * np.array([np.cos(angle), np.sin(angle)])
        _range(held, 15.0)
    assert np.linalg.eigvalsh(held.state.P[col:col + 2, col:col + 2])[-1] < 1.0
    assert not held._held
    x1, p1 = held.state.x[:n].copy(), held.state.P[:n, :n].copy()
    want_x, _ = _linear_update(x1, p1, col, x1[col:col + 2], 14.0)
    _range(held, 14.0)
    np.testing.assert_allclose(held.state.x[:n], want_x, atol=1e-9)


def test_hold_refuses_a_node_not_in_the_state():
    with pytest.raises(ValueError, match="not in the state"):
        _ekf().hold_linearization(99, FIT_XY, 1.0)


def test_iterated_update_keeps_a_held_node_at_the_fit_in_every_pass():
    """``iterations = 3``: each pass restarts from the prior, linearized at the previous
    iterate with the held node at the fit (an independent iterated update in numpy, the
    group's two ranges applied in turn at the pass's linearization point). A second node,
    not held, at another bearing makes the rover move across the held node's line of sight,
    so that the passes differ."""
    other, other_xy = 8, np.array([-6.0, 12.0])
    held, free = _ekf(iterations=3), _ekf(iterations=3)
    for est in (held, free):
        est.add_node_prior(NodePrior(0.0, other, other_xy, 9.0 * np.eye(2)))
    held.hold_linearization(NODE, FIT_XY, release_std_m=1.0)
    cols = [held.state.column(NODE), held.state.column(other)]
    n = held.state.n
    z = np.array([np.linalg.norm(FIT_XY - ROVER_XY) + 0.3, np.linalg.norm(other_xy) - 1.5])
    x0, p0 = held.state.x[:n].copy(), held.state.P[:n, :n].copy()
    at = x0.copy()
    passes = []
    for _ in range(3):
        x, p = x0, p0
        for col, zk in zip(cols, z, strict=True):
            x, p = _linear_update(x, p, col, FIT_XY if col == cols[0] else at[col:col + 2],
                                  zk, at=at)
        passes.append(x)
        at = x.copy()
    for est in (held, free):
        est.update_ranges(RangesEvent(0.0, ROVER, np.array([NODE, other]), z, SIGMA_R))
    np.testing.assert_allclose(held.state.x[:n], x, atol=1e-9)
    np.testing.assert_allclose(held.state.P[:n, :n], p, atol=1e-9)
    assert np.linalg.norm(passes[2] - passes[0]) > 1e-3  # the passes count
    assert np.linalg.norm(free.state.x[:n] - x) > 0.5  # and so does the hold


def test_ekf_batch_holds_its_filters_linearization():
    """``ekf_batch`` passes the hold to its EKF: the same update as the EKF's own."""
    from dataclasses import replace

    from phalanx.estimators.hybrid import HybridEkfBatch

    hybrid = HybridEkfBatch(replace(_setup(), options={"gyro_bias_state": False}))
    ekf = _ekf()
    hybrid.add_node_prior(NodePrior(0.0, NODE, PRIOR_XY, 25.0 * np.eye(2)))
    for est in (hybrid, ekf):
        est.hold_linearization(NODE, FIT_XY, release_std_m=1.0)
    z = float(np.linalg.norm(FIT_XY - ROVER_XY)) + 0.3
    _range(hybrid, z)
    _range(ekf, z)
    n = ekf.state.n
    assert hybrid.ekf._held
    np.testing.assert_allclose(hybrid.state.x[:n], ekf.state.x[:n], atol=1e-12)
