"""The delayed initialization's path fit (phalanx.estimators.initialization.fit_with_path):
its Jacobians against finite differences, known answers on simulated drives whose odometry
has a heading error, and its covariance against its errors over seeded runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from phalanx.estimators.initialization import (
    _path_fit_residuals,
    corrected_path,
    fit_with_path,
    multilaterate,
)
from phalanx.models.motion import integrate_poses


def _finite_difference(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x.shape[0]):
        dx = np.zeros_like(x)
        dx[i] = eps
        cols.append((f(x + dx) - f(x - dx)) / (2 * eps))
    return np.stack(cols, axis=-1)


def _drive(k: int = 400, dt: float = 0.1, seed: int = 0):
    """A rover weaving at 1.5 m/s: times (k+1,), speeds and turn rates (k,), true poses."""
    rng = np.random.default_rng(seed)
    speed = np.full(k, 1.5)
    turn = 0.35 * np.sin(np.arange(k) * dt / 4.0) + 0.05 * rng.standard_normal(k)
    t = np.arange(k + 1) * dt
    return t, speed, turn, integrate_poses(np.zeros(3), speed, turn, np.full(k, dt))


def test_corrected_path_jacobian_matches_finite_differences():
    t, speed, turn, poses = _drive(60)
    turned = poses[:, 2] - poses[0, 2]
    corr = np.array([0.3, -0.2, 0.05, 0.004, -0.02, 0.03])
    _, jac = corrected_path(poses[:, :2], t, turned, corr)
    num = _finite_difference(lambda c: corrected_path(poses[:, :2], t, turned, c)[0], corr)
    np.testing.assert_allclose(jac, num, atol=1e-6)
    # no correction: the path itself
    np.testing.assert_allclose(corrected_path(poses[:, :2], t, turned, np.zeros(6))[0],
                               poses[:, :2], atol=1e-12)


def test_path_fit_residual_jacobian_matches_finite_differences():
    t, speed, turn, poses = _drive(60)
    turned = poses[:, 2] - poses[0, 2]
    rng = np.random.default_rng(3)
    node = rng.integers(0, 2, 40)
    on_path = rng.integers(0, 61, 40)
    theta = np.r_[10.0, 12.0, -4.0, 20.0, 0.05, 0.3, 0.2, -0.1, 0.04, 0.003, 0.02, -0.01]
    args = (2, poses[:, :2], t, turned, node, on_path)
    _, jac = _path_fit_residuals(theta, *args)
    num = _finite_difference(lambda th: _path_fit_residuals(th, *args)[0], theta)
    np.testing.assert_allclose(jac, num, atol=1e-6)


def _biased_case(seed: int, bias_radps: float = 0.006, turn_scale_error: float = 0.02,
                 sigma_m: float = 0.1):
    """Truth, and the dead reckoning of odometry whose turn rate reads ``(w - b) / (1 +
    k)``: a turn-rate bias and a turn-scale error, so that the dead-reckoned path bends
    away from the truth. Ranges from the true path to three nodes."""
    t, speed, turn, truth = _drive(seed=seed)
    dt = np.diff(t)
    measured = (turn - bias_radps) / (1.0 + turn_scale_error)
    dr = integrate_poses(np.zeros(3), speed, measured, dt)
    nodes = np.array([[15.0, 25.0], [40.0, -5.0], [-10.0, 10.0]])
    rng = np.random.default_rng(100 + seed)
    steps = np.repeat(np.arange(1, t.shape[0], 2), 3)
    which = np.tile(np.arange(3), steps.shape[0] // 3)
    z = (np.linalg.norm(truth[steps, :2] - nodes[which], axis=1)
         + rng.normal(0.0, sigma_m, steps.shape[0]))
    return t, dr, steps, which, z, nodes


PRIOR_STD = np.array([0.1, 1.0, 0.0, 0.0, 0.0, 0.01, 0.03, 0.0])
"""(e, b, dx, dy, dtheta, d_rate, d_turn, d_scale): the start pinned, a turn-rate bias of
up to 0.01 rad/s and a turn-scale error of up to 3 % (the real-data priors)."""


def test_path_fit_recovers_a_turn_rate_bias_and_turn_scale():
    """40 s of dead reckoning with a 0.006 rad/s bias and a 2 % turn-scale error lies up to
    metres off the truth: single-node fits against it are off, the joint fit recovers the
    bias, the turn-scale error and the nodes."""
    t, dr, steps, which, z, nodes = _biased_case(seed=0)
    turned = dr[:, 2] - dr[0, 2]
    single = np.array([multilaterate(dr[steps[which == i], :2], z[which == i],
                                     np.full(int((which == i).sum()), 0.1)).position_m
                       for i in range(3)])
    single_err = np.linalg.norm(single - nodes, axis=1)
    fit = fit_with_path(single, which, steps, z, np.full(z.shape[0], 0.1), dr[:, :2], t,
                        turned, PRIOR_STD, np.zeros(2), 2.0)
    assert fit is not None
    err = np.linalg.norm(fit.node_xy - nodes, axis=1)
    assert single_err.max() > 1.0  # measured 2.1-8.2 m
    assert err.max() < 0.1  # measured 0.03-0.08 m
    # the drive's own turn since the start is what the odometry reads: true = (1+k) w + b
    assert fit.path[3] == pytest.approx(0.006, abs=5e-4)
    assert fit.path[4] == pytest.approx(0.02, abs=3e-3)
    assert 0.7 < fit.reduced_chi2 < 1.3


def test_path_fit_straightens_a_bias_on_a_straight_drive():
    """Odometry that reads a straight drive while the rover curves at a 0.008 rad/s bias
    (14 degrees after 30 s): fits against the dead reckoning are metres off; the joint fit
    recovers the bias and the nodes."""
    k, dt = 300, 0.1
    speed = np.full(k, 1.5)
    t = np.arange(k + 1) * dt
    truth = integrate_poses(np.zeros(3), speed, np.full(k, 0.008), np.full(k, dt))
    dr = integrate_poses(np.zeros(3), speed, np.zeros(k), np.full(k, dt))
    nodes = np.array([[20.0, 15.0], [30.0, -12.0]])
    steps = np.repeat(np.arange(1, k + 1, 3), 2)
    which = np.tile([0, 1], steps.shape[0] // 2)
    z = np.linalg.norm(truth[steps, :2] - nodes[which], axis=1)
    fit = fit_with_path(nodes + [1.0, -1.0], which, steps, z, np.full(z.shape[0], 0.1),
                        dr[:, :2], t, dr[:, 2] - dr[0, 2], PRIOR_STD, np.zeros(2), 2.0)
    single = [multilaterate(dr[steps[which == i], :2], z[which == i],
                            np.full(int((which == i).sum()), 0.1)).position_m for i in range(2)]
    assert np.linalg.norm(np.array(single) - nodes, axis=1).min() > 1.0  # measured 2.1 m
    assert fit is not None
    assert fit.path[3] == pytest.approx(0.008, abs=1e-4)  # measured 0.0080
    np.testing.assert_allclose(fit.node_xy, nodes, atol=0.02)  # measured 5 mm


def test_path_fit_covariance_covers_its_error():
    """Over 30 seeded drives the nodes' NEES under the fit's own covariance averages near
    its 2 degrees of freedom: within the 99 % interval of the mean of 90 chi-square(2)."""
    nees = []
    for seed in range(30):
        t, dr, steps, which, z, nodes = _biased_case(seed=seed)
        fit = fit_with_path(nodes + 1.0, which, steps, z, np.full(z.shape[0], 0.1),
                            dr[:, :2], t, dr[:, 2] - dr[0, 2], PRIOR_STD, np.zeros(2),
                            huber_k=10.0)
        assert fit is not None
        err = fit.node_xy - nodes
        nees += [float(e @ np.linalg.solve(c, e)) for e, c in zip(err, fit.node_cov,
                                                                   strict=True)]
    n = len(nees)
    lo, hi = chi2.ppf([0.005, 0.995], 2 * n) / n
    assert lo < np.mean(nees) < hi
