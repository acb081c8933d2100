"""Several estimators on the same seeded simulations (same truth, same measurements).

:func:`compare` draws each run's ground truth and event stream once (run ``i`` uses child
``i`` of ``numpy.random.SeedSequence(seed)``), hands the same stream to every estimator,
and returns a :class:`CompareResult` with one :class:`~phalanx.simulation.run.RunMetrics`
per (estimator, run) and the estimator's wall time per run (the estimator alone: truth
simulation and metrics excluded). A team scenario (``[[rovers]]``) is estimated jointly
and scored as the studies score a team (rover RMSE pooled over every rover's poses).

Estimator specs (:func:`parse_estimator_specs`): ``name`` or ``name(key=value, ...)``;
a bare name uses the scenario's estimator options when the scenario names that estimator,
none otherwise. Values are read as TOML scalars (``3``, ``1.5``, ``true``, ``"huber"``;
a bare word is a string).
"""

from __future__ import annotations

import math
import time
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from phalanx.errors import ConfigError, solver_errors
from phalanx.estimator_specs import split_estimator_specs
from phalanx.estimators import estimator_class, make_estimator_for, resolve_filter_model
from phalanx.scenario.model import Scenario
from phalanx.simulation.run import (
    RunMetrics,
    compute_metrics,
    config_hash,
    estimator_seed,
    estimator_setup,
    package_version,
)
from phalanx.simulation.truth import simulate_truth

PERCENTILES = (5, 25, 50, 75, 95)


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator of a comparison: a label, a registered name and its options."""

    label: str
    name: str
    options: dict[str, Any]


def _scalar(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_estimator_specs(text: str, scenario: Scenario) -> list[EstimatorSpec]:
    """Parse ``"ekf,ukf,isam2(robust=tukey,gate_sigma=4)"`` into specs.

    Raises :class:`ConfigError` on a malformed spec or an unknown estimator name.
    """
    specs = []
    for label, name, args in split_estimator_specs(text):
        estimator_class(name)
        if args is None:
            options = dict(scenario.estimator.options) if name == scenario.estimator.name else {}
        else:
            options = {key: _scalar(value) for key, value in args.items()}
        specs.append(EstimatorSpec(label, name, options))
    if not specs:
        raise ConfigError("--estimators: no estimator given")
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ConfigError("--estimators: an estimator is listed twice")
    return specs


@dataclass(frozen=True)
class CompareResult:
    """Metrics of every estimator on the same runs.

    Attributes
    ----------
    scenario : the scenario compared on.
    specs : the estimators, in the order given.
    seed : base seed; run ``i`` used child ``i`` of ``SeedSequence(seed)``.
    metrics : ``{label: [RunMetrics per run]}``.
    wall_time_s : ``{label: (runs,) seconds}`` of the estimator alone.
    config_hash, version : of the scenario and the package.
    """

    scenario: Scenario
    specs: tuple[EstimatorSpec, ...]
    seed: int
    metrics: dict[str, list[RunMetrics]]
    wall_time_s: dict[str, np.ndarray]
    config_hash: str
    version: str

    @property
    def labels(self) -> list[str]:
        return [s.label for s in self.specs]

    @property
    def runs(self) -> int:
        return len(next(iter(self.metrics.values())))

    def values(self, label: str, field: str) -> np.ndarray:
        """(runs,) values of one :class:`RunMetrics` field for one estimator."""
        return np.array([getattr(m, field) for m in self.metrics[label]], dtype=float)

    def summary(self) -> list[dict[str, Any]]:
        """One row per estimator: percentiles of node and rover RMSE (m), mean NEES, mean
        map NEES per dof, NIS per dof, time per run (s) and per range (us)."""
        rows = []
        for label in self.labels:
            row: dict[str, Any] = {"estimator": label}
            for field in ("node_rmse_m", "rover_rmse_m"):
                v = self.values(label, field)
                v = v[np.isfinite(v)]
                for p in PERCENTILES:
                    row[f"{field}_p{p}"] = float(np.percentile(v, p)) if v.size else math.nan
            nees_map = self.values(label, "map_nees")
            dof = self.values(label, "map_nees_dof")
            ok = dof > 0
            row["rover_nees_mean"] = float(np.nanmean(self.values(label, "rover_nees_mean")))
            row["map_nees_per_dof"] = (
                float(np.sum(nees_map[ok]) / np.sum(dof[ok])) if ok.any() else math.nan)
            nis = self.values(label, "nis_per_dof")
            row["nis_per_dof"] = float(np.mean(nis[np.isfinite(nis)])) if np.isfinite(
                nis).any() else math.nan
            t = self.wall_time_s[label]
            ranges = self.values(label, "n_ranges_used") + self.values(label, "n_ranges_rejected")
            row["time_per_run_s"] = float(np.mean(t))
            row["time_per_range_us"] = (
                float(1e6 * np.sum(t) / np.sum(ranges)) if np.sum(ranges) else math.nan)
            row["ranges_rejected_mean"] = float(np.mean(self.values(label, "n_ranges_rejected")))
            rows.append(row)
        return rows


def _one_run(
    scenario: Scenario, specs: Sequence[EstimatorSpec], seq: np.random.SeedSequence
) -> list[tuple[RunMetrics, float]]:
    rng = np.random.default_rng(seq)
    if scenario.rover is None:
        return _one_team_run(scenario, specs, rng)
    truth, stream = simulate_truth(scenario, rng)
    seed = estimator_seed(rng)
    out = []
    for spec in specs:
        sc, base = _with_estimator(scenario, spec)
        estimator = make_estimator_for(base, estimator_setup(sc, truth, seed), stream)
        output, wall = _timed_run(estimator, stream, spec, scenario)
        out.append((compute_metrics(sc, truth, output), wall))
    return out


def _with_estimator(scenario: Scenario, spec: EstimatorSpec) -> tuple[Scenario, str]:
    """``scenario`` with ``spec``'s estimator (a named filter model resolved) and the
    registered name to build."""
    est_cfg = scenario.estimator.model_copy(update={"name": spec.name, "options": spec.options})
    base, est_cfg = resolve_filter_model(spec.name, est_cfg)
    return scenario.model_copy(update={"estimator": est_cfg}), base


def _timed_run(estimator: Any, stream: Any, spec: EstimatorSpec, scenario: Scenario
               ) -> tuple[Any, float]:
    """The estimator's output on ``stream`` and its wall time alone (s)."""
    start = time.perf_counter()
    with solver_errors(f"estimator '{spec.label}' on scenario '{scenario.name}'"):
        output = estimator.run(stream)
    return output, time.perf_counter() - start


