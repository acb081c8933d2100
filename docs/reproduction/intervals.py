"""95 % intervals for the numbers of docs/reproduction/README.md that the study reports give
without one (bootstrap over runs, fixed seed; paired where the study pairs its runs).

    PYTHONPATH=src python docs/reproduction/intervals.py STUDIES_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from phalanx.experiments.findings import Rows, _paired, bootstrap_interval, median_interval
from phalanx.experiments.storage import read_results


def _ratio(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.median(a) / np.median(b))


def _width(x: np.ndarray) -> float:
    return float(np.percentile(x, 95) - np.percentile(x, 5))


def _fmt(name: str, value: float, ci: tuple[float, float]) -> str:
    return f"  {name}: {value:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def collinear(rows: Rows) -> None:
    groups = ["0.0-0.2", "0.2-0.4", "0.4-0.6", "0.6-0.8", "0.8-0.9", "0.9-0.97", "0.97-1.0"]
    below = np.concatenate([rows.select("node_rmse_m", c_group=g) for g in groups])
    full = rows.select("node_rmse_m", c_group="1.0")
    noisy = rows.select("node_rmse_m", c_group="1.0/noisy")
    meds = [np.median(rows.select("node_rmse_m", c_group=g)) for g in groups]
    lo, hi = groups[int(np.argmin(meds))], groups[int(np.argmax(meds))]
    a, b = rows.select("node_rmse_m", c_group=hi), rows.select("node_rmse_m", c_group=lo)
    print(_fmt(f"node median largest/smallest group C<1 ({hi}/{lo})", _ratio(a, b),
               bootstrap_interval(_ratio, a, b)))
    print(_fmt("node median '1.0' / C<1 pooled", _ratio(full, below),
               bootstrap_interval(_ratio, full, below)))
    print(_fmt("node median '1.0/noisy' / C<1 pooled", _ratio(noisy, below),
               bootstrap_interval(_ratio, noisy, below)))


def anchor_ratio(rows: Rows) -> None:
    for r in (0.2, 0.4):
        a = rows.select("node_rmse_m", anchor_ratio=r, n_nodes=15)
        b = rows.select("node_rmse_m", anchor_ratio=r, n_nodes=5)
        print(_fmt(f"A/N={r}: node median N=15 / N=5", _ratio(a, b),
                   bootstrap_interval(_ratio, a, b)))


def articulation(rows: Rows) -> None:
    for k in (1, 2):
        moved, base = [], []
        for n in (4, 6, 8, 10, 12):
            a, b = _paired(rows.by_run("node_rmse_m", n_nodes=n, n_articulation=k),
                           rows.by_run("node_rmse_m", n_nodes=n, n_articulation=0))
            moved.append(a)
            base.append(b)
        a, b = np.concatenate(moved), np.concatenate(base)
        print(_fmt(f"{k} point(s): pooled node median / 0 points (paired)", _ratio(a, b),
                   bootstrap_interval(_ratio, a, b, paired=True)))
        print(_fmt(f"{k} point(s): 5-95 range / 0 points (paired)", _width(a) / _width(b),
                   bootstrap_interval(lambda x, y: _width(x) / _width(y), a, b, paired=True)))


def rover_collinearity(rows: Rows) -> None:
    mmc = rows.col("mean_momentary_collinearity").astype(float)
    node = rows.col("node_rmse_m").astype(float)
    keep = np.array([str(g) != "1.0" for g in rows.param("c_group")])
    below = node[keep & (mmc < 0.7)]
    above = node[keep & (mmc >= 0.7)]
    below, above = below[np.isfinite(below)], above[np.isfinite(above)]
    print(_fmt("node median MMC >= 0.7 / MMC < 0.7 (noise-free group left out)",
               _ratio(above, below), bootstrap_interval(_ratio, above, below)))


def trajectory(rows: Rows) -> None:
    for s in ("greedy", "collinearity", "tangential", "dop"):
        x = rows.select("node_rmse_m", strategy=s)
        print(_fmt(f"{s}: pooled node median", float(np.median(x)), median_interval(x)))


def main() -> None:
    root = Path(sys.argv[1])
    for name, fn in (("collinear", collinear), ("anchor_ratio", anchor_ratio),
                     ("articulation", articulation), ("rover_collinearity", rover_collinearity),
                     ("trajectory", trajectory)):
        if (root / name).is_dir():
            print(name)
            fn(Rows(read_results(root / name)))


if __name__ == "__main__":
    main()
