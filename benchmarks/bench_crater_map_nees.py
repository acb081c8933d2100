"""The crater's joint map NEES: ``ekf_fej`` against ``batch`` on the same seeds
(docs/terrain.md "EKF divergence", the map's consistency).

    python benchmarks/bench_crater_map_nees.py [--seeds 3]

Per seed and estimator: the final joint NEES of every node's ``x, y`` (16 dof), the
largest single node's (2 dof), and the smallest standard deviation of the joint map
covariance (the best-determined combination of node positions).
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()

    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import simulate

    base = load_scenario("crater")
    print("| estimator | seed | joint map NEES (dof) | largest node NEES (2 dof) | "
          "smallest std |")
    print("|---|---|---|---|---|")
    for name in ("ekf_fej", "batch"):
        sc = base.model_copy(update={"estimator": base.estimator.model_copy(
            update={"name": name})})
        for seed in range(args.seeds):
            res = simulate(sc, seed=seed)
            final, truth = res.output.final, res.truth
            err = truth.node_xy[np.array(final.node_ids)] - final.node_xy
            joint = float(err.ravel() @ np.linalg.solve(final.map_cov, err.ravel()))
            single = max(float(e @ np.linalg.solve(final.node_cov(i), e))
                         for i, e in enumerate(err))
            smallest = float(np.sqrt(np.linalg.eigvalsh(final.map_cov)[0]))
            print(f"| {name} | {seed} | {joint:.1f} ({err.size}) | {single:.1f} | "
                  f"{smallest * 1e3:.2f} mm |", flush=True)


if __name__ == "__main__":
    main()
