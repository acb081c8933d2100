"""Predict a plan's error without Monte Carlo: covariance analysis along the drive.

For each of a few *geometry draws* (the true drive and landing points of a simulated run,
which decide which ranges exist and where every Jacobian is evaluated; no measurement values
are used), the error covariance of the chosen filter is propagated with the mismatched-filter
analysis of :mod:`phalanx.plan._kernels`: the filter's gains from its own model, the truth's
noise. The RMSE of a Gaussian error vector has a generalized chi distribution; its
percentiles are taken from cheap samples of the predicted covariances, pooled over the
geometry draws (that pooling is what widens the spread the way different landings and drives
widen the Monte Carlo spread). Where the EKF's linearization error makes it overconfident
(the analysis' second-order NEES ratio above 1), each sample gets a log-normal scale whose
spread grows with that ratio (:func:`_heavy_tail`; one coefficient calibrated on the
development plans): the real filter's error in such a run is a nonlinear response to the
run's noise, with a heavier tail than any one Gaussian.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from phalanx.errors import ConfigError
from phalanx.estimators._ekf_kernels import ground_reach
from phalanx.estimators.base import EstimatorSetup
from phalanx.estimators.ekf import EkfOptions, ExtendedKalmanFilter, kernel_terrain
from phalanx.events import EventStream, NodeLaunched
from phalanx.metrics.errors import sample_steps
from phalanx.models.deployment import LAUNCH_SAMPLES_PER_CELL, landing_point, launch_sigmas
from phalanx.models.motion import ground_motion_jacobians
from phalanx.models.noise import gyro_drift_radps, gyro_state_sigmas
from phalanx.models.ranging import lifted_range_jacobian, member_range_jacobian
from phalanx.models.terrain import Terrain
from phalanx.plan._kernels import POSE_SCALE_BIAS, error_analysis
from phalanx.scenario.model import NoiseConfig, Scenario
from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive
from phalanx.simulation.run import estimator_setup
from phalanx.simulation.truth import GroundTruth, simulate_truth
from phalanx.types import BoolArray, FloatArray

PREDICTABLE_ESTIMATORS = ("ekf", "ukf", "ekf_thesis", "ekf_fej")
"""Filters the analysis models: the UKF has the EKF's model, so to first order its error;
``ekf_thesis`` is the EKF with the thesis' filter model (white gyro and speed noise, eq. 37
launch covariance), the mismatched case; ``ekf_fej`` (first-estimate Jacobians) is the
EKF's analysis exactly, the analysis being linearized at the true geometry, where first and
current estimates coincide."""

CHI2_2DOF_95 = 5.991464547107979  # 95 % quantile of chi-square with 2 dof
DEFAULT_DRAWS = 4
NOISE_SIGMAS = (
    "sigma_range_m", "sigma_odometry_scale", "sigma_speed_mps", "gyro_drift_dph",
    "gyro_arw_deg_per_sqrt_h", "gyro_heading_walk_deg_per_sqrt_h", "sigma_launch_range_fraction",
    "sigma_launch_azimuth_deg",
    "sigma_anchor_m", "range_outlier_probability", "sigma_radio_bias_m", "sigma_radio_scale",
)
"""Every random effect of the truth model: zeroed, the simulator gives the planned geometry."""
DEFAULT_SAMPLES = 4000
TAIL_SPREAD_PER_LOG_NEES = 0.24
"""Log-spread of the per-run error scale per unit of ``log`` of the analysis' second-order
NEES ratio (:func:`_nees_indices`, :func:`_heavy_tail`). Where the EKF's linearization
error makes it overconfident, its error in a run is a nonlinear response to that run's
noise (on two development plans the real run's node RMSE over its first-order response
has a median of 1.3-1.5 and a 90th percentile of 4-9), which the Gaussian analysis does
not sample: the Monte Carlo's 75th percentiles sit 8-10 % above the analysis' on the
plans whose filter is inconsistent and not on the others. The one coefficient is
*calibrated* on the 52 development plans (``bench_plan.py accuracy --set dev``, their
stored 150-run Monte Carlo; grid 0-0.4 in steps of 0.02): the value whose median signed
errors of the node and rover 75th percentiles are closest to zero together; the held-out
plans were scored once with it (docs/planner.md)."""
_TINY_M2 = 1e-18
NODE_PAIR_WINDOW_STEPS = 10
"""Node-to-node ranges are merged over windows of this many steps (:func:`_merged_ranges`):
against no merging it moved the default, baseline and collinear predictions by less than
1 % and cut the time of a 50-node plan several fold (docs/planner.md)."""
MAX_CLONES = 25
"""Rover errors at most this many of the metric's sample times are carried jointly (most of
the work grows with this count); the error is smooth on that scale: thinning the 100
default samples to 25 moved the rover median, p75 and p95 by at most 0.5 % (the sampling
noise) on the default, baseline and collinear plans, and cut the time 3x."""


@dataclass(frozen=True)
class Percentiles:
    """RMSE distribution summary (metres)."""

    median_m: float
    p75_m: float
    p95_m: float

    @classmethod
    def of(cls, samples: FloatArray) -> Percentiles | None:
        if samples.size == 0:
            return None
        q = np.percentile(samples, [50, 75, 95])
        return cls(float(q[0]), float(q[1]), float(q[2]))

    def as_dict(self) -> dict[str, float]:
        return {"median_m": self.median_m, "p75_m": self.p75_m, "p95_m": self.p95_m}


@dataclass(frozen=True)
class Prediction:
    """A plan's predicted error.

    Attributes
    ----------
    node_rmse, rover_rmse : predicted RMSE percentiles (``node_rmse`` None: no scored node).
    node_xy : (N, 2) planned landing points, scenario order.
    node_cov : (N, 2, 2) predicted second moment of each node's final error (m^2): its
        covariance plus the second moment of its (second-order) bias, averaged over the
        geometry draws.
    filter_node_cov : (N, 2, 2) what the filter itself claims (its covariance).
    scored : (N,) nodes in the node metric (not anchorized in the draws).
    rover_xy : (K+1, 2) planned drive; ``rover_var_m2`` (K+1,) predicted trace of the rover
        position error covariance per step; ``distance_m`` (K+1,) path length covered.
    node_share : (N,) each node's share of the predicted node mean-square error.
    stretch_m : (start, stop) of the stretch of the drive (path length) where the rover
        error is largest, and ``stretch_share`` its share of the rover mean-square error.
    """

    scenario: str
    estimator: str
    draws: int
    node_rmse: Percentiles | None
    rover_rmse: Percentiles
    node_xy: FloatArray
    node_cov: FloatArray
    filter_node_cov: FloatArray
    scored: BoolArray
    rover_xy: FloatArray
    rover_var_m2: FloatArray
    distance_m: FloatArray
    node_share: FloatArray
    stretch_m: tuple[float, float]
    stretch_share: float
    elapsed_s: float
    anchors: BoolArray = field(default_factory=lambda: np.zeros(0, bool))
    node_rmse_3d: Percentiles | None = None
    """On terrain: the node RMSE with the height errors (the metrics' ``node_rmse_3d_m``);
    ``node_rmse`` is horizontal there, as the metrics' ``node_rmse_m``."""
    map_nees_per_dof: float = math.nan
    """The analysis' own measure of the filter's inconsistency: the mean over the scored
    nodes of ``tr(P_i^-1 M_i) / 2``, ``P_i`` the filter's covariance of node ``i``, ``M_i``
    the predicted second moment of its true error (:attr:`node_cov`), averaged over the
    draws (1: the filter is consistent; NaN: no scored node)."""

    def ellipse_95(self, node: int) -> tuple[float, float, float]:
        """Node's predicted 95 % ellipse: semi-major and semi-minor axes (m), orientation of
        the major axis (degrees from +x)."""
        vals, vecs = np.linalg.eigh(self.node_cov[node])
        vals = np.clip(vals, 0.0, None)
        angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        return (math.sqrt(CHI2_2DOF_95 * vals[1]), math.sqrt(CHI2_2DOF_95 * vals[0]), angle)

    def dominant_nodes(self, count: int = 3) -> list[int]:
        """The scored nodes with the largest share of the node error, largest first."""
        order = np.argsort(-self.node_share)
        return [int(i) for i in order[:count] if self.scored[i]]

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (what the CLI writes and the web page shows)."""
        return {
            "scenario": self.scenario,
            "estimator": self.estimator,
            "draws": self.draws,
            "node_rmse": None if self.node_rmse is None else self.node_rmse.as_dict(),
            **({} if self.node_rmse_3d is None else {
                "node_rmse_3d": self.node_rmse_3d.as_dict()}),
            "rover_rmse": self.rover_rmse.as_dict(),
            "nodes": [
                {
                    "index": i,
                    "xy_m": [float(v) for v in self.node_xy[i]],
                    "anchor": bool(self.anchors[i]) if self.anchors.size else False,
                    "scored": bool(self.scored[i]),
                    "ellipse95_m": [float(v) for v in self.ellipse_95(i)],
                    "share": float(self.node_share[i]),
                }
                for i in range(self.node_xy.shape[0])
            ],
            "dominant_nodes": self.dominant_nodes(),
            "stretch_m": [float(v) for v in self.stretch_m],
            "stretch_share": float(self.stretch_share),
            "map_nees_per_dof": None if math.isnan(self.map_nees_per_dof)
            else self.map_nees_per_dof,
            "elapsed_s": self.elapsed_s,
        }


def planned_landings(scenario: Scenario) -> FloatArray:
    """(N, 2) where each node lands if the drive and the launch are exact."""
    plan = plan_drive(scenario.rover)
    steps = launch_steps(scenario, plan)
    targets = launch_targets(scenario, plan, steps)
    out = np.zeros((scenario.n_nodes, 2))
    for i in range(scenario.n_nodes):
        out[i] = landing_point(plan.poses[steps[i]], targets[i, 0], targets[i, 1])
    return out


def _filter_for(scenario: Scenario, truth: GroundTruth, estimator: str) -> ExtendedKalmanFilter:
    """The EKF with the scenario's settings (the model the UKF shares)."""
    if estimator not in PREDICTABLE_ESTIMATORS:
        raise ConfigError(
            f"estimator '{estimator}': the planner predicts "
            f"{', '.join(PREDICTABLE_ESTIMATORS)} (filters with the EKF's model)"
        )
    from phalanx.estimators import estimator_class, resolve_filter_model

    base, config = resolve_filter_model(estimator, scenario.estimator)
    # The named estimator's own options are checked (a misspelt key is an error, as in a
    # run), then the EKF's subset of them drives the analysis.
    estimator_class(base).parse_options(config.options)
    setup = estimator_setup(scenario.model_copy(update={"estimator": config}), truth)
    known = set(EkfOptions.model_fields)
    options = {k: v for k, v in setup.options.items() if k in known}
    ekf = ExtendedKalmanFilter(
        type(setup)(**{**setup.__dict__, "options": options}), capacity_nodes=0
    )
    if ekf.options.calibrate_range:
        raise ConfigError("estimator.options.calibrate_range: the planner does not model it")
    return ekf


def _merged_ranges(
    stream: EventStream, col_of: dict[int, int], window_steps: int = NODE_PAIR_WINDOW_STEPS,
) -> tuple[np.ndarray, ...]:
    """Ranges as rows (step, col_a, col_b, count, one range of the row, its ends' members),
    sorted by step: the stream's index of one of the row's ranges (its step gives the row's
    geometry) and (R, 2) the members at columns ``col_a`` and ``col_b``.

    Repeats of a pair within a step become one row with the variance divided by the count
    (exact for the linearized update: the stacked update of identical rows equals one row
    with their mean). Ranges between two *nodes* are merged the same way over windows of
    ``window_steps`` steps (never across a launch or an anchorization), applied at the last
    step of the pair in the window: both nodes stand still, so the rows are identical, and
    node-only information commutes with the rover's motion steps (marginalizing the old
    rover pose does not touch it); what changes is only that the rover ranges inside the
    window see that information up to ``window_steps - 1`` steps late. Node pairs are most
    of the rows (96 % on the default plan), so this is most of the analysis' speed.
    """
    lut = np.full(max(col_of, default=0) + 2, -1, dtype=np.int64)
    lut[0] = 0
    for node, col in col_of.items():
        lut[node + 1] = col
    ca = lut[stream.range_member + 1]
    cb = lut[stream.range_other + 1]
    keep = (ca >= 0) & (cb >= 0)
    lo, hi = np.minimum(ca, cb)[keep], np.maximum(ca, cb)[keep]
    steps = stream.range_step[keep].astype(np.int64)
    edges = np.unique(np.concatenate([
        np.arange(0, stream.n_steps + 1, max(1, window_steps)),
        np.asarray(stream.deployment_steps, dtype=np.int64),
        np.asarray(stream.anchorization_steps, dtype=np.int64) + 1,
    ]))
    window = np.searchsorted(edges, steps, side="right") - 1
    group = np.where(lo > 0, stream.n_steps + 1 + window, steps)  # rover rows: per step
    width = int(max(lut.max(), 1)) + 2
    key = (group * width + lo) * width + hi
    by_key = np.argsort(key, kind="stable")  # one sort; within a row, stream order
    sorted_key = key[by_key]
    ends = np.flatnonzero(np.diff(sorted_key, append=sorted_key[-1:] + 1)) + 1
    counts = np.diff(ends, prepend=0)
    uniq = sorted_key[ends - 1]
    final = by_key[ends - 1]  # a row's last range: the stream is in step order
    last = steps[final]
    sample = np.flatnonzero(keep)[final]  # any range of the row (all share its geometry)
    swapped = ca[sample] > cb[sample]
    ends = np.column_stack([stream.range_member[sample], stream.range_other[sample]])
    ends[swapped] = ends[swapped][:, ::-1]
    rest = uniq % (width * width)
    a, b = np.divmod(rest, width)
    order = np.argsort(last, kind="stable")
    return last[order], a[order], b[order], counts[order], sample[order], ends[order]


def _range_geometry(
    scenario: Scenario, truth: GroundTruth, stream: EventStream, setup: EstimatorSetup,
    ranges: np.ndarray, ends: np.ndarray, height_states: bool = False,
) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
    """The true geometry of range rows (``ranges`` indexes the stream's ranges, ``ends``
    (R, 2) the members at each row's ends ``a`` and ``b``): the Jacobian (R, 4) of the range
    model at the truth w.r.t. end ``a``'s and end ``b``'s horizontal position, the true
    distance (R,), which rows are NLOS (R,) (the ground blocks them and ``terrain.blocked =
    "nlos"``) and the Jacobian (R, 2) w.r.t. end ``a``'s and end ``b``'s height state (zero
    where the height is the map's).
    Flat: the 2-D ``[u, -u]``; on terrain the 3-D range between antennas
    (:func:`phalanx.models.ranging.lifted_range_jacobian`, the model the EKF ranges with);
    with ``height_states`` (EKF ``node_height = "state"``) a node's height is its own state
    (:func:`phalanx.models.ranging.member_range_jacobian`, the rover's still the map's)."""
    steps = stream.range_step[ranges]
    end_a, end_b = ends[:, 0], ends[:, 1]

    def place(member: np.ndarray) -> tuple[FloatArray, FloatArray | None]:
        node = np.maximum(member, 0)
        xy = np.where((member < 0)[:, None], truth.rover_poses[steps, :2], truth.node_xy[node])
        if truth.rover_z_m is None or truth.node_z_m is None:
            return xy, None
        z = np.where(member < 0, truth.rover_z_m[steps], truth.node_z_m[node])
        return xy, z + setup.antenna_height_m

    (xy_a, z_a), (xy_b, z_b) = place(end_a), place(end_b)
    jac_z = np.zeros((steps.shape[0], 2))
    if height_states:
        d, jac_a, jac_b = _member_rows(setup, xy_a, z_a, xy_b, z_b, end_a, end_b, jac_z)
    else:
        offsets = setup.range_offsets(steps, end_a, end_b) if setup.lifted else 0.0
        d, jac_a, jac_b = lifted_range_jacobian(xy_a, xy_b, offsets, setup.terrain)
    nlos = np.zeros(d.shape, dtype=bool)
    config = scenario.terrain
    if setup.terrain is not None and config is not None and config.blocked == "nlos" \
            and z_a is not None and z_b is not None:
        nlos = ~setup.terrain.line_of_sight(np.column_stack([xy_a, z_a]),
                                            np.column_stack([xy_b, z_b]), config.clearance_m)
    return np.ascontiguousarray(np.hstack([jac_a, jac_b])), d, nlos, jac_z


def _member_rows(
    setup: EstimatorSetup, xy_a: FloatArray, z_a: FloatArray, xy_b: FloatArray,
    z_b: FloatArray, end_a: np.ndarray, end_b: np.ndarray, jac_z: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Distance and horizontal Jacobians of :func:`_range_geometry`'s rows with node heights
    as states (``z_*`` the antennas' true heights), the height Jacobians into ``jac_z``:
    :func:`~phalanx.models.ranging.member_range_jacobian` with the map's gradient for the
    rover's end, a height state for a node's. A row's rover, if any, is its end ``a`` (the
    rover's columns come first)."""
    assert setup.terrain is not None and (end_b >= 0).all()
    d = np.zeros(end_a.shape[0])
    jac_a, jac_b = np.zeros((d.size, 2)), np.zeros((d.size, 2))
    for rover in (True, False):
        rows = (end_a < 0) == rover
        grad_a = setup.terrain.gradient(xy_a[rows]) if rover else None
        d[rows], jac_a[rows], jac_z[rows, 0], jac_b[rows], jac_z[rows, 1] = \
            member_range_jacobian(xy_a[rows], z_a[rows], xy_b[rows], z_b[rows], 0.0, grad_a)
    return d, jac_a, jac_b


def _motion_rows(truth: GroundTruth, stream: EventStream, terrain: Terrain | None
                 ) -> FloatArray:
    """(K, 2, 5) position rows of the truth's motion Jacobian on terrain
    (:func:`phalanx.models.motion.ground_motion_jacobians` at each true pose), empty when
    flat (the kernel's :func:`~phalanx.plan._kernels.flat_motion_rows` then)."""
    if terrain is None:
        return np.zeros((0, 2, 5))
    rows = np.zeros((stream.n_steps, 2, 5))
    for k in range(stream.n_steps):
        rover = np.array([*truth.rover_poses[k], float(truth.odometry_scale)])
        jac_f, _ = ground_motion_jacobians(rover, stream.odometry[k, 2], stream.odometry[k, 1],
                                           terrain)
        rows[k, :, :4] = jac_f[:2]
        rows[k, 0, 4] = stream.odometry[k, 1]
    return rows


@dataclass(frozen=True)
class _DrawResult:
    node_err_cov: FloatArray  # (2N, 2N) scenario order, covariance of the error
    node_err_bias: FloatArray  # (2N, B) its mean by error source (second-order terms)
    filter_node_cov: FloatArray  # (N, 2, 2)
    scored: BoolArray
    rover_var: FloatArray  # (K+1,) trace of the rover position error's covariance
    clone_cov: FloatArray  # (2S, 2S), empty without clones
    clone_bias: FloatArray  # (2S, B)
    sample_steps: np.ndarray  # (S,) the rover metric's sample steps
    node_err_cov_3d: FloatArray | None = None  # (3N, 3N) with heights, None when flat
    node_err_bias_3d: FloatArray | None = None  # (3N, B)

    def rover_rmse_samples(self, rng: np.random.Generator, n: int) -> FloatArray:
        """Rover RMSE samples from the clones' joint covariance, scaled so that their mean
        square is the exact one over all the metric's sample times (the clones may be a
        thinned subset of them)."""
        per = self.clone_cov.shape[0] // 2
        samples = _rmse_samples(self.clone_cov, self.clone_bias, per, rng, n)
        clone_ms = (np.trace(self.clone_cov) + np.trace(_bias_moment(self.clone_bias))) / per
        exact_ms = self.mean_squares()[1]
        return samples * math.sqrt(exact_ms / clone_ms) if clone_ms > 0 else samples

    def nees_sums(self) -> tuple[float, float, float, int]:
        """Sums over the scored nodes of ``tr(P_i^-1 M_i)``, ``P_i`` the filter's covariance
        of node ``i``, for ``M_i`` the linear analysis' error covariance, the second moment
        of the second-order bias alone, and the whole predicted second moment (with the NLOS
        excess); and the count of nodes summed. Nodes whose filter covariance vanishes
        (launched from an exactly known pose with no launch noise: no error either) are
        left out."""
        second = self.node_err_bias.copy()
        second[:, -1] = 0.0  # the NLOS excess: a modelled bias, not the linearization's
        sums, count = np.zeros(3), 0
        for i in np.flatnonzero(self.scored):
            p = self.filter_node_cov[i]
            if np.trace(p) <= _TINY_M2:
                continue
            rows = slice(2 * i, 2 * i + 2)
            cov = self.node_err_cov[rows, rows]
            for j, m in enumerate((cov, _bias_moment(second[rows]),
                                   cov + _bias_moment(self.node_err_bias[rows]))):
                sums[j] += float(np.trace(np.linalg.solve(p, m)))
            count += 1
        return float(sums[0]), float(sums[1]), float(sums[2]), count

    def mean_squares(self) -> tuple[float, float]:
        """Predicted mean over scored nodes of the squared final error and mean over the
        rover metric's sample times of the squared position error (m^2); NaN node value when
        no node is scored. The rover's bias is known at the clones only, so the clones'
        mean square of the bias is added to the exact covariance part."""
        keep = np.flatnonzero(self.scored)
        diag = np.diag(self.node_err_cov) + np.diag(_bias_moment(self.node_err_bias))
        node = float((diag[2 * keep] + diag[2 * keep + 1]).mean()) if keep.size else math.nan
        per = self.clone_bias.shape[0] // 2
        bias_ms = float(np.trace(_bias_moment(self.clone_bias))) / per if per else 0.0
        return node, float(self.rover_var[self.sample_steps].mean()) + bias_ms


def analyse_draw(
    scenario: Scenario,
    truth: GroundTruth,
    stream: EventStream,
    estimator: str = "ekf",
    clones: bool = True,
    second_order: bool = True,
) -> _DrawResult:
    """The mismatched-filter error analysis for one geometry draw; ``clones=False`` skips the
    rover-error correlation over time (what the rover RMSE percentiles need), about half the
    work, for objectives that use only the mean-square errors; ``second_order=False`` drops
    the EKF's linearization-error terms (:mod:`phalanx.plan._kernels`): the analysis of the
    linearized filter."""
    ekf = _filter_for(scenario, truth, estimator)
    setup = ekf.setup
    noise = scenario.noise
    deps = stream.deployments
    width = ekf.layout.node_width  # 3: node heights as states (x, y, z per node)
    cap = POSE_SCALE_BIAS + width * len(deps)
    col_of = {dep.node: POSE_SCALE_BIAS + width * i for i, dep in enumerate(deps)}
    dep_par = np.zeros((len(deps), 4))
    dep_ground = np.full((len(deps), 5), np.nan)
    for i, dep in enumerate(deps):
        if not isinstance(dep, NodeLaunched):
            raise ConfigError(
                f"nodes[{dep.node}].blind: the planner models nodes whose launch the filter is "
                "told (blind = 'none'); blind drops make the map multi-modal (simulate them "
                "with mhekf or rbpf)")
        pose = truth.rover_poses[stream.deployment_steps[i]]
        if setup.terrain is not None and setup.launch_mode == "along_ground" \
                and dep.range_m > 0.0:  # the EKF's launch along the map, at the truth
            dep_ground[i] = ground_reach(*kernel_terrain(setup.terrain), pose[0], pose[1],
                                         pose[2] + dep.azimuth_rad, dep.range_m,
                                         float(LAUNCH_SAMPLES_PER_CELL))
        else:  # flat, or the level-ground model's reach on the map (ballistic launches)
            dep = setup.ground_launch(pose, dep)  # noqa: PLW2901
        sig_rho, sig_beta = launch_sigmas(dep.range_m, noise.sigma_launch_range_fraction,
                                          math.radians(noise.sigma_launch_azimuth_deg))
        dep_par[i] = (dep.range_m, dep.azimuth_rad, sig_rho**2, sig_beta**2)
    node_slot_xy = truth.node_xy[list(stream.node_ids)] if deps else np.zeros((0, 2))
    P = np.zeros((cap, cap))  # noqa: N806
    C = np.zeros((cap, cap))  # noqa: N806
    P[:3, :3] = setup.initial_cov
    C[:3, :3] = setup.initial_cov
    f_scale = 3 if ekf.layout.with_scale else -1
    f_bias = 4 if ekf.layout.with_bias else -1
    if f_scale >= 0:
        P[3, 3] = setup.sigma_odometry_scale**2
    if f_bias >= 0:
        P[4, 4] = setup.sigma_gyro_bias_radps**2
    C[3, 3] = noise.sigma_odometry_scale**2
    C[4, 4] = gyro_drift_radps(noise) ** 2
    white, _, walk = gyro_state_sigmas(noise, scenario.rover.dt_s)
    f_var = np.array(ekf.rover_variances(0))  # the filter's own per-step process variances
    t_var = np.array([noise.sigma_speed_mps**2, white**2, walk**2])
    r_step, r_a, r_b, r_count, r_sample, r_ends = _merged_ranges(stream, col_of)
    r_h, r_d, r_nlos, r_hz = _range_geometry(scenario, truth, stream, setup, r_sample, r_ends,
                                             width == 3)
    r_var = noise.sigma_range_m**2 / r_count
    r_var_true, r_excess = r_var, np.zeros_like(r_var)
    if r_nlos.any():  # the NLOS excess bias + Exp(tail): its mean, and its variance as noise
        config = scenario.terrain
        r_var_true = r_var + r_nlos * config.nlos_tail_mean_m**2 / r_count
        r_excess = r_nlos * (config.nlos_bias_m + config.nlos_tail_mean_m)
    anc_col = np.array([col_of[a.node] for a in stream.anchorizations], dtype=np.int64)
    rover_sample_steps = sample_steps(stream.n_steps, scenario.metrics.rover_samples)
    stride = max(1, math.ceil(rover_sample_steps.size / MAX_CLONES))
    clone_steps = rover_sample_steps[::stride] if clones else rover_sample_steps[:0]
    true_cov, _, clone_cov, clone_mean, mean = error_analysis(
        P, C, f_scale, f_bias, f_var, t_var, setup.augmentation == "full",
        truth.rover_poses, float(truth.odometry_scale), stream.odometry,
        _motion_rows(truth, stream, setup.terrain),
        np.asarray(stream.deployment_steps, dtype=np.int64), dep_par, dep_ground, node_slot_xy,
        r_step, r_a, r_b, r_h, r_d, r_var, r_var_true, r_excess,
        np.asarray(stream.anchorization_steps, dtype=np.int64), anc_col,
        np.full(len(stream.anchorizations), noise.sigma_anchor_m**2),
        clone_steps, second_order,
        *_height_args(width, setup, ekf.options.sigma_node_height_m, node_slot_xy, r_a, r_b,
                      r_ends, r_hz),
        *kernel_terrain(setup.terrain),
    )
    n = scenario.n_nodes
    cols = np.array([[col_of[j] + i for i in range(width)] for j in range(n)],
                    dtype=np.int64).reshape(n, width)
    flat = cols[:, :2].ravel()
    filt = np.array([P[np.ix_(c[:2], c[:2])] for c in cols]).reshape(n, 2, 2)
    rover_var = true_cov[:, 0, 0] + true_cov[:, 1, 1]
    cov_3d, bias_3d = _node_error_3d(truth, setup, C, mean, cols)
    return _DrawResult(C[np.ix_(flat, flat)], mean[flat], filt, ~truth.anchorized, rover_var,
                       clone_cov, clone_mean, rover_sample_steps, cov_3d, bias_3d)


def _height_args(
    width: int, setup: EstimatorSetup, sigma_node_height_m: float, node_slot_xy: FloatArray,
    r_a: np.ndarray, r_b: np.ndarray, r_ends: np.ndarray, r_hz: FloatArray,
) -> tuple[Any, ...]:
    """The kernel's node-height arguments (``node_width`` ... ``rng_hz`` of
    :func:`~phalanx.plan._kernels.error_analysis`): with height states the map's gradient at
    each slot's true landing and each row's height columns (a node end's ``z`` two columns
    after its ``x``); without them the 2-D layout (``None`` rows: compiled as before)."""
    if width != 3:
        return 2, 0.0, np.zeros_like(node_slot_xy), None, None, None
    assert setup.terrain is not None
    grad = np.ascontiguousarray(setup.terrain.gradient(node_slot_xy).reshape(-1, 2))
    z_a = np.where(r_ends[:, 0] >= 0, r_a + 2, -1).astype(np.int64)
    z_b = np.where(r_ends[:, 1] >= 0, r_b + 2, -1).astype(np.int64)
    return 3, sigma_node_height_m**2, grad, z_a, z_b, np.ascontiguousarray(r_hz)


def _node_error_3d(
    truth: GroundTruth, setup: EstimatorSetup, C: FloatArray, mean: FloatArray,  # noqa: N803
    cols: np.ndarray,
) -> tuple[FloatArray | None, FloatArray | None]:
    """(3N, 3N) covariance and (3N, B) mean of the nodes' ``x, y, z`` errors (the metric's
    3-D node error), scenario order; ``None`` when flat. With height states (``cols`` (N,
    3)) the analysis' own; with the map's heights ``z = h(x, y)`` the horizontal error
    lifted by the map's gradient at the truth (the estimate's height error to first
    order)."""
    if setup.terrain is None or truth.node_z_m is None:
        return None, None
    n = cols.shape[0]
    if cols.shape[1] == 3:
        full = cols.ravel()
        return C[np.ix_(full, full)], mean[full]
    lift = np.zeros((3 * n, 2 * n))
    grad = setup.terrain.gradient(truth.node_xy).reshape(n, 2)
    for j in range(n):
        lift[3 * j:3 * j + 2, 2 * j:2 * j + 2] = np.eye(2)
        lift[3 * j + 2, 2 * j:2 * j + 2] = grad[j]
    flat = cols.ravel()
    return lift @ C[np.ix_(flat, flat)] @ lift.T, lift @ mean[flat]


def _bias_moment(bias: FloatArray) -> FloatArray:
    """Second moment ``E (B c)(B c)^T = (B 1)(B 1)^T + B' B'^T`` of the bias ``B c`` (``B``
    (M, S) by source, ``c`` (S,) the source factors of :func:`_rmse_samples`: i.i.d. Exp(1)
    for the second-order sources, 1 for the last, the NLOS excess; ``B'`` without it)."""
    total = bias.sum(axis=1)
    second = bias[:, :-1]
    return np.outer(total, total) + second @ second.T


def _rmse_samples(
    cov: FloatArray, bias: FloatArray, per: int, rng: np.random.Generator, n: int
) -> FloatArray:
    """RMSE samples, averaged over ``per`` points, of an error vector ``B c + w``: ``w``
    Gaussian with covariance ``cov`` (sampled in its eigenbasis), ``B c`` the bias, ``B``
    (M, S) by error source (the rover, each node's launch, the NLOS excess last) and ``c``
    (S,) one factor per source and sample.

    Why the factors: a second-order source's bias comes from ``q ~ t^2 / (2 d)`` terms, so
    in a run it scales with the squared size of that source's own error, a 2-D Gaussian (a
    node's launch error, the rover's position error); over its mean that is chi-square with
    2 dof over 2, i.e. Exp(1), independent between sources. Its mean is 1, so the mean bias
    is ``B 1``; its spread is what makes the runs with large launch errors the long tail.
    The NLOS excess is a sum over many ranges of independent draws: its mean is its bias in
    every run (factor 1), its spread is in ``cov``."""
    lam, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    lam = np.clip(lam, 0.0, None)
    factors = np.ones((n, bias.shape[1]))
    factors[:, :-1] = rng.exponential(1.0, (n, bias.shape[1] - 1))
    e = factors @ (bias.T @ vecs) + rng.standard_normal((n, lam.size)) * np.sqrt(lam)
    return np.sqrt(np.einsum("ij,ij->i", e, e) / per)


ONE_BLAS_THREAD = threadpool_limits.wrap(limits=1)
"""Decorator of the planner's entry points: their matrices are small (at most a few hundred
wide), where BLAS threads only spin; on the 2 shared cores of docs/benchmarks.md two
threads made the default prediction 2-3x and the 50-node one 1.1-1.5x as expensive in CPU
time, and the default suggestion 1.2x, with the same numbers."""


@ONE_BLAS_THREAD
def predict(
    scenario: Scenario,
    estimator: str | None = None,
    draws: int = DEFAULT_DRAWS,
    seed: int = 0,
    samples: int = DEFAULT_SAMPLES,
    second_order: bool = True,
) -> Prediction:
    """Predict rover and node RMSE percentiles, node ellipses and what dominates the error.

    Parameters
    ----------
    scenario : the plan.
    estimator : ``"ekf"`` or ``"ukf"``; default the scenario's estimator.
    draws : geometry draws (true drive and landings) the analysis is averaged over; 0: the
        planned geometry only (drive as commanded, every node on its target).
    seed : seed of the geometry draws and of the RMSE sampling (the result is reproducible).
    samples : Gaussian samples per draw for the RMSE percentiles.
    second_order : model the EKF's linearization error (the second-order terms of the range,
        launch and motion models, :mod:`phalanx.plan._kernels`); False: the analysis of the
        linearized filter (a lower bound of the EKF's error after long launches).
    """
    start = time.perf_counter()
    name = estimator or scenario.estimator.name
    if draws < 0:
        raise ConfigError(f"draws: need 0 or more, got {draws}")
    # draws, sampler, 3-D sampler, the tail's scale factors
    seeds = np.random.SeedSequence(seed).spawn(draws + 3)
    sampler, sampler_3d, tail_rng = (np.random.default_rng(ss) for ss in seeds[draws:])
    results = [
        analyse_draw(scenario, *simulate_truth(geometry, np.random.default_rng(ss)), name,
                     second_order=second_order)
        for geometry, ss in _geometries(scenario, seeds[:draws])
    ]
    node_samples, rover_samples, node_samples_3d = [], [], []
    n = scenario.n_nodes
    for res in results:
        keep = np.flatnonzero(res.scored)
        if keep.size:
            node_samples.append(_node_rmse_samples(res.node_err_cov, res.node_err_bias, keep,
                                                   2, sampler, samples))
            if res.node_err_cov_3d is not None:
                node_samples_3d.append(_node_rmse_samples(
                    res.node_err_cov_3d, res.node_err_bias_3d, keep, 3, sampler_3d, samples))
        rover_samples.append(res.rover_rmse_samples(sampler, samples))
    nees, ratio = _nees_indices(results)
    node_samples, rover_samples, node_samples_3d = (
        _heavy_tail(np.concatenate(parts), ratio, tail_rng) if parts else None
        for parts in (node_samples, rover_samples, node_samples_3d))
    node_cov = np.mean([_blocks(r.node_err_cov, r.node_err_bias) for r in results], axis=0) \
        if n else np.zeros((0, 2, 2))
    scored = np.mean([r.scored for r in results], axis=0) >= 0.5
    traces = np.trace(node_cov, axis1=1, axis2=2) * scored if n else np.zeros(0)
    share = traces / traces.sum() if traces.sum() > 0 else np.zeros(n)
    plan = plan_drive(scenario.rover)
    distance = np.concatenate([[0.0], np.cumsum(plan.speed_mps * plan.dt_s)])
    rover_var = np.mean([r.rover_var for r in results], axis=0)
    stretch, stretch_share = _worst_stretch(distance, rover_var)
    return Prediction(
        scenario=scenario.name,
        estimator=name,
        draws=draws,
        node_rmse=None if node_samples is None else Percentiles.of(node_samples),
        rover_rmse=Percentiles.of(rover_samples),  # type: ignore[arg-type]
        node_xy=planned_landings(scenario),
        node_cov=node_cov,
        filter_node_cov=np.mean([r.filter_node_cov for r in results], axis=0),
        scored=scored,
        rover_xy=plan.poses[:, :2],
        rover_var_m2=rover_var,
        distance_m=distance,
        node_share=share,
        stretch_m=stretch,
        stretch_share=stretch_share,
        elapsed_s=time.perf_counter() - start,
        anchors=np.array([node.anchor for node in scenario.nodes], dtype=bool),
        node_rmse_3d=None if node_samples_3d is None else Percentiles.of(node_samples_3d),
        map_nees_per_dof=nees,
    )


def _nees_indices(results: list[_DrawResult]) -> tuple[float, float]:
    """The analysis' map NEES/dof (:attr:`Prediction.map_nees_per_dof`) and how much the
    second-order bias raises the linear analysis' NEES (``tr(P^-1 (C + M_2)) / tr(P^-1
    C)`` summed over the scored nodes, ``M_2`` the second moment of the second-order bias):
    the overconfidence the EKF's linearization error causes, with what the linear analysis
    already carries (a mismatched filter model, the NLOS excess) left out. Each averaged
    over the draws; NaN, 1 when no node is scored."""
    sums = np.array([r.nees_sums() for r in results]).reshape(-1, 4)
    sums = sums[(sums[:, 3] > 0) & (sums[:, 0] > 0)]
    if not sums.size:
        return math.nan, 1.0
    return (float(np.mean(sums[:, 2] / (2.0 * sums[:, 3]))),
            float(np.mean(1.0 + sums[:, 1] / sums[:, 0])))


def _heavy_tail(samples: FloatArray, ratio: float, rng: np.random.Generator) -> FloatArray:
    """RMSE samples times a per-sample scale ``exp(sigma z)``, ``z ~ N(0, 1)``, with
    ``sigma = TAIL_SPREAD_PER_LOG_NEES * log(ratio)``, ``ratio`` the second-order NEES
    ratio of :func:`_nees_indices` (1: the linearization adds no overconfidence, and the
    samples are returned as they are)."""
    if not ratio > 1.0 or TAIL_SPREAD_PER_LOG_NEES == 0.0:
        return samples
    sigma = TAIL_SPREAD_PER_LOG_NEES * math.log(ratio)
    return samples * np.exp(sigma * rng.standard_normal(samples.size))


def _node_rmse_samples(
    cov: FloatArray, bias: FloatArray, keep: np.ndarray, width: int,
    rng: np.random.Generator, n: int,
) -> FloatArray:
    """Node RMSE samples (:func:`_rmse_samples`) over the nodes ``keep`` of an error whose
    covariance and bias have ``width`` rows per node (2 horizontal, 3 with the height)."""
    cols = (width * keep[:, None] + np.arange(width)).ravel()
    return _rmse_samples(cov[np.ix_(cols, cols)], bias[cols], keep.size, rng, n)


def nominal_analysis(
    scenario: Scenario, estimator: str | None = None, clones: bool = False,
    second_order: bool = True,
) -> _DrawResult:
    """The analysis on the planned geometry alone: deterministic, what optimizers compare."""
    return analyse_draw(scenario, *nominal_geometry(scenario),
                        estimator or scenario.estimator.name, clones, second_order)


def nominal_geometry(scenario: Scenario) -> tuple[GroundTruth, EventStream]:
    """The planned geometry's truth and stream: the drive as commanded, every node on its
    target, no noise and no dropouts."""
    geometry, ss = _geometries(scenario, [])[0]
    return simulate_truth(geometry, np.random.default_rng(ss))


def with_anchor_subset(
    truth: GroundTruth, stream: EventStream, anchors: set[int]
) -> tuple[GroundTruth, EventStream]:
    """The truth and stream of the same plan with only ``anchors`` anchorized, from those of
    a plan with *more* anchors: anchor flags change nothing in a run but its anchor fixes
    (each node's fix step depends on the drive alone, and the fixes' noise is drawn for
    every node whatever the flags), so an anchor search simulates its geometry once."""
    keep = [i for i, a in enumerate(stream.anchorizations) if a.node in anchors]
    steps = np.where(np.isin(np.arange(truth.anchor_steps.size), list(anchors)),
                     truth.anchor_steps, -1)
    return (replace(truth, anchor_steps=steps),
            replace(stream, anchorizations=tuple(stream.anchorizations[i] for i in keep),
                    anchorization_steps=tuple(stream.anchorization_steps[i] for i in keep)))


def check_one_rover(scenario: Scenario) -> None:
    """The planner plans one rover's drive and nodes: a team is a :class:`ConfigError`."""
    if scenario.n_rovers != 1:
        raise ConfigError(
            f"rovers: the planner plans one rover; this scenario has {scenario.n_rovers} "
            "(plan each rover on its own: Scenario.solo(r), or a file with one [rover])")


def _geometries(
    scenario: Scenario, seeds: list[np.random.SeedSequence]
) -> list[tuple[Scenario, np.random.SeedSequence]]:
    """The scenarios whose simulated truth gives each draw's geometry: the scenario itself
    (one seed per draw), or with no seeds a noise-free copy (the planned geometry)."""
    check_one_rover(scenario)
    if seeds:
        return [(scenario, ss) for ss in seeds]
    exact = scenario.model_copy(update={
        "noise": NoiseConfig(**{k: 0.0 for k in NOISE_SIGMAS}),
        "ranging": scenario.ranging.model_copy(update={"dropout_probability": 0.0}),
    })
    return [(exact, np.random.SeedSequence(0))]


def _blocks(cov: FloatArray, bias: FloatArray) -> FloatArray:
    """(N, 2, 2) second moments of each node's error: its covariance block plus the second
    moment of its bias."""
    n = cov.shape[0] // 2
    moment = cov + _bias_moment(bias)
    return np.array([moment[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(n)])


def _worst_stretch(
    distance_m: FloatArray, rover_var: FloatArray, pieces: int = 10
) -> tuple[tuple[float, float], float]:
    """The tenth of the drive (by time) with the largest rover mean-square error, and its
    share of the total."""
    edges = np.linspace(0, rover_var.shape[0], pieces + 1).astype(int)
    sums = np.array([rover_var[a:b].sum() for a, b in zip(edges[:-1], edges[1:], strict=True)])
    best = int(np.argmax(sums))
    total = float(sums.sum())
    lo, hi = edges[best], max(edges[best + 1] - 1, edges[best])
    return (float(distance_m[lo]), float(distance_m[hi])), (float(sums[best]) / total
                                                           if total > 0 else 0.0)
