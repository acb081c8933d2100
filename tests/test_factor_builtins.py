"""One model, written once: each GTSAM built-in (C++) factor the smoothers use in place of a
Python factor has the residual and the Jacobians of the model function it stands for
(:mod:`phalanx.models`, through the smoothers' residual functions), at random points."""

from __future__ import annotations

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam", reason="the smoothers need the optional extra phalanx[gtsam]")

from phalanx.estimators.factor_graph import (  # noqa: E402
    _body_to_world,
    _builtin_pose_pose_range_factor,
    calibrated_point_range_error,
    calibrated_pose_range_error,
    pose_pose_range_error,
)
from phalanx.models.deployment import range_bearing, range_bearing_jacobians  # noqa: E402

SEEDS = range(5)
_UNIT = gtsam.noiseModel.Unit.Create(1)
"""Unit noise: the linearization's whitened Jacobian is the Jacobian itself."""


def _pose(rng: np.random.Generator) -> np.ndarray:
    return np.array([*rng.uniform(-20.0, 20.0, 2), rng.uniform(-np.pi, np.pi)])


def _values(**members: np.ndarray) -> tuple[gtsam.Values, dict[str, int]]:
    """Values with a Pose2 (3,) or a Point2 (2,) per member, keyed 1, 2, ... in order."""
    values, keys = gtsam.Values(), {}
    for i, (name, v) in enumerate(members.items(), start=1):
        values.insert(i, gtsam.Pose2(*v) if v.size == 3 else gtsam.Point2(*v))
        keys[name] = i
    return values, keys


def _linearized(factor, values: gtsam.Values) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """The factor's residual and its Jacobian per key (unit noise)."""
    a, _ = factor.linearize(values).jacobian()
    dims, jac, col = values.dims(), {}, 0
    for key in factor.keys():
        jac[key] = a[:, col:col + dims[key]]
        col += dims[key]
    return np.asarray(factor.unwhitenedError(values)), jac


def _assert_same(factor, values, keys, model_e, model_jac) -> None:
    e, jac = _linearized(factor, values)
    np.testing.assert_allclose(e, model_e, atol=1e-10)
    for name, h in model_jac.items():
        np.testing.assert_allclose(jac[keys[name]], h, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("seed", SEEDS)
def test_rover_node_range_factors_are_the_range_model(seed):
    """``RangeFactor2D`` (keyframe to node) and ``RangeFactorWithTransform2D`` (through the
    dead-reckoned body offset) against :func:`calibrated_pose_range_error` without
    calibration."""
    rng = np.random.default_rng(seed)
    pose, node, offset = _pose(rng), rng.uniform(-20.0, 20.0, 2), rng.normal(0.0, 2.0, 2)
    z = float(rng.uniform(1.0, 30.0))
    values, keys = _values(pose=pose, node=node)
    for off, factor in (
        (np.zeros(2), gtsam.RangeFactor2D(1, 2, z, _UNIT)),
        (offset, gtsam.RangeFactorWithTransform2D(
            1, 2, z, _UNIT, gtsam.Pose2(offset[0], offset[1], rng.uniform(-3.0, 3.0)))),
    ):
        e, h_pose, h_node, _ = calibrated_pose_range_error(pose, node, np.zeros(2), off, z)
        _assert_same(factor, values, keys, e, {"pose": h_pose, "node": h_node})


@pytest.mark.parametrize("seed", SEEDS)
def test_node_node_range_factor_is_the_range_model(seed):
    """``RangeFactor2`` against :func:`calibrated_point_range_error` without calibration."""
    rng = np.random.default_rng(seed)
    a, b, z = rng.uniform(-20.0, 20.0, 2), rng.uniform(-20.0, 20.0, 2), 12.0
    values, keys = _values(a=a, b=b)
    e, h_a, h_b, _ = calibrated_point_range_error(a, b, np.zeros(2), z)
    _assert_same(gtsam.RangeFactor2(1, 2, z, _UNIT), values, keys, e, {"a": h_a, "b": h_b})


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("moved", ["none", "a", "b"])
def test_rover_rover_range_factors_are_the_range_model(seed, moved):
    """The built-in rover-to-rover factors (``RangeFactorPose2``,
    ``RangeFactorWithTransformPose2`` with the moved rover first) against
    :func:`pose_pose_range_error` without calibration, whichever rover has moved since its
    keyframe."""
    rng = np.random.default_rng(seed)
    pose_a, pose_b = _pose(rng), _pose(rng)
    off = {"none": (np.zeros(2), np.zeros(2)), "a": (rng.normal(0.0, 2.0, 2), np.zeros(2)),
           "b": (np.zeros(2), rng.normal(0.0, 2.0, 2))}[moved]
    z = float(rng.uniform(1.0, 30.0))
    values, keys = _values(a=pose_a, b=pose_b)
    factor = _builtin_pose_pose_range_factor(_UNIT, [1, 2], z, *off)
    assert "CustomFactor" not in type(factor).__name__
    e, h_a, h_b, _ = pose_pose_range_error(pose_a, off[0], pose_b, off[1], np.zeros(2), z)
    _assert_same(factor, values, keys, e, {"a": h_a, "b": h_b})


@pytest.mark.parametrize("seed", SEEDS)
def test_launch_factor_is_the_launch_model_read_backwards(seed):
    """``BearingRangeFactor2D`` (launch pose to node, measured azimuth and range) against
    :func:`~phalanx.models.deployment.range_bearing`: residual ``[wrap(beta - beta_m),
    rho - rho_m]`` and the model's world-frame pose Jacobian carried to GTSAM's Pose2
    tangent."""
    rng = np.random.default_rng(seed)
    pose, node = _pose(rng), rng.uniform(-20.0, 20.0, 2)
    rho_m, beta_m = float(rng.uniform(2.0, 20.0)), float(rng.uniform(-np.pi, np.pi))
    values, keys = _values(pose=pose, node=node)
    factor = gtsam.BearingRangeFactor2D(1, 2, gtsam.Rot2(beta_m), rho_m,
                                        gtsam.noiseModel.Unit.Create(2))
    rho, beta = range_bearing(pose, node)
    j_pose, j_node = range_bearing_jacobians(pose, node)
    order = [1, 0]  # GTSAM: bearing first
    e = np.array([np.angle(np.exp(1j * (beta - beta_m))), rho - rho_m])
    _assert_same(factor, values, keys, e, {
        "pose": (j_pose @ _body_to_world(pose[2]))[order], "node": j_node[order]})
