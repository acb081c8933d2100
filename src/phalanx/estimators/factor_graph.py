"""Factor-graph smoothing with GTSAM: iSAM2 online (``isam2``) and batch Levenberg-Marquardt
(``batch``). Needs the optional extra ``phalanx[gtsam]``.

Variables: a ``Pose2`` ``x<k>`` per keyframe (once at least ``pose_every`` steps and
``keyframe_s`` seconds have passed since the last one; defaults 1 step and 0.5 s: at most
two poses a second, every step of a slower odometry such as the simulator's 1 s; plus every
step at which a node is launched), a ``Point2`` ``l<j>`` per node, and per keyframe the
odometry parameters that are states, each a 1-vector chained from keyframe to keyframe (so
that the cost of an update does not grow with the run, as one variable shared by every
odometry factor made it): with ``odometry_scale = "state"`` the scale ``s<k>`` (prior
``N(1, sigma_s^2)`` on the first, random walk ``parameter_walk_per_sqrt_s`` = 3e-4 per
sqrt(s) between keyframes: nearly constant), with ``sigma_turn_scale > 0`` the turn scale
``k<k>`` (the same), and with ``gyro_bias_state = true`` a gyro bias ``b<k>`` (prior
``sigma_gyro_bias_radps``, random walk ``sigma_gyro_bias_walk_radps`` per step, white rate
noise ``sigma_gyro_white_radps``: the simulator's gyro model, as the EKF's option of that
name) instead of the white turn-rate noise ``sigma_turn_rate_radps`` that covers it. The
default ``"auto"`` carries the bias where it is an unknown constant (:func:`constant_bias`:
a prior and no walk, as a recording without an initial standstill to measure it on gets),
whose heading error grows with time and which no white noise covers; without it isam2's
solution on Plaza 2 started while driving came out rotated by 2.5-3 deg (docs/datasets.md
"isam2 on starts while driving"). A constant bias's chain walks by
``constant_bias_walk_radps_per_sqrt_s`` (3e-5 rad/s per sqrt(s): 0.6 mrad/s over 400 s, 6 %
of real data's 0.01 rad/s prior, so nearly constant; 1e-5 to 1e-4 gave the same RMSE within
0.05 m on 15 later starts of Plaza 2, 3e-6 and below left GTSAM's elimination
indeterminate on one of them, as an exactly constant chain does).

Factors (all noise from the :class:`~phalanx.estimators.base.EstimatorSetup`):

* start prior ``PriorFactorPose2`` from ``initial_pose`` / ``initial_cov`` (the world-frame
  covariance is rotated into GTSAM's body-frame tangent; a zero covariance becomes 1e-6);
* odometry: :func:`odometry_error`, a custom factor on ``(x_a, x_b[, s0])`` with the exact
  unicycle model of the EKF: over a segment of steps, the dead-reckoned translation ``T``
  (keyframe frame, nominal scale) and turn ``Phi`` give
  ``e = [R_a^T (t_b - t_a) - s T; wrap(theta_b - theta_a - Phi - dt_seg b_a)]``
  (the bias term only with bias states; within a segment of several steps the bias's effect
  on the translation is neglected). Its covariance is the
  EKF's process noise propagated over the segment, plus ``lateral_sigma_m^2`` per step
  across the track (the unicycle has none; a smoother needs a full-rank factor);
* launch: ``BearingRangeFactor2D`` from the launch pose with the launch target (bearing
  ``beta``, range ``rho``) and noise ``(sigma_beta, sigma_rho)``: the launch model itself,
  nonlinear, exact, with no first-order covariance; a drop at the rover uses
  :func:`offset_error` (the node at the rover, ``drop_sigma_m``);
* node prior: ``PriorFactorPoint2`` with the given covariance; anchor fix:
  ``PriorFactorPoint2`` with ``sigma_a`` (a proper fusion; the EKF replaces instead);
* rover-node ranges: ``RangeFactor2D`` at the keyframe, or ``RangeFactorWithTransform2D``
  from the keyframe through the dead-reckoned offset when ``pose_every > 1``;
* node-node ranges: ``RangeFactor2`` (Point2-Point2). Nodes are static, so the ranges of
  one pair within ``node_range_window`` steps are fused into one factor with their mean and
  variance ``sigma_r^2 / m``: for the Gaussian model this is exact (the sum of squares
  differs by a constant); with a robust kernel the window's mean is weighted as a whole.

Range calibration (``calibrate_range``): one variable ``c0 = [b, e]`` with prior
``(sigma_range_bias_m, sigma_range_scale)`` and custom range factors
``(1 + e) ||p_a - p_b|| + b`` (:func:`calibrated_pose_range_error`,
:func:`calibrated_point_range_error`), as the EKF's option of that name.

Robust ranging: ``robust = "huber" | "tukey"`` wraps every range factor's noise in
``gtsam.noiseModel.Robust`` (threshold ``robust_k`` sigmas, defaults 1.345 and 4.685);
``huber_k = k`` / ``tukey_c = c`` are the same with the filters' option names.
Gating (``gate_sigma``): iSAM2 refuses a range whose residual at the current estimate exceeds
``gate_sigma`` sigmas of ``sigma_r^2 + u^T (P_a + P_b) u`` (marginals, no cross terms);
the batch smoother optimizes, drops the range factors whose whitened residual exceeds the
gate, and optimizes again.

iSAM2 cadence (as GTSAM's range-SLAM example): the new factors go to the solver once
``update_ranges`` (10) range factors have come in; after each update the online step reads
each rover's last keyframe and odometry parameters, the calibration and the nodes from their
joint marginal at the top of the Bayes tree (:class:`_RootMarginal`: the exact Gauss-Newton
step, at a cost that does not grow with the run), not from iSAM2's back-substitution, which
runs only where it checks relinearization; relinearization as GTSAM's defaults
(``relinearize_threshold`` 0.1, ``relinearize_skip`` 10) except positions of poses and nodes,
relinearized beyond ``relinearize_position_m`` (1 m). The final estimate is converged
(``converge_final``, on: two Gauss-Newton steps over iSAM2's graph from its estimate, every
factor relinearized, marginals of the last linearization; with a fixed lag
Levenberg-Marquardt over every factor of the run, kept aside); iSAM2's own
left the map overconfident. A standstill adds
no heading noise, so each odometry factor's heading sigma is floored at
``min_step_heading_sigma_rad`` (1e-4 rad per step) to stay well conditioned. An
indeterminate system still left ends in a :class:`~phalanx.errors.SolverError` naming the
variable (exit code 2 in the CLI).

Fixed lag (``fixed_lag_s``, default off): iSAM2 keeps only the keyframes of the last
``fixed_lag_s`` seconds (and each rover's current one, the nodes and the calibration, which
stay to the end) and marginalizes the older ones, in batches once the oldest is half a lag
past (each marginalization re-eliminates the window), into a linear prior on what they
were tied to (``ISAM2.marginalizeLeaves``); the nodes' and the boundary keyframes'
linearization points are then fixed. Each node pair's fused range factor is replaced by one
over all its ranges so far, so that no factor piles up on the nodes. The cost of an update
then stays bounded instead of growing with the run (iSAM2 gathers every factor of each
re-eliminated node). The online estimate is the plain iSAM2's wherever the window's start
is not relinearized; the smoothed paths are each keyframe's estimate when it left the
window, or with ``converge_final`` those of the final convergence. ``fixed_lag_s =
"auto"``: the lag from the model, :data:`AUTO_LAG_NODE_TIMES` times the time the rovers
take to drive one node distance (the largest launch range so far over
the mean odometry speed so far): a keyframe is informed by later ranges through the nodes
it ranged, until those have been ranged from a baseline about as long as their distance
(docs/team.md "Fixed lag"). Nothing leaves the window before the first launch, so with
nodes given by priors only it is the plain iSAM2.

A team (``EstimatorSetup.initial_pose`` (R, 3)) is one graph: every rover has its own
keyframe chain and odometry parameters (keys ``pose_key(k, r)``, ...: rover ``r``'s
variables are indexed ``k + r 2^40``, so rover 0's keys are the single rover's), one start
prior each (the start covariance must be block-diagonal), the nodes are shared, any rover
launches, and a rover-to-rover range is :func:`pose_pose_range_error` between the two
rovers' last keyframes through their dead-reckoned segments (calibrated as every range
with ``calibrate_range``). iSAM2 reports every rover online with its own covariance; the
smoothed team paths are ``extras["smoothed_team_pose"]`` (K+1, R, 3); the batch reports
them as ``team_pose`` / ``team_cov``.

On terrain (``EstimatorSetup.terrain``; or known heights, a 3-D recording) the variables
stay ``Pose2`` / ``Point2`` with every antenna at ``z = h(x, y) + a`` from the map: the
odometry factor integrates its segment's along-ground steps from the keyframe with the
ground motion step (:func:`ground_odometry_error`), every range factor is the 3-D range
with the terrain-gradient terms (:func:`lifted_range_error`), and a launch is
:func:`ground_launch_error`: the node minus the landing point over the map
(:func:`~phalanx.models.deployment.terrain_landing_jacobians`, the scenario's launch mode)
from the launch pose, with the landing's analytic Jacobian w.r.t. the pose and the launch
noise carried to the landing point at the launch-time pose estimate.

Node heights as states (option ``node_height = "state"``, as the EKF's; default ``"map"``):
each node is a ``Point3`` ``(x, y, z)`` (``z`` the height of its ground point, its antenna
``antenna_height_m`` above it) instead of a ``Point2`` with ``z = h(x, y)``; the rover's
height stays the map's (without a map, a 3-D recording's known height, in the range's
antenna offset). A range is :func:`member_range_error` (the model's
:func:`~phalanx.models.ranging.member_range_jacobian`: d/dz = dz / d at a node, the
terrain-gradient terms at the rover); a launch is :func:`ground_launch_error` with the
height row ``z - h(L)`` (its Jacobian through the landing's) and the launch noise lifted
through ``grad h(L)`` plus ``sigma_node_height_m^2`` (default 0.2 m, the EKF's) on ``z``; a
drop likewise at the rover; a prior or anchor without a height takes the map's at its
point (the EKF's :func:`~phalanx.estimators.ekf.prior_3d` /
:func:`~phalanx.estimators.ekf.anchor_3d`, here ``PriorFactorPoint3``), a 3-D one is used
as given; the estimate carries ``node_z_m`` and the joint ``x, y, z`` covariance
(``node_cov_3d``). One rover only (a team is refused, as in the EKF).

The batch runs Levenberg-Marquardt from Python (:func:`levenberg_marquardt`): GTSAM's own
optimizer copies every variable for each call of a Python factor.

Output: ``rover_pose`` of ``isam2`` is the online (filtered) estimate after each step with
its marginal covariance; the smoothed trajectory is in ``extras["smoothed_rover_pose"]``.
``batch`` has no online estimate: its ``rover_pose`` is the smoothed trajectory. ``final``
is the smoothed map with the joint marginal covariance of all nodes. Frames: poses and
covariances are reported in the world frame (``x, y, heading``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Final, Literal, NamedTuple

import gtsam
import numpy as np
from numba import njit
from pydantic import Field, model_validator

from phalanx.errors import ConfigError, SolverError
from phalanx.estimators.base import (
    Estimate,
    Estimator,
    EstimatorOutput,
    EstimatorSetup,
    with_heights,
)
from phalanx.estimators.ekf import anchor_3d, check_node_height, ground_height, prior_3d
from phalanx.events import (
    EventStream,
    NodeAnchorized,
    NodeLaunched,
    NodePrior,
    Odometry,
    member_rover,
)
from phalanx.events import Ranges as RangesEvent
from phalanx.models.angles import wrap_angle
from phalanx.models.deployment import landing_jacobians, landing_point, terrain_landing_jacobians
from phalanx.models.motion import (
    ground_cos_pitch,
    ground_motion_jacobians,
    ground_motion_step,
)
from phalanx.models.ranging import (
    HeightField,
    calibrated_range,
    calibrated_range_jacobian,
    lifted_range_jacobian,
    member_range_jacobian,
)
from phalanx.models.terrain import Terrain
from phalanx.scenario.model import StrictModel
from phalanx.types import FloatArray, IntArray

_MIN_SIGMA = 1e-6
_DEFAULT_K = {"huber": 1.345, "tukey": 4.685}


class FactorGraphOptions(StrictModel):
    """Validated smoother options (see the module docstring)."""

    pose_every: int = Field(1, ge=1)
    keyframe_s: float = Field(0.5, ge=0.0)
    robust: Literal["none", "huber", "tukey"] = "none"
    robust_k: float | None = Field(None, gt=0.0)
    huber_k: float | None = Field(None, gt=0.0)
    tukey_c: float | None = Field(None, gt=0.0)
    gate_sigma: float | None = Field(None, gt=0.0)
    calibrate_range: bool = False
    sigma_range_bias_m: float = Field(0.5, gt=0.0)
    sigma_range_scale: float = Field(0.01, gt=0.0)
    node_range_window: int = Field(10, ge=1)
    node_range_fusion: Literal["auto", "mean", "median", "none"] = "auto"
    lateral_sigma_m: float = Field(1e-3, gt=0.0)
    drop_sigma_m: float = Field(1e-3, gt=0.0)
    gyro_bias_state: bool | Literal["auto"] = "auto"
    relinearize_threshold: float = Field(0.1, gt=0.0)
    relinearize_skip: int = Field(10, ge=1)
    relinearize_position_m: float = Field(1.0, gt=0.0)
    update_ranges: int = Field(10, ge=1)
    converge_final: bool = True
    fixed_lag_s: Annotated[float, Field(gt=0.0)] | Literal["auto"] | None = None
    parameter_walk_per_sqrt_s: float = Field(3e-4, gt=0.0)
    constant_bias_walk_radps_per_sqrt_s: float = Field(3e-5, gt=0.0)
    odometry_parameters: Literal["auto", "chain", "shared"] = "auto"
    min_step_heading_sigma_rad: float = Field(1e-4, gt=0.0)
    max_iterations: int = Field(100, ge=1)
    node_height: Literal["map", "state"] = "map"
    sigma_node_height_m: float = Field(0.2, gt=0.0)

    @model_validator(mode="after")
    def _one_kernel(self) -> FactorGraphOptions:
        given = [self.robust != "none", self.huber_k is not None, self.tukey_c is not None]
        if sum(given) > 1:
            raise ValueError("give one of 'robust', 'huber_k', 'tukey_c'")
        return self

    @property
    def kernel(self) -> tuple[str, float]:
        """Robust kernel and its threshold in sigmas (``"none"``, 0 when off)."""
        if self.huber_k is not None:
            return "huber", self.huber_k
        if self.tukey_c is not None:
            return "tukey", self.tukey_c
        k = self.robust_k if self.robust_k is not None else _DEFAULT_K.get(self.robust, 0.0)
        return self.robust, k


AUTO_LAG_NODE_TIMES: Final[float] = 2.0
"""``fixed_lag_s = "auto"``: the lag in units of the time to drive one node distance. Two,
from the lane teams measured (docs/team.md "Fixed lag"): a lag of 1.2 such times (30 s at
25 s) kept the plain iSAM2's accuracy and 0.4 (10 s) or 0.6 (30 s at 50 s) did not."""

