"""Figures of a team run: one colour per rover, rover-to-rover ranging links, shared nodes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from phalanx.events import EventStream
from phalanx.models.terrain import Terrain
from phalanx.plots.maps import finish_map, plot_nodes
from phalanx.plots.terrain import plot_links, plot_terrain
from phalanx.types import BoolArray, FloatArray, IntArray

MAX_LINKS = 300
"""At most this many rover-to-rover ranges are drawn (evenly spaced), so the map stays
readable on recordings with thousands."""


@dataclass(frozen=True)
class TerrainView:
    """What the team map shows of the ground: the map, the nodes' true positions (N, 2),
    the node pairs within range (L, 2) with their line of sight (L,), and the margin
    (m) kept around the drives and nodes."""

    terrain: Terrain
    node_xy: FloatArray
    node_pairs: IntArray
    node_seen: BoolArray
    pad_m: float


def _zoom(ax: Axes, extent_m: tuple[float, float, float, float], xy: FloatArray,
          pad_m: float) -> None:
    """Limit the axes to ``xy`` (M, 2) grown by ``pad_m``, inside the map's extent."""
    x_min, x_max, y_min, y_max = extent_m
    ax.set_xlim(max(x_min, xy[:, 0].min() - pad_m), min(x_max, xy[:, 0].max() + pad_m))
    ax.set_ylim(max(y_min, xy[:, 1].min() - pad_m), min(y_max, xy[:, 1].max() + pad_m))
    ax.set_aspect("equal", adjustable="box")


def rover_colour(rover: int) -> str:
    """Colour of rover ``rover`` (matplotlib's qualitative cycle)."""
    return f"C{rover % 10}"


def rover_links(stream: EventStream, team_xy: FloatArray, limit: int = MAX_LINKS) -> FloatArray:
    """Segments (M, 2, 2) between the two rovers of each rover-to-rover range, at the
    positions ``team_xy`` (K+1, R, 2) of its step; at most ``limit``, evenly spaced."""
    both = np.flatnonzero((stream.range_member < 0) & (stream.range_other < 0))
    if both.size > limit:
        both = both[np.linspace(0, both.size - 1, limit).astype(np.int64)]
    steps = stream.range_step[both]
    a = team_xy[steps, -1 - stream.range_member[both]]
    b = team_xy[steps, -1 - stream.range_other[both]]
    return np.stack([a, b], axis=1).reshape(-1, 2, 2)


def plot_team_paths(
    ax: Axes, names: Sequence[str], est_paths: Sequence[FloatArray],
    true_paths: Sequence[FloatArray | None], dr_paths: Sequence[FloatArray | None] = (),
    links: FloatArray | None = None,
) -> None:
    """Each rover's estimated path (solid, its colour), true path (thin black) and dead
    reckoning (dashed, its colour); rover-to-rover links in light grey."""
    if links is not None and links.size:
        ax.add_collection(LineCollection(list(links), colors="0.75", lw=0.4, zorder=0,
                                         label="rover-to-rover range"))
    for r, name in enumerate(names):
        colour = rover_colour(r)
        true = true_paths[r] if r < len(true_paths) else None
        if true is not None:
            ax.plot(*true[:, :2].T, color="k", lw=0.8, alpha=0.6,
                    label="true paths" if r == 0 else None)
        dr = dr_paths[r] if r < len(dr_paths) else None
        if dr is not None:
            ax.plot(*dr[:, :2].T, color=colour, ls="--", lw=0.8, alpha=0.7,
                    label="dead reckoning" if r == 0 else None)
        ax.plot(*est_paths[r][:, :2].T, color=colour, lw=1.3, label=f"rover {name}")
        ax.plot(*est_paths[r][0, :2], "o", color=colour, ms=5)


def plot_team_errors(
    ax: Axes, names: Sequence[str], times_s: Sequence[FloatArray],
    errors_m: Sequence[FloatArray], dr_errors_m: Sequence[FloatArray] = (),
) -> None:
    """Position error over time per rover (solid) and its dead reckoning's (dashed)."""
    for r, name in enumerate(names):
        colour = rover_colour(r)
        ax.plot(times_s[r], errors_m[r], color=colour, lw=1.0, label=f"rover {name}")
        if r < len(dr_errors_m):
            ax.plot(times_s[r], dr_errors_m[r], color=colour, ls="--", lw=0.8, alpha=0.7)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, title="dashed: dead reckoning", title_fontsize=8)


def team_figures(
    title: str, names: Sequence[str], stream: EventStream, team_pose: FloatArray,
    rover_steps: Sequence[FloatArray], true_paths: Sequence[FloatArray | None],
    dr_paths: Sequence[FloatArray | None], true_nodes: FloatArray | None,
    est_nodes: FloatArray, node_covs: FloatArray, ground: TerrainView | None = None,
) -> dict[str, Figure]:
    """``{"map": ..., "error": ...}``: the team map (one colour per rover, rover-to-rover
    links, nodes with 95 % ellipses) and each rover's error over time.

    ``team_pose`` (K+1, R, 3) every rover after each step; ``rover_steps[r]`` the steps of
    rover ``r``'s own poses; ``true_paths[r]``, ``dr_paths[r]`` (K_r+1, 3) at those steps.
    On terrain (``ground``) the map lies on its hillshade with the node-node links
    (blocked ones dashed red), as the single rover's map.
    """
    est_paths = [team_pose[np.asarray(s, dtype=np.int64), r] for r, s in enumerate(rover_steps)]
    fig_map = Figure(figsize=(7.5, 6.5))
    ax = fig_map.add_subplot()
    if ground is not None:
        plot_terrain(ax, ground.terrain)
        pairs = ground.node_pairs
        plot_links(ax, ground.node_xy[pairs[:, 0]], ground.node_xy[pairs[:, 1]],
                   ground.node_seen)
    plot_team_paths(ax, names, est_paths, true_paths, dr_paths,
                    rover_links(stream, team_pose[:, :, :2]))
    plot_nodes(ax, true_nodes, est_nodes, node_covs)
    finish_map(ax, title)
    if ground is not None:
        _zoom(ax, ground.terrain.extent_m,
              np.vstack([*(p[:, :2] for p in est_paths), ground.node_xy]), ground.pad_m)
    fig_err = Figure(figsize=(8.0, 3.8))
    ax2 = fig_err.add_subplot()
    times = stream.times_s - stream.times_s[0]
    have = [t is not None for t in true_paths]
    if all(have):
        errs = [np.linalg.norm(e[:, :2] - t[:, :2], axis=1)  # type: ignore[index]
                for e, t in zip(est_paths, true_paths, strict=True)]
        drs = [np.linalg.norm(d[:, :2] - t[:, :2], axis=1)  # type: ignore[index]
               for d, t in zip(dr_paths, true_paths, strict=True) if d is not None]
        plot_team_errors(ax2, names, [times[np.asarray(s, dtype=np.int64)] for s in rover_steps],
                         errs, drs)
    ax2.set_title(f"{title}: position error per rover")
    fig_map.tight_layout()
    fig_err.tight_layout()
    return {"map": fig_map, "error": fig_err}
