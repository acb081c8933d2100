"""The thesis' own proposal (its §6): the EKF online, with an intermittent batch
re-optimization of the whole history fed back into the filter (``ekf_batch``).

Online it is the thesis EKF (:class:`~phalanx.estimators.ekf.ExtendedKalmanFilter`, event by
event). Beside it, every event also goes to a
:class:`~phalanx.estimators.factor_graph.BatchSmoother` (one pose per step), whose initial
values are the EKF's own estimates: each step's pose is the EKF pose at the end of that
step, and the nodes and odometry scale are the EKF's at the time of the re-optimization.
Poses already optimized keep the previous batch solution (warm start).

A re-optimization runs

* periodically, every ``period_s`` seconds of record time (default 200 s; ``None``: never),
* or on an outlier burst: when the mean NIS per degree of freedom of the last
  ``burst_window`` range groups exceeds ``burst_nis_per_dof`` (default 3.0; ``None``: off),
* never within ``min_interval_s`` (default 20 s) of the previous one,
* and once more at :meth:`finalize` (``final_batch``, default true), so the final map is the
  smoothed one.

What is fed back (exactly): the batch optimum of the current rover pose ``x, y, heading``,
the odometry scale, the gyro bias and the range calibration ``b, e`` (when they are states)
and every node position replace the EKF's mean, and
the joint marginal covariance of exactly those variables (GTSAM ``Marginals``, the pose
block rotated from GTSAM's body-frame tangent to the world frame) replaces the EKF's whole
covariance, cross-covariances included. The past trajectory is not part of the EKF state, so
the filtered trajectory already reported is left as it was; the smoothed one is in
``extras["smoothed_rover_pose"]``.

Options: every EKF option (``gyro_bias_state`` and ``calibrate_range`` with their sigmas
apply to both halves), plus the trigger options above and ``smoother``: a table of
:class:`~phalanx.estimators.factor_graph.FactorGraphOptions` for the batch (one pose per
step is forced).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import gtsam
import numpy as np
from pydantic import Field

from phalanx.estimators.base import Estimate, Estimator, EstimatorOutput, EstimatorSetup
from phalanx.estimators.ekf import EkfOptions, ExtendedKalmanFilter
from phalanx.estimators.factor_graph import (
    CALIBRATION_KEY,
    BatchSmoother,
    _body_to_world,
    _vec,
    marginals_of,
    node_key,
    pose_key,
)
from phalanx.events import EventStream, NodeAnchorized, NodeLaunched, NodePrior, Odometry
from phalanx.events import Ranges as RangesEvent
from phalanx.scenario.model import StrictModel


class HybridOptions(EkfOptions):
    """Validated ``ekf_batch`` options (see the module docstring)."""

    period_s: float | None = Field(200.0, gt=0.0)
    burst_window: int = Field(20, ge=1)
    burst_nis_per_dof: float | None = Field(3.0, gt=0.0)
    min_interval_s: float = Field(20.0, ge=0.0)
    final_batch: bool = True
    smoother: dict[str, Any] = Field(default_factory=dict)


class HybridEkfBatch(ExtendedKalmanFilter):
    """EKF online + intermittent batch re-optimization fed back into the filter."""

    name: ClassVar[str] = "ekf_batch"
    summary: ClassVar[str] = (
        "thesis proposal: EKF online + periodic / outlier-triggered batch re-optimization"
    )
    options_model: ClassVar[type[StrictModel]] = HybridOptions
    supports_team: ClassVar[bool] = False

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup, capacity_nodes)
        o = self.options
        smoother = dict(o.smoother) | {
            "pose_every": 1, "keyframe_s": 0.0, "gyro_bias_state": self.bias_col >= 0,
            "calibrate_range": o.calibrate_range, "sigma_range_bias_m": o.sigma_range_bias_m,
            "sigma_range_scale": o.sigma_range_scale}
        self.batch = BatchSmoother(replace(setup, options=smoother))
        self.step = 0
        self.t_s = 0.0
        self.last_opt_s = 0.0
        self.n_reoptimizations = 0
        self.reopt_times_s: list[float] = []
        self._optimized_upto = -1

    # --- both estimators see every event ------------------------------------------
    def predict(self, event: Odometry) -> None:
        self._end_of_step()
        super().predict(event)
        self.batch.predict(event)
        self.step += 1
        self.t_s = event.t_s

    def add_launched_node(self, event: NodeLaunched) -> None:
        super().add_launched_node(event)
        self.batch.add_launched_node(event)

    def add_node_prior(self, event: NodePrior) -> None:
        super().add_node_prior(event)
        self.batch.add_node_prior(event)

    def update_ranges(self, event: RangesEvent) -> None:
        super().update_ranges(event)
        self.batch.update_ranges(event)

    def anchorize(self, event: NodeAnchorized) -> None:
        super().anchorize(event)
        self.batch.anchorize(event)

    # --- re-optimization ------------------------------------------------------------
    def _end_of_step(self) -> None:
        """Seed the batch with this step's EKF pose, then maybe re-optimize."""
        self._seed_pose()
        if self._triggered():
            self.reoptimize()

    def _seed_pose(self) -> None:
        key = pose_key(self.step)
        pose = gtsam.Pose2(*self.x[:3])
        if self.step > self._optimized_upto:
            for vals in (self.batch.new_values, self.batch.values):
                if vals.exists(key):
                    vals.update(key, pose)

    def _triggered(self) -> bool:
        o = self.options
        since = self.t_s - self.last_opt_s
        if self.step == 0 or since < o.min_interval_s:
            return False
        if o.period_s is not None and since >= o.period_s:
            return True
        if o.burst_nis_per_dof is not None and len(self._nis) >= o.burst_window:
            nis = np.sum(self._nis[-o.burst_window:])
            dof = np.sum(self._nis_dof[-o.burst_window:])
            return bool(dof > 0 and nis / dof > o.burst_nis_per_dof)
        return False

    def reoptimize(self) -> None:
        """Batch LM over the history from the EKF's estimates; feed the optimum back."""
        b = self.batch
        b._end_of_step()
        ids = sorted(self.slots, key=self.slots.__getitem__)
        for node in ids:
            c = self.column(node)
            b.values.update(node_key(node), gtsam.Point2(self.x[c], self.x[c + 1]))
        motion_cols = [c for c in (self.scale_col, self.bias_col, self.turn_col) if c >= 0]
        for key, col in zip(b.param_keys(), motion_cols, strict=True):
            b.values.update(key, np.array([self.x[col]]))
        cal = self.options.calibrate_range
        m = self.motion_size
        if cal:
            b.values.update(CALIBRATION_KEY, self.x[m : m + 2].copy())
        result = b.optimize()
        b.values = gtsam.Values(result)
        # the EKF's column order: pose, scale, gyro bias, turn scale, calibration, nodes
        keys = ([b.kf_key] + b.param_keys() + ([CALIBRATION_KEY] if cal else [])
                + [node_key(n) for n in ids])
        joint = marginals_of(b.graph, result).jointMarginalCovariance(keys).fullMatrix()
        pose = result.atPose2(b.kf_key)
        t = np.eye(joint.shape[0])
        t[:3, :3] = _body_to_world(pose.theta())
        cov = t @ joint @ t.T
        n = self.n
        self.x[:3] = (pose.x(), pose.y(), pose.theta())
        for key, col in zip(b.param_keys(), motion_cols, strict=True):
            self.x[col] = result.atVector(key)[0]
        if cal:
            self.x[m : m + 2] = result.atVector(CALIBRATION_KEY)
        for node in ids:
            c = self.column(node)
            self.x[c : c + 2] = result.atPoint2(node_key(node))
        self.P[:n, :n] = 0.5 * (cov + cov.T)
        self.last_opt_s = self.t_s
        self._optimized_upto = self.step
        self.n_reoptimizations += 1
        self.reopt_times_s.append(self.t_s)

    def finalize(self) -> Estimate:
        if self.options.final_batch and self._optimized_upto != self.step:
            self._seed_pose()
            self.reoptimize()
        return self.estimate()

    def extras(self) -> dict[str, Any]:
        out = super().extras()
        out["n_reoptimizations"] = self.n_reoptimizations
        out["reoptimization_times_s"] = np.array(self.reopt_times_s)
        if self.batch.result is not None:
            res = self.batch.result
            out["smoothed_rover_pose"] = np.array([
                _vec(res.atPose2(pose_key(k))) for k in self.batch.keyframes
                if res.exists(pose_key(k))])
        return out

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Event by event (the base driver)."""
        return Estimator.run(self, stream)