_ROVER_STRIDE = 1 << 40
"""Rover ``r``'s variables are indexed ``step + r * _ROVER_STRIDE`` (rover 0: the step
itself), so one letter per variable type keeps one relinearization threshold per type."""


def pose_key(k: int, rover: int = 0) -> int:
    """Key of rover ``rover``'s pose at (team) step ``k``."""
    return gtsam.symbol("x", k + rover * _ROVER_STRIDE)


def node_key(node: int) -> int:
    return gtsam.symbol("l", node)


def bias_key(k: int, rover: int = 0) -> int:
    return gtsam.symbol("b", k + rover * _ROVER_STRIDE)


def scale_key(k: int, rover: int = 0) -> int:
    return gtsam.symbol("s", k + rover * _ROVER_STRIDE)


def turn_key(k: int, rover: int = 0) -> int:
    return gtsam.symbol("k", k + rover * _ROVER_STRIDE)


CALIBRATION_KEY = gtsam.symbol("c", 0)
"""``[b, e]``: common range bias (m) and scale error, ``z = (1 + e) d + b``."""


def _rot_t(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s], [-s, c]])


def odometry_error(
    pose_a: FloatArray,
    pose_b: FloatArray,
    scale: float,
    seg_t: FloatArray,
    seg_phi: float,
    bias: float = 0.0,
    seg_dt_s: float = 0.0,
    turn_scale: float = 1.0,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Odometry residual between two keyframes and its Jacobians.

    Parameters
    ----------
    pose_a, pose_b : (3,) ``x, y, theta`` (world frame).
    scale : odometry scale ``s``.
    seg_t : (2,) dead-reckoned translation in the frame of ``pose_a`` at scale 1 (m).
    seg_phi : dead-reckoned turn (rad).
    bias, seg_dt_s : gyro bias (rad/s) over the segment's duration (s).
    turn_scale : ``k``: the turn is ``k seg_phi + seg_dt_s * bias``
        (:func:`phalanx.models.motion.motion_step`).

    Returns
    -------
    e : (3,) residual.
    h_a, h_b : (3, 3) Jacobians w.r.t. GTSAM's ``Pose2`` tangent (body-frame ``dx, dy``,
        ``dtheta``; retract ``p * Expmap(delta)``) of ``pose_a`` and ``pose_b``.
    h_s : (3, 1) Jacobian w.r.t. ``s``.
    h_bias : (3, 1) Jacobian w.r.t. the bias.
    h_turn : (3, 1) Jacobian w.r.t. the turn scale.
    """
    rt = _rot_t(pose_a[2])
    b = rt @ (pose_b[:2] - pose_a[:2])
    e = np.array([b[0] - scale * seg_t[0], b[1] - scale * seg_t[1],
                  wrap_angle(pose_b[2] - pose_a[2] - turn_scale * seg_phi - seg_dt_s * bias)])
    h_a = np.array([[-1.0, 0.0, b[1]], [0.0, -1.0, -b[0]], [0.0, 0.0, -1.0]])
    h_b = np.zeros((3, 3))
    h_b[:2, :2] = rt @ _rot_t(pose_b[2]).T
    h_b[2, 2] = 1.0
    h_s = np.array([[-seg_t[0]], [-seg_t[1]], [0.0]])
    h_bias = np.array([[0.0], [0.0], [-seg_dt_s]])
    h_turn = np.array([[0.0], [0.0], [-seg_phi]])
    return e, h_a, h_b, h_s, h_bias, h_turn


def ground_odometry_error(
    pose_a: FloatArray,
    pose_b: FloatArray,
    steps: tuple[Odometry, ...],
    terrain: Terrain,
    scale: float = 1.0,
    bias: float = 0.0,
    turn_scale: float = 1.0,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`odometry_error` on terrain: the segment's along-ground steps integrated from
    ``pose_a`` with the ground motion step (:func:`~phalanx.models.motion.ground_motion_step`:
    horizontal step = along-ground step x cos(pitch) where each step starts, so the
    segment's translation depends on where ``pose_a`` lies on the map), heading
    ``+ dt (k w + b)`` per step; ``e = [R_a^T (t_b - t_end); wrap(theta_b - theta_end)]``
    (on level ground :func:`odometry_error`'s residual). Returns the residual and Jacobians
    of :func:`odometry_error`, chained through
    :func:`~phalanx.models.motion.ground_motion_jacobians` step by step."""
    rover = np.array([*pose_a, scale], dtype=float)
    # d[x, y, theta, s] / d[x_a, y_a, theta_a (world), s, b, k]
    jac = np.zeros((4, 6))
    jac[:4, :4] = np.eye(4)
    for o in steps:
        jac_f, _ = ground_motion_jacobians(rover, o.speed_mps, o.dt_s, terrain)
        rover = ground_motion_step(rover, o.speed_mps, o.turn_rate_radps, o.dt_s, terrain,
                                   turn_scale)
        rover[2] += o.dt_s * bias
        jac = jac_f @ jac
        jac[2, 4] += o.dt_s
        jac[2, 5] += o.dt_s * o.turn_rate_radps
    rt = _rot_t(pose_a[2])
    b = rt @ (pose_b[:2] - rover[:2])
    e = np.array([b[0], b[1], wrap_angle(pose_b[2] - rover[2])])
    d_end = -np.vstack([rt @ jac[:2], jac[2:3]])  # de / d[pose_a (world), s, b, k]
    d_end[0, 2] += b[1]  # R_a^T turning with theta_a
    d_end[1, 2] -= b[0]
    h_b = np.zeros((3, 3))
    h_b[:2, :2] = rt @ _rot_t(pose_b[2]).T
    h_b[2, 2] = 1.0
    return (e, d_end[:, :3] @ _body_to_world(pose_a[2]), h_b, d_end[:, 3:4], d_end[:, 4:5],
            d_end[:, 5:6])


def offset_error(
    pose: FloatArray, point: FloatArray, offset: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``R^T (p - t) - offset`` (2,) and its Jacobians (2, 3) w.r.t. the Pose2 tangent and
    (2, 2) w.r.t. the point."""
    rt = _rot_t(pose[2])
    b = rt @ (point - pose[:2])
    h_pose = np.array([[-1.0, 0.0, b[1]], [0.0, -1.0, -b[0]]])
    return b - offset, h_pose, rt


def calibrated_pose_range_error(
    pose: FloatArray, point: FloatArray, cal: FloatArray, offset: FloatArray, z: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(1 + e) ||t + R o - l|| + b - z`` (1,) from a keyframe pose through the body offset
    ``o`` (2,), and its Jacobians (1, 3) w.r.t. the Pose2 tangent, (1, 2) w.r.t. the point,
    (1, 2) w.r.t. ``cal = [b, e]``."""
    theta = float(pose[2])
    e, h_x, h_y, h_theta, n_x, n_y, d = _pose_range_row(
        float(pose[0]), float(pose[1]), math.cos(theta), math.sin(theta), float(offset[0]),
        float(offset[1]), float(point[0]), float(point[1]), float(cal[0]), float(cal[1]), z)
    return (np.array([e]), np.array([[h_x, h_y, h_theta]]), np.array([[n_x, n_y]]),
            np.array([[1.0, d]]))


def _pose_range_row(x: float, y: float, c: float, s: float, o_x: float, o_y: float,
                    l_x: float, l_y: float, bias_m: float, scale_error: float, z: float
                    ) -> tuple[float, float, float, float, float, float, float]:
    """:func:`calibrated_pose_range_error` in scalars (every linearization of iSAM2 and the
    final calls it per range), from the pose ``x, y`` and ``cos, sin`` of its heading: the
    residual, its gradient w.r.t. the Pose2 tangent (3) and the point (2), and ``d``."""
    predicted, j_x, j_y, d = _calibrated_range_scalars(
        x + c * o_x - s * o_y - l_x, y + s * o_x + c * o_y - l_y, bias_m,
        scale_error)  # from t + R o - l
    a, b = j_x * c + j_y * s, j_y * c - j_x * s  # the gradient through t + R o: j R
    return predicted - z, a, b, b * o_x - a * o_y, -j_x, -j_y, d


def _calibrated_range_scalars(d_x: float, d_y: float, bias_m: float, scale_error: float
                              ) -> tuple[float, float, float, float]:
    """The model's :func:`~phalanx.models.ranging.calibrated_range_jacobian` of one flat pair
    in scalars, bit for bit (a test holds it there), from ``p_a - p_b = (d_x, d_y)``: the
    predicted range ``(1 + e) d + b``, its gradient ``(j_x, j_y)`` w.r.t. ``p_a`` (minus
    that w.r.t. ``p_b``) and ``d`` (m). The NumPy form costs 8 us a call, this 1.5."""
    d = float(np.hypot(d_x, d_y))  # libm's hypot, as the model's (math.hypot rounds apart)
    gain = 1.0 + scale_error
    j_x, j_y = (gain * (d_x / d), gain * (d_y / d)) if d > 0.0 else (0.0, 0.0)
    return gain * d + bias_m, j_x, j_y, d


def calibrated_point_range_error(
    a: FloatArray, b: FloatArray, cal: FloatArray, z: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(1 + e) ||a - b|| + b0 - z`` (1,) between two points and its Jacobians (1, 2),
    (1, 2), (1, 2) w.r.t. ``a``, ``b``, ``cal = [b0, e]``."""
    predicted, jac = calibrated_range_jacobian(a, b, cal[0], cal[1])
    return np.array([predicted - z]), jac[None, :2], jac[None, 2:4], jac[None, 4:]


def lifted_range_error(
    q_a: FloatArray, j_a: FloatArray, q_b: FloatArray, j_b: FloatArray, cal: FloatArray,
    dz_offset_m: float, terrain: HeightField | None, z: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """3-D range residual between two antennas known by their horizontal positions
    ``q_a``, ``q_b`` (2,): the calibrated (``cal = [b, e]``) lifted range
    (:func:`~phalanx.models.ranging.lifted_range_jacobian`: heights from the map plus the
    known offset ``dz_offset_m``) minus ``z``. ``j_a`` (2, n_a), ``j_b`` (2, n_b) are the
    positions' Jacobians w.r.t. their variables (a node: the identity; a pose:
    :func:`_body_point_jacobian`). Returns the residual (1,) and its Jacobians (1, n_a),
    (1, n_b) and (1, 2) w.r.t. ``cal``."""
    d, g_a, g_b = lifted_range_jacobian(q_a, q_b, dz_offset_m, terrain)
    gain = 1.0 + float(cal[1])
    predicted = float(calibrated_range(float(d), float(cal[0]), float(cal[1])))
    return (np.array([predicted - z]), (gain * g_a @ j_a)[None, :],
            (gain * g_b @ j_b)[None, :], np.array([[1.0, float(d)]]))


class RangeMember(NamedTuple):
    """A range member with node heights as states: its antenna's horizontal position
    ``xy`` (2,), its ground height ``z_m`` and that height's gradient ``grad`` (2,) when the
    height is the map's (a rover; zeros without a map, where the rover's known height is in
    the range's ``dz_offset_m``), ``None`` when it is a state (a ``Point3`` node); ``jac``:
    the Jacobian of ``xy`` (2, n) w.r.t. the member's variable (a pose's tangent), or of
    ``(x, y, z)`` (3, 3) for a node with a height state."""

    xy: FloatArray
    z_m: float
    grad: FloatArray | None
    jac: FloatArray


def member_range_error(a: RangeMember, b: RangeMember, cal: FloatArray, dz_offset_m: float,
                       z: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """3-D range residual with node heights as states: the calibrated (``cal = [b, e]``)
    range of :func:`~phalanx.models.ranging.member_range_jacobian` between the members
    (:class:`RangeMember`; heights plus the known antenna offset ``dz_offset_m``) minus
    ``z``. Returns the residual (1,) and its Jacobians (1, n_a), (1, n_b) w.r.t. the
    members' variables and (1, 2) w.r.t. ``cal``."""
    d, jxy_a, jz_a, jxy_b, jz_b = member_range_jacobian(
        a.xy, a.z_m, b.xy, b.z_m, dz_offset_m, a.grad, b.grad)
    gain = 1.0 + float(cal[1])
    predicted = float(calibrated_range(float(d), float(cal[0]), float(cal[1])))
    return (np.array([predicted - z]), (gain * _member_row(a, jxy_a, jz_a))[None, :],
            (gain * _member_row(b, jxy_b, jz_b))[None, :], np.array([[1.0, float(d)]]))


def _member_row(m: RangeMember, jac_xy: FloatArray, jac_z: FloatArray) -> FloatArray:
    """The range's gradient w.r.t. member ``m``'s variable: through ``x, y`` (a map height
    moves with them) or ``x, y, z`` (a height state)."""
    if m.grad is not None:
        return jac_xy @ m.jac
    return np.r_[jac_xy, jac_z] @ m.jac


def _ground(terrain: HeightField | None, xy: FloatArray) -> tuple[float, FloatArray]:
    """The map's height (m) at ``xy`` (2,) and its gradient (2,); 0 and zeros without a
    map (a 3-D recording: the rover's known height is in the range's offset)."""
    if terrain is None:
        return 0.0, np.zeros(2)
    return float(terrain.height(xy)), np.asarray(terrain.gradient(xy), dtype=float)


def _height_member(values: gtsam.Values, key: int, offset: FloatArray | None,
                   terrain: HeightField | None) -> RangeMember:
    """:class:`RangeMember` of a ``Point3`` node (``offset`` None) or of a keyframe pose
    through the body offset since it (its height the map's)."""
    if offset is None:
        v = np.asarray(values.atPoint3(key), dtype=float)
        return RangeMember(v[:2], float(v[2]), None, np.eye(3))
    xy, jac = _body_point_jacobian(_vec(values.atPose2(key)), offset)
    return RangeMember(xy, *_ground(terrain, xy), jac)


def _height_range_factor(
    noise: Any, keys: list[int], z: float, offsets: tuple[FloatArray | None, FloatArray | None],
    dz_offset_m: float, terrain: HeightField | None,
) -> gtsam.CustomFactor:
    """:func:`member_range_error` between the members of keys ``[a, b]`` or ``[a, b, c0]``
    (``offsets`` as :func:`_lifted_range_factor`'s)."""

    def residual(values: gtsam.Values, ks: list[int], cal: FloatArray) -> tuple:
        return member_range_error(_height_member(values, ks[0], offsets[0], terrain),
                                  _height_member(values, ks[1], offsets[1], terrain), cal,
                                  dz_offset_m, z)

    return _two_member_factor(noise, keys, residual)


def _member_xy(values: gtsam.Values, key: int, offset: FloatArray | None
               ) -> tuple[FloatArray, FloatArray]:
    """A range member's antenna position (2,) and its Jacobian w.r.t. its variable: a node
    (``offset`` None) or a keyframe pose through the body offset since it."""
    if offset is None:
        return np.asarray(values.atPoint2(key), dtype=float), np.eye(2)
    return _body_point_jacobian(_vec(values.atPose2(key)), offset)


