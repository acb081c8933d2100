"""Node heights as states in the GTSAM smoothers (``isam2``, ``batch`` with
``node_height = "state"``: ``Point3`` nodes): the 3-D range factor held to the model
(:func:`phalanx.models.ranging.member_range_jacobian`) and to central differences, the
launch factor's height, noise-free recovery of the node heights, the refusal list held to
the registry, and the batch's covariance against its errors (docs/terrain.md "Node
heights as states")."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from test_node_height_state import _central, _rough_small

from phalanx.errors import ConfigError
from phalanx.estimators import available_estimators, estimator_class
from phalanx.estimators.base import EstimatorSetup
from phalanx.estimators.ekf import NODE_HEIGHT_STATES
from phalanx.estimators.factor_graph import (
    RangeMember,
    _body_point_jacobian,
    ground_launch_error,
    lifted_range_error,
    marginals_of,
    member_range_error,
    node_key,
)
from phalanx.events import NodeAnchorized, NodeLaunched
from phalanx.metrics.consistency import chi2_mean_interval
from phalanx.models.ranging import member_range
from phalanx.models.terrain import rough
from phalanx.scenario import EstimatorConfig
from phalanx.simulation.run import simulate

TERRAIN = rough(np.random.default_rng(4), (-40.0, 40.0, -40.0, 40.0), 1.0, 2.0, 6.0)
POSE = np.array([3.37, -2.21, 0.7])  # off the grid lines: the gradient jumps across them
OFFSET = np.array([0.83, -0.31])


def _retract(pose, delta):
    q = gtsam.Pose2(*pose).retract(delta)
    return np.array([q.x(), q.y(), q.theta()])


def _rover(pose, terrain=TERRAIN):
    """The rover member through the body offset, its height the map's (0 without one)."""
    xy, jac = _body_point_jacobian(pose, OFFSET)
    if terrain is None:
        return RangeMember(xy, 0.0, np.zeros(2), jac)
    return RangeMember(xy, float(terrain.height(xy)), terrain.gradient(xy), jac)


def _node(v):
    return RangeMember(v[:2], float(v[2]), None, np.eye(3))


@pytest.mark.parametrize("terrain", [TERRAIN, None])
def test_height_range_factor_is_the_model_with_central_difference_jacobians(terrain):
    """Rover (Pose2 tangent, through its body offset, map height) to a ``Point3`` node and
    node to node, calibrated: the residual is the model's ``member_range`` scaled and
    biased, and its Jacobians w.r.t. the pose tangent, both points and the calibration are
    the central differences; with the node's height the map's it is the map factor's."""
    rng = np.random.default_rng(8)
    cal, z = np.array([0.12, 0.004]), 20.0
    for _ in range(10):
        node = np.r_[rng.uniform(-25, 25, 2) + 0.37, rng.normal(0.0, 3.0)]
        other = np.r_[rng.uniform(-25, 25, 2) + 0.21, rng.normal(0.0, 3.0)]
        off = rng.normal(0.0, 1.0)
        e, h_pose, h_node, h_cal = member_range_error(_rover(POSE, terrain), _node(node),
                                                      cal, off, z)
        rover = _rover(POSE, terrain)
        d = member_range(rover.xy, rover.z_m, node[:2], node[2], off)
        assert e[0] == pytest.approx((1 + cal[1]) * d + cal[0] - z, rel=1e-12)

        def at_pose(delta, node=node, off=off):
            return member_range_error(_rover(_retract(POSE, delta), terrain), _node(node),
                                      cal, off, z)[0]

        def at_node(v, off=off):
            return member_range_error(_rover(POSE, terrain), _node(v), cal, off, z)[0]

        def at_cal(c, node=node, off=off):
            return member_range_error(_rover(POSE, terrain), _node(node), c, off, z)[0]

        np.testing.assert_allclose(h_pose, _central(at_pose, np.zeros(3)), atol=1e-6)
        np.testing.assert_allclose(h_node, _central(at_node, node), atol=1e-6)
        np.testing.assert_allclose(h_cal, _central(at_cal, cal), atol=1e-6)
        _, h_a, h_b, _ = member_range_error(_node(node), _node(other), cal, off, z)
        num = _central(lambda v, off=off: member_range_error(
            _node(v[:3]), _node(v[3:]), cal, off, z)[0], np.r_[node, other])
        np.testing.assert_allclose(np.c_[h_a, h_b], num, atol=1e-6)
        if terrain is not None:  # a node at the map's height: the map factor's residual
            on_map = np.r_[node[:2], TERRAIN.height(node[:2])]
            e3 = member_range_error(_rover(POSE), _node(on_map), cal, off, z)[0]
            e2 = lifted_range_error(rover.xy, rover.jac, node[:2], np.eye(2), cal, off,
                                    TERRAIN, z)[0]
            assert e3[0] == pytest.approx(e2[0], abs=1e-10)


