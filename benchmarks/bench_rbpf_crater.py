"""mhekf and rbpf on the built-in ``crater`` with and without first-estimate Jacobians in the
bank, beside ``ekf_fej`` and ``ekf`` on the same seeds: runs that diverged (time-averaged
rover NEES above 20 for 3 dof, tests/test_terrain_ekf.py's rule), the mean time-averaged
rover NEES, the rover RMSE median / 95th percentile / max and the node RMSE median.
``--blind N``: node N (0-based) a ``range_only`` blind drop as well, so that the bank
carries a ring of modes, each hypothesis with its own first estimates.

    python benchmarks/bench_rbpf_crater.py [--seeds 30] [--blind 2] \
        [--estimators ekf_fej,ekf,mhekf,mhekf_off,rbpf,rbpf_off]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

SPECS = {
    "ekf_fej": ("ekf_fej", {}),
    "ekf": ("ekf", {}),
    "mhekf": ("mhekf", {}),
    "mhekf_off": ("mhekf", {"first_estimate_jacobians": False}),
    "rbpf": ("rbpf", {}),
    "rbpf_off": ("rbpf", {"first_estimate_jacobians": False}),
}


def main() -> None:
    from phalanx.metrics.consistency import nees, pose_error
    from phalanx.metrics.errors import sample_steps
    from phalanx.scenario import load_scenario
    from phalanx.scenario.model import EstimatorConfig
    from phalanx.simulation.run import simulate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--blind", type=int, default=None)
    parser.add_argument("--estimators", default=",".join(SPECS))
    args = parser.parse_args()
    base = load_scenario("crater")
    if args.blind is not None:
        nodes = list(base.nodes)
        nodes[args.blind] = nodes[args.blind].model_copy(update={"blind": "range_only"})
        base = base.model_copy(update={"nodes": nodes})
    print(f"# crater{'' if args.blind is None else f', node {args.blind} blind (range_only)'}"
          f", seeds 0-{args.seeds - 1}, load average {os.getloadavg()[0]:.1f}")
    print("| estimator | diverged | rover NEES time-averaged, mean | rover RMSE median / p95 / "
          "max [m] | node RMSE median / p95 [m] | CPU per run [s] |")
    print("|---|---:|---:|---|---|---:|")
    for key in args.estimators.split(","):
        name, options = SPECS[key]
        sc = base.model_copy(update={"estimator": EstimatorConfig(name=name, options=options)})
        averaged, rover, node = [], [], []
        cpu = time.process_time()
        for seed in range(args.seeds):
            res = simulate(sc, seed=seed)
            truth, out = res.truth, res.output
            idx = sample_steps(truth.times_s.shape[0] - 1, sc.metrics.rover_samples)[1:]
            step = nees(pose_error(truth.rover_poses[idx], out.rover_pose[idx]),
                        out.rover_cov[idx])
            averaged.append(float(np.mean(step)))
            rover.append(res.metrics.rover_rmse_m)
            node.append(res.metrics.node_rmse_m)
        cpu = (time.process_time() - cpu) / args.seeds
        r = np.percentile(rover, [50, 95, 100])
        q = np.nanpercentile(node, [50, 95])
        print(f"| {key} | {int(np.sum(np.array(averaged) > 20.0))}/{args.seeds} | "
              f"{np.mean(averaged):.3g} | {r[0]:.3f} / {r[1]:.3f} / {r[2]:.3f} | "
              f"{q[0]:.3f} / {q[1]:.3f} | {cpu:.2f} |", flush=True)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