def _lifted_range_factor(
    noise: Any, keys: list[int], z: float, offsets: tuple[FloatArray | None, FloatArray | None],
    dz_offset_m: float, terrain: HeightField | None,
) -> gtsam.CustomFactor:
    """A 3-D range (:func:`lifted_range_error`) between the members of keys ``[a, b]`` or
    ``[a, b, c0]`` (range calibration); ``offsets``: each member's body offset if it is a
    keyframe pose, ``None`` if it is a node."""

    def residual(values: gtsam.Values, ks: list[int], cal: FloatArray) -> tuple:
        q_a, j_a = _member_xy(values, ks[0], offsets[0])
        q_b, j_b = _member_xy(values, ks[1], offsets[1])
        return lifted_range_error(q_a, j_a, q_b, j_b, cal, dz_offset_m, terrain, z)

    return _two_member_factor(noise, keys, residual)


def _two_member_factor(noise: Any, keys: list[int], residual: Any) -> gtsam.CustomFactor:
    """A range factor on keys ``[a, b]`` or ``[a, b, c0]`` (range calibration; zeros
    without): ``residual(values, keys, cal)`` gives the residual (1,) and its Jacobians
    w.r.t. ``a``, ``b`` and ``cal``."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> FloatArray:
        ks = this.keys()
        cal = values.atVector(ks[2]) if len(ks) == 3 else np.zeros(2)
        e, h_a, h_b, h_c = residual(values, ks, cal)
        if jac is not None:
            jac[0], jac[1] = h_a, h_b
            if len(ks) == 3:
                jac[2] = h_c
        return e

    return gtsam.CustomFactor(noise, keys, error)


def _body_point_jacobian(pose: FloatArray, offset: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The world point ``t + R o`` (2,) of the body offset ``o`` of ``pose`` and its Jacobian
    (2, 3) w.r.t. GTSAM's Pose2 tangent (retract ``p * Expmap(delta)``)."""
    r = _rot_t(pose[2]).T
    return pose[:2] + r @ offset, np.column_stack([r, r @ np.array([-offset[1], offset[0]])])


def pose_pose_range_error(
    pose_a: FloatArray, offset_a: FloatArray, pose_b: FloatArray, offset_b: FloatArray,
    cal: FloatArray, z: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Rover-to-rover range residual: the calibrated range
    (:func:`~phalanx.models.ranging.calibrated_range_jacobian`, ``cal = [b, e]``) between the
    points ``t + R o`` of two keyframe poses (3,) through their body offsets (2,) (the
    dead reckoning since each keyframe), minus ``z``; and its Jacobians (1, 3), (1, 3)
    w.r.t. the Pose2 tangents and (1, 2) w.r.t. ``cal``."""
    q_a, j_a = _body_point_jacobian(pose_a, offset_a)
    q_b, j_b = _body_point_jacobian(pose_b, offset_b)
    predicted, jac = calibrated_range_jacobian(q_a, q_b, float(cal[0]), float(cal[1]))
    return (np.array([predicted - z]), (jac[:2] @ j_a)[None, :], (jac[2:4] @ j_b)[None, :],
            jac[4:][None, :])


def _pose_pose_range_factor(
    noise: Any, keys: list[int], z: float, offset_a: FloatArray, offset_b: FloatArray
) -> gtsam.CustomFactor:
    """Keys ``[pose_a, pose_b]`` or ``[pose_a, pose_b, c0]`` (range calibration)."""

    def residual(values: gtsam.Values, ks: list[int], cal: FloatArray) -> tuple:
        return pose_pose_range_error(_vec(values.atPose2(ks[0])), offset_a,
                                     _vec(values.atPose2(ks[1])), offset_b, cal, z)

    return _two_member_factor(noise, keys, residual)


def _builtin_pose_pose_range_factor(
    noise: Any, keys: list[int], z: float, offset_a: FloatArray, offset_b: FloatArray
) -> Any:
    """:func:`pose_pose_range_error` without calibration as GTSAM's own C++ factor, for a
    pair of which at most one member has moved since its keyframe (the usual case: a
    keyframe at every step of 0.5 s or more): ``RangeFactorPose2`` between the keyframes,
    or ``RangeFactorWithTransformPose2`` through the moved member's body offset (GTSAM puts
    the transform on the first key). A Python factor costs a call into Python at every
    linearization; these cost none."""
    if np.any(offset_b):
        keys, offset_a = [keys[1], keys[0]], offset_b
    if not np.any(offset_a):
        return gtsam.RangeFactorPose2(keys[0], keys[1], z, noise)
    return gtsam.RangeFactorWithTransformPose2(keys[0], keys[1], z, noise,
                                               gtsam.Pose2(offset_a[0], offset_a[1], 0.0))


def _calibrated_range_factor(
    noise: Any, keys: list[int], z: float, offset: FloatArray | None
) -> gtsam.CustomFactor:
    """Keys ``[pose, point, c0]`` (``offset`` given) or ``[point, point, c0]``."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> FloatArray:
        ks = this.keys()
        cal = values.atVector(ks[2])
        if offset is not None:
            pose = values.atPose2(ks[0])
            e, h1, h2, hc = calibrated_pose_range_error(
                (pose.x(), pose.y(), pose.theta()), values.atPoint2(ks[1]), cal, offset, z)
        else:
            e, h1, h2, hc = calibrated_point_range_error(
                values.atPoint2(ks[0]), values.atPoint2(ks[1]), cal, z)
        if jac is not None:
            jac[0], jac[1], jac[2] = h1, h2, hc
        return e

    return gtsam.CustomFactor(noise, keys, error)


class _RangeRow(NamedTuple):
    """One calibrated range from a keyframe pose to a node: the node's key, the range (m)
    and the antenna's body offset from the keyframe (m)."""

    node: int
    z: float
    o_x: float
    o_y: float


def _calibrated_range_block(noise: Any, pose: int, rows: list[_RangeRow]) -> gtsam.CustomFactor:
    """The calibrated ranges from one keyframe pose (:func:`calibrated_pose_range_error`,
    each through its own body offset) as one factor of one row each, on keys ``[pose,
    nodes in order of first range, c0]``: one Python call per linearization for them all.
    ``noise`` (``len(rows)`` rows) weights each row alone (a robust kernel's ``Scalar``
    reweighting), so the linearization is the per-range factors' stacked and the error
    their sum (GTSAM takes a ``Scalar`` kernel's loss row by row)."""
    nodes = list(dict.fromkeys(row.node for row in rows))
    slot = [nodes.index(row.node) for row in rows]
    m = len(rows)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> FloatArray:
        p = values.atPose2(pose)
        x, y, theta = p.x(), p.y(), p.theta()
        c, s = math.cos(theta), math.sin(theta)
        bias_m, scale_error = values.atVector(CALIBRATION_KEY).tolist()
        at = [values.atPoint2(key).tolist() for key in nodes]
        out = [_pose_range_row(x, y, c, s, r.o_x, r.o_y, *at[j], bias_m, scale_error, r.z)
               for r, j in zip(rows, slot, strict=True)]
        if jac is not None:
            jac[0] = np.array([r[1:4] for r in out])
            for j in range(len(nodes)):
                h = np.zeros((m, 2))
                for i, k in enumerate(slot):
                    if k == j:
                        h[i] = out[i][4:6]
                jac[1 + j] = h
            jac[1 + len(nodes)] = np.array([[1.0, r[6]] for r in out])
        return np.array([r[0] for r in out])

    return gtsam.CustomFactor(noise, [pose, *nodes, CALIBRATION_KEY], error)


def _vec(p: gtsam.Pose2) -> FloatArray:
    return np.array([p.x(), p.y(), p.theta()])


def _body_to_world(theta: float) -> FloatArray:
    """(3, 3) map from GTSAM's Pose2 tangent to world ``dx, dy, dtheta``."""
    t = np.eye(3)
    t[:2, :2] = _rot_t(theta).T
    return t


