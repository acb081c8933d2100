"""One simulation: truth, measurements, an estimator over them, and the run's metrics."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from phalanx._meta import SeedLike, config_hash, finite_or_none, make_rng, package_version
from phalanx.core.truth import GroundTruth
from phalanx.errors import ConfigError, solver_errors
from phalanx.estimators import (
    EstimatorOutput,
    EstimatorSetup,
    make_estimator_for,
    resolve_filter_model,
)
from phalanx.events import EventStream
from phalanx.metrics.run import RunMetrics, compute_metrics
from phalanx.models.noise import filter_sigmas, gyro_state_sigmas
from phalanx.models.terrain import Terrain
from phalanx.scenario.model import Scenario
from phalanx.simulation.truth import simulate_truth

__all__ = [  # the utilities' and metrics' old home re-exports them
    "RunMetrics",
    "SeedLike",
    "SimulationResult",
    "compute_metrics",
    "config_hash",
    "estimator_seed",
    "estimator_setup",
    "finite_or_none",
    "make_rng",
    "package_version",
    "simulate",
]


def estimator_seed(rng: np.random.Generator) -> int:
    """The seed of the estimator's own generator, drawn from the run's generator *after*
    the truth and measurements, so that it changes no other draw of the run; every
    estimator of one run gets a generator from this one seed."""
    return int(rng.integers(0, 2**63 - 1))


def estimator_setup(
    scenario: Scenario, truth: GroundTruth, seed: int | None = None
) -> EstimatorSetup:
    """What the estimator is told: the exact start pose, the matched noise sigmas and, on
    terrain, the map the run happened on (a rover with a perfect map); ``seed``
    (:func:`estimator_seed`) seeds its generator (``None``: a fixed one)."""
    k = truth.times_s.shape[0] - 1
    sigma_v, sigma_w = filter_sigmas(
        scenario.noise, scenario.estimator, k, scenario.rover.dt_s, scenario.rover.speed_mps
    )
    est = scenario.estimator
    gyro_white, gyro_bias, gyro_walk = gyro_state_sigmas(scenario.noise, scenario.rover.dt_s)
    return EstimatorSetup(
        initial_pose=truth.planned_poses[0].copy(),
        initial_cov=np.zeros((3, 3)),
        sigma_speed_mps=sigma_v,
        sigma_turn_rate_radps=sigma_w,
        sigma_odometry_scale=scenario.noise.sigma_odometry_scale,
        odometry_scale=est.odometry_scale,
        augmentation=est.augmentation,
        options=dict(est.options),
        sigma_gyro_white_radps=gyro_white,
        sigma_gyro_bias_radps=gyro_bias,
        sigma_gyro_bias_walk_radps=gyro_walk,
        rng=None if seed is None else np.random.default_rng(seed),
        **map_setup(scenario, truth.terrain),
    )


def map_setup(scenario: Scenario, terrain: Terrain | None) -> dict[str, Any]:
    """The :class:`EstimatorSetup` fields of a run on ``terrain`` (the map the run happened
    on, the antenna height, the launch mode); the flat defaults without one."""
    if scenario.terrain is None:
        return {"terrain": terrain}
    return {"terrain": terrain, "antenna_height_m": scenario.terrain.antenna_height_m,
            "launch_mode": scenario.terrain.launch,
            "launch_elevation_rad": math.radians(scenario.terrain.launch_elevation_deg)}


@dataclass(frozen=True)
class SimulationResult:
    """Everything one simulation produced, with what is needed to regenerate it."""

    scenario: Scenario
    seed: int | None
    truth: GroundTruth
    stream: EventStream
    output: EstimatorOutput
    metrics: RunMetrics
    estimator: str
    wall_time_s: float
    config_hash: str
    version: str

    def summary(self) -> dict[str, object]:
        """Flat summary for printing and JSON."""
        return {
            "scenario": self.scenario.name,
            "estimator": self.estimator,
            "seed": self.seed,
            **self.metrics.as_dict(),
            "wall_time_s": self.wall_time_s,
            "config_hash": self.config_hash,
            "version": self.version,
        }


def simulate(
    scenario: Scenario | None = None,
    seed: SeedLike = 0,
    estimator: str | None = None,
) -> SimulationResult:
    """Simulate one run of ``scenario`` and estimate it.

    Parameters
    ----------
    scenario : a :class:`~phalanx.scenario.Scenario`; ``None`` uses the built-in default.
    seed : the run's seed; every random draw of the run flows from it.
    estimator : estimator name overriding ``scenario.estimator.name``.

    Returns
    -------
    SimulationResult with truth, estimator output and metrics.
    """
    if scenario is None:
        from phalanx.scenario import default_scenario

        scenario = default_scenario()
    if scenario.rover is None:
        raise ConfigError(
            f"{scenario.name}: a team scenario ([[rovers]]): simulate it with "
            "phalanx.simulation.team.simulate_team"
        )
    name = estimator or scenario.estimator.name
    start = time.perf_counter()
    rng = make_rng(seed)
    truth, stream = simulate_truth(scenario, rng)
    base, config = resolve_filter_model(name, scenario.estimator)
    filter_scenario = scenario.model_copy(update={"estimator": config})
    setup = estimator_setup(filter_scenario, truth, estimator_seed(rng))
    with solver_errors(f"estimator '{name}' on scenario '{scenario.name}'"):
        output = make_estimator_for(base, setup, stream).run(stream)
    metrics = compute_metrics(scenario, truth, output)
    wall = time.perf_counter() - start
    return SimulationResult(
        scenario=scenario,
        seed=seed if isinstance(seed, int) else None,
        truth=truth,
        stream=stream,
        output=output,
        metrics=metrics,
        estimator=name,
        wall_time_s=wall,
        config_hash=config_hash(scenario),
        version=package_version(),
    )

