"""Cost of the multi-modal estimators (``mhekf``, ``rbpf``) against the EKF, per run and per
scalar range, on the default scenario (15 nodes, no ambiguity: one hypothesis, one mode per
node) and on the ``flip`` scenario (a blind drop: rings of hypotheses / modes until the
turn). The estimator alone is timed on the same ``--repeat`` seeded runs (truth simulation
excluded, numba warmed up first); printed: median and range over the repeats.

    python benchmarks/bench_multimodal.py [--repeat 5] [--particles 100]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import replace

import numpy as np


def _time(name: str, options: dict, scenario, seeds: range) -> tuple[list[float], int]:
    from phalanx.estimators import make_estimator_for
    from phalanx.simulation.run import estimator_seed, estimator_setup
    from phalanx.simulation.truth import simulate_truth

    times, ranges = [], 0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        truth, stream = simulate_truth(scenario, rng)
        setup = replace(estimator_setup(scenario, truth, estimator_seed(rng)), options=options)
        est = make_estimator_for(name, setup, stream)
        start = time.perf_counter()
        est.run(stream)
        times.append(time.perf_counter() - start)
        ranges = stream.range_m.shape[0]
    return times, ranges


def main() -> None:
    from phalanx.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--particles", type=int, default=100)
    args = parser.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    specs = [("ekf", {}), ("mhekf", {}), ("rbpf", {"particles": args.particles})]
    for scenario_name in ("default", "flip"):
        sc = load_scenario(scenario_name)
        for name, opts in specs:  # warm up numba (compiled kernels are cached on disk)
            _time(name, opts, sc, range(1))
        print(f"\n## {scenario_name}\n")
        print("| estimator | time per run [s] median (min-max) | per range [us] | x EKF |")
        print("|---|---|---|---|")
        ref = None
        for name, opts in specs:
            times, ranges = _time(name, opts, sc, range(args.repeat))
            med = float(np.median(times))
            ref = med if ref is None else ref
            label = name + (f"(particles={opts['particles']})" if opts else "")
            print(f"| {label} | {med:.3f} ({min(times):.3f}-{max(times):.3f}) | "
                  f"{1e6 * med / ranges:.2f} | {med / ref:.1f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