def _odometry_factor(
    noise: Any, keys: list[int], seg_t: FloatArray, seg_phi: float, seg_dt_s: float,
    params: tuple[str, ...], ground: tuple[tuple[Odometry, ...], Terrain] | None = None,
) -> gtsam.CustomFactor:
    """Keys: ``x_a, x_b`` then one per name in ``params`` (``"scale"``, ``"bias"``,
    ``"turn"``, in that order: the keyframe's odometry parameters). On terrain ``ground``
    is the segment's steps and the map (:func:`ground_odometry_error`)."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> FloatArray:
        ks = this.keys()
        pa = _vec(values.atPose2(ks[0]))
        pb = _vec(values.atPose2(ks[1]))
        par = {name: float(values.atVector(ks[2 + i])[0]) for i, name in enumerate(params)}
        if ground is None:
            e, h_a, h_b, h_s, h_bias, h_turn = odometry_error(
                pa, pb, par.get("scale", 1.0), seg_t, seg_phi, par.get("bias", 0.0), seg_dt_s,
                par.get("turn", 1.0))
        else:
            e, h_a, h_b, h_s, h_bias, h_turn = ground_odometry_error(
                pa, pb, *ground, par.get("scale", 1.0), par.get("bias", 0.0),
                par.get("turn", 1.0))
        if jac is not None:
            jac[0] = h_a
            jac[1] = h_b
            h = {"scale": h_s, "bias": h_bias, "turn": h_turn}
            for i, name in enumerate(params):
                jac[2 + i] = h[name]
        return e

    return gtsam.CustomFactor(noise, keys, error)


def ground_launch_error(
    pose: FloatArray, point: FloatArray, range_m: float, azimuth_rad: float,
    terrain: Terrain | None, mode: str, elevation_rad: float, ground_z_m: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """A launch over the map: ``point - L(pose)`` (2,) with ``L`` the landing of
    :func:`~phalanx.models.deployment.terrain_landing_jacobians` for the target ``range_m``,
    ``azimuth_rad``; its Jacobians w.r.t. the pose (2, 3) in GTSAM's Pose2 tangent (the
    world ones ``dL/d(x, y)`` turned by the pose's rotation, ``dL/d heading``, negated) and
    the point (the identity), and ``J_l`` (2, 2), the landing's Jacobian w.r.t. ``(range,
    azimuth)`` that carries the launch noise to the landing point.

    A ``point`` (3,) has a height state: the residual gains ``z - h(L)``, the landing's
    height, with its Jacobians chained through the landing (``grad h(L) dL``; (3, 3),
    (3, 3), (3, 2)). ``terrain`` ``None`` (a 3-D recording without a map): the level-ground
    landing (:func:`~phalanx.models.deployment.landing_point`) at height ``ground_z_m``."""
    if terrain is None:
        land = landing_point(pose, range_m, azimuth_rad)
        jac_world, jac_l = landing_jacobians(pose, range_m, azimuth_rad)
        h_pose = -jac_world @ _body_to_world(pose[2])
    else:
        land, jac_xy, jac_bearing, jac_range = terrain_landing_jacobians(
            np.asarray(pose[:2], dtype=float), float(pose[2]) + azimuth_rad, range_m, terrain,
            mode, elevation_rad)
        h_pose = -np.column_stack([jac_xy @ _rot_t(pose[2]).T, jac_bearing])
        jac_l = np.column_stack([jac_range, jac_bearing])
    point = np.asarray(point, dtype=float)
    if point.shape[0] == 2:
        return point - land, h_pose, np.eye(2), jac_l
    z, grad = (ground_z_m, np.zeros(2)) if terrain is None else _ground(terrain, land)
    lift = np.vstack([np.eye(2), grad[None, :]])  # d(x, y, h(L)) / dL
    return np.r_[point[:2] - land, point[2] - z], lift @ h_pose, np.eye(3), lift @ jac_l


def _landing_covariance(jac_l: FloatArray, event: NodeLaunched) -> FloatArray:
    """The launch noise (range, azimuth; floored at ``_MIN_SIGMA``) carried to the landing
    point through ``jac_l`` ((2, 2), or (3, 2) with the landing's height row)."""
    var = np.array([max(event.sigma_range_m, _MIN_SIGMA), max(event.sigma_azimuth_rad,
                                                              _MIN_SIGMA)]) ** 2
    return jac_l @ np.diag(var) @ jac_l.T


def _ground_launch_factor(noise: Any, pose: int, point: int, event: NodeLaunched,
                          setup: EstimatorSetup, ground_z_m: float = 0.0
                          ) -> gtsam.CustomFactor:
    """The launch factor :func:`ground_launch_error` on ``(pose, point)`` (a ``Point2``, or
    a ``Point3`` with a height state; ``ground_z_m``: the height without a map)."""
    terrain = setup.terrain
    at = gtsam.Values.atPoint3 if noise.dim() == 3 else gtsam.Values.atPoint2

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> FloatArray:
        e, h_pose, h_point, _ = ground_launch_error(
            _vec(values.atPose2(this.keys()[0])), at(values, this.keys()[1]),
            event.range_m, event.azimuth_rad, terrain, setup.launch_mode,
            setup.launch_elevation_rad, ground_z_m)
        if jac is not None:
            jac[0] = h_pose
            jac[1] = h_point
        return e

    return gtsam.CustomFactor(noise, [pose, point], error)


def _offset_factor(noise: Any, pose: int, point: int, offset: FloatArray) -> gtsam.CustomFactor:
    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> FloatArray:
        e, h_pose, h_point = offset_error(
            _vec(values.atPose2(this.keys()[0])), values.atPoint2(this.keys()[1]), offset
        )
        if jac is not None:
            jac[0] = h_pose
            jac[1] = h_point
        return e

    return gtsam.CustomFactor(noise, [pose, point], error)


def _segment_cov_step(cov: FloatArray, a: float, b: float, c: float, s: float,
                      var_along: float, var_heading: float, var_lat: float) -> FloatArray:
    """``F cov F^T + G Q G^T + var_lat l l^T`` of one dead-reckoning step, written out in
    scalars (the 3 x 3 matrix products cost more than the rest of the step): ``F`` the
    identity with ``F[0, 2] = a``, ``F[1, 2] = b``; ``var_along`` along the heading ``(c, s)``,
    ``var_heading`` on the heading, ``var_lat`` across it (``l = (-s, c, 0)``)."""
    (p00, p01, p02), (_, p11, p12), (_, _, p22) = cov.tolist()
    q02, q12 = p02 + a * p22, p12 + b * p22
    m00 = p00 + a * p02 + a * q02 + var_along * c * c + var_lat * s * s
    m01 = p01 + a * p12 + b * q02 + (var_along - var_lat) * c * s
    m11 = p11 + b * p12 + b * q12 + var_along * s * s + var_lat * c * c
    return np.array([[m00, m01, q02], [m01, m11, q12], [q02, q12, p22 + var_heading]])


@dataclass
class _Segment:
    """Dead reckoning since the last keyframe, in its frame (nominal scale)."""

    t: FloatArray = field(default_factory=lambda: np.zeros(2))
    phi: float = 0.0
    cov: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    steps: int = 0
    dt_s: float = 0.0
    odometry: list[Odometry] = field(default_factory=list)
    """The segment's steps (on terrain, where :func:`ground_odometry_error` integrates them
    again from the keyframe at every linearization)."""

    def advance(self, o: Odometry, var_v: float, var_w: float, var_lat: float,
                cos_pitch: float | None = None) -> None:
        """One step; on terrain ``cos_pitch`` is the horizontal share of the along-ground
        step at the current estimate (:func:`~phalanx.models.motion.ground_cos_pitch`)."""
        dist = o.dt_s * o.speed_mps
        if cos_pitch is not None:  # the horizontal share of the step and of its noise
            dist *= cos_pitch
            var_v *= cos_pitch**2
            self.odometry.append(o)
        c, s = math.cos(self.phi), math.sin(self.phi)
        self.cov = _segment_cov_step(self.cov, -dist * s, dist * c, c, s,
                                     var_v * o.dt_s**2, var_w * o.dt_s**2, var_lat)
        self.t = self.t + dist * np.array([c, s])
        self.phi += o.dt_s * o.turn_rate_radps
        self.steps += 1
        self.dt_s += o.dt_s


def constant_bias(setup: EstimatorSetup) -> bool:
    """Whether ``setup``'s gyro bias is an unknown constant (a prior, no random walk: a
    recording with no initial standstill to measure it on), the smoothers' default for a bias
    state (``gyro_bias_state = "auto"``). A bias that walks (the simulator's gyro) is left to
    the white turn-rate noise matched to cover it; nothing covers a constant one, whose
    heading error grows with time (0.0065 rad/s on Plaza 2 is 0.4 rad a minute)."""
    return setup.sigma_gyro_bias_radps > 0.0 and setup.sigma_gyro_bias_walk_radps == 0.0


def _start_priors(setup: EstimatorSetup) -> list[tuple[FloatArray, FloatArray]]:
    """Each rover's start pose (3,) and its world-frame covariance (3, 3).

    The smoothers put one prior on each rover's first pose, so a team's joint start
    covariance must be block-diagonal (as the simulator's ``start = "prior"`` makes it)."""
    poses = setup.start_poses()
    cov = np.asarray(setup.initial_cov, dtype=float)
    if poses.shape[0] == 1:
        return [(poses[0], cov[:3, :3])]
    blocks = [cov[3 * r:3 * r + 3, 3 * r:3 * r + 3] for r in range(poses.shape[0])]
    off = cov.copy()
    for r in range(poses.shape[0]):
        off[3 * r:3 * r + 3, 3 * r:3 * r + 3] = 0.0
    if np.any(off != 0.0):
        raise ConfigError("the smoothers take an independent start prior per rover: the "
                          "team's start covariance must be block-diagonal")
    return list(zip(poses, blocks, strict=True))


@dataclass
class _Chain:
    """One rover's keyframe chain: its last keyframe, the keyframe steps and the dead
    reckoning since the last one."""

    rover: int
    kf_step: int = 0
    keyframes: list[int] = field(default_factory=lambda: [0])
    segment: _Segment = field(default_factory=_Segment)
    _key: tuple[int, int] = (-1, 0)
    """The keyframe step and key last asked for (asked for many times per step)."""

    @property
    def kf_key(self) -> int:
        if self._key[0] != self.kf_step:
            self._key = (self.kf_step, pose_key(self.kf_step, self.rover))
        return self._key[1]


class FactorGraphEstimator(Estimator):
    """Builds the factor graph from events; subclasses decide when and how to solve.

    A team is one graph: a keyframe chain per rover (:class:`_Chain`, keys
    :func:`pose_key` ``(k, rover)``), the shared nodes, and rover-to-rover range factors
    (:func:`pose_pose_range_error`) between the rovers' chains. One rover is the team of
    one (the same keys and factors as before teams)."""

    name: ClassVar[str] = "factor_graph"
    options_model: ClassVar[type[StrictModel]] = FactorGraphOptions
    supports_team: ClassVar[bool] = True
    supports_3d: ClassVar[bool] = True
    online_gate: ClassVar[bool] = True
    """Gate each range when it arrives (iSAM2); the batch gates after optimizing instead."""
    chain_by_default: ClassVar[bool] = True
    """``odometry_parameters = "auto"``: the scale and the turn scale as a chain of one
    variable per keyframe (iSAM2: an update's cost then does not grow with the run) or one
    variable for the whole run (the batch: a chain would double its variables and slow
    every LM iteration; the gyro bias, a random walk, is a chain in both)."""

    def __init__(self, setup: EstimatorSetup) -> None:
        super().__init__(setup)
        o = self.options
        self.with_scale = setup.odometry_scale == "state"
        self.with_bias = (o.gyro_bias_state and setup.has_gyro_bias
                          if isinstance(o.gyro_bias_state, bool) else constant_bias(setup))
        self.terrain = setup.terrain
        """The map on terrain (ground odometry, 3-D ranges, launches along the ground)."""
        check_node_height(self.name, o.node_height, setup)
        self.node_width = 3 if o.node_height == "state" else 2
        """Node variables: ``Point2`` (height the map's) or ``Point3`` (a height state)."""
        self.step = 0
        self.chains = [_Chain(r) for r in range(setup.n_rovers)]
        self.nodes: list[int] = []
        self.pair_buffer: dict[tuple[int, int], list[float]] = {}
        self.new_factors = gtsam.NonlinearFactorGraph()
        self.new_values = gtsam.Values()
        self._variances: tuple[Odometry | None, tuple[float, float]] = (None, (0.0, 0.0))
        """The last odometry step and its input variances (:meth:`_step_variances`)."""
        self._variance_table: FloatArray | None = None
        self._sigma_range = 0.2
        self._kernel, self._range_k = o.kernel
        self._noise_of: dict[tuple[float, int], Any] = {}
        self.range_log: list[tuple[Any, float, int]] = []
        """Every range factor added, with its sigma and the ranges it stands for."""
        # the odometry parameters, one variable per keyframe each (a chain, so that the cost
        # of an update does not grow with the run): name, key, prior mean and std
        self.params: list[tuple[str, Any, float, float]] = []
        if self.with_scale:
            self.params.append(("scale", scale_key, 1.0, max(setup.sigma_odometry_scale,
                                                             _MIN_SIGMA)))
        if self.with_bias:
            self.params.append(("bias", bias_key, 0.0, max(setup.sigma_gyro_bias_radps, 1e-12)))
        if setup.sigma_turn_scale > 0.0:
            self.params.append(("turn", turn_key, 1.0, setup.sigma_turn_scale))
        for rover, (pose0, cov_w) in enumerate(_start_priors(setup)):
            t = _body_to_world(pose0[2]).T
            cov_b = t @ cov_w @ t.T + _MIN_SIGMA**2 * np.eye(3)
            self._add(gtsam.PriorFactorPose2(pose_key(0, rover), gtsam.Pose2(*pose0),
                                             gtsam.noiseModel.Gaussian.Covariance(cov_b)))
            self.new_values.insert(pose_key(0, rover), gtsam.Pose2(*pose0))
            for _, key, mean, sigma in self.params:
                self._add(gtsam.PriorFactorVector(
                    key(0, rover), np.array([mean]), gtsam.noiseModel.Isotropic.Sigma(1, sigma)))
                self.new_values.insert(key(0, rover), np.array([mean]))
        self._param_key_of = {name: key for name, key, _, _ in self.params}
        chain = o.odometry_parameters
        self.chain_parameters = (self.chain_by_default if chain == "auto"
                                 else chain == "chain")
        if o.calibrate_range:
            self._add(gtsam.PriorFactorVector(
                CALIBRATION_KEY, np.zeros(2), gtsam.noiseModel.Diagonal.Sigmas(
                    np.array([o.sigma_range_bias_m, o.sigma_range_scale]))))
            self.new_values.insert(CALIBRATION_KEY, np.zeros(2))

    # --- rover 0's chain under the names of the single-rover smoother ----------------
    @property
    def kf_step(self) -> int:
        return self.chains[0].kf_step

    @property
    def keyframes(self) -> list[int]:
        return self.chains[0].keyframes

    @property
    def segment(self) -> _Segment:
        return self.chains[0].segment

    @property
    def kf_key(self) -> int:
        return self.chains[0].kf_key

    # --- what subclasses provide ----------------------------------------------------
    def pose_value(self, key: int) -> gtsam.Pose2:
        """Current estimate of a keyframe pose."""
        raise NotImplementedError

    def point_value(self, key: int) -> FloatArray:
        """Current estimate of a node position (2,); with a height state ``x, y, z`` (3,)."""
        raise NotImplementedError

    def _point(self, values: gtsam.Values, key: int) -> FloatArray:
        """A node's position in ``values``: (2,), or (3,) with a height state."""
        if self.node_width == 3:
            return np.asarray(values.atPoint3(key), dtype=float)
        return np.asarray(values.atPoint2(key))

    def vector_value(self, key: int, index: int = 0) -> float:
        """Current estimate of entry ``index`` of a vector variable (scale, bias, calibration)."""
        raise NotImplementedError

    def param_value(self, name: str, values: gtsam.Values | None = None, rover: int = 0
                    ) -> float:
        """Current estimate of an odometry parameter of rover ``rover`` at its last keyframe
        (``"scale"``, ``"bias"``, ``"turn"``; 1, 0, 1 where it is not a variable), from
        ``values`` or the solver."""
        key = self._param_key_of.get(name)
        if key is None:
            return 0.0 if name == "bias" else 1.0
        k = key(self._param_step(name, rover), rover)
        if values is not None:
            return float(values.atVector(k)[0])
        return self.vector_value(k)

    def _param_step(self, name: str, rover: int = 0) -> int:
        """Keyframe index of rover ``rover``'s current variable of parameter ``name``."""
        return self.chains[rover].kf_step if self.chain_parameters or name == "bias" else 0

    def scale_value(self, rover: int = 0) -> float:
        """Current odometry-scale estimate of rover ``rover`` (1 without the scale variable)."""
        return self.param_value("scale", rover=rover)

    def param_keys(self, rover: int = 0) -> list[int]:
        """Keys of rover ``rover``'s last keyframe's odometry parameters, in the EKF's column
        order."""
        return [key(self._param_step(name, rover), rover) for name, key, _, _ in self.params]

    def marginal_xy(self, key: int) -> FloatArray | None:
        """(2, 2) world-frame position marginal of a variable; ``None``: no gating."""
        return None

    # --- graph building -------------------------------------------------------------
    def _add(self, factor: Any) -> None:
        self.new_factors.add(factor)

    def _range_noise(self, sigma_m: float, rows: int = 1) -> Any:
        """The range noise model of ``sigma_m`` for a factor of ``rows`` ranges, the robust
        kernel weighting each alone (one per sigma and size: a recording's ranges share
        theirs, and GTSAM's noise models are immutable)."""
        if (sigma_m, rows) not in self._noise_of:
            base = gtsam.noiseModel.Isotropic.Sigma(rows, max(sigma_m, _MIN_SIGMA))
            m_est = gtsam.noiseModel.mEstimator
            scheme = m_est.Base.ReweightScheme.Block if rows == 1 else (
                m_est.Base.ReweightScheme.Scalar)
            if self._kernel == "huber":
                base = gtsam.noiseModel.Robust.Create(m_est.Huber.Create(self._range_k, scheme),
                                                      base)
            elif self._kernel == "tukey":
                base = gtsam.noiseModel.Robust.Create(m_est.Tukey.Create(self._range_k, scheme),
                                                      base)
            self._noise_of[sigma_m, rows] = base
        return self._noise_of[sigma_m, rows]

    def _segment_offset(self, values: gtsam.Values | None = None, rover: int = 0
                        ) -> gtsam.Pose2:
        """Rover ``rover``'s segment since its last keyframe under the current odometry
        parameters."""
        seg = self.chains[rover].segment
        s, k, bias = self._params_now(rover, values)
        return gtsam.Pose2(s * seg.t[0], s * seg.t[1], k * seg.phi + seg.dt_s * bias)

    def _params_now(self, rover: int, values: gtsam.Values | None = None
                    ) -> tuple[float, float, float]:
        """Rover ``rover``'s odometry scale, turn scale and gyro bias at its last keyframe
        (:meth:`param_value`)."""
        return (self.param_value("scale", values, rover), self.param_value("turn", values, rover),
                self.param_value("bias", values, rover))

    def _current_pose(self, rover: int = 0) -> gtsam.Pose2:
        """Estimate of rover ``rover`` now: its last keyframe composed with the scaled
        segment."""
        return self.pose_value(self.chains[rover].kf_key).compose(
            self._segment_offset(rover=rover))

    def _new_keyframe(self, rover: int = 0) -> None:
        chain = self.chains[rover]
        seg = chain.segment
        if seg.steps == 0:
            return
        guess = self._current_pose(rover)
        key = pose_key(self.step, rover)
        self.new_values.insert(key, guess)
        keys = [chain.kf_key, key, *self.param_keys(rover)]
        for name, pkey, _, _ in self.params:
            if not (self.chain_parameters or name == "bias"):
                continue  # one variable for the run
            self.new_values.insert(pkey(self.step, rover),
                                   np.array([self.param_value(name, rover=rover)]))
            if name == "bias":
                walk = self._bias_walk_sigma(seg.steps, seg.dt_s)
            else:
                walk = self.options.parameter_walk_per_sqrt_s * math.sqrt(max(seg.dt_s, 1e-9))
            self._add(gtsam.BetweenFactorVector(
                pkey(chain.kf_step, rover), pkey(self.step, rover), np.array([0.0]),
                gtsam.noiseModel.Isotropic.Sigma(1, walk)))
        noise = gtsam.noiseModel.Gaussian.Covariance(seg.cov)
        ground = None if self.terrain is None else (tuple(seg.odometry), self.terrain)
        self._add(_odometry_factor(noise, keys, seg.t.copy(), seg.phi, seg.dt_s,
                                   tuple(name for name, _, _, _ in self.params), ground))
        chain.kf_step = self.step
        chain.keyframes.append(self.step)
        chain.segment = _Segment()

    def _bias_walk_sigma(self, steps: int, dt_s: float) -> float:
        """Std of the gyro bias's random walk over ``steps`` steps of ``dt_s`` seconds in
        all: the setup's walk, or for a constant bias (a prior and no walk) the chain's
        ``constant_bias_walk_radps_per_sqrt_s`` (a chain of variables held exactly equal
        leaves GTSAM's elimination indeterminate)."""
        walk = self.setup.sigma_gyro_bias_walk_radps
        if walk > 0.0:
            return max(walk * math.sqrt(steps), 1e-12)
        return self.options.constant_bias_walk_radps_per_sqrt_s * math.sqrt(max(dt_s, 1e-9))

    def predict(self, event: Odometry) -> None:
        self._end_of_step()
        var_v, var_w = self._step_variances(event)
        self.step += 1
        # a floor keeps the factor full rank at a standstill (no heading noise there)
        floor = (self.options.min_step_heading_sigma_rad / event.dt_s) ** 2
        seg = self.chains[event.rover].segment
        cos_pitch = None
        if self.terrain is not None:  # the step's horizontal share where the rover is now
            now = _vec(self._current_pose(event.rover))
            cos_pitch = float(ground_cos_pitch(self.terrain, now[:2], now[2])[0])
        seg.advance(event, float(var_v), max(float(var_w), floor),
                    self.options.lateral_sigma_m**2, cos_pitch)
        if seg.steps >= self.options.pose_every and seg.dt_s >= self.options.keyframe_s - 1e-9:
            self._new_keyframe(event.rover)
        if self.step % self.options.node_range_window == 0:
            self._flush_pairs()

    def _step_variances(self, event: Odometry) -> tuple[float, float]:
        """The speed and turn-rate noise variances of an odometry step
        (:meth:`EstimatorSetup.input_variances`), computed once per step (iSAM2's covariance
        propagation asks for them too)."""
        if self._variances[0] is not event:
            table, row = self._variance_table, self.step
            if table is not None and row < table.shape[0] and (
                    table[row, :4].tolist() == [event.t_s, event.dt_s, event.speed_mps,
                                                event.turn_rate_radps]):
                var_v, var_w = table[row, 4:].tolist()
            else:  # not the stream :meth:`run` was given (a replay): this step alone
                var_v, var_w = self.setup.input_variances(
                    event.speed_mps, event.turn_rate_radps, event.dt_s, self.with_bias,
                    event.rover)
            self._variances = (event, (float(var_v), float(var_w)))
        return self._variances[1]

    def run(self, stream: EventStream) -> EstimatorOutput:
        """The base driver, with every step's input variances computed at once (the same
        numbers: the formula is elementwise)."""
        od = stream.odometry
        variances = np.zeros((od.shape[0], 2))
        for rover in np.unique(stream.odometry_rover):
            rows = stream.odometry_rover == rover
            var_v, var_w = self.setup.input_variances(od[rows, 2], od[rows, 3], od[rows, 1],
                                                      self.with_bias, int(rover))
            variances[rows] = np.column_stack([var_v, var_w])
        self._variance_table = np.column_stack([od, variances])
        """Per odometry row of the stream: ``t_s, dt_s, speed, turn rate, var_v, var_w``."""
        return super().run(stream)

    def _end_of_step(self) -> None:
        """Hook: called before each odometry step and at the end (flush to the solver)."""

    def _check_new_node(self, node: int) -> None:
        if node in self.nodes:
            raise ValueError(f"node {node} deployed twice")
        self.nodes.append(node)

    def add_launched_node(self, event: NodeLaunched) -> None:
        self._check_new_node(event.node)
        self._new_keyframe(event.rover)
        pose = self._current_pose(event.rover)
        launch_key = self.chains[event.rover].kf_key
        key = node_key(event.node)
        terrain = self.setup.terrain
        if self.node_width == 3:
            self._add_launched_node_3d(event, launch_key, _vec(pose))
            return
        if terrain is not None and event.range_m > 0.0:
            # over the map: the landing with its Jacobian w.r.t. the pose, the launch noise
            # carried to the landing point at this pose estimate
            land, _, _, jac_l = ground_launch_error(
                _vec(pose), np.zeros(2), event.range_m, event.azimuth_rad, terrain,
                self.setup.launch_mode, self.setup.launch_elevation_rad)
            cov = _landing_covariance(jac_l, event)
            self.new_values.insert(key, gtsam.Point2(*(-land)))
            self._add(_ground_launch_factor(gtsam.noiseModel.Gaussian.Covariance(cov),
                                            launch_key, key, event, self.setup))
            return
        rho, beta = event.range_m, event.azimuth_rad
        guess = gtsam.Point2(*landing_point(_vec(pose), rho, beta))
        self.new_values.insert(key, guess)
        if event.range_m > 0.0:
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([
                max(event.sigma_azimuth_rad, _MIN_SIGMA), max(event.sigma_range_m, _MIN_SIGMA)]))
            self._add(gtsam.BearingRangeFactor2D(
                launch_key, key, gtsam.Rot2(event.azimuth_rad), event.range_m, noise))
        else:
            noise = gtsam.noiseModel.Isotropic.Sigma(2, self.options.drop_sigma_m)
            self._add(_offset_factor(noise, launch_key, key, np.zeros(2)))

    def _add_launched_node_3d(self, event: NodeLaunched, launch_key: int, pose: FloatArray
                              ) -> None:
        """A launch or drop of a node with a height state (a ``Point3``): the launch factor
        :func:`ground_launch_error` with the height (the landing's, or without a map the
        rover's known height at this step), its noise the launch's carried to the landing
        (a drop: ``drop_sigma_m``) lifted through the ground's gradient there, plus
        ``sigma_node_height_m^2`` on the height, as the EKF's launch."""
        z_rover = 0.0 if self.terrain is not None else ground_height(
            self.setup, pose[:2], self.steps_seen)[0]
        e, _, _, jac_l = ground_launch_error(
            pose, np.zeros(3), event.range_m, event.azimuth_rad, self.terrain,
            self.setup.launch_mode, self.setup.launch_elevation_rad, z_rover)
        guess = -e  # the landing point and its height
        if event.range_m > 0.0:
            cov = _landing_covariance(jac_l, event)
        else:  # a drop at the rover
            lift = np.vstack([np.eye(2), _ground(self.terrain, guess[:2])[1][None, :]])
            cov = self.options.drop_sigma_m**2 * lift @ lift.T
        cov[2, 2] += self.options.sigma_node_height_m**2
        self.new_values.insert(node_key(event.node), gtsam.Point3(*guess))
        self._add(_ground_launch_factor(gtsam.noiseModel.Gaussian.Covariance(cov), launch_key,
                                        node_key(event.node), event, self.setup, z_rover))

    def add_node_prior(self, event: NodePrior) -> None:
        if event.position_m is None or event.covariance_m2 is None:
            raise ConfigError(
                f"the smoother needs a prior for node {event.node}; initialise nodes from "
                "ranges first"
            )
        self._check_new_node(event.node)
        key = node_key(event.node)
        if self.node_width == 3:  # a 3-D prior, or a horizontal one lifted (as the EKF's)
            pos, cov = prior_3d(self.setup, event, self.options.sigma_node_height_m**2)
            self.new_values.insert(key, gtsam.Point3(*pos))
            self._add(gtsam.PriorFactorPoint3(key, gtsam.Point3(*pos),
                                              gtsam.noiseModel.Gaussian.Covariance(cov)))
            return
        self.new_values.insert(key, gtsam.Point2(*event.position_m))
        self._add(gtsam.PriorFactorPoint2(
            key, gtsam.Point2(*event.position_m),
            gtsam.noiseModel.Gaussian.Covariance(np.asarray(event.covariance_m2, dtype=float))))

    def anchorize(self, event: NodeAnchorized) -> None:
        if event.node not in self.nodes:
            raise ValueError(f"node {event.node} anchorized before it was deployed")
        if self.node_width == 3:  # all three coordinates (the EKF's fix, here a prior)
            xyz, cov = anchor_3d(self.setup, event, self.options.sigma_node_height_m**2,
                                 float(self.point_value(node_key(event.node))[2]))
            self._add(gtsam.PriorFactorPoint3(node_key(event.node), gtsam.Point3(*xyz),
                                              gtsam.noiseModel.Gaussian.Covariance(cov)))
            return
        self._add(gtsam.PriorFactorPoint2(
            node_key(event.node), gtsam.Point2(*event.position_m),
            gtsam.noiseModel.Isotropic.Sigma(2, max(event.sigma_m, _MIN_SIGMA))))

    def _gate(self, z: float, predicted: float, us: list[Any], keys: list[int],
              var: float) -> tuple[bool, float]:
        """(accept, squared normalized residual) under ``gate_sigma`` (always accept if off);
        ``us``: the range's gradient (2,) w.r.t. each member's position."""
        gate = self.options.gate_sigma
        if gate is None or not self.online_gate:
            return True, math.nan
        s = var
        for key, u in zip(keys, us, strict=True):
            cov = self.marginal_xy(key)
            if cov is not None:  # u^T P u in scalars (the NumPy form costs 3 us)
                (p00, p01), (p10, p11) = cov.tolist()
                u_x, u_y = float(u[0]), float(u[1])
                s += (u_x * p00 + u_y * p10) * u_x + (u_x * p01 + u_y * p11) * u_y
        nu2 = (z - predicted) ** 2 / s
        return nu2 <= gate**2, nu2

    def _gate_members(self, z: float, a: int, b: int, where: dict[int, tuple[FloatArray, int]],
                      dz_off: float, var: float) -> tuple[bool, float]:
        """:meth:`_gate` for a range between members ``a`` and ``b`` at their current
        estimates (predicted only when gating: it costs as much as adding the factor)."""
        if self.options.gate_sigma is None or not self.online_gate:
            return True, math.nan
        (p_a, key_a), (p_b, key_b) = self._member_at(a, where), self._member_at(b, where)
        predicted, us = self._predicted_range(p_a, p_b, dz_off)
        return self._gate(z, predicted, us, [key_a, key_b], var)

    def update_ranges(self, event: RangesEvent) -> None:
        used = rejected = dof = 0
        nis = 0.0
        var = event.sigma_m**2
        self._sigma_range = event.sigma_m
        where: dict[int, tuple[FloatArray, int]] = {}
        for other, z in zip(event.others, event.range_m, strict=True):
            a, b = event.member, int(other)
            if not (self._known(a) and self._known(b)):
                rejected += 1
                continue
            if a >= 0 and b >= 0:
                self.pair_buffer.setdefault((min(a, b), max(a, b)), []).append(float(z))
                used += 1
                continue
            if a >= 0:  # a node's range to a rover: the rover first, as the rover's own
                a, b = b, a
            dz_off = self._dz_offset(a, b)
            ok, nu2 = self._gate_members(float(z), a, b, where, dz_off, var)
            if not ok:
                rejected += 1
                continue
            if b >= 0:
                self._add_rover_range(b, float(z), event.sigma_m, member_rover(a), dz_off)
            else:
                self._add_rover_rover_range(member_rover(a), member_rover(b), float(z),
                                            event.sigma_m, dz_off)
            used += 1
            if not math.isnan(nu2):
                nis += nu2
                dof += 1
        self._record_group(nis, dof, used, rejected)

    def _dz_offset(self, a: int, b: int) -> float:
        """Known height difference (m) of the antennas of members ``a``, ``b`` above the
        terrain now (:meth:`EstimatorSetup.range_offsets`; 0 when flat)."""
        if not self.setup.lifted:
            return 0.0
        return float(self.setup.range_offsets(
            np.array([self.steps_seen]), np.array([a]), np.array([b]),
            self.node_width == 3)[0])

    def _predicted_range(self, p_a: FloatArray, p_b: FloatArray, dz_off: float
                         ) -> tuple[float, list[Any]]:
        """Predicted (calibrated) range between members at ``p_a``, ``p_b`` (2,) and its
        gradients (2,) w.r.t. each position: the flat model, or on terrain / in 3-D the
        lifted one (:func:`lifted_range_error`)."""
        cal = self._calibration()
        if not self.setup.lifted:
            predicted, j_x, j_y, _ = _calibrated_range_scalars(
                float(p_a[0]) - float(p_b[0]), float(p_a[1]) - float(p_b[1]), float(cal[0]),
                float(cal[1]))
            return predicted, [(j_x, j_y), (j_x, j_y)]
        if self.node_width == 3:  # a node's position is (3,) then, the rover's (2,)
            e, h_a, h_b, _ = member_range_error(self._range_member(p_a),
                                                self._range_member(p_b), cal, dz_off, 0.0)
            return float(e[0]), [h_a[0, :2], h_b[0, :2]]
        e, h_a, h_b, _ = lifted_range_error(p_a, np.eye(2), p_b, np.eye(2), cal, dz_off,
                                            self.terrain, 0.0)
        return float(e[0]), [h_a[0], h_b[0]]

    def _range_member(self, p: FloatArray) -> RangeMember:
        """:class:`RangeMember` of a position: a node's ``x, y, z`` (3,) or a rover's
        ``x, y`` (2,) with the map's height."""
        if p.shape[0] == 3:
            return RangeMember(p[:2], float(p[2]), None, np.eye(3))
        return RangeMember(p, *_ground(self.terrain, p), np.eye(2))

    def _known(self, member: int) -> bool:
        """Whether a range member is in the graph (a rover of the team, a deployed node)."""
        return member_rover(member) < len(self.chains) if member < 0 else member in self.nodes

    def _member_at(self, member: int, cache: dict[int, tuple[FloatArray, int]]
                   ) -> tuple[FloatArray, int]:
        """Current position (2,) of a range member and the key whose marginal gates it (a
        rover's last keyframe), cached in ``cache`` for one range group."""
        if member not in cache:
            if member < 0:
                rover = member_rover(member)
                pose = self._current_pose(rover)
                cache[member] = np.array([pose.x(), pose.y()]), self.chains[rover].kf_key
            else:
                cache[member] = self.point_value(node_key(member)), node_key(member)
        return cache[member]

    def _add_range(self, factor: Any, sigma_m: float, count: int) -> None:
        self._add(factor)
        self.range_log.append((factor, sigma_m, count))

    def _calibration(self) -> FloatArray:
        """Current ``[b, e]`` (zeros without calibration)."""
        if not self.options.calibrate_range:
            return np.zeros(2)
        return np.array([self.vector_value(CALIBRATION_KEY, 0),
                         self.vector_value(CALIBRATION_KEY, 1)])

    def _segment_translation(self, rover: int) -> FloatArray:
        """Rover ``rover``'s position offset (2,) from its last keyframe, in that keyframe's
        frame, under the current odometry scale."""
        seg = self.chains[rover].segment
        return seg.t * self.scale_value(rover) if seg.steps else np.zeros(2)

    def _add_rover_range(self, node: int, z: float, sigma_m: float, rover: int = 0,
                         dz_off: float = 0.0) -> None:
        noise = self._range_noise(sigma_m)
        chain = self.chains[rover]
        keys = [chain.kf_key, node_key(node)]
        if self.setup.lifted:
            self._add_range(self._lifted_factor(
                noise, keys, z, (self._segment_translation(rover), None), dz_off), sigma_m, 1)
            return
        if self.options.calibrate_range:
            offset = self._segment_translation(rover)
            self._add_calibrated_range(keys[0], _RangeRow(keys[1], z, *offset.tolist()),
                                       sigma_m)
            return
        if chain.segment.steps == 0:
            factor = gtsam.RangeFactor2D(*keys, z, noise)
        else:  # through the segment under the current odometry scale, as every other range
            t = self._segment_translation(rover)
            factor = gtsam.RangeFactorWithTransform2D(
                *keys, z, noise, gtsam.Pose2(t[0], t[1], chain.segment.phi))
        self._add_range(factor, sigma_m, 1)

    def _add_calibrated_range(self, pose: int, row: _RangeRow, sigma_m: float) -> None:
        """A calibrated range from keyframe ``pose`` to a node (flat)."""
        self._add_range(self._calibrated_range(pose, row, sigma_m), sigma_m, 1)

    def _calibrated_range(self, pose: int, row: _RangeRow, sigma_m: float
                          ) -> gtsam.CustomFactor:
        return _calibrated_range_factor(self._range_noise(sigma_m),
                                        [pose, row.node, CALIBRATION_KEY], row.z,
                                        np.array([row.o_x, row.o_y]))

    def _lifted_factor(self, noise: Any, keys: list[int], z: float,
                       offsets: tuple[FloatArray | None, FloatArray | None], dz_off: float
                       ) -> gtsam.CustomFactor:
        """The 3-D range factor (:func:`lifted_range_error`) between the members of
        ``keys``, calibrated when ``calibrate_range``."""
        if self.options.calibrate_range:
            keys = [*keys, CALIBRATION_KEY]
        if self.node_width == 3:
            return _height_range_factor(noise, keys, z, offsets, dz_off, self.terrain)
        return _lifted_range_factor(noise, keys, z, offsets, dz_off, self.terrain)

    def _add_rover_rover_range(self, rover_a: int, rover_b: int, z: float, sigma_m: float,
                               dz_off: float = 0.0) -> None:
        """A range between two rovers' current poses: their keyframes through their
        segments (:func:`pose_pose_range_error`, on terrain :func:`lifted_range_error`),
        calibrated as every range when ``calibrate_range``."""
        keys = [self.chains[rover_a].kf_key, self.chains[rover_b].kf_key]
        if self.setup.lifted:
            self._add_range(self._lifted_factor(
                self._range_noise(sigma_m), keys, z, (self._segment_translation(rover_a),
                                                      self._segment_translation(rover_b)),
                dz_off), sigma_m, 1)
            return
        noise = self._range_noise(sigma_m)
        offsets = (self._segment_translation(rover_a), self._segment_translation(rover_b))
        if self.options.calibrate_range:
            keys.append(CALIBRATION_KEY)
        elif not (np.any(offsets[0]) and np.any(offsets[1])):
            self._add_range(_builtin_pose_pose_range_factor(noise, keys, z, *offsets), sigma_m,
                            1)
            return
        self._add_range(_pose_pose_range_factor(noise, keys, z, *offsets), sigma_m, 1)

    def _flush_pairs(self) -> None:
        sigma = self._sigma_range
        fusion = self.options.node_range_fusion
        if fusion == "auto":
            robust = self._kernel != "none" or self.options.gate_sigma is not None
            fusion = "none" if robust else "mean"
        groups: list[tuple[int, int, list[float]]] = []
        for (a, b), zs in self.pair_buffer.items():
            if fusion == "none":
                groups.extend((a, b, [z]) for z in zs)
            else:
                groups.append((a, b, zs))
        for a, b, zs in groups:
            m = len(zs)
            if fusion == "median" and m > 2:
                mean = float(np.median(zs))
                m_eff = 2.0 * m / math.pi
            else:
                mean = float(np.mean(zs))
                m_eff = float(m)
            ka, kb = node_key(a), node_key(b)
            dz_off = self._dz_offset(a, b)
            if self.options.gate_sigma is not None and self.online_gate:
                predicted, us = self._predicted_range(self.point_value(ka),
                                                      self.point_value(kb), dz_off)
                ok, _ = self._gate(mean, predicted, us, [ka, kb], sigma**2 / m_eff)
                if not ok:
                    self.stats.used -= m
                    self.stats.rejected += m
                    continue
            mean, m_eff = self._pair_total((a, b), mean, m_eff)
            noise = self._range_noise(sigma / math.sqrt(m_eff))
            if self.setup.lifted:
                factor = self._lifted_factor(noise, [ka, kb], mean, (None, None), dz_off)
            elif self.options.calibrate_range:
                factor = _calibrated_range_factor(noise, [ka, kb, CALIBRATION_KEY], mean, None)
            else:
                factor = gtsam.RangeFactor2(ka, kb, mean, noise)
            self._add_pair_factor((a, b), factor, sigma / math.sqrt(m_eff), m)
        self.pair_buffer = {}

    def _pair_total(self, pair: tuple[int, int], mean: float, m_eff: float
                    ) -> tuple[float, float]:
        """Hook: the mean and effective count of the node pair's ranges the new factor
        stands for (here the window's own)."""
        return mean, m_eff

    def _add_pair_factor(self, pair: tuple[int, int], factor: Any, sigma_m: float,
                         count: int) -> None:
        """Hook: add the fused range factor of a node pair (here: one more factor)."""
        self._add_range(factor, sigma_m, count)

    def _finish_building(self) -> None:
        self._flush_pairs()
        self._end_of_step()

    # --- reporting ------------------------------------------------------------------
    def _estimate_from(self, values: gtsam.Values, marginals: Any) -> Estimate:
        pose = self._pose_from(values)
        key = self.kf_key
        cov = _pose_cov_world(marginals.marginalCovariance(key), pose_value=values.atPose2(key))
        ids = tuple(self.nodes)
        w = self.node_width
        nodes = np.array([self._point(values, node_key(n)) for n in ids]).reshape(-1, w)
        if ids:
            joint = marginals.jointMarginalCovariance([node_key(n) for n in ids]).fullMatrix()
        else:
            joint = np.zeros((0, 0))
        if w == 2:
            return Estimate(rover_pose=pose, rover_cov=cov, node_ids=ids, node_xy=nodes,
                            map_cov=joint)
        flat = np.flatnonzero(np.arange(joint.shape[0]) % 3 != 2)  # every node's x, y
        return Estimate(rover_pose=pose, rover_cov=cov, node_ids=ids,
                        node_xy=nodes[:, :2].copy(), map_cov=joint[np.ix_(flat, flat)],
                        node_z_m=nodes[:, 2].copy(), node_cov_3d=joint)

    def _pose_from(self, values: gtsam.Values) -> FloatArray:
        pose = values.atPose2(self.kf_key)
        if self.segment.steps:
            pose = pose.compose(self._segment_offset(values))
        return _vec(pose)

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Every rover's current pose (R, 3) and covariance (R, 3, 3)."""
        if len(self.chains) == 1:  # once per step
            pose, cov = self.rover_estimate(0)
            return pose[None], cov[None]
        now = [self.rover_estimate(r) for r in range(len(self.chains))]
        return np.array([p for p, _ in now]), np.array([c for _, c in now])

    def smoothed_path(self, values: gtsam.Values, online: FloatArray, rover: int,
                      moves: FloatArray) -> tuple[FloatArray, IntArray]:
        """Rover ``rover``'s smoothed pose after every step (K+1, 3) from the solution
        ``values``, and the index of each step's keyframe in its chain (K+1,).

        ``online`` (K+1, 3) is the rover's online path, ``moves`` (K,) whether each step
        moves the rover. A step at which the rover has not moved since its keyframe takes the
        keyframe's pose; one between keyframes (``pose_every > 1``, ``keyframe_s``) its
        online pose shifted by its keyframe's change."""
        steps = np.array(self.chains[rover].keyframes)
        poses = np.array([_vec(values.atPose2(pose_key(k, rover))) for k in steps])
        own = np.concatenate([[0], np.cumsum(moves)])
        idx = np.searchsorted(steps, np.arange(own.size), side="right") - 1
        exact = own[steps[idx]] == own
        path = online.copy()
        path[exact] = poses[idx[exact]]
        kf = idx[~exact]
        path[~exact, :2] += poses[kf, :2] - online[steps[kf], :2]
        return path, idx

    def _smoothed_team(self, values: gtsam.Values, stream: EventStream, online: FloatArray
                       ) -> FloatArray:
        """Every rover's smoothed path (K+1, R, 3) (:meth:`smoothed_path`)."""
        return np.stack([self.smoothed_path(values, online[:, r], r,
                                            stream.odometry_rover == r)[0]
                         for r in range(len(self.chains))], axis=1)

    def _extras_from(self, values: gtsam.Values) -> dict[str, Any]:
        out: dict[str, Any] = {"keyframe_steps": np.array(self.keyframes, dtype=np.int64)}
        out["smoothed_rover_pose"] = np.array(
            [_vec(values.atPose2(pose_key(k))) for k in self.keyframes])
        names = {"scale": "odometry_scale", "bias": "gyro_bias_radps", "turn": "turn_scale"}
        for name, _, _, _ in self.params:
            out[names[name]] = self.param_value(name, values)
            if len(self.chains) > 1:
                out[f"{names[name]}_per_rover"] = np.array(
                    [self.param_value(name, values, r) for r in range(len(self.chains))])
        if self.options.calibrate_range:
            cal = values.atVector(CALIBRATION_KEY)
            out["range_bias_m"], out["range_scale_error"] = float(cal[0]), float(cal[1])
        return out


