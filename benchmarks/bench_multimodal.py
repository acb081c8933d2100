"""Cost of the multi-modal estimators (``mhekf``, ``rbpf``) against the EKF, per run and per
scalar range, on the default scenario (15 nodes, no ambiguity: one hypothesis, one mode per
node) and on the ``flip`` scenario (a blind drop: rings of hypotheses / modes until the
turn). The estimator alone is timed on the same ``--repeat`` seeded runs (truth simulation
excluded, numba warmed up first); printed: median and range over the repeats of the wall
time, and the median CPU time of the process (on a loaded machine the wall time is the
CPU time stretched by the other processes' share).

    python benchmarks/bench_multimodal.py [--repeat 5] [--particles 100] \
        [--more-particles 300 1000] [--sampled 100 300]

``--particles`` and ``--more-particles``: Gaussian particles (``rbpf``'s default pose);
``--sampled``: sampled paths (``pose = "sampled"``, FastSLAM).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import replace

import numpy as np


def _time(name: str, options: dict, scenario, seeds: range
          ) -> tuple[list[float], list[float], int]:
    from phalanx.estimators import make_estimator_for
    from phalanx.simulation.run import estimator_seed, estimator_setup
    from phalanx.simulation.truth import simulate_truth

    times, cpu, ranges = [], [], 0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        truth, stream = simulate_truth(scenario, rng)
        setup = replace(estimator_setup(scenario, truth, estimator_seed(rng)), options=options)
        est = make_estimator_for(name, setup, stream)
        start, start_cpu = time.perf_counter(), time.process_time()
        est.run(stream)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        ranges = stream.range_m.shape[0]
    return times, cpu, ranges


def main() -> None:
    from phalanx.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--more-particles", type=int, nargs="*", default=[],
                        help="also time rbpf with these particle counts")
    parser.add_argument("--sampled", type=int, nargs="*", default=[100],
                        help="time rbpf with sampled paths at these particle counts")
    args = parser.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    specs = [("ekf", {}), ("mhekf", {}), ("rbpf", {"particles": args.particles})]
    specs += [("rbpf", {"particles": p}) for p in args.more_particles]
    specs += [("rbpf", {"pose": "sampled", "particles": p}) for p in args.sampled]
    for scenario_name in ("default", "flip"):
        sc = load_scenario(scenario_name)
        for name, opts in specs:  # warm up numba (compiled kernels are cached on disk)
            _time(name, opts, sc, range(1))
        print(f"\n## {scenario_name}\n")
        print("| estimator | wall per run [s] median (min-max) | CPU per run [s] | "
              "per range [us] (CPU) | x EKF (CPU) |")
        print("|---|---|---|---:|---:|")
        ref = None
        for name, opts in specs:
            times, cpu, ranges = _time(name, opts, sc, range(args.repeat))
            med, med_cpu = float(np.median(times)), float(np.median(cpu))
            ref = med_cpu if ref is None else ref
            label = name + (f" ({opts['particles']} {opts.get('pose', 'gaussian')} particles)"
                            if opts else "")
            print(f"| {label} | {med:.3f} ({min(times):.3f}-{max(times):.3f}) | {med_cpu:.3f} | "
                  f"{1e6 * med_cpu / ranges:.2f} | {med_cpu / ref:.1f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
