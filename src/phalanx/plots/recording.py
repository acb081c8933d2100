"""Figures of an estimator run on a recording: the map and the error over time."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from phalanx.plots.errors import plot_position_error, position_sigma
from phalanx.plots.maps import finish_map, plot_nodes, plot_paths

if TYPE_CHECKING:
    from phalanx.datasets.evaluate import EvaluationResult


def recording_figures(result: EvaluationResult) -> dict[str, Figure]:
    """``{"map": ..., "error": ...}`` for one :class:`EvaluationResult`.

    The map shows the true (GT) and estimated rover paths, dead reckoning, surveyed and
    estimated beacons with 95 % ellipses; the error figure shows the rover position error
    over time with the filter's 2-sigma bound and the dead-reckoning error.
    """
    rec = result.recording
    out = result.output
    fig_map = Figure(figsize=(7.5, 6.5))
    ax = fig_map.add_subplot()
    true_xy = None if rec.true_poses is None else rec.true_poses[:, :2]
    plot_paths(ax, true_xy=true_xy, est_xy=out.rover_pose[:, :2],
               dead_reckoned_xy=rec.dead_reckoning()[:, :2])
    have = np.isfinite(result.beacon_xy).all(axis=1)
    surveyed = None if np.isnan(rec.beacon_xy).any() else rec.beacon_xy
    plot_nodes(ax, surveyed, result.beacon_xy[have], result.beacon_cov[have],
               labels=[str(b) for b in result.beacon_ids] if surveyed is not None else None)
    finish_map(ax, f"{rec.name}: {result.estimator}, {result.mode} mode "
                   f"(beacon RMSE {result.beacon_rmse_m:.2f} m, path RMSE "
                   f"{result.path_rmse_m:.2f} m)")
    fig_err = Figure(figsize=(8.0, 3.8))
    ax2 = fig_err.add_subplot()
    t = out.times_s - out.times_s[0]
    if np.isfinite(result.path_error_m).any():
        plot_position_error(ax2, t, result.path_error_m, position_sigma(out.rover_cov),
                            result.dead_reckoning_error_m, label=result.estimator)
        ax2.set_ylim(0.0, max(3.0 * float(np.nanpercentile(result.path_error_m, 99)), 1.0))
    else:
        plot_position_error(ax2, t, np.full(t.shape, np.nan), position_sigma(out.rover_cov),
                            label=result.estimator)
    ax2.set_title(f"{rec.name}: rover position error (against ground truth)")
    fig_map.tight_layout()
    fig_err.tight_layout()
    return {"map": fig_map, "error": fig_err}