def _pose_cov_world(cov_body: FloatArray, pose_value: gtsam.Pose2) -> FloatArray:
    t = _body_to_world(pose_value.theta())
    return t @ np.asarray(cov_body) @ t.T


def _segment_cov_world(seg: _Segment, kf_theta: float) -> FloatArray:
    t = _body_to_world(kf_theta)
    return t @ seg.cov @ t.T


@dataclass(frozen=True)
class _RootMarginal:
    """A joint marginal of some of iSAM2's variables at its current linearization: the
    mean offset (tangent space) and covariance, blocks in the order of ``at``."""

    at: dict[int, slice]
    mean: FloatArray
    covariance: FloatArray

    @classmethod
    def of(cls, isam: gtsam.ISAM2, keys: list[int], dims: list[int]) -> _RootMarginal:
        """The marginal of ``keys`` (all in the solver, of dimensions ``dims``): the joint
        factor graph iSAM2 gives for them, its information matrix inverted."""
        if not keys:
            return cls({}, np.zeros(0), np.zeros((0, 0)))
        info, eta = isam.joint(keys).hessian(gtsam.Ordering(keys))
        cov = np.linalg.inv(info)
        cov = 0.5 * (cov + cov.T)
        ends = np.cumsum(dims)
        at = {k: slice(int(e - d), int(e)) for k, d, e in zip(keys, dims, ends, strict=True)}
        return cls(at, cov @ eta.ravel(), cov)

    def delta(self, key: int) -> FloatArray:
        return self.mean[self.at[key]]

    def cov(self, keys: list[int]) -> FloatArray:
        idx = np.concatenate([np.arange(self.at[k].start, self.at[k].stop) for k in keys])
        return self.covariance[np.ix_(idx, idx)]


