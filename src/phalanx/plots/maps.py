"""Map of a run (thesis fig. 23): paths, nodes, 95 % covariance ellipses, comm circles."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Ellipse
from scipy import stats

from phalanx.types import FloatArray

CONFIDENCE = 0.95


def covariance_ellipse(
    center: FloatArray, cov: FloatArray, confidence: float = CONFIDENCE, **kwargs: object
) -> Ellipse:
    """Ellipse patch holding ``confidence`` of a 2-D Gaussian (center (2,), cov (2, 2))."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0.0, None)
    scale = np.sqrt(stats.chi2.ppf(confidence, 2))
    width, height = 2.0 * scale * np.sqrt(vals[::-1])
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(tuple(center), width, height, angle=angle, fill=False, **kwargs)


def plot_paths(
    ax: Axes,
    planned_xy: FloatArray | None = None,
    true_xy: FloatArray | None = None,
    est_xy: FloatArray | None = None,
    dead_reckoned_xy: FloatArray | None = None,
) -> None:
    """Rover paths (K, 2): planned, true, estimated, dead-reckoned (each optional)."""
    if planned_xy is not None:
        ax.plot(*planned_xy.T, color="0.6", ls=":", lw=1.2, label="planned")
    if dead_reckoned_xy is not None:
        ax.plot(*dead_reckoned_xy.T, color="tab:orange", ls="--", lw=1.0, label="dead reckoned")
    if true_xy is not None:
        ax.plot(*true_xy.T, color="k", lw=1.4, label="true rover")
    if est_xy is not None:
        ax.plot(*est_xy.T, color="tab:blue", lw=1.2, label="estimated rover")


def plot_nodes(
    ax: Axes,
    true_xy: FloatArray | None,
    est_xy: FloatArray | None = None,
    est_cov: FloatArray | None = None,
    anchors: FloatArray | None = None,
    comm_range_m: float | None = None,
    labels: list[str] | None = None,
) -> None:
    """Nodes: true (N, 2) as triangles, estimates (N, 2) as crosses with 95 % ellipses from
    ``est_cov`` (N, 2, 2), anchors (bool (N,)) filled, communication circles if a range is
    given."""
    anchor_mask = np.zeros(0 if true_xy is None else true_xy.shape[0], dtype=bool)
    if anchors is not None:
        anchor_mask = np.asarray(anchors, dtype=bool)
    if true_xy is not None:
        plain = ~anchor_mask if anchor_mask.size else np.ones(true_xy.shape[0], bool)
        ax.scatter(*true_xy[plain].T, marker="^", s=40, facecolor="none", edgecolor="k",
                   label="true node", zorder=3)
        if anchor_mask.any():
            ax.scatter(*true_xy[anchor_mask].T, marker="^", s=55, color="tab:red",
                       label="anchor", zorder=3)
        if comm_range_m is not None:
            for p in true_xy:
                ax.add_patch(Circle(tuple(p), comm_range_m, fill=False, color="0.85", lw=0.6))
        if labels is not None:
            for p, text in zip(true_xy, labels, strict=True):
                ax.annotate(text, p, textcoords="offset points", xytext=(4, 4), fontsize=7)
    if est_xy is not None:
        ax.scatter(*est_xy.T, marker="x", s=30, color="tab:blue", label="estimated node",
                   zorder=4)
        if est_cov is not None:
            for i, (p, c) in enumerate(zip(est_xy, est_cov, strict=True)):
                ax.add_patch(covariance_ellipse(
                    p, c, color="tab:blue", lw=0.8,
                    label="95 % ellipse" if i == 0 else None))


def finish_map(ax: Axes, title: str = "") -> None:
    """Equal axes in metres, legend, title."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=7)
    if title:
        ax.set_title(title)
