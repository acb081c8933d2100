"""Terrain under the map (hillshade and contours), links the ground blocks, and the drive's
elevation profile; axes-level functions, nothing computed here but the shading."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import LightSource

from phalanx.models.terrain import Terrain
from phalanx.types import BoolArray, FloatArray


def plot_terrain(ax: Axes, terrain: Terrain, contour_step_m: float | None = None) -> None:
    """Hillshade of ``terrain`` (sun from the north-west, 45 degrees up) tinted by height,
    with contour lines every ``contour_step_m`` (``None``: about ten levels)."""
    heights = terrain.heights_m
    x_min, x_max, y_min, y_max = terrain.extent_m
    dx, dy = terrain.spacing_m
    shade = LightSource(azdeg=315, altdeg=45).shade(
        heights, cmap=_terrain_cmap(), vert_exag=1.0, dx=dx, dy=dy, blend_mode="soft")
    ax.imshow(shade, origin="lower", zorder=0, alpha=0.85,
              extent=(x_min - dx / 2, x_max + dx / 2, y_min - dy / 2, y_max + dy / 2))
    relief = float(heights.max() - heights.min())
    if relief > 0.0:
        step = contour_step_m or _nice_step(relief / 10.0)
        levels = np.arange(np.floor(heights.min() / step) * step, heights.max() + step, step)
        x = x_min + dx * np.arange(heights.shape[1])
        y = y_min + dy * np.arange(heights.shape[0])
        cs = ax.contour(x, y, heights, levels=levels, colors="0.25", linewidths=0.4,
                        alpha=0.6, zorder=1)
        ax.clabel(cs, fontsize=6, fmt=f"%.{max(0, -int(np.floor(np.log10(step))))}f m")
    ax.set_xlim(x_min, x_max)
    ax.set_ylim(y_min, y_max)


def _terrain_cmap():
    from matplotlib import colormaps

    return colormaps["gist_earth"]


def _nice_step(raw: float) -> float:
    """1, 2 or 5 times a power of ten, at or above ``raw``."""
    power = 10.0 ** np.floor(np.log10(raw))
    return float(next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw))


def plot_links(
    ax: Axes, a_xy: FloatArray, b_xy: FloatArray, seen: BoolArray, what: str = "node-node"
) -> None:
    """Links between points ``a_xy``, ``b_xy`` (L, 2): with line of sight thin green, blocked
    by the ground dashed red (``seen`` (L,) bool)."""
    seen = np.asarray(seen, dtype=bool)
    segments = np.stack([a_xy, b_xy], axis=1)
    if seen.any():
        ax.add_collection(LineCollection(segments[seen], colors="tab:green", linewidths=0.6,
                                         alpha=0.6, zorder=2, label=f"{what} link in sight"))
    if (~seen).any():
        ax.add_collection(LineCollection(segments[~seen], colors="tab:red", linewidths=1.0,
                                         linestyles="--", zorder=2,
                                         label=f"{what} link blocked"))


def plot_elevation_profile(
    ax: Axes,
    distance_m: FloatArray,
    rover_z_m: FloatArray,
    launch_distance_m: FloatArray | None = None,
    node_z_m: FloatArray | None = None,
) -> None:
    """Ground height under the rover (K+1,) against distance driven (K+1,), with each node's
    landing height (N,) marked at the distance of its launch."""
    ax.fill_between(distance_m, rover_z_m, rover_z_m.min() - 1.0, color="0.85", lw=0)
    ax.plot(distance_m, rover_z_m, color="k", lw=1.2, label="ground under the rover")
    if launch_distance_m is not None and node_z_m is not None:
        ax.scatter(launch_distance_m, node_z_m, marker="^", color="tab:brown", zorder=3,
                   label="node landing height (at launch distance)")
    ax.set_xlabel("distance driven [m]")
    ax.set_ylabel("height [m]")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=7)


def plot_blocked_share(ax: Axes, times_s: FloatArray, in_range: FloatArray,
                       blocked: FloatArray) -> None:
    """Rover-node links in communication range and how many the ground blocks, per step."""
    ax.step(times_s, in_range, where="post", color="0.4", lw=0.9, label="rover links in range")
    ax.step(times_s, blocked, where="post", color="tab:red", lw=0.9, label="blocked by ground")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("links")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=7)
