"""Monte Carlo check of a prediction: the real simulator and estimator, seeded runs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from phalanx.plan.prediction import Percentiles, Prediction
from phalanx.scenario.model import Scenario
from phalanx.simulation.run import simulate


@dataclass(frozen=True)
class MonteCarlo:
    """Per-run RMSE values (m) of ``runs`` seeded simulations and their percentiles."""

    runs: int
    seed: int
    node_rmse_m: np.ndarray
    rover_rmse_m: np.ndarray
    map_nees_per_dof: np.ndarray  # (runs,) the filter's map NEES / dof (1: consistent)

    @property
    def node(self) -> Percentiles | None:
        values = self.node_rmse_m[np.isfinite(self.node_rmse_m)]
        return Percentiles.of(values)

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
    for i in range(runs):
        m = simulate(scenario, seed=seed + i, estimator=estimator).metrics
        node[i] = m.node_rmse_m
        rover[i] = m.rover_rmse_m
        nees[i] = m.map_nees / m.map_nees_dof if m.map_nees_dof else np.nan
        if progress is not None:
            progress(i + 1, runs)
    return MonteCarlo(runs, seed, node, rover, nees)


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
