"""Where the crater's joint map NEES of ``ekf_fej`` comes from: per node pair, the angle
between its first-estimate row (the separation of the two nodes' first estimates) and the
true separation, the final estimate's angle, and the pair's relative error along the
first-estimate row (docs/terrain.md "EKF divergence", the map's consistency).

    python benchmarks/bench_crater_fej_rows.py [--seeds 3]
    python benchmarks/bench_crater_fej_rows.py --summary 300 [--option KEY=VALUE ...]
    python benchmarks/bench_crater_fej_rows.py --summary 30 --estimator ekf_batch \
        [--option first_estimate_jacobians=true]

``--summary N``: over crater seeds ``0..N-1`` instead, ``ekf_fej`` (or ``--estimator``)
with the given options (values read as TOML: ``true``, ``0.2``, ``"auto"``):
the joint map NEES (median, quartiles, mean), the node RMSE, the rover's final and
time-averaged NEES, the runs that diverged (time-averaged rover NEES above 20, as
tests/test_terrain_ekf.py's heavy test counts them), the rover RMSE and the wall time per
run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _angle_deg(p: np.ndarray, q: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(p[0] * q[1] - p[1] * q[0], p @ q)))


def summary(runs: int, options: dict[str, object], name: str | None = None) -> None:
    from phalanx.metrics.consistency import nees, pose_error
    from phalanx.metrics.errors import sample_steps
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import simulate

    base = load_scenario("crater")
    sc = base.model_copy(update={"estimator": base.estimator.model_copy(
        update={"options": options, "name": name or base.estimator.name})})
    joint, node, final, averaged, rover, wall = [], [], [], [], [], []
    for seed in range(runs):
        start = time.perf_counter()
        res = simulate(sc, seed=seed)
        wall.append(time.perf_counter() - start)
        rover.append(res.metrics.rover_rmse_m)
        f, truth, out = res.output.final, res.truth, res.output
        err = (truth.node_xy[np.array(f.node_ids)] - f.node_xy).ravel()
        joint.append(float(err @ np.linalg.solve(f.map_cov, err)))
        node.append(res.metrics.node_rmse_m)
        idx = sample_steps(truth.times_s.shape[0] - 1, sc.metrics.rover_samples)[1:]
        step = nees(pose_error(truth.rover_poses[idx], out.rover_pose[idx]),
                    out.rover_cov[idx])
        final.append(float(step[-1]))
        averaged.append(float(np.mean(step)))

    def quartiles(v: list[float]) -> str:
        return "{1:.3g} [{0:.3g}, {2:.3g}]".format(*np.percentile(v, [25, 50, 75]))

    print(f"crater, {sc.estimator.name} {options or ''}, {runs} seeds: joint map NEES "
          f"({err.size} dof) "
          f"{quartiles(joint)}, mean {np.mean(joint):.1f}; node RMSE {quartiles(node)} m; "
          f"rover NEES final mean {np.mean(final):.2f}, time-averaged {np.mean(averaged):.2f};"
          f" diverged {int(np.sum(np.array(averaged) > 20.0))}/{runs}; rover RMSE "
          f"{quartiles(rover)} m; wall {quartiles(wall)} s per run")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--summary", type=int, default=0, metavar="N")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--estimator", default=None, help="--summary: instead of ekf_fej")
    args = parser.parse_args()
    if args.summary:
        import tomllib

        options = tomllib.loads("\n".join(args.option))
        summary(args.summary, options, args.estimator)
        return

    from phalanx.estimators import resolve_filter_model
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import estimator_seed, estimator_setup
    from phalanx.simulation.truth import simulate_truth

    sc = load_scenario("crater")
    _, config = resolve_filter_model(sc.estimator.name, sc.estimator)
    print("| seed | joint map NEES (dof) | pair | node-node ranges | separation | first-estimate "
          "row off the truth | final estimate off | relative error along the row |")
    print("|---|---|---|---|---|---|---|---|")
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)  # the draws of simulate(sc, seed)
        truth, stream = simulate_truth(sc, rng)
        setup = estimator_setup(sc.model_copy(update={"estimator": config}), truth,
                                estimator_seed(rng))
        ekf = ExtendedKalmanFilter(setup)
        final = ekf.run(stream).final
        assert ekf._first is not None  # the compiled loop keeps its first estimates there
        ids = list(final.node_ids)
        col = ekf.layout.rover_size
        first = ekf._first[col:col + 2 * len(ids)].reshape(-1, 2)
        true = truth.node_xy[np.array(ids)]
        err = (true - final.node_xy).ravel()
        joint = float(err @ np.linalg.solve(final.map_cov, err))
        pairs: dict[tuple[int, int], int] = {}
        for a, b in zip(stream.range_member, stream.range_other, strict=True):
            if a >= 0 and b >= 0:
                key = (int(min(a, b)), int(max(a, b)))
                pairs[key] = pairs.get(key, 0) + 1
        for (a, b), count in sorted(pairs.items(), key=lambda item: -item[1]):
            i, j = ids.index(a), ids.index(b)
            row = first[i] - first[j]
            rel = (true[i] - final.node_xy[i]) - (true[j] - final.node_xy[j])
            print(f"| {seed} | {joint:.1f} ({err.size}) | {a}-{b} | {count} | "
                  f"{np.linalg.norm(true[i] - true[j]):.1f} m | "
                  f"{_angle_deg(row, true[i] - true[j]):+.2f} deg | "
                  f"{_angle_deg(final.node_xy[i] - final.node_xy[j], true[i] - true[j]):+.2f}"
                  f" deg | {1e3 * rel @ row / np.linalg.norm(row):+.1f} mm |", flush=True)


if __name__ == "__main__":
    main()
