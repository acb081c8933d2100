"""Monte Carlo study figures: percentile boxes and percentile lines on a given Axes.

The functions draw precomputed percentiles (``phalanx.experiments.report`` computes them
from stored results); nothing here reads files or computes statistics.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Patch

from phalanx.types import FloatArray

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def plot_percentile_boxes(
    ax: Axes,
    percentiles: Sequence[Sequence[FloatArray | None]],
    x_labels: Sequence[str],
    group_labels: Sequence[str] | None = None,
    x_label: str = "",
    y_label: str = "",
    counts: Sequence[Sequence[int]] | None = None,
) -> None:
    """Boxes from percentiles, thesis style (figs. 24-37).

    Parameters
    ----------
    percentiles : ``[group][x]`` -> (5,) array of the 5th, 25th, 50th, 75th and 95th
        percentile, or None where that combination has no data. One group: plain boxes.
    x_labels : (X,) tick labels.
    group_labels : (G,) legend entries (None: a single group, no legend).
    counts : ``[group][x]`` number of runs behind each box, written above it.

    Whiskers span the 5th to 95th percentile, boxes the 25th to 75th, the line is the
    median; no outliers are drawn.
    """
    n_groups = len(percentiles)
    width = 0.8 / n_groups
    for g, row in enumerate(percentiles):
        items = [(i, p) for i, p in enumerate(row) if p is not None and np.all(np.isfinite(p))]
        if not items:
            continue
        stats = [{"whislo": p[0], "q1": p[1], "med": p[2], "q3": p[3], "whishi": p[4],
                  "fliers": []} for _, p in items]
        pos = [i + (g - (n_groups - 1) / 2) * width for i, _ in items]
        color = _COLORS[g % len(_COLORS)]
        ax.bxp(stats, positions=pos, widths=width * 0.85, showfliers=False, patch_artist=True,
               boxprops={"facecolor": color, "alpha": 0.35, "edgecolor": color},
               medianprops={"color": "black", "lw": 1.6},
               whiskerprops={"color": color}, capprops={"color": color})
        if counts is not None:
            for x, (i, p) in zip(pos, items, strict=True):
                ax.annotate(f"{counts[g][i]}", (x, p[4]), textcoords="offset points",
                            xytext=(0, 2), ha="center", fontsize=6, color="0.4")
    ax.set_xticks(range(len(x_labels)), list(x_labels),
                  rotation=30 if max((len(s) for s in x_labels), default=0) > 6 else 0)
    ax.set_xlim(-0.6, len(x_labels) - 0.4)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.grid(axis="y", alpha=0.3)
    if group_labels is not None and n_groups > 1:
        handles = [Patch(facecolor=_COLORS[g % len(_COLORS)], alpha=0.35, label=lab)
                   for g, lab in enumerate(group_labels)]
        ax.legend(handles=handles, fontsize=8)


def plot_percentile_lines(
    ax: Axes,
    x: Sequence[FloatArray],
    percentiles: Sequence[FloatArray],
    group_labels: Sequence[str] | None = None,
    x_label: str = "",
    y_label: str = "",
) -> None:
    """Median against ``x`` with a 25th-75th percentile band, one line per group.

    Parameters
    ----------
    x : ``[group]`` -> (M,) x values (sorted).
    percentiles : ``[group]`` -> (M, 5) 5/25/50/75/95th percentiles at those x.
    group_labels : (G,) legend entries.
    """
    for g, (xs, p) in enumerate(zip(x, percentiles, strict=True)):
        color = _COLORS[g % len(_COLORS)]
        label = group_labels[g] if group_labels is not None else None
        ax.plot(xs, p[:, 2], marker="o" if len(xs) <= 30 else None, ms=3, color=color,
                label=label)
        ax.fill_between(xs, p[:, 1], p[:, 3], color=color, alpha=0.2, lw=0)
        ax.plot(xs, p[:, 4], color=color, ls=":", lw=0.8)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.grid(alpha=0.3)
    if group_labels is not None:
        ax.legend(fontsize=8, title="median, 25-75 % band, 95 % dotted", title_fontsize=7)
