"""Metrics of thesis §3.2 and estimator consistency (NEES, NIS); imported on first use."""

from __future__ import annotations

from typing import TYPE_CHECKING

from phalanx._lazy import lazy_getattr

if TYPE_CHECKING:  # pragma: no cover
    from phalanx.metrics.consistency import chi2_mean_interval, nees, pose_error
    from phalanx.metrics.errors import node_rmse, rover_rmse, sample_steps
    from phalanx.metrics.geometry import (
        articulation_points,
        collinearity,
        communication_graph,
        mean_momentary_collinearity,
    )

__getattr__ = lazy_getattr(__name__, {
    "chi2_mean_interval": "phalanx.metrics.consistency",
    "nees": "phalanx.metrics.consistency",
    "pose_error": "phalanx.metrics.consistency",
    "node_rmse": "phalanx.metrics.errors",
    "rover_rmse": "phalanx.metrics.errors",
    "sample_steps": "phalanx.metrics.errors",
    "articulation_points": "phalanx.metrics.geometry",
    "collinearity": "phalanx.metrics.geometry",
    "communication_graph": "phalanx.metrics.geometry",
    "mean_momentary_collinearity": "phalanx.metrics.geometry",
})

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
