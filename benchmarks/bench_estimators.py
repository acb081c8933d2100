"""Time per run and per range update of every estimator on the default scenario, and the
ratio of the node RMSE to the posterior Cramer-Rao bound on the baseline scenario.

Part 1 (speed): each estimator on the same ``--repeat`` seeded runs of the default scenario
(15 nodes, ~2000 steps, ~57,000 scalar ranges); the estimator alone is timed (truth
simulation excluded; numba is warmed up first). "Per range" divides a run's time by the
scalar ranges it was given (used or rejected); it includes prediction, launches and, for
the smoothers, the solver.

Part 2 (accuracy against the bound): ``--crb-runs`` seeded runs of the baseline scenario;
for each run the bound of :func:`phalanx.metrics.crb.posterior_crb` (the simulator's own
noise model, gyro bias included); the ratio is ``sqrt(mean node RMSE^2) /
sqrt(mean bound^2)`` over the runs.

    python benchmarks/bench_estimators.py [--repeat 3] [--crb-runs 100]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import replace

import numpy as np

SPEED = [
    ("ekf", {}),
    ("ekf", {"iterations": 3}),
    ("ekf", {"gyro_bias_state": True}),
    ("ekf", {"calibrate_range": True}),
    ("ukf", {}),
    ("isam2", {}),
    ("batch", {}),
    ("ekf_batch", {}),
]
ACCURACY = [
    ("ekf", {}),
    ("ekf", {"gyro_bias_state": True}),
    ("ukf", {"gyro_bias_state": True}),
    ("isam2", {"gyro_bias_state": True}),
    ("batch", {"gyro_bias_state": True}),
]


def _label(name: str, opts: dict) -> str:
    if not opts:
        return name
    return f"{name}(" + ",".join(f"{k}={v}" for k, v in opts.items()) + ")"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--crb-runs", type=int, default=100)
    parser.add_argument("--skip-speed", action="store_true")
    args = parser.parse_args()

    from phalanx.estimators import make_estimator
    from phalanx.metrics.crb import posterior_crb
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import compute_metrics, estimator_setup, simulate
    from phalanx.simulation.truth import simulate_truth

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, one core per run")
    simulate(seed=0)  # warm up numba
    if not args.skip_speed:
        scenario = load_scenario("default")
        print(f"\n## speed: default scenario, {args.repeat} runs each")
        print("| estimator | time per run [s] | time per range [us] | ranges per run | "
              "node RMSE median [m] |")
        print("|---|---:|---:|---:|---:|")
        runs = [simulate_truth(scenario, np.random.default_rng(s)) for s in range(args.repeat)]
        per_range = {}
        for name, opts in SPEED:
            times, ranges, errs = [], [], []
            for truth, stream in runs:
                setup = replace(estimator_setup(scenario, truth), options=opts)
                est = make_estimator(name, setup)
                t = time.perf_counter()
                out = est.run(stream)
                times.append(time.perf_counter() - t)
                ranges.append(out.n_ranges_used + out.n_ranges_rejected)
                errs.append(compute_metrics(scenario, truth, out).node_rmse_m)
            us = 1e6 * sum(times) / sum(ranges)
            per_range[_label(name, opts)] = us
            print(f"| {_label(name, opts)} | {np.mean(times):.3f} | {us:.2f} | "
                  f"{np.mean(ranges):.0f} | {np.median(errs):.3f} |", flush=True)
        print(f"\nEKF vs iSAM2 per range: {per_range['isam2'] / per_range['ekf']:.0f}x faster")

    baseline = load_scenario("baseline")
    print(f"\n## node RMSE against the posterior CRB: baseline, {args.crb_runs} runs")
    seqs = np.random.SeedSequence(0).spawn(args.crb_runs)
    bound2 = []
    err2: dict[str, list[float]] = {_label(n, o): [] for n, o in ACCURACY}
    times: dict[str, float] = {k: 0.0 for k in err2}
    for seq in seqs:
        truth, stream = simulate_truth(baseline, np.random.default_rng(seq))
        bound2.append(posterior_crb(baseline.noise, truth, stream).node_rmse_bound_m ** 2)
        setup0 = estimator_setup(baseline, truth)
        for name, opts in ACCURACY:
            t = time.perf_counter()
            out = make_estimator(name, replace(setup0, options=opts)).run(stream)
            times[_label(name, opts)] += time.perf_counter() - t
            err2[_label(name, opts)].append(compute_metrics(baseline, truth, out).node_rmse_m ** 2)
    crb = float(np.sqrt(np.mean(bound2)))
    print(f"CRB node RMSE: {crb:.4f} m")
    print("| estimator | RMS node RMSE [m] | ratio to CRB | time per run [s] |")
    print("|---|---:|---:|---:|")
    for label, e in err2.items():
        rms = float(np.sqrt(np.mean(e)))
        print(f"| {label} | {rms:.4f} | {rms / crb:.3f} | {times[label] / args.crb_runs:.2f} |")


if __name__ == "__main__":
    main()
