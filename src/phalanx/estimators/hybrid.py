"""The thesis' own proposal (its §6): the EKF online, with an intermittent batch
re-optimization of the whole history fed back into the filter (``ekf_batch``).

Online it is the thesis EKF (:class:`~phalanx.estimators.ekf.ExtendedKalmanFilter`, event by
event), which the hybrid holds (with its :class:`~phalanx.estimators.state.GaussianState`)
rather than derives from. Beside it, every event also goes to a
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

A re-optimization whose marginal covariance GTSAM refuses (a nearly indeterminate system,
e.g. a straight drive beside collinear nodes) feeds nothing back: the filter goes on as it
is (``extras["n_failed_reoptimizations"]``).

What is fed back (exactly): the batch optimum of the current rover pose ``x, y, heading``,
the odometry scale, the gyro bias and the range calibration ``b, e`` (when they are states)
and every node position replace the EKF's mean, and
the joint marginal covariance of exactly those variables (GTSAM ``Marginals``, the pose
block rotated from GTSAM's body-frame tangent to the world frame) replaces the EKF's whole
covariance, cross-covariances included. The past trajectory is not part of the EKF state, so
the filtered trajectory already reported is left as it was; the smoothed one is in
``extras["smoothed_rover_pose"]``.

A team (``EstimatorSetup.initial_pose`` (R, 3)) runs jointly: the EKF on the team layout
(a motion block per rover), the batch over every rover's keyframe chain (one keyframe per
step of the rover that moves; a rover that stands keeps its last keyframe, seeded with its
EKF pose until a re-optimization solves it), and the hand-back replaces every rover's
block (pose and odometry parameters), the calibration and the nodes with the batch optimum
and their joint marginal, in the EKF's column order. One rover is the team of one (the
same keys and columns as before teams). With one batch at the end only, the final map and
every rover's final pose are the team batch's with one pose per step and the same states
(to LM's stopping rule; ``tests/test_team_hybrid.py``). A team's paths as the last
re-optimization smoothed them are ``extras["smoothed_team_pose"]`` (K+1, R, 3).

Node heights as states (``node_height = "state"``): the EKF's ``x, y, z`` node columns and
the batch's ``Point3`` nodes, fed back as every node's three coordinates with their joint
covariance.

Options: every EKF option (``gyro_bias_state``, ``calibrate_range`` and ``node_height``
with their sigmas apply to both halves), plus the trigger options above and ``smoother``: a table of
:class:`~phalanx.estimators.factor_graph.FactorGraphOptions` for the batch (one pose per
step is forced).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import gtsam
import numpy as np
from pydantic import Field

from phalanx.core.config import StrictModel
from phalanx.estimators.base import Estimate, Estimator, EstimatorSetup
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
from phalanx.events import NodeAnchorized, NodeLaunched, NodePrior, Odometry
from phalanx.events import Ranges as RangesEvent
from phalanx.types import FloatArray


class HybridOptions(EkfOptions):
    """Validated ``ekf_batch`` options (see the module docstring)."""

    period_s: float | None = Field(200.0, gt=0.0)
    burst_window: int = Field(20, ge=1)
    burst_nis_per_dof: float | None = Field(3.0, gt=0.0)
    min_interval_s: float = Field(20.0, ge=0.0)
    final_batch: bool = True
    smoother: dict[str, Any] = Field(default_factory=dict)


class HybridEkfBatch(Estimator):
    """EKF online + intermittent batch re-optimization fed back into the filter; holds
    both (:attr:`ekf`, :attr:`batch`) and feeds each event to both."""

    name: ClassVar[str] = "ekf_batch"
    summary: ClassVar[str] = (
        "thesis proposal: EKF online + periodic / outlier-triggered batch re-optimization"
    )
    options_model: ClassVar[type[StrictModel]] = HybridOptions
    supports_team: ClassVar[bool] = True
    supports_3d: ClassVar[bool] = True  # the EKF and the batch both have the 3-D model

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup)
        o = self.options
        self.ekf = ExtendedKalmanFilter(
            setup, capacity_nodes, o.model_dump(include=set(EkfOptions.model_fields)))
        self.stats = self.ekf.stats  # the EKF's innovations are the hybrid's
        self.layout = self.ekf.layout
        self.state = self.ekf.state
        smoother = dict(o.smoother) | {
            "pose_every": 1, "keyframe_s": 0.0, "gyro_bias_state": self.layout.with_bias,
            "calibrate_range": o.calibrate_range, "sigma_range_bias_m": o.sigma_range_bias_m,
            "sigma_range_scale": o.sigma_range_scale, "node_height": o.node_height,
            "sigma_node_height_m": o.sigma_node_height_m}
        self.batch = BatchSmoother(replace(setup, options=smoother))
        self.step = 0
        self.t_s = 0.0
        self.last_opt_s = 0.0
        self.n_reoptimizations = 0
        self.n_failed_reoptimizations = 0
        self.reopt_times_s: list[float] = []
        self._optimized_upto = -1

    # --- both estimators see every event ------------------------------------------
    def predict(self, event: Odometry) -> None:
        self._end_of_step()
        self.ekf.predict(event)
        self.batch.predict(event)
        self.step += 1
        self.t_s = event.t_s

    def add_launched_node(self, event: NodeLaunched) -> None:
        self.ekf.add_launched_node(event)
        self.batch.add_launched_node(event)

    def add_node_prior(self, event: NodePrior) -> None:
        self.ekf.add_node_prior(event)
        self.batch.add_node_prior(event)

    def update_ranges(self, event: RangesEvent) -> None:
        self.ekf.update_ranges(event)
        self.batch.update_ranges(event)

    def hold_linearization(self, node: int, position_m: FloatArray, release_std_m: float
                           ) -> None:
        """The EKF's (:meth:`ExtendedKalmanFilter.hold_linearization`); the batch
        relinearizes at every iteration, and a re-optimization fed back gives the EKF the
        batch's node covariance, against which the hold's release is then checked."""
        self.ekf.hold_linearization(node, position_m, release_std_m)

    def anchorize(self, event: NodeAnchorized) -> None:
        self.ekf.anchorize(event)
        self.batch.anchorize(event)

    def estimate(self) -> Estimate:
        return self.state.estimate()

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Every rover's pose (R, 3) and covariance (R, 3, 3): the EKF's."""
        return self.state.team_estimate()

    # --- re-optimization ------------------------------------------------------------
    def _end_of_step(self) -> None:
        """Seed the batch with this step's EKF pose, then maybe re-optimize."""
        self._seed_pose()
        if self._triggered():
            self.reoptimize()

    def _seed_pose(self) -> None:
        """Each rover's last keyframe (one rover: this step's pose) takes the rover's EKF
        pose now, unless a re-optimization already solved it."""
        x = self.state.x
        for r, chain in enumerate(self.batch.chains):
            if chain.kf_step <= self._optimized_upto:
                continue
            base = self.layout.rover_columns(r)[0]
            pose = gtsam.Pose2(*x[base:base + 3])
            for vals in (self.batch.new_values, self.batch.values):
                if vals.exists(chain.kf_key):
                    vals.update(chain.kf_key, pose)

    def _triggered(self) -> bool:
        o = self.options
        since = self.t_s - self.last_opt_s
        if self.step == 0 or since < o.min_interval_s:
            return False
        if o.period_s is not None and since >= o.period_s:
            return True
        stats = self.stats
        if o.burst_nis_per_dof is not None and len(stats.nis) >= o.burst_window:
            nis = np.sum(stats.nis[-o.burst_window:])
            dof = np.sum(stats.dof[-o.burst_window:])
            return bool(dof > 0 and nis / dof > o.burst_nis_per_dof)
        return False

    def reoptimize(self) -> None:
        """Batch LM over the history from the EKF's estimates; feed the optimum back."""
        b, st, lay = self.batch, self.state, self.layout
        x = st.x
        b._end_of_step()
        ids = st.node_ids
        w = lay.node_width  # x, y (Point2) or x, y, z (Point3: height states)
        point = gtsam.Point3 if w == 3 else gtsam.Point2
        for node in ids:
            c = st.column(node)
            b.values.update(node_key(node), point(*x[c:c + w]))
        rovers = range(lay.n_rovers)
        for r in rovers:
            for key, col in zip(b.param_keys(r), lay.motion_params(r), strict=True):
                b.values.update(key, np.array([x[col]]))
        cal = self.options.calibrate_range
        m = lay.calibration_col
        if cal:
            b.values.update(CALIBRATION_KEY, x[m : m + 2].copy())
        result = b.optimize()
        b.values = gtsam.Values(result)
        # the EKF's column order: per rover its pose, scale, gyro bias, turn scale; then the
        # calibration and the nodes (every rover's segment is empty: a keyframe per step)
        keys = ([k for r in rovers for k in (b.chains[r].kf_key, *b.param_keys(r))]
                + ([CALIBRATION_KEY] if cal else []) + [node_key(n) for n in ids])
        try:
            joint = marginals_of(b.graph, result).jointMarginalCovariance(keys).fullMatrix()
        except RuntimeError as exc:  # GTSAM refuses a nearly indeterminate system
            if "Indeterminate" not in str(exc):
                raise
            # no covariance to feed back: the filter goes on as it is, and waits a
            # min_interval_s before the next try
            self.n_failed_reoptimizations += 1
            self.last_opt_s = self.t_s
            return
        t = np.eye(joint.shape[0])
        mean = st.mean.copy()
        for r in rovers:
            base = lay.rover_columns(r)[0]
            pose = result.atPose2(b.chains[r].kf_key)
            t[base:base + 3, base:base + 3] = _body_to_world(pose.theta())
            mean[base:base + 3] = (pose.x(), pose.y(), pose.theta())
            for key, col in zip(b.param_keys(r), lay.motion_params(r), strict=True):
                mean[col] = result.atVector(key)[0]
        cov = t @ joint @ t.T
        if cal:
            mean[m : m + 2] = result.atVector(CALIBRATION_KEY)
        for node in ids:
            c = st.column(node)
            mean[c : c + w] = b._point(result, node_key(node))
        st.assign(mean, 0.5 * (cov + cov.T))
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
        out = self.state.extras()
        out["n_reoptimizations"] = self.n_reoptimizations
        out["n_failed_reoptimizations"] = self.n_failed_reoptimizations
        out["reoptimization_times_s"] = np.array(self.reopt_times_s)
        if self.batch.result is not None:
            res = self.batch.result
            out["smoothed_rover_pose"] = np.array([
                _vec(res.atPose2(pose_key(k))) for k in self.batch.keyframes
                if res.exists(pose_key(k))])
            if self.layout.n_rovers > 1:
                out["smoothed_team_pose"] = self._smoothed_team(res)
        return out

    def _smoothed_team(self, res: gtsam.Values) -> FloatArray:
        """(K+1, R, 3) every rover's pose after each step in the last re-optimization:
        its keyframe at or before the step (a keyframe per step it moves); NaN after the
        last step that re-optimization solved."""
        path = np.full((self.step + 1, self.layout.n_rovers, 3), np.nan)
        for r, chain in enumerate(self.batch.chains):
            steps = np.array([k for k in chain.keyframes if res.exists(pose_key(k, r))])
            poses = np.array([_vec(res.atPose2(pose_key(k, r))) for k in steps])
            upto = np.arange(min(self._optimized_upto, self.step) + 1)
            path[upto, r] = poses[np.searchsorted(steps, upto, side="right") - 1]
        return path
