"""The terrain of a scenario's run: read from its elevation model or drawn from its
synthetic kind (docs/terrain.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from phalanx.core.truth import GroundTruth
from phalanx.errors import ConfigError
from phalanx.io.dem import MAX_DEM_CELLS, read_dem
from phalanx.models.deployment import landing_point, terrain_landing_point
from phalanx.models.terrain import SYNTHETIC, Terrain
from phalanx.scenario.model import Scenario, TerrainConfig
from phalanx.scenario.plan import plan_drive
from phalanx.types import BoolArray, FloatArray, IntArray

DEFAULT_SYNTHETIC_RESOLUTION_M = 1.0
"""Cell size of a synthetic terrain: the Gale DEM's 1 m, finer than the rover (~1-2 m)."""


def scenario_terrain(scenario: Scenario, rng: np.random.Generator) -> Terrain | None:
    """The run's terrain (``None`` on flat ground, no draw made).

    A synthetic terrain without a fixed ``seed`` is drawn from a child of the run's
    generator (``rng.spawn``), which leaves the run's own stream untouched: a terrain run
    and the flat run of one seed share their odometry, launch and range noise draws.
    """
    config = scenario.terrain
    if config is None:
        return None
    if config.dem is not None:
        return _read_cached(config.dem, config.origin_m, config.resolution_m,
                            config.assume_metres, config.fill_nodata)
    source = np.random.default_rng(config.seed) if config.seed is not None else rng.spawn(1)[0]
    extent = config.extent_m or drive_extent(scenario, config.margin_m)
    resolution = config.resolution_m or DEFAULT_SYNTHETIC_RESOLUTION_M
    cells = ((extent[1] - extent[0]) / resolution + 1) * ((extent[3] - extent[2]) / resolution
                                                          + 1)
    if cells > MAX_DEM_CELLS:
        raise ConfigError(
            f"{scenario.name}: terrain.resolution_m: {resolution:g} m over "
            f"{extent[1] - extent[0]:.0f} m x {extent[3] - extent[2]:.0f} m is {cells:.3g} "
            f"cells, beyond the bound of {MAX_DEM_CELLS:,}; expected a coarser resolution "
            "or a smaller extent_m")
    params = getattr(config, config.kind).model_dump()  # type: ignore[arg-type]
    return SYNTHETIC[config.kind](source, extent, resolution, **params)  # type: ignore[index]


@lru_cache(maxsize=8)
def _read_cached(path: str, origin_m, resolution_m, assume_metres: bool, fill: bool) -> Terrain:
    """One read per file and setting in a process (a Monte Carlo study runs thousands)."""
    return read_dem(path, origin_m, resolution_m, assume_metres, fill)


def drive_extent(scenario: Scenario, margin_m: float) -> tuple[float, float, float, float]:
    """``(x_min, x_max, y_min, y_max)`` of every planned drive of the scenario, grown by
    ``margin_m`` on each side."""
    xy = np.concatenate([plan_drive(r).poses[:, :2]
                         for r in scenario.team_rovers])
    lo, hi = xy.min(axis=0) - margin_m, xy.max(axis=0) + margin_m
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def check_on_map(terrain: Terrain, xy: np.ndarray, what: str, scenario: Scenario) -> None:
    """ConfigError naming the scenario when planned points (..., 2) leave the map."""
    off = ~terrain.contains(xy)
    if off.any():
        bad = np.asarray(xy)[off][0]
        x_min, x_max, y_min, y_max = terrain.extent_m
        raise ConfigError(
            f"{scenario.name}: terrain: the {what} leaves the map {terrain.name} at "
            f"({bad[0]:.1f}, {bad[1]:.1f}) m; expected inside x {x_min:.1f}..{x_max:.1f}, "
            f"y {y_min:.1f}..{y_max:.1f} m (the scenario frame; move terrain.origin_m or "
            "shorten the drive)")


def land(pose: FloatArray, range_m: float, azimuth_rad: float, terrain: Terrain | None,
         config: TerrainConfig | None) -> FloatArray:
    """Horizontal landing point (2,) of a node launched from ``pose`` (3,) at ``range_m``
    and ``azimuth_rad`` (body frame): :func:`landing_point` on flat ground, else
    :func:`terrain_landing_point` in the scenario's launch mode."""
    if terrain is None or config is None:
        return landing_point(pose, range_m, azimuth_rad)
    return terrain_landing_point(pose[:2], pose[2] + azimuth_rad, range_m, terrain,
                                 config.launch, math.radians(config.launch_elevation_deg))


@dataclass(frozen=True)
class LinkVisibility:
    """Which links of a terrain run the ground blocks (for figures and reports).

    Attributes
    ----------
    node_pairs : (L, 2) node index pairs ``i < j`` within communication range (3-D).
    node_seen : (L,) their line of sight.
    rover_in_range : (K+1,) landed nodes within communication range of the rover per step.
    rover_blocked : (K+1,) of those, how many the ground blocks.
    """

    node_pairs: IntArray
    node_seen: BoolArray
    rover_in_range: IntArray
    rover_blocked: IntArray


def link_visibility(truth: GroundTruth, config: TerrainConfig) -> LinkVisibility:
    """The blocked links of a run on terrain (``truth.terrain`` set), with the antennas and
    clearance of ``config``."""
    terrain = truth.terrain
    if terrain is None or truth.node_z_m is None or truth.rover_z_m is None:
        raise ValueError("link_visibility needs a run on terrain")
    lift, comm = config.antenna_height_m, truth.comm_range_m
    nodes = np.column_stack([truth.node_xy, truth.node_z_m + lift])
    rover = np.column_stack([truth.rover_poses[:, :2], truth.rover_z_m + lift])
    pairs, node_seen = node_links(terrain, nodes, comm, config.clearance_m)
    in_range = (np.linalg.norm(rover[:, None, :] - nodes[None, :, :], axis=2) <= comm) & (
        truth.node_present())
    step, node = np.nonzero(in_range)
    seen = terrain.line_of_sight(rover[step], nodes[node], config.clearance_m)
    blocked = np.bincount(step[~seen], minlength=rover.shape[0])
    return LinkVisibility(pairs, node_seen, in_range.sum(axis=1), blocked)


def node_links(terrain: Terrain, nodes_xyz: FloatArray, comm_range_m: float,
               clearance_m: float) -> tuple[IntArray, BoolArray]:
    """The node pairs ``i < j`` (L, 2) whose antennas ``nodes_xyz`` (N, 3) lie within
    ``comm_range_m`` (3-D), and their line of sight (L,)."""
    ia, ib = np.triu_indices(nodes_xyz.shape[0], 1)
    near = np.linalg.norm(nodes_xyz[ia] - nodes_xyz[ib], axis=1) <= comm_range_m
    pairs = np.column_stack([ia[near], ib[near]]).astype(np.int64)
    return pairs, terrain.line_of_sight(nodes_xyz[pairs[:, 0]], nodes_xyz[pairs[:, 1]],
                                        clearance_m)
