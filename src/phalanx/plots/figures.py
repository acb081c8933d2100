"""Whole figures of one simulation, built from the axes-level functions."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from phalanx.plots.errors import plot_position_error, position_sigma
from phalanx.plots.maps import finish_map, plot_nodes, plot_paths
from phalanx.plots.terrain import (
    plot_blocked_share,
    plot_elevation_profile,
    plot_links,
    plot_terrain,
)
from phalanx.simulation.run import SimulationResult
from phalanx.simulation.terrain import link_visibility


def simulation_figures(result: SimulationResult) -> dict[str, Figure]:
    """``{"map": ..., "error": ...}`` for one run; on terrain the map lies on its hillshade
    with the node-node links (blocked ones dashed red), and ``"profile"`` adds the drive's
    elevation profile and the rover links the ground blocks over time."""
    truth, out = result.truth, result.output
    ids = list(out.final.node_ids)

    map_fig = Figure(figsize=(7.5, 7.0), layout="constrained")
    ax = map_fig.add_subplot()
    links = None
    if truth.terrain is not None and result.scenario.terrain is not None:
        links = link_visibility(truth, result.scenario.terrain)
        plot_terrain(ax, truth.terrain)
        plot_links(ax, truth.node_xy[links.node_pairs[:, 0]],
                   truth.node_xy[links.node_pairs[:, 1]], links.node_seen)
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
    ax.text(0.01, 0.01, "planned path = dead-reckoned path (open-loop commands)"
            if links is None else "on terrain: the commands drive the planned horizontal path",
            transform=ax.transAxes, fontsize=7, color="0.4")
    if links is not None:
        x_min, x_max, y_min, y_max = truth.terrain.extent_m
        pad = 10.0 + truth.comm_range_m
        xy = np.vstack([truth.rover_poses[:, :2], truth.node_xy])
        ax.set_xlim(max(x_min, xy[:, 0].min() - pad), min(x_max, xy[:, 0].max() + pad))
        ax.set_ylim(max(y_min, xy[:, 1].min() - pad), min(y_max, xy[:, 1].max() + pad))
        ax.set_aspect("equal", adjustable="box")  # the limits are fixed: shape the box instead

    err_fig = Figure(figsize=(8.0, 3.6), layout="constrained")
    ax2 = err_fig.add_subplot()
    err = np.linalg.norm(truth.rover_poses[:, :2] - out.rover_pose[:, :2], axis=1)
    dr = np.linalg.norm(truth.rover_poses[:, :2] - truth.planned_poses[:, :2], axis=1)
    plot_position_error(ax2, truth.times_s, err, position_sigma(out.rover_cov), dr,
                        label=result.estimator)
    ax2.set_title("rover position error and the filter's own 2-sigma bound")
    figures = {"map": map_fig, "error": err_fig}
    if links is not None:
        figures["profile"] = _profile_figure(result, links)
    return figures


def _profile_figure(result: SimulationResult, links) -> Figure:
    """Elevation profile of the true drive over the rover links the ground blocks."""
    truth = result.truth
    step = np.linalg.norm(np.diff(truth.rover_poses[:, :2], axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(step)])
    fig = Figure(figsize=(8.0, 5.0), layout="constrained")
    top, bottom = fig.subplots(2, 1)
    plot_elevation_profile(top, distance, truth.rover_z_m, distance[truth.launch_steps],
                           truth.node_z_m)
    top.set_title(f"{result.scenario.name}: elevation profile of the drive on "
                  f"{truth.terrain.name}")
    plot_blocked_share(bottom, truth.times_s, links.rover_in_range, links.rover_blocked)
    total = max(int(links.rover_in_range.sum()), 1)
    bottom.set_title(f"rover-node links in range blocked by the ground: "
                     f"{100.0 * links.rover_blocked.sum() / total:.0f} % of link-steps "
                     f"({result.scenario.terrain.blocked})")
    return fig
