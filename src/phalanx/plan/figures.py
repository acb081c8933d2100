"""Figures of the planner: a predicted-error map and a before/after comparison."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from phalanx.plan.prediction import Prediction
from phalanx.plots.maps import covariance_ellipse, finish_map


def ellipse_exaggeration(predictions: list[Prediction]) -> float:
    """A round factor that makes the largest predicted 95 % ellipse about 8 % of the map."""
    extent = max(float(np.ptp(np.vstack([p.rover_xy, p.node_xy]), axis=0).max())
                 for p in predictions)
    biggest = max((p.ellipse_95(i)[0] for p in predictions for i in range(p.node_xy.shape[0])),
                  default=0.0)
    if biggest <= 0.0:
        return 1.0
    raw = 0.08 * max(extent, 1.0) / biggest
    return float(10 ** np.floor(np.log10(raw)) * (5 if raw / 10 ** np.floor(np.log10(raw)) >= 5
                                                 else 1))


def draw_prediction(ax, pred: Prediction, comm_range_m: float, scale: float,  # noqa: ANN001
                    title: str) -> None:
    """Planned drive, planned landings, comm circles, exaggerated predicted 95 % ellipses."""
    ax.plot(*pred.rover_xy.T, color="0.3", lw=1.2, label="planned drive")
    for p in pred.node_xy:
        ax.add_patch(Circle(tuple(p), comm_range_m, fill=False, color="0.88", lw=0.5))
    plain = ~pred.anchors if pred.anchors.size else np.ones(pred.node_xy.shape[0], bool)
    ax.scatter(*pred.node_xy[plain].T, marker="^", s=36, facecolor="none", edgecolor="k",
               label="node (planned landing)", zorder=3)
    if pred.anchors.any():
        ax.scatter(*pred.node_xy[pred.anchors].T, marker="^", s=50, color="tab:red",
                   label="anchor", zorder=3)
    for i, p in enumerate(pred.node_xy):
        ax.add_patch(covariance_ellipse(p, pred.node_cov[i] * scale**2, color="tab:blue",
                                        lw=0.9, label=f"95 % ellipse x{scale:g}" if i == 0
                                        else None))
        ax.annotate(str(i), p, textcoords="offset points", xytext=(4, 4), fontsize=7)
    node = pred.node_rmse
    text = "node RMSE n/a" if node is None else (
        f"node RMSE median {node.median_m:.3f} m, p95 {node.p95_m:.3f} m")
    finish_map(ax, f"{title}\n{text}; rover median {pred.rover_rmse.median_m:.3f} m")


def prediction_figure(pred: Prediction, comm_range_m: float) -> Figure:
    """Map with predicted ellipses and the predicted rover error along the drive."""
    fig = Figure(figsize=(11, 5.2))
    ax_map, ax_err = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.3, 1]})
    draw_prediction(ax_map, pred, comm_range_m, ellipse_exaggeration([pred]),
                    f"predicted error: {pred.scenario} ({pred.estimator})")
    ax_err.plot(pred.distance_m, np.sqrt(pred.rover_var_m2), color="tab:blue")
    lo, hi = pred.stretch_m
    ax_err.axvspan(lo, hi, color="tab:orange", alpha=0.25,
                   label=f"largest error stretch ({100 * pred.stretch_share:.0f} % of MSE)")
    ax_err.set_xlabel("path length driven [m]")
    ax_err.set_ylabel("predicted rover position error RMS [m]")
    ax_err.grid(True, lw=0.3)
    ax_err.legend(fontsize=7)
    fig.tight_layout()
    return fig


def before_after_figure(before: Prediction, after: Prediction, comm_range_m: float) -> Figure:
    """Side-by-side maps of the plan before and after a suggestion, one ellipse scale."""
    fig = Figure(figsize=(12, 5.5))
    axes = fig.subplots(1, 2)
    scale = ellipse_exaggeration([before, after])
    draw_prediction(axes[0], before, comm_range_m, scale, "before")
    draw_prediction(axes[1], after, comm_range_m, scale, "after (suggested)")
    lo = np.minimum(*(np.array([a.get_xlim(), a.get_ylim()])[:, 0] for a in axes))
    hi = np.maximum(*(np.array([a.get_xlim(), a.get_ylim()])[:, 1] for a in axes))
    for ax in axes:  # one window for both, so the change is visible
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal", adjustable="box")
    fig.tight_layout()
    return fig
