"""One simulation: truth, measurements, an estimator over them, and the run's metrics."""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from phalanx.errors import solver_errors
from phalanx.estimators import (
    EstimatorOutput,
    EstimatorSetup,
    make_estimator_for,
    resolve_filter_model,
)
from phalanx.events import EventStream
from phalanx.metrics.consistency import nees, pose_error
from phalanx.metrics.errors import node_rmse, rover_rmse, sample_steps
from phalanx.metrics.geometry import (
    articulation_points,
    collinearity,
    mean_momentary_collinearity,
)
from phalanx.models.noise import filter_sigmas, gyro_state_sigmas
from phalanx.scenario.model import Scenario
from phalanx.simulation.truth import GroundTruth, simulate_truth
from phalanx.types import FloatArray
from phalanx.version import package_version

SeedLike = int | np.random.SeedSequence | np.random.Generator


def config_hash(scenario: Scenario) -> str:
    """SHA-256 (first 16 hex digits) of the resolved scenario, defaults included."""
    return hashlib.sha256(scenario.model_dump_json().encode()).hexdigest()[:16]


def make_rng(seed: SeedLike) -> np.random.Generator:
    """The run's one generator from an int, a SeedSequence, or a Generator (used as is)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def estimator_seed(rng: np.random.Generator) -> int:
    """The seed of the estimator's own generator, drawn from the run's generator *after*
    the truth and measurements, so that it changes no other draw of the run; every
    estimator of one run gets a generator from this one seed."""
    return int(rng.integers(0, 2**63 - 1))


def estimator_setup(
    scenario: Scenario, truth: GroundTruth, seed: int | None = None
) -> EstimatorSetup:
    """What the estimator is told: the exact start pose and the matched noise sigmas;
    ``seed`` (:func:`estimator_seed`) seeds its generator (``None``: a fixed one)."""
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
    )


@dataclass(frozen=True)
class RunMetrics:
    """One value per simulation (SPEC.md "Metrics"). Lengths in metres.

    NaN marks a metric that does not apply (node RMSE with no non-anchor node, collinearity
    with fewer than two nodes).
    """

    rover_rmse_m: float
    node_rmse_m: float
    rover_max_error_m: float
    node_max_error_m: float
    dead_reckoning_rmse_m: float
    rover_nees_mean: float
    map_nees: float
    map_nees_dof: int
    nis_per_dof: float
    n_nodes: int
    n_anchors: int
    n_ranges_used: int
    n_ranges_rejected: int
    collinearity: float
    mean_momentary_collinearity: float
    n_articulation_points: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _node_estimates(truth: GroundTruth, output: EstimatorOutput) -> tuple[FloatArray, FloatArray]:
    """Estimated node positions (N, 2) in scenario order and the joint covariance of all."""
    n = truth.node_xy.shape[0]
    est = np.full((n, 2), np.nan)
    order = np.array(output.final.node_ids, dtype=np.int64)
    if order.size:
        est[order] = output.final.node_xy
    return est, order


def compute_metrics(
    scenario: Scenario, truth: GroundTruth, output: EstimatorOutput
) -> RunMetrics:
    """Metrics of one run from its truth and an estimator's output."""
    samples = scenario.metrics.rover_samples
    est_nodes, order = _node_estimates(truth, output)
    rover_err = np.linalg.norm(truth.rover_poses[:, :2] - output.rover_pose[:, :2], axis=1)
    idx = sample_steps(truth.times_s.shape[0] - 1, samples)
    rover_nees = nees(
        pose_error(truth.rover_poses[idx], output.rover_pose[idx]), output.rover_cov[idx]
    )
    scored = ~truth.anchorized
    node_err = np.linalg.norm(truth.node_xy - est_nodes, axis=1)
    map_nees_value, map_dof = float("nan"), 0
    if order.size and scored[order].any():
        pick = np.flatnonzero(scored[order])
        cols = np.stack([2 * pick, 2 * pick + 1], axis=1).ravel()
        err = (output.final.node_xy[pick] - truth.node_xy[order[pick]]).ravel()
        map_nees_value = float(nees(err, output.final.map_cov[np.ix_(cols, cols)]))
        map_dof = int(cols.size)
    n_nodes = truth.node_xy.shape[0]
    final_nodes = truth.node_xy
    return RunMetrics(
        rover_rmse_m=rover_rmse(truth.rover_poses[:, :2], output.rover_pose[:, :2], samples),
        node_rmse_m=node_rmse(truth.node_xy, est_nodes, truth.anchorized),
        rover_max_error_m=float(rover_err.max()),
        node_max_error_m=float(node_err[scored].max()) if scored.any() else float("nan"),
        dead_reckoning_rmse_m=rover_rmse(
            truth.rover_poses[:, :2], truth.planned_poses[:, :2], samples
        ),
        rover_nees_mean=float(np.mean(rover_nees)),
        map_nees=map_nees_value,
        map_nees_dof=map_dof,
        nis_per_dof=float(output.nis.sum() / output.nis_dof.sum())
        if output.nis_dof.sum() > 0
        else float("nan"),
        n_nodes=n_nodes,
        n_anchors=int(truth.anchorized.sum()),
        n_ranges_used=output.n_ranges_used,
        n_ranges_rejected=output.n_ranges_rejected,
        collinearity=collinearity(final_nodes) if n_nodes >= 2 else float("nan"),
        mean_momentary_collinearity=mean_momentary_collinearity(
            truth.rover_poses[:, :2], final_nodes, truth.launch_steps, samples
        ),
        n_articulation_points=len(articulation_points(final_nodes, truth.comm_range_m))
        if n_nodes >= 3
        else 0,
    )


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


def finite_or_none(value: float) -> float | None:
    """JSON-friendly: NaN becomes None."""
    return None if isinstance(value, float) and math.isnan(value) else value
