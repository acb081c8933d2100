"""The Gaussian state every Kalman-type estimator holds: mean, covariance, column layout,
and the operations on them (augment, update, fix, marginalize).

The EKF, the UKF and ``ekf_batch`` hold one :class:`GaussianState` (composition: none of
them derives from another). The EKF's compiled kernels work in place on its arrays
``x`` / ``P``; the UKF and the hybrid use the operations below.

Column layout (:class:`StateLayout`), in this order:

* per rover ``r`` a motion block at ``r * motion_size``: ``x_m, y_m, heading_rad``, then
  the odometry scale ``s`` (``odometry_scale = "state"``), the gyro bias ``b`` in rad/s
  (EKF option ``gyro_bias_state`` with a gyro model that has a bias), the turn scale ``k``
  (``EstimatorSetup.sigma_turn_scale > 0``), each present or not for every rover alike;
* the range calibration ``b_m, e`` (option ``calibrate_range``);
* per node, in the order the nodes entered the state, ``x_m, y_m`` (``node_width`` 2: the
  height is the map's, ``z = h(x, y)``, or a known one), or ``x_m, y_m, z_m`` (``node_width``
  3, estimator option ``node_height = "state"``: the height of the node's ground point is
  estimated; docs/terrain.md "Node heights as states").

``x`` and ``P`` are allocated with room for more nodes than are in the state; only the
leading ``n`` entries are the state (:attr:`GaussianState.mean`, :attr:`GaussianState.cov`).
Every operation leaves ``P`` symmetric (:meth:`GaussianState.assign` stores the covariance
its caller computed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from phalanx.estimators.base import Estimate, EstimatorSetup
from phalanx.events import member_rover
from phalanx.models.angles import wrap_angle
from phalanx.types import FloatArray

HEADING = 2
"""Offset of the heading inside a rover's motion block (the only angle in the state)."""


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity lives in the state vector (see the module docstring)."""

    n_rovers: int = 1
    with_scale: bool = True
    with_bias: bool = False
    with_turn: bool = False
    with_calibration: bool = False
    node_width: int = 2

    @classmethod
    def for_setup(cls, setup: EstimatorSetup, gyro_bias_state: bool,
                  calibrate_range: bool, node_height: str = "map") -> StateLayout:
        """The layout of ``setup`` with the estimator's bias, calibration and node-height
        options (``node_height = "state"``: three columns per node)."""
        return cls(
            n_rovers=setup.n_rovers,
            with_scale=setup.odometry_scale == "state",
            with_bias=gyro_bias_state and setup.has_gyro_bias,
            with_turn=setup.sigma_turn_scale > 0.0,
            with_calibration=calibrate_range,
            node_width=3 if node_height == "state" else 2,
        )

    @property
    def motion_size(self) -> int:
        """Columns of one rover's motion block."""
        return 3 + self.with_scale + self.with_bias + self.with_turn

    @property
    def scale_col(self) -> int:
        """Rover 0's odometry-scale column (its offset in every block); -1 if absent."""
        return 3 if self.with_scale else -1

    @property
    def bias_col(self) -> int:
        """Rover 0's gyro-bias column (offset in every block); -1 if absent."""
        return 3 + self.with_scale if self.with_bias else -1

    @property
    def turn_col(self) -> int:
        """Rover 0's turn-scale column (offset in every block); -1 if absent."""
        return 3 + self.with_scale + self.with_bias if self.with_turn else -1

    @property
    def calibration_col(self) -> int:
        """Column of the range bias ``b_m`` (the scale error ``e`` follows); -1 if absent."""
        return self.n_rovers * self.motion_size if self.with_calibration else -1

    @property
    def rover_size(self) -> int:
        """Columns before the first node: every rover's block and the calibration."""
        return self.n_rovers * self.motion_size + 2 * self.with_calibration

    def rover_columns(self, rover: int) -> tuple[int, int, int]:
        """Columns of rover ``rover``'s ``x`` (its block start), odometry scale and gyro
        bias (-1 where not estimated)."""
        base = rover * self.motion_size
        return (base, base + self.scale_col if self.with_scale else -1,
                base + self.bias_col if self.with_bias else -1)

    def turn_column(self, rover: int) -> int:
        """Column of rover ``rover``'s turn scale (-1 where not estimated)."""
        return rover * self.motion_size + self.turn_col if self.with_turn else -1

    def motion_params(self, rover: int = 0) -> list[int]:
        """Columns of rover ``rover``'s odometry parameters present (scale, bias, turn)."""
        base = rover * self.motion_size
        return [base + c for c in (self.scale_col, self.bias_col, self.turn_col) if c >= 0]

    @property
    def headings(self) -> tuple[int, ...]:
        """The heading column of every rover."""
        return tuple(r * self.motion_size + HEADING for r in range(self.n_rovers))

    @property
    def pose_columns(self) -> np.ndarray:
        """(3R,) the ``x, y, heading`` columns of every rover, rover by rover."""
        return np.concatenate([np.arange(3) + r * self.motion_size
                               for r in range(self.n_rovers)])


