"""The metrics of one run (SPEC.md "Metrics") from its truth and an estimator's output."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from phalanx.core.truth import GroundTruth
from phalanx.estimators.base import EstimatorOutput
from phalanx.metrics.consistency import nees, pose_error
from phalanx.metrics.errors import node_rmse, rover_rmse, sample_steps
from phalanx.metrics.geometry import (
    articulation_points,
    collinearity,
    mean_momentary_collinearity,
)
from phalanx.scenario.model import Scenario
from phalanx.types import FloatArray


@dataclass(frozen=True)
class RunMetrics:
    """One value per simulation (SPEC.md "Metrics"). Lengths in metres.

    NaN marks a metric that does not apply (node RMSE with no non-anchor node, collinearity
    with fewer than two nodes).

    On terrain (truth with heights) the position errors above are horizontal, and
    ``rover_rmse_3d_m`` / ``node_rmse_3d_m`` add the error of the estimated heights (the
    map's height at the estimated position, or a height state): the same samples and nodes.
    ``None`` when flat (and then absent from :meth:`as_dict`, so flat rows are unchanged).
    """

    rover_rmse_m: float
    node_rmse_m: float
    rover_max_error_m: float
    node_max_error_m: float
    dead_reckoning_rmse_m: float
    rover_nees_mean: float
    map_nees: float
    map_nees_dof: int
    nis_per_dof: float
    n_nodes: int
    n_anchors: int
    n_ranges_used: int
    n_ranges_rejected: int
    collinearity: float
    mean_momentary_collinearity: float
    n_articulation_points: int
    rover_rmse_3d_m: float | None = None
    node_rmse_3d_m: float | None = None

    def as_dict(self) -> dict[str, float | int]:
        return {k: v for k, v in asdict(self).items() if v is not None}


def _node_estimates(truth: GroundTruth, output: EstimatorOutput) -> tuple[FloatArray, FloatArray]:
    """Estimated node positions (N, 2) in scenario order (NaN for nodes never estimated) and
    the scenario indices of the estimated nodes in deployment order."""
    n = truth.node_xy.shape[0]
    est = np.full((n, 2), np.nan)
    order = np.array(output.final.node_ids, dtype=np.int64)
    if order.size:
        est[order] = output.final.node_xy
    return est, order


def _errors_3d(
    scenario: Scenario, truth: GroundTruth, output: EstimatorOutput, est_nodes: FloatArray,
    order: FloatArray,
) -> tuple[float | None, float | None]:
    """Rover and node RMSE in 3-D (:class:`RunMetrics`), ``None`` when truth or estimate is
    flat."""
    node_z = output.final.node_z_m
    if truth.rover_z_m is None or truth.node_z_m is None or output.rover_z_m is None \
            or node_z is None:
        return None, None
    true_rover = np.column_stack([truth.rover_poses[:, :2], truth.rover_z_m])
    est_rover = np.column_stack([output.rover_pose[:, :2], output.rover_z_m])
    est_z = np.full(truth.node_xy.shape[0], np.nan)
    if order.size:
        est_z[order] = node_z
    return (rover_rmse(true_rover, est_rover, scenario.metrics.rover_samples),
            node_rmse(np.column_stack([truth.node_xy, truth.node_z_m]),
                      np.column_stack([est_nodes, est_z]), truth.anchorized))


def compute_metrics(
    scenario: Scenario, truth: GroundTruth, output: EstimatorOutput
) -> RunMetrics:
    """Metrics of one run from its truth and an estimator's output."""
    samples = scenario.metrics.rover_samples
    est_nodes, order = _node_estimates(truth, output)
    rover_err = np.linalg.norm(truth.rover_poses[:, :2] - output.rover_pose[:, :2], axis=1)
    idx = sample_steps(truth.times_s.shape[0] - 1, samples)
    rover_nees = nees(
        pose_error(truth.rover_poses[idx], output.rover_pose[idx]), output.rover_cov[idx]
    )
    scored = ~truth.anchorized
    node_err = np.linalg.norm(truth.node_xy - est_nodes, axis=1)
    map_nees_value, map_dof = float("nan"), 0
    if order.size and scored[order].any():
        pick = np.flatnonzero(scored[order])
        cols = np.stack([2 * pick, 2 * pick + 1], axis=1).ravel()
        err = (output.final.node_xy[pick] - truth.node_xy[order[pick]]).ravel()
        cov = output.final.map_cov[np.ix_(cols, cols)]
        # the dof are the directions the covariance spans: a node known exactly (dropped at
        # the known start) adds no variance, and nees() (a pseudo-inverse) leaves it out;
        # matrix_rank's tolerance is the pseudo-inverse's (largest singular value x size x eps)
        map_dof = int(np.linalg.matrix_rank(cov, hermitian=True))
        if map_dof:
            map_nees_value = float(nees(err, cov))
    n_nodes = truth.node_xy.shape[0]
    final_nodes = truth.node_xy
    rover_3d, node_3d = _errors_3d(scenario, truth, output, est_nodes, order)
    return RunMetrics(
        rover_rmse_m=rover_rmse(truth.rover_poses[:, :2], output.rover_pose[:, :2], samples),
        node_rmse_m=node_rmse(truth.node_xy, est_nodes, truth.anchorized),
        rover_max_error_m=float(rover_err.max()),
        node_max_error_m=float(node_err[scored].max()) if scored.any() else float("nan"),
        dead_reckoning_rmse_m=rover_rmse(
            truth.rover_poses[:, :2], truth.planned_poses[:, :2], samples
        ),
        rover_nees_mean=float(np.mean(rover_nees)),
        map_nees=map_nees_value,
        map_nees_dof=map_dof,
        nis_per_dof=float(output.nis.sum() / output.nis_dof.sum())
        if output.nis_dof.sum() > 0
        else float("nan"),
        n_nodes=n_nodes,
        n_anchors=int(truth.anchorized.sum()),
        n_ranges_used=output.n_ranges_used,
        n_ranges_rejected=output.n_ranges_rejected,
        collinearity=collinearity(final_nodes) if n_nodes >= 2 else float("nan"),
        mean_momentary_collinearity=mean_momentary_collinearity(
            truth.rover_poses[:, :2], final_nodes, truth.launch_steps, samples
        ),
        n_articulation_points=len(articulation_points(final_nodes, truth.comm_range_m))
        if n_nodes >= 3
        else 0,
        rover_rmse_3d_m=rover_3d,
        node_rmse_3d_m=node_3d,
    )
