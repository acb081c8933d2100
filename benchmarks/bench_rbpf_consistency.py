"""Consistency of ``rbpf`` against its particle count and pose representation: the final
map NEES of the weighted mixture (the particles' spread plus their covariances) over seeded
runs of a built-in scenario, beside the EKF on the same runs and the 95 % chi-square
interval of the mean. ``--particles``: Gaussian particles (the default ``pose``);
``--sampled``: sampled paths (``pose = "sampled"``, FastSLAM).

    python benchmarks/bench_rbpf_consistency.py [--scenario baseline] [--runs 8] \
        [--particles 100] [--sampled 100 1000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    from phalanx.metrics.consistency import chi2_mean_interval
    from phalanx.scenario import load_scenario
    from phalanx.scenario.model import EstimatorConfig
    from phalanx.simulation.run import simulate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="baseline")
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--particles", type=int, nargs="*", default=[100])
    parser.add_argument("--sampled", type=int, nargs="*", default=[100, 1000])
    args = parser.parse_args()
    base = load_scenario(args.scenario)
    print(f"# {args.scenario}, seeds 0-{args.runs - 1}, load average {os.getloadavg()[0]:.1f}")
    print("| estimator | map NEES mean | median | min-max | dof | 95 % interval of the mean | "
          "node RMSE median [m] | CPU per run [s] |")
    print("|---|---:|---:|---|---:|---|---:|---:|")
    specs = [("ekf", {})] + [("rbpf", {"particles": p}) for p in args.particles]
    specs += [("rbpf", {"pose": "sampled", "particles": p}) for p in args.sampled]
    for name, options in specs:
        sc = base.model_copy(update={"estimator": EstimatorConfig(name=name, options=options)})
        start = time.process_time()
        metrics = [simulate(sc, seed=seed).metrics for seed in range(args.runs)]
        cpu = (time.process_time() - start) / args.runs
        nees = np.array([m.map_nees for m in metrics])
        dof = metrics[0].map_nees_dof
        lo, hi = chi2_mean_interval(dof, args.runs)
        label = name + (f" ({options['particles']} {options.get('pose', 'gaussian')} "
                        "particles)" if options else "")
        print(f"| {label} | {nees.mean():.1f} | {np.median(nees):.1f} | {nees.min():.1f}-"
              f"{nees.max():.1f} | {dof} | {lo:.1f}-{hi:.1f} | "
              f"{np.median([m.node_rmse_m for m in metrics]):.3f} | {cpu:.2f} |", flush=True)
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
