"""Draw example scenarios of the thesis study generators (like thesis figs. 23 and 34).

Run from the repository root::

    python docs/reproduction/plot_examples.py

writes ``docs/reproduction/examples/*.png``: planned drives (black), node targets (blue
crosses, anchors red), the 30 m communication range of the nodes (light circles) where it
helps. Seeds are fixed, so the figures are reproducible.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from phalanx.experiments.generators import STRATEGIES
from phalanx.experiments.study import get_generator
from phalanx.metrics.geometry import articulation_points, collinearity
from phalanx.scenario.model import Scenario
from phalanx.scenario.plan import plan_drive

OUT = Path(__file__).resolve().parent / "examples"


def draw(ax, scenario: Scenario, title: str, circles: bool = False) -> None:  # noqa: ANN001
    poses = plan_drive(scenario.rover).poses
    xy = np.array([n.target_xy_m for n in scenario.nodes], dtype=float).reshape(-1, 2)
    anchors = list(scenario.anchor_nodes)
    ax.plot(poses[:, 0], poses[:, 1], "k--", lw=1.0, label="planned drive")
    ax.plot(0.0, 0.0, "ko", ms=4)
    if xy.size:
        if circles:
            for p in xy:
                ax.add_patch(
                    Circle(p, 30.0, fill=False, ls=":", lw=0.5, color="tab:blue", alpha=0.5)
                )
        plain = [i for i in range(xy.shape[0]) if i not in anchors]
        ax.plot(xy[plain, 0], xy[plain, 1], "x", color="tab:blue", ms=7, label="node target")
        if anchors:
            ax.plot(
                xy[anchors, 0], xy[anchors, 1], "x", color="tab:red", ms=8, mew=2, label="anchor"
            )
        cuts = articulation_points(xy, 30.0) if xy.shape[0] >= 3 else []
        if cuts:
            ax.plot(
                xy[cuts, 0],
                xy[cuts, 1],
                "o",
                mfc="none",
                mec="tab:orange",
                ms=12,
                label="articulation point",
            )
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)


def grid(name: str, items: list[tuple[Scenario, str]], cols: int, circles: bool = False) -> None:
    rows = (len(items) + cols - 1) // cols
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, (scenario, title) in zip(axes, items, strict=False):
        draw(ax, scenario, title, circles)
    for ax in axes[len(items) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best")
    fig.savefig(OUT / f"{name}.png", dpi=110)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    base = get_generator("baseline")
    grid(
        "baseline",
        [
            (
                base({"n_nodes": n, "n_anchors": a}, np.random.default_rng(s)),
                f"baseline: {n} nodes, {a} anchors",
            )
            for n, a, s in ((1, 0, 1), (5, 1, 2), (10, 2, 3), (15, 3, 4))
        ],
        cols=4,
        circles=False,
    )
    col = get_generator("collinear")
    items = []
    for group in ("0.0-0.2", "0.4-0.6", "0.8-0.9", "1.0"):
        sc = col({"c_group": group}, np.random.default_rng(5))
        xy = np.array([n.target_xy_m for n in sc.nodes])
        items.append((sc, f"collinear group {group}: C = {collinearity(xy):.2f}"))
    for path in ("through", "zigzag"):
        sc = col({"c_group": "0.8-0.9", "path": path}, np.random.default_rng(5))
        items.append((sc, f"group 0.8-0.9, drive '{path}'"))
    grid("collinear", items, cols=3)
    art = get_generator("articulation")
    grid(
        "articulation",
        [
            (
                art({"n_nodes": 8, "n_articulation": k}, np.random.default_rng(11)),
                f"8 nodes, {k} articulation point(s)",
            )
            for k in (0, 1, 2)
        ],
        cols=3,
        circles=True,
    )
    traj = get_generator("trajectory")
    grid(
        "trajectory",
        [
            (
                traj({"placement": 0, "strategy": s, "n_nodes": 6, "copy": c}, None),
                f"placement 0, {s}, copy {c}",
            )
            for s in STRATEGIES
            for c in (0, 1)
        ],
        cols=4,
    )


if __name__ == "__main__":
    main()
