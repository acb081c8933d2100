"""Range measurement model (thesis eqs. 24-25, 30), with the common calibration terms.

Positions are (..., d) arrays with ``d = 2`` (flat world) or ``d = 3``; every function
broadcasts over the leading axes. The calibrated model (range bias ``b`` in metres, scale
error ``e``, :mod:`phalanx.estimators.calibration`) is ``z = (1 + e) ||p_a - p_b|| + b``.

In 3-D with a horizontal state (the rover's ``x, y, heading`` and nodes' ``x, y``), the
heights are not states: a member's antenna is at ``z = h(x, y) + a`` with ``h`` the known
terrain (the rover's map) and ``a`` its known height above it (:class:`MemberHeights`), and
:func:`lifted_range` / :func:`lifted_range_jacobian` are the range and its Jacobian with the
terrain-gradient terms. Every estimator calls these (the compiled EKF kernel inlines them;
``tests/test_kernels_model.py`` holds it to them).

With node heights as states (EKF/UKF option ``node_height = "state"``: nodes ``x, y, z``),
:func:`member_range_jacobian` is the range between a member whose height is the map's
(the rover) and one whose height is estimated, with the derivative w.r.t. that height.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from phalanx.types import FloatArray, IntArray


def range_between(p_a: FloatArray, p_b: FloatArray) -> FloatArray:
    """Euclidean distance ``||p_a - p_b||`` (...,) of positions (..., d)."""
    return _norm(np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float))


def _norm(diff: FloatArray) -> FloatArray:
    """``||diff||`` over the last axis (libm's hypot in 2-D)."""
    if diff.shape[-1] == 2:
        return np.hypot(diff[..., 0], diff[..., 1])
    return np.sqrt(np.sum(diff * diff, axis=-1))


def _unit(diff: FloatArray, dist: FloatArray) -> FloatArray:
    """``diff / dist``, zero where ``dist`` is 0 (one pair: plain division, the hot case of
    every range factor's linearization)."""
    if diff.ndim == 1:
        return diff / dist if dist > 0.0 else np.zeros_like(diff)
    dist = np.asarray(dist)[..., None]
    return np.divide(diff, dist, out=np.zeros_like(diff), where=dist > 0.0)


def range_jacobian(p_a: FloatArray, p_b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``d||p_a - p_b||/dp_a`` and ``/dp_b`` (each (..., d)): the unit vector and its
    negative; zero where the points coincide (no direction: the subgradient 0)."""
    diff = np.asarray(p_a, dtype=float) - np.asarray(p_b, dtype=float)
    u = _unit(diff, _norm(diff))
    return u, -u


def calibrated_range(distance_m: FloatArray, bias_m: FloatArray, scale_error: FloatArray
                     ) -> FloatArray:
    """``(1 + e) d + b`` from the true distance ``d`` (broadcasting)."""
    return (1.0 + scale_error) * distance_m + bias_m


def calibrated_range_jacobian(
    p_a: FloatArray, p_b: FloatArray, bias_m: float, scale_error: float
) -> tuple[float, FloatArray]:
    """Predicted calibrated range between ``p_a``, ``p_b`` (d,) and its Jacobian (2d + 2,)
    w.r.t. ``[p_a, p_b, b, e]``."""
    diff = np.subtract(p_a, p_b, dtype=float)  # once, for the range and its Jacobian
    d = float(_norm(diff))
    u = _unit(diff, d)
    g = 1.0 + scale_error
    return float(calibrated_range(d, bias_m, scale_error)), np.concatenate(
        [g * u, -g * u, [1.0, d]])


class HeightField(Protocol):
    """What the 3-D range model needs of a terrain (:class:`phalanx.models.terrain.Terrain`):
    the ground height (...,) and its gradient (..., 2) at horizontal points (..., 2)."""

    def height(self, xy: FloatArray) -> FloatArray: ...

    def gradient(self, xy: FloatArray) -> FloatArray: ...


def lifted_range(
    xy_a: FloatArray, xy_b: FloatArray, dz_offset_m: FloatArray | float = 0.0,
    terrain: HeightField | None = None,
) -> FloatArray:
    """3-D range (...,) between two members known by their horizontal positions (..., 2).

    The vertical separation is ``dz = h(xy_a) - h(xy_b) + dz_offset_m``: the ground heights
    from ``terrain`` (none: 0) plus the known difference of the members' heights above it
    (antenna heights; without a terrain, the absolute heights of a 3-D recording: a depth
    sensor or altimeter for the vehicle, surveyed beacons). ``d = sqrt(|xy_a - xy_b|^2 +
    dz^2)``.
    """
    diff = np.asarray(xy_a, dtype=float) - np.asarray(xy_b, dtype=float)
    dz = _vertical(xy_a, xy_b, dz_offset_m, terrain)
    return np.sqrt(np.sum(diff * diff, axis=-1) + dz * dz)


def lifted_range_jacobian(
    xy_a: FloatArray, xy_b: FloatArray, dz_offset_m: FloatArray | float = 0.0,
    terrain: HeightField | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`lifted_range` ``d`` (...,) and its Jacobians (..., 2) w.r.t. ``xy_a`` and
    ``xy_b``: ``(xy_a - xy_b + dz grad h(xy_a)) / d`` and ``-(xy_a - xy_b + dz grad h(xy_b))
    / d`` (the terrain gradient terms: moving a member uphill raises its antenna); zero
    where the members coincide."""
    xy_a = np.asarray(xy_a, dtype=float)
    xy_b = np.asarray(xy_b, dtype=float)
    diff = xy_a - xy_b
    dz = _vertical(xy_a, xy_b, dz_offset_m, terrain)
    d = np.sqrt(np.sum(diff * diff, axis=-1) + dz * dz)
    grad_a = diff.copy()
    grad_b = -diff
    if terrain is not None:
        grad_a = grad_a + dz[..., None] * terrain.gradient(xy_a)
        grad_b = grad_b - dz[..., None] * terrain.gradient(xy_b)
    inv = np.divide(1.0, d, out=np.zeros_like(d), where=d > 0.0)[..., None]
    return d, grad_a * inv, grad_b * inv


def member_range(xy_a: FloatArray, z_a: FloatArray, xy_b: FloatArray, z_b: FloatArray,
                 dz_offset_m: FloatArray | float = 0.0) -> FloatArray:
    """3-D range (...,) between members at horizontal positions (..., 2) and heights
    (...,): ``sqrt(|xy_a - xy_b|^2 + (z_a - z_b + dz_offset_m)^2)``; the value of
    :func:`member_range_jacobian`."""
    diff = np.asarray(xy_a, dtype=float) - np.asarray(xy_b, dtype=float)
    dz = np.asarray(z_a, dtype=float) - np.asarray(z_b, dtype=float) + dz_offset_m
    return np.sqrt(np.sum(diff * diff, axis=-1) + dz * dz)


def member_range_jacobian(
    xy_a: FloatArray, z_a: FloatArray, xy_b: FloatArray, z_b: FloatArray,
    dz_offset_m: FloatArray | float = 0.0, grad_a: FloatArray | None = None,
    grad_b: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """3-D range between two members whose heights ``z_a``, ``z_b`` (...,) are each either
    estimated (a node with a height state, EKF option ``node_height = "state"``) or a
    function of the member's horizontal position (the map's ground ``h(x, y)``, with its
    gradient ``grad_*`` (..., 2)); ``None`` for an estimated one).

    ``d = sqrt(|xy_a - xy_b|^2 + dz^2)`` with ``dz = z_a - z_b + dz_offset_m`` (the known
    height difference of the antennas above those heights). Returns ``d`` (...,) and its
    Jacobians: w.r.t. ``xy_a`` (..., 2) ``(xy_a - xy_b + dz grad_a) / d``, w.r.t. ``z_a``
    (...,) ``dz / d`` (zero where the height is the map's: it moves with ``xy_a`` only),
    and the same for ``b`` with the signs turned; zero where the members coincide. With
    both heights from the map this is :func:`lifted_range_jacobian`.
    """
    xy_a = np.asarray(xy_a, dtype=float)
    xy_b = np.asarray(xy_b, dtype=float)
    diff = xy_a - xy_b
    dz = np.asarray(z_a, dtype=float) - np.asarray(z_b, dtype=float) + dz_offset_m
    d = np.sqrt(np.sum(diff * diff, axis=-1) + dz * dz)
    inv = np.divide(1.0, d, out=np.zeros_like(d), where=d > 0.0)
    jac_xy_a = diff + (0.0 if grad_a is None else dz[..., None] * np.asarray(grad_a))
    jac_xy_b = -diff - (0.0 if grad_b is None else dz[..., None] * np.asarray(grad_b))
    jac_z_a = np.zeros_like(d) if grad_a is not None else dz * inv
    jac_z_b = np.zeros_like(d) if grad_b is not None else -dz * inv
    return d, jac_xy_a * inv[..., None], jac_z_a, jac_xy_b * inv[..., None], jac_z_b


def _vertical(xy_a: FloatArray, xy_b: FloatArray, dz_offset_m: FloatArray | float,
              terrain: HeightField | None) -> FloatArray:
    """``h(xy_a) - h(xy_b) + dz_offset_m`` (...,)."""
    shape = np.broadcast_shapes(np.shape(xy_a), np.shape(xy_b))[:-1]
    dz = np.broadcast_to(np.asarray(dz_offset_m, dtype=float), shape).copy()
    if terrain is not None:
        dz += terrain.height(np.asarray(xy_a, dtype=float))
        dz -= terrain.height(np.asarray(xy_b, dtype=float))
    return dz


@dataclass(frozen=True)
class MemberHeights:
    """The heights of the members above the terrain (or, without one, above the world
    frame's ``z = 0``): the part of the vertical geometry an estimator with a horizontal
    state knows without estimating it.

    On terrain these are the antenna heights (the rover's mast, a node's antenna above the
    ground it landed on); in a 3-D recording without a terrain, the absolute heights: the
    vehicle's from its own sensors per step (a depth sensor, an altimeter, or the 3-D
    odometry integrated) and the beacons' from their survey.

    Attributes
    ----------
    rover_m : the rover's height, one value or (K+1,) per step (step ``k`` after ``k``
        odometry steps); a team's (K+1, R), rover ``r`` (member ``-1 - r``) in column ``r``.
    node_m : every node's height, one value or ``{node id: height}`` (a node not in the
        mapping: ``default_node_m``).
    default_node_m : height of a node missing from ``node_m``.
    """

    rover_m: FloatArray | float = 0.0
    node_m: Mapping[int, float] | float = 0.0
    default_node_m: float = 0.0

    def of(self, members: IntArray, steps: IntArray) -> FloatArray:
        """(R,) the height of each member (``ROVER`` < 0 or a node id) at its step (R,)."""
        members = np.asarray(members, dtype=np.int64)
        steps = np.asarray(steps, dtype=np.int64)
        rover = np.asarray(self.rover_m, dtype=float)
        if rover.ndim == 2:  # a team: each rover member's own column
            rover_z = rover[steps, np.clip(-1 - members, 0, rover.shape[1] - 1)]
        else:
            rover_z = rover[steps] if rover.ndim else np.full(steps.shape, float(rover))
        if isinstance(self.node_m, Mapping):
            table = self.node_m
            node_z = np.array([table.get(int(m), self.default_node_m) for m in members],
                              dtype=float).reshape(members.shape)
        else:
            node_z = np.full(members.shape, float(self.node_m))
        return np.where(members < 0, rover_z, node_z)

    def offsets(self, steps: IntArray, members: IntArray, others: IntArray) -> FloatArray:
        """(R,) ``dz_offset_m`` of :func:`lifted_range` for ranges from ``members`` to
        ``others`` at ``steps``."""
        return self.of(members, steps) - self.of(others, steps)