_PARAM_KINDS: Final[dict[str, int]] = {"scale": 0, "bias": 1, "turn": 2}
"""The odometry parameters' codes in :func:`_propagate_cov`."""


@njit(cache=True)
def _propagate_cov(cov: FloatArray, pose_f: FloatArray, pose_g: FloatArray, kinds: IntArray,
                   dt_s: float, turn_rate_radps: float, var_v: float, var_w: float,
                   var_lateral: float, heading: float, var_bias_walk: float) -> FloatArray:
    """One motion step of the joint covariance (n, n) of a rover pose (world frame) and its
    odometry parameters (codes ``kinds`` (n - 3,), :data:`_PARAM_KINDS`), as the EKF
    predicts it: ``F P F^T + G V G^T + Q`` with the pose rows of ``F`` and ``G`` the motion
    model's (``pose_f`` (>= 3, >= 4): column 3 the scale's; ``pose_g`` (>= 3, 2)), the
    parameters' heading terms (bias: ``dt``, turn scale: ``dt w``), the lateral stand-in
    across the heading and the bias's random walk. Compiled: it runs once per step."""
    n = cov.shape[0]
    jac_f = np.eye(n)
    jac_f[:3, :3] = pose_f[:3, :3]
    for i in range(kinds.size):
        if kinds[i] == 0:
            jac_f[:3, 3 + i] = pose_f[:3, 3]
        elif kinds[i] == 1:
            jac_f[2, 3 + i] = dt_s
        else:
            jac_f[2, 3 + i] = dt_s * turn_rate_radps
    out = jac_f @ cov @ jac_f.T
    for r in range(3):
        for c in range(3):
            out[r, c] += pose_g[r, 0] * var_v * pose_g[c, 0] + pose_g[r, 1] * var_w * pose_g[c, 1]
    across = np.array([-math.sin(heading), math.cos(heading)])
    for r in range(2):
        for c in range(2):
            out[r, c] += var_lateral * across[r] * across[c]
    for i in range(kinds.size):
        if kinds[i] == 1:
            out[3 + i, 3 + i] += var_bias_walk
    return out


@njit(cache=True)
def _propagate_flat(cov: FloatArray, heading: float, scale: float, speed_mps: float,
                    kinds: IntArray, dt_s: float, turn_rate_radps: float, var_v: float,
                    var_w: float, var_lateral: float, var_bias_walk: float) -> FloatArray:
    """:func:`_propagate_cov` with the flat motion model's Jacobians
    (:func:`~phalanx.models.motion.motion_jacobians` of ``x, y, heading, scale``) written
    out here, in the same operations (a test holds them to the model's): one compiled call
    per step instead of three NumPy arrays and two calls."""
    c, s = math.cos(heading), math.sin(heading)
    pose_f = np.eye(4)
    pose_f[0, 2] = -dt_s * speed_mps * scale * s
    pose_f[1, 2] = dt_s * speed_mps * scale * c
    pose_f[0, 3] = dt_s * speed_mps * c
    pose_f[1, 3] = dt_s * speed_mps * s
    pose_g = np.zeros((4, 2))
    pose_g[0, 0] = dt_s * c
    pose_g[1, 0] = dt_s * s
    pose_g[2, 1] = dt_s
    return _propagate_cov(cov, pose_f, pose_g, kinds, dt_s, turn_rate_radps, var_v, var_w,
                          var_lateral, heading, var_bias_walk)


