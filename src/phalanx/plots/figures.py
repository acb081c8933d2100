"""Whole figures of one simulation, built from the axes-level functions."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from phalanx.plots.errors import plot_position_error, position_sigma
from phalanx.plots.maps import finish_map, plot_nodes, plot_paths
from phalanx.simulation.run import SimulationResult


def simulation_figures(result: SimulationResult) -> dict[str, Figure]:
    """``{"map": ..., "error": ...}`` for one run."""
    truth, out = result.truth, result.output
    ids = list(out.final.node_ids)

    map_fig = Figure(figsize=(7.5, 7.0), layout="constrained")
    ax = map_fig.add_subplot()
    plot_paths(ax, planned_xy=truth.planned_poses[:, :2], true_xy=truth.rover_poses[:, :2],
               est_xy=out.rover_pose[:, :2])
    plot_nodes(
        ax,
        true_xy=truth.node_xy,
        est_xy=out.final.node_xy if ids else None,
        est_cov=out.final.node_covs() if ids else None,
        anchors=truth.anchorized,
        comm_range_m=truth.comm_range_m,
        labels=[str(i) for i in range(truth.node_xy.shape[0])],
    )
    m = result.metrics
    finish_map(ax, f"{result.scenario.name} / {result.estimator}, seed {result.seed}: rover "
                   f"RMSE {m.rover_rmse_m:.2f} m, node RMSE {m.node_rmse_m:.2f} m")
    ax.text(0.01, 0.01, "planned path = dead-reckoned path (open-loop commands)",
            transform=ax.transAxes, fontsize=7, color="0.4")

    err_fig = Figure(figsize=(8.0, 3.6), layout="constrained")
    ax2 = err_fig.add_subplot()
    err = np.linalg.norm(truth.rover_poses[:, :2] - out.rover_pose[:, :2], axis=1)
    dr = np.linalg.norm(truth.rover_poses[:, :2] - truth.planned_poses[:, :2], axis=1)
    plot_position_error(ax2, truth.times_s, err, position_sigma(out.rover_cov), dr,
                        label=result.estimator)
    ax2.set_title("rover position error and the filter's own 2-sigma bound")
    return {"map": map_fig, "error": err_fig}