@pytest.mark.parametrize(("terrain", "mode"), [
    (TERRAIN, "along_ground"), (TERRAIN, "ballistic"), (None, "along_ground")])
def test_launch_factor_with_height_is_the_landing_with_central_difference_jacobians(
        terrain, mode):
    """The launch factor of a ``Point3`` node: ``x, y`` exactly the map factor's, the
    height residual ``z - h(L)`` (without a map: the known ground height), and its
    Jacobians w.r.t. the pose tangent, the point and ``(range, azimuth)`` against central
    differences."""
    point = np.array([20.0, 18.0, 1.3])
    elev = np.radians(35.0)
    args = (terrain, mode, elev, 0.7)
    e, h_pose, h_point, j_l = ground_launch_error(POSE, point, 29.7, 0.4, *args)
    if terrain is not None:
        e2 = ground_launch_error(POSE, point[:2], 29.7, 0.4, *args)[0]
        np.testing.assert_array_equal(e[:2], e2)
        from phalanx.models.deployment import terrain_landing_point

        land = terrain_landing_point(POSE[:2], POSE[2] + 0.4, 29.7, TERRAIN, mode, elev)
        assert e[2] == pytest.approx(point[2] - TERRAIN.height(land), abs=1e-12)
    else:
        assert e[2] == pytest.approx(point[2] - 0.7)

    def at_pose(delta):
        return ground_launch_error(_retract(POSE, delta), point, 29.7, 0.4, *args)[0]

    def at_launch(v):
        return -ground_launch_error(POSE, point, v[0], v[1], *args)[0]

    # the sampled profile has kinks at the map's cell edges: one-sided derivatives there
    np.testing.assert_allclose(h_pose, _central(at_pose, np.zeros(3), 1e-5), rtol=2e-2,
                               atol=2e-3)
    if mode == "along_ground":  # the ballistic trace's sample count steps with the range
        np.testing.assert_allclose(j_l, _central(at_launch, np.array([29.7, 0.4]), 1e-5),
                                   rtol=2e-2, atol=2e-3)
    np.testing.assert_allclose(h_point, np.eye(3))


def test_registry_holds_the_list_of_estimators_with_height_states():
    """Every registered estimator either takes ``node_height = "state"`` on terrain or
    refuses it with one ConfigError naming the option; those that take it are the list
    the refusal message gives (``NODE_HEIGHT_STATES``)."""
    setup = EstimatorSetup(initial_pose=np.zeros(3), initial_cov=np.diag([0.1, 0.1, 0.01]),
                           sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01, terrain=TERRAIN,
                           antenna_height_m=0.5, options={"node_height": "state"})
    taking = []
    for name in available_estimators():
        try:
            estimator_class(name)(setup)
        except ConfigError as exc:
            assert "node_height" in str(exc), (name, str(exc))
            continue
        taking.append(name)
    listed = NODE_HEIGHT_STATES.replace(" and ", ", ").split(", ")
    assert taking == listed
    assert {"isam2", "batch"} <= set(taking)


