"""Figures of an estimator comparison (:mod:`phalanx.experiments.compare`)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure


class CompareResult(Protocol):
    """What these figures read of a :class:`phalanx.experiments.compare.CompareResult`
    (plots sit below experiments and do not import them)."""

    scenario: Any
    wall_time_s: dict[str, np.ndarray]

    @property
    def labels(self) -> list[str]: ...

    @property
    def runs(self) -> int: ...

    def values(self, label: str, field: str) -> np.ndarray: ...

    def summary(self) -> list[dict[str, Any]]: ...


def plot_metric_boxes(ax: Axes, result: CompareResult, field: str, ylabel: str) -> None:
    """Box plot per estimator of one metric: median, 25/75 box, 5/95 whiskers."""
    data = []
    for label in result.labels:
        v = result.values(label, field)
        data.append(v[np.isfinite(v)])
    ax.boxplot(data, whis=(5, 95), showfliers=False)
    ax.set_xticks(range(1, len(result.labels) + 1), result.labels, rotation=20, ha="right",
                  fontsize=8)
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y", lw=0.3)


def plot_time_per_run(ax: Axes, result: CompareResult) -> None:
    """Mean wall time per run of each estimator (log scale)."""
    means = [float(np.mean(result.wall_time_s[label])) for label in result.labels]
    ax.bar(range(len(means)), means, color="tab:gray")
    ax.set_xticks(range(len(means)), result.labels, rotation=20, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("time per run [s]")
    ax.grid(True, axis="y", lw=0.3)


def plot_nees(ax: Axes, result: CompareResult) -> None:
    """Mean rover NEES (3 dof) and map NEES per dof of each estimator (1 = consistent)."""
    rows = result.summary()
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["rover_nees_mean"] / 3.0 for r in rows], 0.4, label="rover NEES / 3")
    ax.bar(x + 0.2, [r["map_nees_per_dof"] for r in rows], 0.4, label="map NEES / dof")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(x, result.labels, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("NEES per degree of freedom")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", lw=0.3)


def compare_figure(result: CompareResult) -> Figure:
    """Node RMSE, rover RMSE, NEES and time per run side by side."""
    fig = Figure(figsize=(12.0, 8.0), layout="constrained")
    axes = fig.subplots(2, 2)
    plot_metric_boxes(axes[0, 0], result, "node_rmse_m", "final node RMSE [m]")
    plot_metric_boxes(axes[0, 1], result, "rover_rmse_m", "rover RMSE [m]")
    plot_nees(axes[1, 0], result)
    plot_time_per_run(axes[1, 1], result)
    fig.suptitle(f"{result.scenario.name}: {result.runs} runs, same truth and measurements")
    return fig