class Isam2Smoother(FactorGraphEstimator):
    """Online incremental smoothing (iSAM2), updated in batches of ranges.

    As GTSAM's own range-SLAM example does, the new factors are handed to iSAM2 once
    ``update_ranges`` range factors have come in (and at the end), not at every step; in
    between, the rover estimate is the last solution dead-reckoned forward and its
    covariance is propagated with the motion model (the odometry parameters' uncertainty
    is left out of that propagation until the next update).
    """

    name: ClassVar[str] = "isam2"
    summary: ClassVar[str] = (
        "GTSAM iSAM2 online smoother: Pose2 chain, range/launch/anchor factors, robust options"
    )

    def __init__(self, setup: EstimatorSetup) -> None:
        super().__init__(setup)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self._thresholds())
        params.relinearizeSkip = self.options.relinearize_skip
        self._lag = self.options.fixed_lag_s
        self._launch_m = 0.0
        self._driven = [0.0, 0.0]
        """``fixed_lag_s = "auto"``: the largest launch range so far, and the metres and
        seconds of odometry so far (all rovers)."""
        self.isam = gtsam.ISAM2(params)
        self._theta = self.isam.getLinearizationPoint()
        """A Python handle on iSAM2's own linearization point (a reference, not a copy).
        pybind11 hands a C++ object it already knows to Python as that object; without the
        handle every call of a Python factor (:class:`gtsam.CustomFactor`) from inside
        iSAM2 copies every variable first, and an update's cost grows with the run."""
        self._marginal_cache: dict[int, FloatArray] = {}
        self._vector_cache: dict[int, FloatArray] = {}
        self._value_cache: dict[int, Any] = {}
        """Poses and points of the last solution asked for: a team asks for every rover's
        keyframe each step."""
        self._root_keys: list[int] = []
        self._root: _RootMarginal | None = None
        """The variables an online step asks for (each rover's last keyframe and odometry
        parameters, the calibration, the nodes: the top of the Bayes tree) when the solver
        last took factors, and their joint marginal since (:meth:`_root_marginal`)."""
        self._params_cache: dict[int, tuple[int, tuple[float, float, float]]] = {}
        """Each rover's keyframe step and odometry parameters there (:meth:`_params_now`)."""
        self._now_cache: dict[int, tuple[tuple[int, int], gtsam.Pose2]] = {}
        """Each rover's current pose with its (keyframe step, segment steps) when composed:
        asked for about three times a step (the output, the covariance propagation, the
        gate)."""
        self._pending_ranges = 0
        self._range_rows: dict[tuple[int, float], list[_RangeRow]] = {}
        """Calibrated ranges not yet in a factor, per keyframe and sigma: each flush hands
        them to iSAM2 as one factor per keyframe (:func:`_calibrated_range_block`)."""
        self._param_kinds = np.array([_PARAM_KINDS[name] for name, _, _, _ in self.params],
                                     dtype=np.int64)
        self._rover_cov: list[FloatArray | None] = [None] * len(self.chains)
        """Per rover: the joint covariance of its pose now and its odometry parameters,
        propagated since the last solve (``None``: take it from the solver)."""
        self._now_s = 0.0
        self._stamps: dict[int, float] = {}
        """Fixed lag: the time each variable in the window was last current."""
        self._retired = gtsam.Values()
        """Fixed lag: each variable's estimate when it left the window."""
        self._converged: gtsam.Values | None = None
        """The converged estimate of :meth:`finalize`."""
        self._pair_sums: dict[tuple[int, int], tuple[float, float]] = {}
        self._pair_slots: dict[tuple[int, int], int] = {}
        self._pair_pending: dict[tuple[int, int], int] = {}
        """Fixed lag, node pairs: the sum and count of all their ranges so far, the solver's
        slot of the one factor that stands for them, and its place in ``new_factors``."""
        self._history = gtsam.NonlinearFactorGraph()
        self._pair_latest: dict[tuple[int, int], Any] = {}
        """Fixed lag with ``converge_final``: every factor handed to iSAM2 but the node
        pairs' replaced ones, and the latest of those per pair: the whole problem, for
        :meth:`finalize`."""
        self._flush()

    def _thresholds(self) -> Any:
        """Relinearization thresholds per variable type: ``relinearize_position_m`` for
        positions (poses and nodes), ``relinearize_threshold`` for headings and the scalar
        variables. A position change of that size turns a range's direction by
        ``dx / distance`` (1 m at 20 m: 3 deg) and leaves an odometry factor's Jacobian as it
        is, while relinearizing a node re-eliminates every pose that ranged to it: the
        whole history."""
        o = self.options
        out = gtsam.ISAM2ThresholdMap()
        pos = o.relinearize_position_m
        out.insert(("x", np.array([pos, pos, o.relinearize_threshold])))
        out.insert(("l", np.full(self.node_width, pos)))
        out.insert(("c", np.full(2, o.relinearize_threshold)))
        for letter in "sbk":
            out.insert((letter, np.array([o.relinearize_threshold])))
        return out

    def _add_range(self, factor: Any, sigma_m: float, count: int) -> None:
        super()._add_range(factor, sigma_m, count)
        self._pending_ranges += 1

    def _end_of_step(self) -> None:
        if self._pending_ranges >= self.options.update_ranges:
            self._flush()

    def _add_calibrated_range(self, pose: int, row: _RangeRow, sigma_m: float) -> None:
        """Without a fixed lag, held until the flush, which adds each keyframe's ranges as
        one factor: a Python call of every factor costs 5-10 us beyond its arithmetic at
        every linearization, and one factor per range doubles iSAM2's work on the factors
        of the nodes at each update. With a fixed lag one factor each (the window removes
        and marginalizes them one by one)."""
        if self._lag is not None:
            super()._add_calibrated_range(pose, row, sigma_m)
            return
        self._range_rows.setdefault((pose, sigma_m), []).append(row)
        self._pending_ranges += 1

    def _add_range_blocks(self) -> None:
        """The held calibrated ranges as one factor per keyframe and sigma (one range: the
        single factor)."""
        for (pose, sigma_m), rows in self._range_rows.items():
            if len(rows) == 1:
                FactorGraphEstimator._add_range(self, self._calibrated_range(pose, rows[0],
                                                                             sigma_m),
                                                sigma_m, 1)
                continue
            factor = _calibrated_range_block(self._range_noise(sigma_m, len(rows)), pose, rows)
            FactorGraphEstimator._add_range(self, factor, sigma_m, len(rows))
        self._range_rows = {}

    def _flush(self) -> None:
        """Hand the new factors and values to iSAM2."""
        self._add_range_blocks()
        if self.new_factors.size() == 0 and self.new_values.size() == 0:
            return
        try:
            if self._lag is None:
                self.isam.update(self.new_factors, self.new_values)
            else:
                self._lag_update()
        except RuntimeError as exc:
            if "Indeterminate" not in str(exc):
                raise
            raise SolverError(
                f"isam2: the data leave the system undetermined near step {self.step} "
                f"({str(exc).split('(Symbol: ')[-1].split(')')[0]}); GTSAM said: "
                "IndeterminateSystemException") from None
        self.new_factors = gtsam.NonlinearFactorGraph()
        self.new_values = gtsam.Values()
        self._marginal_cache = {}
        self._vector_cache = {}
        self._value_cache = {}
        self._root = None
        self._root_keys = [key for key in self._online_keys() if self._in_solver(key)]
        self._params_cache = {}
        self._now_cache = {}
        self._pending_ranges = 0
        self._rover_cov = [None] * len(self.chains)

    def _lag_update(self) -> None:
        """One update with a fixed lag: every variable is stamped with the time it was last
        current. The nodes, the range calibration and each rover's last keyframe and
        odometry parameters are current until the end (a rover that stops keeps its
        keyframe); an earlier keyframe leaves the window ``fixed_lag_s`` after the rover's
        next one. Once the oldest is half a lag past that, every variable past it is
        marginalized (its estimate kept for the smoothed paths): the window is eliminated
        again with those first and the newest last (as iSAM2 orders a plain update), and
        iSAM2 replaces them by a linear prior on what they were tied to. In batches, as a
        marginalization re-eliminates the whole window. The node pairs' fused factors are
        replaced by ones over all their ranges so far."""
        live = [node_key(n) for n in self.nodes]
        if self.options.calibrate_range:
            live.append(CALIBRATION_KEY)
        for chain in self.chains:
            live.extend([chain.kf_key, *self.param_keys(chain.rover)])
        new = list(self.new_values.keys())
        self._stamps.update(dict.fromkeys([*new, *live], self._now_s))
        lag = self.lag_s()
        horizon = self._now_s - lag
        retire: set[int] = set()
        if min(self._stamps.values()) < horizon - 0.5 * lag:
            retire = {k for k, t in self._stamps.items() if t < horizon}
        remove = [self._pair_slots.pop(pair) for pair in self._pair_pending
                  if pair in self._pair_slots]
        if self.options.converge_final:
            self._keep_history()
        if not retire:
            result = self.isam.update(self.new_factors, self.new_values, remove)
        else:
            observed = set(new) | {k for f in range(self.new_factors.size())
                                   for k in self.new_factors.at(f).keys()}
            groups, window, leaves = gtsam.KeyGroupMap(), gtsam.KeyList(), gtsam.KeyList()
            for key in self._stamps:
                groups.insert2(key, 0 if key in retire else 2 if key in observed else 1)
                if not self.new_values.exists(key):
                    window.push_back(key)
            result = self.isam.update(self.new_factors, self.new_values, remove, groups,
                                      None, window)
            for key in retire:
                del self._stamps[key]
                leaves.push_back(key)
                if gtsam.Symbol(key).chr() == ord("x"):
                    self._retired.insert(key, self.isam.calculateEstimatePose2(key))
                else:
                    self._retired.insert(key, self.isam.calculateEstimateVector(key))
            self.isam.marginalizeLeaves(leaves)
        slots = result.getNewFactorsIndices()
        for pair, place in self._pair_pending.items():
            self._pair_slots[pair] = int(slots[place])
        self._pair_pending = {}

    def _keep_history(self) -> None:
        """Fixed lag: keep the new factors for :meth:`finalize` (a node pair's factor
        replaces its predecessor, as in the solver)."""
        pairs = {place: pair for pair, place in self._pair_pending.items()}
        for i in range(self.new_factors.size()):
            if i in pairs:
                self._pair_latest[pairs[i]] = self.new_factors.at(i)
            else:
                self._history.add(self.new_factors.at(i))

    def lag_s(self) -> float:
        """The fixed lag in seconds: the option, or with ``"auto"`` (module doc)
        :data:`AUTO_LAG_NODE_TIMES` x the largest launch range / the mean speed so far
        (infinite before the first launch or motion)."""
        if self._lag != "auto":
            return math.inf if self._lag is None else float(self._lag)
        metres, seconds = self._driven
        if self._launch_m <= 0.0 or metres <= 0.0:
            return math.inf
        return AUTO_LAG_NODE_TIMES * self._launch_m * seconds / metres

    def add_launched_node(self, event: NodeLaunched) -> None:
        super().add_launched_node(event)
        self._launch_m = max(self._launch_m, event.range_m)

    def _pair_total(self, pair: tuple[int, int], mean: float, m_eff: float
                    ) -> tuple[float, float]:
        """Fixed lag: the mean of all the pair's ranges so far (the nodes never leave the
        window, so one factor per window would pile up on them for ever)."""
        if self._lag is None:
            return mean, m_eff
        total, count = self._pair_sums.get(pair, (0.0, 0.0))
        total, count = total + mean * m_eff, count + m_eff
        self._pair_sums[pair] = total, count
        return total / count, count

    def _add_pair_factor(self, pair: tuple[int, int], factor: Any, sigma_m: float,
                         count: int) -> None:
        if self._lag is not None:
            if pair in self._pair_pending:  # its predecessor has not reached the solver
                self._flush()
            self._pair_pending[pair] = self.new_factors.size()
        super()._add_pair_factor(pair, factor, sigma_m, count)

    def solution(self) -> gtsam.Values:
        """The smoothed estimate of every variable: the solver's (after :meth:`finalize`
        its converged one), and with a fixed lag the retired variables' estimates when they
        left the window."""
        values = gtsam.Values(self._converged if self._converged is not None
                              else self.isam.calculateEstimate())
        if self._lag is not None and self._converged is None:
            values.insert(self._retired)
        return values

    def predict(self, event: Odometry) -> None:
        if self._rover_cov[event.rover] is not None:
            self._propagate(event)
        self._now_s = event.t_s
        self._driven[0] += abs(event.speed_mps) * event.dt_s
        self._driven[1] += event.dt_s
        super().predict(event)

    def _propagate(self, event: Odometry) -> None:
        """One motion step of the joint covariance of the rover pose (world frame) and the
        odometry parameters of the moving rover, as the EKF predicts it
        (:mod:`phalanx.models.motion`)."""
        rover = event.rover
        cov = self._rover_cov[rover]
        assert cov is not None
        now = self._current_pose(rover)
        var_v, var_w = self._step_variances(event)
        var_lat = self.options.lateral_sigma_m**2
        var_walk = self._bias_walk_sigma(1, event.dt_s)**2
        if self.terrain is None:
            self._rover_cov[rover] = _propagate_flat(
                cov, now.theta(), self._params_now(rover)[0], event.speed_mps,
                self._param_kinds, event.dt_s, event.turn_rate_radps, var_v, var_w, var_lat,
                var_walk)
            return
        state = np.array([now.x(), now.y(), now.theta(), self._params_now(rover)[0]])
        pose_f, pose_g = ground_motion_jacobians(state, event.speed_mps, event.dt_s,
                                                 self.terrain)
        self._rover_cov[rover] = _propagate_cov(
            cov, pose_f, pose_g, self._param_kinds, event.dt_s, event.turn_rate_radps, var_v,
            var_w, var_lat, state[2], var_walk)

    def _in_solver(self, key: int) -> bool:
        return self.isam.valueExists(key)

    def _params_now(self, rover: int, values: gtsam.Values | None = None
                    ) -> tuple[float, float, float]:
        """:meth:`FactorGraphEstimator._params_now`, looked up once per keyframe and
        solution (each step composes the current pose with them)."""
        if values is not None:
            return super()._params_now(rover, values)
        step = self.chains[rover].kf_step
        cached = self._params_cache.get(rover)
        if cached is None or cached[0] != step:
            cached = self._params_cache[rover] = (step, super()._params_now(rover))
        return cached[1]

    def _current_pose(self, rover: int = 0) -> gtsam.Pose2:
        """:meth:`FactorGraphEstimator._current_pose`, composed once per segment step and
        solution (a flush clears it; on terrain the pose is asked before the segment
        advances too)."""
        chain = self.chains[rover]
        stamp = (chain.kf_step, chain.segment.steps)
        cached = self._now_cache.get(rover)
        if cached is None or cached[0] != stamp:
            cached = self._now_cache[rover] = (stamp, super()._current_pose(rover))
        return cached[1]

    def pose_value(self, key: int) -> gtsam.Pose2:
        cached = self._value_cache.get(key)  # first: asked for at every step
        if cached is not None:  # (a key in the cache is in the solver, not new_values)
            return cached
        if self.new_values.exists(key):
            return self.new_values.atPose2(key)
        root = self._root_marginal()
        self._value_cache[key] = (
            self._theta.atPose2(key).retract(root.delta(key)) if key in root.at
            else self.isam.calculateEstimatePose2(key))
        return self._value_cache[key]

    def point_value(self, key: int) -> FloatArray:
        if self.new_values.exists(key):
            return self._point(self.new_values, key)
        if key not in self._value_cache:
            root = self._root_marginal()
            if key in root.at:  # a point retracts by adding
                self._value_cache[key] = self._point(self._theta, key) + root.delta(key)
            else:
                self._value_cache[key] = np.asarray(
                    self.isam.calculateEstimatePoint3(key) if self.node_width == 3
                    else self.isam.calculateEstimatePoint2(key))
        return self._value_cache[key]

    def vector_value(self, key: int, index: int = 0) -> float:
        if self.new_values.exists(key):
            return float(self.new_values.atVector(key)[index])
        if key not in self._vector_cache:
            root = self._root_marginal()
            self._vector_cache[key] = (
                np.asarray(self._theta.atVector(key)) + root.delta(key) if key in root.at
                else np.asarray(self.isam.calculateEstimateVector(key)))
        return float(self._vector_cache[key][index])

    def marginal_xy(self, key: int) -> FloatArray | None:
        if not self._in_solver(key):
            for chain in self.chains:
                if key == chain.kf_key:
                    return self.rover_estimate(chain.rover)[1][:2, :2]
        if not self._in_solver(key):
            return None
        if key not in self._marginal_cache:
            root = self._root_marginal()
            cov = (root.cov([key]) if key in root.at
                   else self.isam.marginalCovariance(key))
            if gtsam.Symbol(key).chr() == ord("x"):
                cov = _pose_cov_world(cov, self.pose_value(key))
            self._marginal_cache[key] = cov[:2, :2]
        return self._marginal_cache[key]

    def _online_keys(self) -> list[int]:
        """The variables an online step asks for: each rover's last keyframe and odometry
        parameters, the range calibration, the nodes."""
        keys = [k for chain in self.chains
                for k in (chain.kf_key, *self.param_keys(chain.rover))]
        if self.options.calibrate_range:
            keys.append(CALIBRATION_KEY)
        return keys + [node_key(n) for n in self.nodes]

    def _root_marginal(self) -> _RootMarginal:
        """The joint marginal of :attr:`_root_keys` at the last update (mean offsets from
        the linearization point and covariance), from the top of the Bayes tree: it costs
        the same at any run length, while iSAM2's own estimate of any variable first
        back-substitutes the whole tree below what the update changed (on Plaza 2 0.2 ms
        per update at the start, 1.5 ms at the end of the drive). The marginal's mean is
        the update's exact Gauss-Newton step (the back-substitution's within its wildfire
        threshold: 1e-11 m apart on Plaza 2)."""
        if self._root is None:
            dims = {ord("x"): 3, ord("l"): self.node_width, ord("c"): 2}
            self._root = _RootMarginal.of(self.isam, self._root_keys,
                                          [dims.get(gtsam.Symbol(k).chr(), 1)
                                           for k in self._root_keys])
        return self._root

    def rover_estimate(self, rover: int = 0) -> tuple[FloatArray, FloatArray]:
        self._end_of_step()
        pose = _vec(self._current_pose(rover))
        if self._rover_cov[rover] is None:
            self._solve_rover_covs()
        cov = self._rover_cov[rover]
        assert cov is not None
        return pose, cov[:3, :3].copy()

    def _solve_rover_covs(self) -> None:
        """:meth:`_solved_rover_cov` of every rover whose covariance is not propagated, from
        one joint marginal of their keyframes and parameters (a team asks for every rover
        after each update; one joint of all costs a third of one per rover)."""
        rovers = [r for r, cov in enumerate(self._rover_cov) if cov is None]
        if not all(self._in_solver(self.chains[r].kf_key) for r in rovers):
            self._flush()
            rovers = list(range(len(self.chains)))
        keys = [[self.chains[r].kf_key, *self.param_keys(r)] for r in rovers]
        flat = [k for ks in keys for k in ks]
        root = self._root_marginal()
        joint = (root.cov(flat) if all(k in root.at for k in flat)
                 else self.isam.jointMarginalCovariance(flat).fullMatrix())
        at = 0
        for rover, ks in zip(rovers, keys, strict=True):
            n = 3 + len(ks) - 1
            self._rover_cov[rover] = self._solved_rover_cov(rover, joint[at:at + n, at:at + n])
            at += n

    def _solved_rover_cov(self, rover: int, joint: FloatArray) -> FloatArray:
        """Joint covariance of rover ``rover`` now (world frame) and its odometry parameters
        from the solver's ``joint`` marginal of its last keyframe (body frame) and
        parameters: the keyframe's marginal composed with the segment since."""
        chain = self.chains[rover]
        kf = self.pose_value(chain.kf_key)
        t = np.eye(joint.shape[0])
        t[:3, :3] = _body_to_world(kf.theta())
        cov = t @ joint @ t.T
        seg = chain.segment
        if seg.steps:
            # first order: the segment offset rotates with the keyframe heading
            off = _rot_t(kf.theta()).T @ (self.scale_value(rover) * seg.t)
            j = np.eye(cov.shape[0])
            j[0, 2], j[1, 2] = -off[1], off[0]
            cov = j @ cov @ j.T
            cov[:3, :3] += _segment_cov_world(seg, kf.theta())
        return cov

    def estimate(self) -> Estimate:
        self._flush()
        values = self.isam.calculateEstimate()
        return self._estimate_from(values, self.isam)

    def finalize(self) -> Estimate:
        """The final estimate at convergence: :data:`FINAL_GAUSS_NEWTON_STEPS` Gauss-Newton
        steps over iSAM2's own graph from its estimate, every factor relinearized at each
        step, and the marginals of the last linearization (Levenberg-Marquardt from
        iSAM2's estimate, with the marginals there as the batch's, where the steps do not
        contract).

        iSAM2's estimate is one Gauss-Newton step from linearization points that may lag it
        by the relinearization thresholds (1 m for positions) and are revisited every
        ``relinearize_skip`` updates only: on rough terrain the map it left was off its
        own optimum by more than its covariance (map NEES 2.2 per degree of freedom, 0.95
        after this step; docs/terrain.md "iSAM2's final map"). ``converge_final = false``
        keeps iSAM2's own estimate and marginals (the refinement costs two linearizations
        of the whole graph).

        With a fixed lag the graph is every factor of the run (kept aside), from the
        window's estimate and each retired variable's when it left: the window's marginal
        priors hold the linearization at which their keyframes left it, which no
        refinement of the window can turn (map NEES 3.0-3.6 per dof, 3.3 with the window
        converged, 0.92 over the whole graph; docs/terrain.md "The fixed-lag final").
        The retired variables start where they left, farther from the optimum than the
        plain iSAM2's estimate: Levenberg-Marquardt there."""
        self._finish_building()
        if not self.options.converge_final:
            return self.estimate()
        self._flush()
        graph = gtsam.NonlinearFactorGraph()
        stepped = None
        if self._lag is None:
            factors = self.isam.getFactorsUnsafe()
            for i in range(factors.size()):
                if factors.exists(i):
                    graph.add(factors.at(i))
            stepped = gauss_newton_steps(graph, self.solution(), FINAL_GAUSS_NEWTON_STEPS)
        else:
            graph.push_back(self._history)
            for factor in self._pair_latest.values():
                graph.add(factor)
        if stepped is None:  # a fixed lag, or not contracting: damped, to convergence
            self._converged = levenberg_marquardt(graph, self.solution(),
                                                  self.options.max_iterations)
            return self._estimate_from(self._converged,
                                       marginals_of(graph, self._converged))
        self._converged, tree = stepped
        return self._estimate_from(self._converged, tree)

    def extras(self) -> dict[str, Any]:
        self._flush()
        return self._extras_from(self.solution())

    def run(self, stream: EventStream) -> EstimatorOutput:
        """The base driver; a team's smoothed paths go to ``extras["smoothed_team_pose"]``
        (K+1, R, 3)."""
        out = super().run(stream)
        if out.team_pose is not None:
            out.extras["smoothed_team_pose"] = self._smoothed_team(
                self.solution(), stream, out.team_pose)
        return out