def test_anchor_of_a_point3_node_fixes_its_height():
    """Anchors of a ``Point3`` node (priors: the smoother fuses them with the launch): one
    with a height pins ``z`` to it; one without takes the map's height at the fixed point
    (variance ``sigma_m^2 + sigma_node_height_m^2``), which halves the launch's height
    variance where the two agree (the fix at the landing point)."""
    from phalanx.models.deployment import terrain_landing_point

    setup = EstimatorSetup(initial_pose=POSE, initial_cov=np.diag([1e-4, 1e-4, 1e-6]),
                           sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01, terrain=TERRAIN,
                           antenna_height_m=0.5, options={"node_height": "state"})
    launch = NodeLaunched(0.0, 1, 20.0, 0.3, 2.0, 0.05)
    land = terrain_landing_point(POSE[:2], POSE[2] + 0.3, 20.0, TERRAIN)

    def run(*fixes):
        batch = estimator_class("batch")(setup)
        batch.add_launched_node(launch)
        for fix in fixes:
            batch.anchorize(NodeAnchorized(0.0, 1, fix, 0.01))
        return batch.finalize()

    alone = run()
    pinned = run(np.r_[land + 0.5, 7.0])
    np.testing.assert_allclose(pinned.node_xy[0], land + 0.5, atol=0.01)
    assert pinned.node_z_m[0] == pytest.approx(7.0, abs=0.03)  # 3 sigma of the fix
    on_map = run(land)
    assert on_map.node_z_m[0] == pytest.approx(float(TERRAIN.height(land)), abs=1e-6)
    var_alone, var_fixed = alone.node_cov_3d[2, 2], on_map.node_cov_3d[2, 2]
    assert var_alone > 0.04  # the launch's height: 0.2 m plus the landing's spread
    assert var_fixed == pytest.approx(1.0 / (1.0 / 0.0401 + 1.0 / 0.04), rel=0.02)


def test_hybrid_feeds_back_every_node_coordinate():
    """``ekf_batch`` with height states: a re-optimization puts the batch's ``Point3``
    nodes (``x, y, z``) and their joint covariance into the EKF's three node columns (a
    short drive past a launched node, ranged each step; the noise-free whole run is the
    heavy case of test_node_height_state.py)."""
    from phalanx.events import Odometry, Ranges

    setup = EstimatorSetup(initial_pose=POSE, initial_cov=np.diag([1e-4, 1e-4, 1e-6]),
                           sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01, terrain=TERRAIN,
                           antenna_height_m=0.5, options={"node_height": "state",
                                                          "period_s": None})
    hybrid = estimator_class("ekf_batch")(setup)
    hybrid.add_launched_node(NodeLaunched(0.0, 1, 12.0, 1.2, 1.0, 0.05))
    for k in range(1, 9):
        hybrid.predict(Odometry(float(k), 1.0, 1.0, 0.0))
        hybrid.update_ranges(Ranges(float(k), -1, np.array([1]), np.array([11.0 - 0.5 * k]),
                                    0.1))
    hybrid.finalize()
    batch = hybrid.batch.result
    col = hybrid.state.column(1)
    np.testing.assert_array_equal(hybrid.state.x[col:col + 3],
                                  np.asarray(batch.atPoint3(node_key(1))))
    joint = marginals_of(hybrid.batch.graph, batch).marginalCovariance(node_key(1))
    np.testing.assert_allclose(hybrid.state.P[col:col + 3, col:col + 3], joint, rtol=1e-9)
    assert hybrid.estimate().node_cov_3d.shape == (3, 3)


@pytest.mark.heavy
def test_batch_with_height_states_is_consistent_on_terrain():
    """Final 3-D map NEES (every node's ``x, y, z``, 15 dof) of the batch with height
    states over 40 seeded small rough-terrain runs: not above the 95 % chi-square interval
    of its mean (not overconfident). It sits on the conservative side (measured 9.93, the
    interval's lower end 13.35): the default 0.2 m height variance is for a real map's
    error, the simulator's map is exact (the EKF: 13.49 over 300 seeds, same cause); the
    lower bound at 0.65 of the interval's end sits near the measured 0.74 of it.
    About 6 minutes at load 8 on 2 cores."""
    sc = _rough_small(estimator=EstimatorConfig(name="batch",
                                                options={"node_height": "state"}))
    nees = []
    for seed in range(40):
        res = simulate(sc, seed=seed)
        f, tr = res.output.final, res.truth
        order = np.array(f.node_ids)
        err = np.column_stack([tr.node_xy[order] - f.node_xy,
                               tr.node_z_m[order] - f.node_z_m]).ravel()
        nees.append(err @ np.linalg.solve(f.node_cov_3d, err))
    lo, hi = chi2_mean_interval(15, 40)
    assert 0.65 * lo <= float(np.mean(nees)) <= hi