def _one_team_run(
    scenario: Scenario, specs: Sequence[EstimatorSpec], rng: np.random.Generator
) -> list[tuple[RunMetrics, float]]:
    """:func:`_one_run` of a team scenario (``[[rovers]]``): one team truth and stream
    (:func:`~phalanx.simulation.team.simulate_team_truth`), every estimator jointly on it,
    each scored by the studies' pooled team metrics (:meth:`~phalanx.simulation.team.
    TeamSimulationResult.run_metrics`); each estimator's generator seeded from the run's
    generator after the truth, as for one rover."""
    from phalanx.simulation.team import (
        TeamSimulationResult,
        simulate_team_truth,
        team_metrics,
        team_setup,
    )

    truth, stream, told = simulate_team_truth(scenario, rng)
    seed = estimator_seed(rng)
    out = []
    for spec in specs:
        sc, base = _with_estimator(scenario, spec)
        setup = team_setup(sc, truth, told, seed)
        output, wall = _timed_run(make_estimator_for(base, setup, stream), stream, spec,
                                  scenario)
        result = TeamSimulationResult(
            scenario=sc, seed=None, truth=truth, stream=stream, output=output,
            metrics=team_metrics(truth, output), estimator=spec.label, wall_time_s=wall,
            config_hash="", version="")
        out.append((result.run_metrics(), wall))
    return out


def compare(
    scenario: Scenario,
    estimators: Sequence[str | EstimatorSpec],
    runs: int = 200,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> CompareResult:
    """Run every estimator on the same ``runs`` seeded simulations of ``scenario``.

    Parameters
    ----------
    scenario : the scenario.
    estimators : registered names or :class:`EstimatorSpec` s.
    runs : simulations; each estimator sees the same truth and measurements.
    seed : base seed.
    workers : processes (1: this process). The numbers do not depend on it.
    progress : called with the number of runs finished so far.
    """
    if runs < 1:
        raise ConfigError("--runs must be at least 1")
    specs = tuple(
        s if isinstance(s, EstimatorSpec) else parse_estimator_specs(s, scenario)[0]
        for s in estimators
    )
    # validate every estimator's options before the first run
    for spec in specs:
        est_cfg = scenario.estimator.model_copy(update={"name": spec.name,
                                                        "options": spec.options})
        estimator_class(spec.name).parse_options(dict(est_cfg.options))
    seqs = np.random.SeedSequence(seed).spawn(runs)
    per_run: list[list[tuple[RunMetrics, float]]] = []
    if workers <= 1:
        for i, seq in enumerate(seqs):
            per_run.append(_one_run(scenario, specs, seq))
            if progress:
                progress(i + 1)
    else:
        with ProcessPoolExecutor(workers) as pool:
            futures = [pool.submit(_one_run, scenario, specs, seq) for seq in seqs]
            for i, fut in enumerate(futures):
                per_run.append(fut.result())
                if progress:
                    progress(i + 1)
    metrics = {s.label: [r[j][0] for r in per_run] for j, s in enumerate(specs)}
    walls = {s.label: np.array([r[j][1] for r in per_run]) for j, s in enumerate(specs)}
    return CompareResult(
        scenario=scenario,
        specs=specs,
        seed=seed,
        metrics=metrics,
        wall_time_s=walls,
        config_hash=config_hash(scenario),
        version=package_version(),
    )