class GaussianState:
    """Mean ``x`` and covariance ``P`` in a :class:`StateLayout`, with the node slots.

    Parameters
    ----------
    layout : the column layout.
    setup : the start poses and priors (odometry scale ``N(1, sigma_s^2)``, gyro bias
        ``N(0, sigma_b^2)``, turn scale ``N(1, sigma_k^2)``).
    sigma_range_bias_m, sigma_range_scale : calibration priors (with a calibration block).
    capacity_nodes : nodes to allocate room for (the arrays grow when more arrive).
    """

    def __init__(self, layout: StateLayout, setup: EstimatorSetup,
                 sigma_range_bias_m: float = 0.5, sigma_range_scale: float = 0.01,
                 capacity_nodes: int = 16) -> None:
        self.layout = layout
        self._setup = setup
        self._calibration_sigmas = (sigma_range_bias_m, sigma_range_scale)
        self.reset(capacity_nodes)

    # --- storage -------------------------------------------------------------------
    def reset(self, capacity_nodes: int) -> None:
        """Back to the prior (no nodes), with room for ``capacity_nodes`` nodes."""
        lay, setup = self.layout, self._setup
        capacity = lay.rover_size + lay.node_width * capacity_nodes
        self.x = np.zeros(capacity)
        self.P = np.zeros((capacity, capacity))
        pose_cols = lay.pose_columns
        self.x[pose_cols] = setup.start_poses().ravel()
        self.P[np.ix_(pose_cols, pose_cols)] = setup.initial_cov
        for r in range(lay.n_rovers):
            _, scale_col, bias_col = lay.rover_columns(r)
            turn_col = lay.turn_column(r)
            if scale_col >= 0:
                self.x[scale_col] = 1.0
                self.P[scale_col, scale_col] = setup.sigma_odometry_scale**2
            if bias_col >= 0:
                self.P[bias_col, bias_col] = setup.sigma_gyro_bias_radps**2
            if turn_col >= 0:
                self.x[turn_col] = 1.0
                self.P[turn_col, turn_col] = setup.sigma_turn_scale**2
        if lay.with_calibration:
            m = lay.calibration_col
            self.P[m, m] = self._calibration_sigmas[0] ** 2
            self.P[m + 1, m + 1] = self._calibration_sigmas[1] ** 2
        self.n = lay.rover_size
        self.slots: dict[int, int] = {}

    @property
    def capacity(self) -> int:
        """Length of the allocated arrays."""
        return int(self.x.shape[0])

    def ensure_room(self, extra: int = 2) -> None:
        """Grow the arrays (doubling) so that ``extra`` more columns fit."""
        cap = self.capacity
        if self.n + extra <= cap:
            return
        new = max(2 * cap, self.n + extra)
        x, P = self.x, self.P  # noqa: N806
        self.x = np.zeros(new)
        self.P = np.zeros((new, new))
        self.x[:cap] = x
        self.P[:cap, :cap] = P

    @property
    def mean(self) -> FloatArray:
        """(n,) view of the state mean."""
        return self.x[: self.n]

    @property
    def cov(self) -> FloatArray:
        """(n, n) view of the state covariance."""
        return self.P[: self.n, : self.n]

    # --- nodes ---------------------------------------------------------------------
    def new_slot(self, node: int) -> int:
        """Reserve the next ``node_width`` columns for ``node`` (a node enters once); returns
        its column. The caller fills them (an EKF kernel, or :meth:`augment`)."""
        if node in self.slots:
            raise ValueError(f"node {node} deployed twice")
        self.ensure_room(self.layout.node_width)
        self.slots[node] = len(self.slots)
        return self.layout.rover_size + self.layout.node_width * self.slots[node]

    def column(self, member: int) -> int:
        """State column of a member's x coordinate (a rover: its block start); -1 when the
        node is not in the state."""
        if member < 0:
            rover = member_rover(member)
            return self.layout.rover_columns(rover)[0] if rover < self.layout.n_rovers else -1
        slot = self.slots.get(member)
        return -1 if slot is None else self.layout.rover_size + self.layout.node_width * slot

    @property
    def node_ids(self) -> tuple[int, ...]:
        """Nodes in the state, in column order."""
        return tuple(sorted(self.slots, key=self.slots.__getitem__))

    # --- operations ----------------------------------------------------------------
    def augment(self, mean: FloatArray, cross: FloatArray | None, block: FloatArray) -> None:
        """Append ``k`` entries: mean (k,), cross-covariance with the current state (k, n)
        (``None``: uncorrelated) and their own covariance (k, k); the arrays grow if
        needed. A node's columns are reserved first with :meth:`new_slot`."""
        k, n = len(mean), self.n
        self.ensure_room(k)
        self.x[n : n + k] = mean
        self.P[n : n + k, :n] = 0.0 if cross is None else cross
        self.P[:n, n : n + k] = self.P[n : n + k, :n].T
        self.P[n : n + k, n : n + k] = 0.5 * (block + np.transpose(block))
        self.n = n + k

    def assign(self, mean: FloatArray, cov: FloatArray) -> None:
        """Replace the leading ``len(mean)`` entries (at least the current state; more
        when the caller augmented through a joint transform) by ``mean`` and ``cov``.
        ``cov`` is stored as given: the caller symmetrizes it where its construction does
        not (a sigma-point covariance ``R^T W R`` is symmetric to rounding)."""
        n = len(mean)
        if n < self.n:
            raise ValueError(f"assign: {n} entries for a state of {self.n}")
        self.ensure_room(n - self.n)
        self.x[:n] = mean
        self.P[:n, :n] = cov
        self.n = n

    def correct(self, gain: FloatArray, innovation: FloatArray,
                innovation_cov: FloatArray) -> None:
        """Kalman correction ``x += K nu``, ``P -= K S K^T`` (symmetrized) with the gain
        (n, m), the innovation (m,) and its covariance (m, m); headings wrapped."""
        n = self.n
        self.x[:n] += gain @ innovation
        self.wrap_headings()
        P = self.P[:n, :n] - gain @ innovation_cov @ gain.T  # noqa: N806
        self.P[:n, :n] = 0.5 * (P + P.T)

    def linear_update(self, jac: FloatArray, innovation: FloatArray,
                      noise_cov: FloatArray) -> None:
        """Update with a linear(ized) measurement ``z = H x + v``, ``v ~ N(0, R)``:
        Joseph form ``(I - K H) P (I - K H)^T + K R K^T``, which stays PD in floating
        point; ``jac`` (m, n), ``innovation`` (m,), ``noise_cov`` (m, m)."""
        n = self.n
        P = self.P[:n, :n]  # noqa: N806
        ph = P @ jac.T
        s = jac @ ph + noise_cov
        gain = np.linalg.solve(s, ph.T).T
        ikh = np.eye(n) - gain @ jac
        P_new = ikh @ P @ ikh.T + gain @ noise_cov @ gain.T  # noqa: N806
        self.x[:n] += gain @ innovation
        self.wrap_headings()
        self.P[:n, :n] = 0.5 * (P_new + P_new.T)

    def fix(self, col: int, value: FloatArray, variance: float) -> None:
        """Replace entries ``col : col + len(value)`` by an external fix with variance
        ``variance`` each, uncorrelated with the rest (an anchor)."""
        k, n = len(value), self.n
        self.x[col : col + k] = value
        self.P[col : col + k, :n] = 0.0
        self.P[:n, col : col + k] = 0.0
        self.P[col : col + k, col : col + k] = variance * np.eye(k)

    def marginalize_node(self, node: int) -> None:
        """Remove ``node`` from the state (its marginal is dropped; the rest keep their
        joint Gaussian, which is exactly the marginal of a Gaussian)."""
        col = self.column(node)
        if col < 0:
            raise ValueError(f"node {node} is not in the state")
        n, w = self.n, self.layout.node_width
        keep = np.r_[0:col, col + w : n]
        self.x[: n - w] = self.x[keep]
        self.P[: n - w, : n - w] = self.P[np.ix_(keep, keep)]
        self.x[n - w : n] = 0.0
        self.P[n - w : n, :] = 0.0
        self.P[:, n - w : n] = 0.0
        gone = self.slots.pop(node)
        self.slots = {m: s - (s > gone) for m, s in self.slots.items()}
        self.n = n - w

    def wrap_headings(self) -> None:
        """Every rover heading to ``[-pi, pi)``."""
        for h in self.layout.headings:
            self.x[h] = float(wrap_angle(self.x[h]))

    def is_positive_definite(self) -> bool:
        """Whether ``P`` is symmetric positive definite (a Cholesky factor exists)."""
        cov = self.cov
        if not np.array_equal(cov, cov.T):
            return False
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            return False
        return True

    # --- reporting -----------------------------------------------------------------
    def estimate(self) -> Estimate:
        """Rover 0's pose and covariance, the nodes and their joint covariance (with node
        heights as states: the horizontal marginal in ``map_cov``, the heights in
        ``node_z_m`` and the joint ``x, y, z`` covariance in ``node_cov_3d``)."""
        r, n, w = self.layout.rover_size, self.n, self.layout.node_width
        if w == 2:
            return Estimate(
                rover_pose=self.x[:3].copy(),
                rover_cov=self.P[:3, :3].copy(),
                node_ids=self.node_ids,
                node_xy=self.x[r:n].reshape(-1, 2).copy(),
                map_cov=self.P[r:n, r:n].copy(),
            )
        nodes = self.x[r:n].reshape(-1, 3)
        cols = np.arange(r, n)
        flat = cols[(cols - r) % 3 != 2]
        return Estimate(
            rover_pose=self.x[:3].copy(),
            rover_cov=self.P[:3, :3].copy(),
            node_ids=self.node_ids,
            node_xy=nodes[:, :2].copy(),
            map_cov=self.P[np.ix_(flat, flat)].copy(),
            node_z_m=nodes[:, 2].copy(),
            node_cov_3d=self.P[r:n, r:n].copy(),
        )

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Every rover's pose (R, 3), heading wrapped, and covariance (R, 3, 3)."""
        bases = [self.layout.rover_columns(r)[0] for r in range(self.layout.n_rovers)]
        pose = np.array([self.x[b : b + 3] for b in bases])
        pose[1:, 2] = wrap_angle(pose[1:, 2])  # the EKF's update wraps rover 0's heading only
        return pose, np.array([self.P[b : b + 3, b : b + 3] for b in bases])

    def _value(self, col: int) -> tuple[float, float]:
        return float(self.x[col]), float(math.sqrt(max(self.P[col, col], 0.0)))

    def extras(self) -> dict[str, Any]:
        """Rover 0's odometry parameters and the calibration, each with its std."""
        lay = self.layout
        out: dict[str, Any] = {}
        for name, col in (("odometry_scale", lay.scale_col), ("gyro_bias_radps", lay.bias_col),
                          ("turn_scale", lay.turn_col)):
            if col >= 0:
                out[name], out[f"{name}_std"] = self._value(col)
        if lay.with_calibration:
            m = lay.calibration_col
            out["range_bias_m"], out["range_bias_std_m"] = self._value(m)
            out["range_scale_error"], out["range_scale_error_std"] = self._value(m + 1)
        return out


__all__ = ["HEADING", "GaussianState", "StateLayout"]
