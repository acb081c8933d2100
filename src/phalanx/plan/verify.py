"""Monte Carlo check of a prediction: the real simulator and estimator, seeded runs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from phalanx.errors import ConfigError
from phalanx.estimators import make_estimator_for, resolve_filter_model
from phalanx.metrics.run import compute_metrics
from phalanx.models.ranging import range_between
from phalanx.plan.prediction import Percentiles, Prediction, planned_landings
from phalanx.scenario.model import Scenario
from phalanx.simulation.run import estimator_seed, estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

FIRST_ORDER_SCALE = 1e-3
"""How far :func:`first_order_response` shrinks a run's deviations from the plan: small
enough that the EKF's second-order terms (relative size ~ the deviation over the ranged
distances) are below 1e-3 of its first-order ones, large enough that rounding (1e-16 of
positions of ~100 m) stays far below them."""


@dataclass(frozen=True)
class MonteCarlo:
    """Per-run RMSE values (m) of ``runs`` seeded simulations and their percentiles."""

    runs: int
    seed: int
    node_rmse_m: np.ndarray
    rover_rmse_m: np.ndarray
    map_nees_per_dof: np.ndarray  # (runs,) the filter's map NEES / dof (1: consistent)
    node_rmse_3d_m: np.ndarray | None = None  # (runs,) on terrain: with the height errors

    @property
    def node(self) -> Percentiles | None:
        values = self.node_rmse_m[np.isfinite(self.node_rmse_m)]
        return Percentiles.of(values)

    @property
    def node_3d(self) -> Percentiles | None:
        """Percentiles of the 3-D node RMSE (on terrain; ``None`` when flat)."""
        if self.node_rmse_3d_m is None:
            return None
        return Percentiles.of(self.node_rmse_3d_m[np.isfinite(self.node_rmse_3d_m)])

    @property
    def rover(self) -> Percentiles:
        return Percentiles.of(self.rover_rmse_m)  # type: ignore[return-value]


def monte_carlo(
    scenario: Scenario,
    runs: int,
    seed: int = 0,
    estimator: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> MonteCarlo:
    """Simulate ``runs`` runs with seeds ``seed, seed + 1, ...`` (the same seeds for every
    plan, so a before/after comparison is paired) and collect node and rover RMSE."""
    node = np.empty(runs)
    rover = np.empty(runs)
    nees = np.empty(runs)
    node_3d = np.full(runs, np.nan) if scenario.terrain is not None else None
    for i in range(runs):
        m = simulate(scenario, seed=seed + i, estimator=estimator).metrics
        node[i] = m.node_rmse_m
        rover[i] = m.rover_rmse_m
        nees[i] = m.map_nees / m.map_nees_dof if m.map_nees_dof else np.nan
        if node_3d is not None and m.node_rmse_3d_m is not None:
            node_3d[i] = m.node_rmse_3d_m
        if progress is not None:
            progress(i + 1, runs)
    return MonteCarlo(runs, seed, node, rover, nees, node_3d)


@dataclass(frozen=True)
class FirstOrderResponse:
    """The filter's first-order error in one run (m): node and rover RMSE as the run's
    metrics define them, each node's final error ``node_error_m`` (N, 2, scenario order)
    and the rover's position error after every step ``rover_error_m`` (K+1, 2)."""

    node_rmse_m: float
    rover_rmse_m: float
    node_error_m: np.ndarray
    rover_error_m: np.ndarray


def first_order_response(
    scenario: Scenario, seed: int, estimator: str | None = None,
    scale: float = FIRST_ORDER_SCALE,
) -> FirstOrderResponse:
    """The filter's *first-order* response to run ``seed``'s deviations from the plan: what
    the linearized error analysis (``predict(..., second_order=False)``) describes, run by
    run.

    The run's truth and ranges are drawn as in :func:`~phalanx.simulation.run.simulate`;
    then every deviation from the planned geometry (the true drive from the planned one,
    each landing from its planned point, each range's and anchor fix's noise) is shrunk by
    ``scale`` while the filter keeps its full noise model (its gains), the same ranges are
    kept (which links exist is the run's), and the resulting error is scaled back up. As
    ``scale -> 0`` that is the error of the filter linearized at the planned geometry with
    its own gains, for this run's noise; ``scale = 1`` gives the run itself.
    """
    if scenario.terrain is not None:
        raise ConfigError(f"{scenario.name}: first_order_response models flat ground only")
    name = estimator or scenario.estimator.name
    rng = np.random.default_rng(seed)
    truth, stream = simulate_truth(scenario, rng)
    planned = truth.planned_poses
    landed = planned_landings(scenario)
    poses = planned + scale * (truth.rover_poses - planned)
    nodes = landed + scale * (truth.node_xy - landed)

    def distances(rover: np.ndarray, node_xy: np.ndarray) -> np.ndarray:
        def place(member: np.ndarray) -> np.ndarray:
            return np.where((member < 0)[:, None], rover[stream.range_step, :2],
                            node_xy[np.maximum(member, 0)])
        return range_between(place(stream.range_member), place(stream.range_other))

    noise = stream.range_m - distances(truth.rover_poses, truth.node_xy)
    shrunk_stream = replace(
        stream, range_m=distances(poses, nodes) + scale * noise,
        anchorizations=tuple(
            replace(a, position_m=nodes[a.node] + scale * (a.position_m - truth.node_xy[a.node]))
            for a in stream.anchorizations),
    )
    shrunk = replace(truth, rover_poses=poses, node_xy=nodes,
                     odometry_scale=1.0 + scale * (truth.odometry_scale - 1.0))
    base, config = resolve_filter_model(name, scenario.estimator)
    setup = estimator_setup(scenario.model_copy(update={"estimator": config}), shrunk,
                            estimator_seed(rng))
    output = make_estimator_for(base, setup, shrunk_stream).run(shrunk_stream)
    metrics = compute_metrics(scenario, shrunk, output)
    node_error = np.full((scenario.n_nodes, 2), np.nan)
    node_error[list(output.final.node_ids)] = output.final.node_xy
    return FirstOrderResponse(
        metrics.node_rmse_m / scale, metrics.rover_rmse_m / scale,
        (node_error - nodes) / scale, (output.rover_pose[:, :2] - poses[:, :2]) / scale)


def verify_table(scenario: Scenario, suggestion, runs: int, seed: int = 0) -> str:  # noqa: ANN001
    """CSV of predicted against Monte Carlo percentiles before and after a suggestion, the
    same seeds for both plans."""
    lines = ["plan,metric,percentile,predicted_m,monte_carlo_m,runs"]
    for label, plan, pred in (("before", scenario, suggestion.before),
                              ("after", suggestion.scenario, suggestion.after)):
        mc = monte_carlo(plan, runs, seed=seed)
        lines += _rows(label, pred, mc)
    return "\n".join(lines) + "\n"


def _rows(label: str, pred: Prediction, mc: MonteCarlo) -> list[str]:
    rows = []
    for metric, p, m in (("node_rmse", pred.node_rmse, mc.node),
                         ("rover_rmse", pred.rover_rmse, mc.rover)):
        if p is None or m is None:
            continue
        for q, a, b in (("median", p.median_m, m.median_m), ("p75", p.p75_m, m.p75_m),
                        ("p95", p.p95_m, m.p95_m)):
            rows.append(f"{label},{metric},{q},{a:.4f},{b:.4f},{mc.runs}")
    return rows