class BatchSmoother(FactorGraphEstimator):
    """Levenberg-Marquardt over the whole history at :meth:`finalize`."""

    name: ClassVar[str] = "batch"
    summary: ClassVar[str] = (
        "GTSAM batch Levenberg-Marquardt smoother over the whole history (offline)"
    )
    online_gate: ClassVar[bool] = False
    chain_by_default: ClassVar[bool] = False
    online_estimate: ClassVar[bool] = False
    """No rover estimate until the end: nothing to place unknown nodes from."""

    def __init__(self, setup: EstimatorSetup) -> None:
        self.factors: list[Any] = []
        super().__init__(setup)
        if self.options.fixed_lag_s is not None:
            raise ConfigError("batch: fixed_lag_s is an isam2 option (the batch smooths the "
                              "whole history); remove it or use isam2")
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.result: gtsam.Values | None = None
        self._end_of_step()

    def _end_of_step(self) -> None:
        self.graph.push_back(self.new_factors)
        self.values.insert(self.new_values)
        self.new_factors = gtsam.NonlinearFactorGraph()
        self.new_values = gtsam.Values()

    def pose_value(self, key: int) -> gtsam.Pose2:
        if self.new_values.exists(key):
            return self.new_values.atPose2(key)
        return self.values.atPose2(key)

    def point_value(self, key: int) -> FloatArray:
        if self.new_values.exists(key):
            return self._point(self.new_values, key)
        return self._point(self.values, key)

    def vector_value(self, key: int, index: int = 0) -> float:
        if self.new_values.exists(key):
            return float(self.new_values.atVector(key)[index])
        return float(self.values.atVector(key)[index])

    def rover_estimate(self, rover: int = 0) -> tuple[FloatArray, FloatArray]:
        return _vec(self._current_pose(rover)), np.full((3, 3), np.nan)

    def _add(self, factor: Any) -> None:
        super()._add(factor)
        self.factors.append(factor)

    def optimize(self) -> gtsam.Values:
        """Run LM from the current values (with the batch gate, if set); returns the result."""
        self._finish_building()
        result = self._lm(self.graph, self.values)
        gate = self.options.gate_sigma
        if gate is not None:
            drop = {id(f) for f, sigma, _ in self.range_log
                    if abs(float(f.unwhitenedError(result)[0])) > gate * sigma}
            if drop:
                n_drop = sum(m for f, _, m in self.range_log if id(f) in drop)
                self.range_log = [r for r in self.range_log if id(r[0]) not in drop]
                self.factors = [f for f in self.factors if id(f) not in drop]
                self.graph = gtsam.NonlinearFactorGraph()
                for f in self.factors:
                    self.graph.add(f)
                self.stats.rejected += n_drop
                self.stats.used -= n_drop
                result = self._lm(self.graph, result)
        self.result = result
        return result

    def _lm(self, graph: gtsam.NonlinearFactorGraph, init: gtsam.Values) -> gtsam.Values:
        return levenberg_marquardt(graph, init, self.options.max_iterations)

    def finalize(self) -> Estimate:
        result = self.optimize()
        marginals = marginals_of(self.graph, result)
        self._marginals = marginals
        return self._estimate_from(result, marginals)

    def estimate(self) -> Estimate:
        if self.result is None:
            return self.finalize()
        return self._estimate_from(self.result, marginals_of(self.graph, self.result))

    def extras(self) -> dict[str, Any]:
        assert self.result is not None
        return self._extras_from(self.result)

    def run(self, stream: EventStream) -> EstimatorOutput:
        """The base driver, then the smoothed trajectories and marginals as ``rover_pose``
        (and ``team_pose`` / ``team_cov`` for a team)."""
        out = super().run(stream)
        assert self.result is not None
        online = out.team_pose if out.team_pose is not None else out.rover_pose[:, None]
        paths, covs = [], []
        for r, chain in enumerate(self.chains):
            path, idx = self.smoothed_path(self.result, online[:, r], r,
                                           stream.odometry_rover == r)
            keys = [pose_key(k, r) for k in chain.keyframes]
            kf_covs = np.array([_pose_cov_world(self._marginals.marginalCovariance(key),
                                                self.result.atPose2(key)) for key in keys])
            paths.append(path)
            covs.append(kf_covs[idx])
        team = len(self.chains) > 1
        return with_heights(EstimatorOutput(
            times_s=out.times_s, rover_pose=paths[0], rover_cov=covs[0], final=out.final,
            nis=out.nis, nis_dof=out.nis_dof, n_ranges_used=self.stats.used,
            n_ranges_rejected=self.stats.rejected, extras=out.extras,
            team_pose=np.stack(paths, axis=1) if team else None,
            team_cov=np.stack(covs, axis=1) if team else None,
        ), self.setup)


FINAL_GAUSS_NEWTON_STEPS: Final[int] = 2
"""iSAM2's final convergence: Gauss-Newton steps relinearized at the estimate. Measured on
Plaza 2 (docs/benchmarks.md, Plaza section): the first step moves the map by up to 0.3 m,
the second by 2 cm, a third by under 1 mm; two leave the map within 1 mm and the marginal
stds within 0.1 % of Levenberg-Marquardt's convergence at a third of its cost (three
linearizations and four error evaluations of every Python factor, and the marginals
linearized again)."""


def gauss_newton_steps(graph: gtsam.NonlinearFactorGraph, init: gtsam.Values, steps: int
                       ) -> tuple[gtsam.Values, gtsam.GaussianBayesTree] | None:
    """``steps`` undamped Gauss-Newton steps on ``graph`` from ``init`` (each linearized at
    the last step's result, as iSAM2 would with every variable relinearized), and the
    elimination of the last linearization (its marginals, as ``gtsam.Marginals`` of that
    linearization would give them without eliminating it again: at the result of the step
    before, a step within the last one's size). ``None`` where a step is not smaller than
    the one before (largest entry of the tangent step) or the elimination refuses the
    system: the caller takes the damped iterations instead. No error evaluations: each
    costs a call of every Python factor, as a linearization does."""
    values, last = init, math.inf
    for _ in range(steps):
        linear = graph.linearize(values)
        try:
            tree = linear.eliminateMultifrontal()
        except RuntimeError as exc:  # left to the damped iterations, as a failed trial
            if "Indeterminate" not in str(exc):
                raise
            return None
        delta = tree.optimize()
        size = float(np.max(np.abs(delta.vector()), initial=0.0))
        if size >= last and size > 0.0:
            return None
        values, last = values.retract(delta), size
    return values, tree


_LM_LAMBDA_INITIAL, _LM_LAMBDA_FACTOR, _LM_LAMBDA_MAX = 1e-5, 10.0, 1e5
_LM_RELATIVE_TOL = _LM_ABSOLUTE_TOL = 1e-5


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, init: gtsam.Values,
                        max_iterations: int) -> gtsam.Values:
    """Levenberg-Marquardt on ``graph`` from ``init``, driven from Python with GTSAM's
    linearization and sparse elimination, under the defaults of GTSAM's optimizer (initial
    damping 1e-5 times the identity, factor 10, up to 1e5; stop when the error falls by
    less than 1e-5 relative or absolute; a damped system the elimination refuses as
    indeterminate is a failed trial: more damping).

    Why not ``gtsam.LevenbergMarquardtOptimizer``: inside GTSAM's optimizer every call of a
    Python ``CustomFactor`` (the odometry and rover-to-rover factors) copies the whole
    ``Values`` to hand it to Python, so one iteration costs (custom factors) x (variables):
    22 s for a two-rover run of 2,259 steps against 0.5 s here. Values the optimizer holds
    in Python are handed over without a copy."""
    values = init
    error = graph.error(values)
    lam = _LM_LAMBDA_INITIAL
    dims = values.dims()
    for _ in range(max_iterations):
        linear = graph.linearize(values)
        while True:
            try:
                delta = _damped(linear, dims, lam).optimize()
            except RuntimeError as exc:  # as GTSAM's optimizer: a trial the elimination
                if "Indeterminate" not in str(exc):  # refuses is a failed trial
                    raise
                trial_error = math.inf
            else:
                trial = values.retract(delta)
                trial_error = graph.error(trial)
            if trial_error < error:
                break
            lam *= _LM_LAMBDA_FACTOR
            if lam > _LM_LAMBDA_MAX:
                return values
        decrease = error - trial_error
        values, lam = trial, lam / _LM_LAMBDA_FACTOR
        error = trial_error
        if decrease <= _LM_ABSOLUTE_TOL or decrease <= _LM_RELATIVE_TOL * (error + decrease):
            break
    return values


def _damped(linear: gtsam.GaussianFactorGraph, dims: dict[int, int], lam: float
            ) -> gtsam.GaussianFactorGraph:
    """``linear`` with the damping ``lam ||delta||^2`` (one unit prior per variable)."""
    damped = linear.clone()
    sigma = 1.0 / math.sqrt(lam)
    for key, dim in dims.items():
        damped.add(gtsam.JacobianFactor(key, np.eye(dim), np.zeros(dim),
                                        gtsam.noiseModel.Isotropic.Sigma(dim, sigma)))
    return damped


def marginals_of(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> Any:
    """Marginal covariances of ``graph`` linearized at ``values`` (``gtsam.Marginals``).

    GTSAM refuses badly conditioned systems; keep ``lateral_sigma_m`` at or above about
    1e-3 x the along-track odometry sigma."""
    return gtsam.Marginals(graph, values)


__all__ = [
    "BatchSmoother",
    "FactorGraphOptions",
    "Isam2Smoother",
    "RangeMember",
    "odometry_error",
    "ground_launch_error",
    "ground_odometry_error",
    "lifted_range_error",
    "member_range_error",
    "offset_error",
]
