"""Metrics on cases with known answers."""

import math

import numpy as np
import pytest

from phalanx.metrics import (
    articulation_points,
    chi2_mean_interval,
    collinearity,
    mean_momentary_collinearity,
    nees,
    node_rmse,
    pose_error,
    rover_rmse,
    sample_steps,
)


def test_collinearity_circle_line_and_between():
    """0 for points evenly on a circle, 1 on a line, strictly between otherwise."""
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    circle = np.column_stack([np.cos(ang), np.sin(ang)])
    assert collinearity(circle) == pytest.approx(0.0, abs=1e-12)
    t = np.linspace(-3, 5, 7)
    assert collinearity(np.column_stack([t, 2 * t + 1])) == pytest.approx(1.0, abs=1e-12)
    rect = np.array([[0, 0], [4, 0], [4, 1], [0, 1]], dtype=float)
    c = collinearity(rect)
    assert 0.0 < c < 1.0
    # eigenvalues of the rectangle's covariance are 16/3 and 1/3 (ddof=1): C = 2*16/17 - 1
    assert c == pytest.approx(2 * 16 / 17 - 1)


def test_collinearity_of_degenerate_input():
    """One point is refused; coincident points have an undefined collinearity: NaN, a
    value to report, not an error (issue 7)."""
    with pytest.raises(ValueError):
        collinearity(np.zeros((1, 2)))
    assert np.isnan(collinearity(np.ones((3, 2))))


def test_mean_momentary_collinearity_counts_only_placed_nodes():
    """Rover on the nodes' line gives 1; steps with < 2 nodes placed are skipped."""
    rover = np.column_stack([np.linspace(0, 10, 11), np.zeros(11)])
    nodes = np.array([[2.0, 0.0], [5.0, 0.0], [3.0, 4.0]])
    assert mean_momentary_collinearity(rover, nodes[:2], np.array([0, 0]), 11) == pytest.approx(1.0)
    # third node off the line from step 6 on: mean is below 1 and above 0
    mixed = mean_momentary_collinearity(rover, nodes, np.array([0, 0, 6]), 11)
    assert 0.0 < mixed < 1.0
    assert math.isnan(mean_momentary_collinearity(rover, nodes[:1], np.array([0]), 11))


def test_articulation_points_of_known_graphs():
    """A chain has all interior vertices as cut vertices; a ring has none; two triangles
    joined through one node have exactly that node."""
    chain = np.column_stack([np.arange(5) * 20.0, np.zeros(5)])
    assert articulation_points(chain, 30.0) == [1, 2, 3]
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = 30.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    assert articulation_points(ring, 25.0) == []
    bow = np.array([[8, 12], [20, 8], [22, 22], [45, 15], [68, 22], [70, 8], [82, 12]], float)
    assert articulation_points(bow, 30.0) == [3]


def test_rmse_known_answers():
    """Rover RMSE over evenly spaced samples and node RMSE excluding anchors."""
    true = np.zeros((101, 2))
    est = np.column_stack([np.full(101, 3.0), np.full(101, 4.0)])
    assert rover_rmse(true, est, 10) == pytest.approx(5.0)
    assert sample_steps(100, 5).tolist() == [0, 25, 50, 75, 100]
    nodes_t = np.zeros((3, 2))
    nodes_e = np.array([[1.0, 0.0], [0.0, 100.0], [0.0, 3.0]])
    anchors = np.array([False, True, False])
    assert node_rmse(nodes_t, nodes_e, anchors) == pytest.approx(math.sqrt(5))
    assert math.isnan(node_rmse(nodes_t, nodes_e, np.ones(3, bool)))


def test_nees_and_pose_error():
    """NEES of a known error; heading error wraps across +-pi."""
    cov = np.diag([4.0, 1.0, 0.01])
    err = np.array([2.0, 1.0, 0.1])
    assert nees(err, cov) == pytest.approx(1 + 1 + 1)
    e = pose_error(np.array([0, 0, np.pi - 0.05]), np.array([0, 0, -np.pi + 0.05]))
    assert e[2] == pytest.approx(0.1)


def test_chi2_interval_matches_simulation():
    """The interval for the mean of n chi-square values holds ~95 % of simulated means."""
    rng = np.random.default_rng(0)
    lo, hi = chi2_mean_interval(3, 50)
    means = rng.chisquare(3, size=(4000, 50)).mean(axis=1)
    inside = np.mean((means >= lo) & (means <= hi))
    assert 0.93 < inside < 0.97


def test_3d_errors_add_the_height_error_and_flat_rows_are_unchanged():
    """With heights, ``rover_rmse_3d_m^2 = rover_rmse_m^2 + dz^2`` for a constant height
    error ``dz`` (same samples), likewise for the nodes; a flat run has no 3-D fields."""
    from dataclasses import replace

    from phalanx import simulate
    from phalanx.metrics.run import compute_metrics
    from phalanx.scenario import default_scenario

    sc = default_scenario()
    res = simulate(sc, seed=3)
    assert "rover_rmse_3d_m" not in res.metrics.as_dict()
    truth, out = res.truth, res.output
    rng = np.random.default_rng(0)
    truth3 = replace(truth, rover_z_m=rng.normal(0, 2, truth.rover_poses.shape[0]),
                     node_z_m=rng.normal(0, 2, truth.node_xy.shape[0]))
    z_nodes = truth3.node_z_m[np.array(out.final.node_ids)]
    out3 = replace(out, rover_z_m=truth3.rover_z_m + 0.7,
                   final=replace(out.final, node_z_m=z_nodes - 1.3))
    m = compute_metrics(sc, truth3, out3)
    assert m.rover_rmse_m == res.metrics.rover_rmse_m
    assert m.rover_rmse_3d_m == pytest.approx(math.hypot(m.rover_rmse_m, 0.7), rel=1e-12)
    assert m.node_rmse_3d_m == pytest.approx(math.hypot(m.node_rmse_m, 1.3), rel=1e-12)
    assert {"rover_rmse_3d_m", "node_rmse_3d_m"} <= set(m.as_dict())
