"""The terrain of a scenario's run: read from its elevation model or drawn from its
synthetic kind (docs/terrain.md)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from phalanx.errors import ConfigError
from phalanx.io.dem import read_dem
from phalanx.models.terrain import SYNTHETIC, Terrain
from phalanx.scenario.model import Scenario
from phalanx.scenario.plan import plan_drive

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
