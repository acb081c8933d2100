"""Metrics of thesis §3.2 and estimator consistency (NEES, NIS)."""

from phalanx.metrics.consistency import chi2_mean_interval, nees, pose_error
from phalanx.metrics.errors import node_rmse, rover_rmse, sample_steps
from phalanx.metrics.geometry import (
    articulation_points,
    collinearity,
    communication_graph,
    mean_momentary_collinearity,
)

__all__ = [
    "articulation_points",
    "chi2_mean_interval",
    "collinearity",
    "communication_graph",
    "mean_momentary_collinearity",
    "nees",
    "node_rmse",
    "pose_error",
    "rover_rmse",
    "sample_steps",
]
