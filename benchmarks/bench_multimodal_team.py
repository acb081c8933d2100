"""Cost of ``mhekf`` and ``rbpf`` on a team of rovers against the team EKF, per run and per
scalar range, on the same seeded team runs: the built-in ``team`` (two rovers, five nodes,
rover-to-rover ranges; no ambiguity: one hypothesis, the team EKF's compiled loop) and the
same with two blind range-only drops, one per rover (``--blind``, default nodes 1 and 3:
each opens a ring of up to 24 modes; the EKF gets the delayed initialization). The estimator
alone is timed (truth simulation excluded, numba warmed up first) on seeds
``0..--seeds-1``; printed: the median and range over the seeds of the wall time, the median
CPU time of the process (on a loaded machine the wall time is the CPU time stretched by the
other processes' share), per range, and against the team EKF in the same run (on the blind
runs also the team EKF told every launch, "ekf, launches known": the cost without the
ambiguity).

    python benchmarks/bench_multimodal_team.py [--seeds 5] [--particles 100]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import replace

import numpy as np


def _time(name: str, options: dict, scenario, seeds: range
          ) -> tuple[list[float], list[float], list[int], list[float]]:
    """Wall and CPU seconds, ranges and node RMSE (m) of ``name`` on each seeded run."""
    from phalanx.estimators import make_estimator_for
    from phalanx.simulation.run import estimator_seed, make_rng
    from phalanx.simulation.team import simulate_team_truth, team_metrics, team_setup

    times, cpu, ranges, node_rmse = [], [], [], []
    for seed in seeds:
        rng = make_rng(seed)
        truth, stream, told = simulate_team_truth(scenario, rng)
        setup = replace(team_setup(scenario, truth, told, estimator_seed(rng)),
                        options=options)
        est = make_estimator_for(name, setup, stream)
        start, start_cpu = time.perf_counter(), time.process_time()
        out = est.run(stream)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        ranges.append(int(stream.range_m.shape[0]))
        node_rmse.append(team_metrics(truth, out).node_rmse_m)
    return times, cpu, ranges, node_rmse


def main() -> None:
    from phalanx.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--blind", type=int, nargs="*", default=[1, 3],
                        help="team node indices made blind range-only drops")
    args = parser.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    specs = [("ekf", {}), ("mhekf", {}), ("rbpf", {"particles": args.particles})]
    team = load_scenario("team")
    for label, sc in (("team", team), (f"team, nodes {args.blind} blind",
                                       team.with_blind(set(args.blind)))):
        for name, opts in specs:  # warm up numba (compiled kernels are cached on disk)
            _time(name, opts, sc, range(1))
        print(f"\n## {label}\n")
        print("| estimator | wall per run [s] median (min-max) | CPU per run [s] | "
              "per range [us] (CPU) | x team EKF (CPU) | node RMSE median [m] |")
        print("|---|---|---|---:|---:|---:|")
        ref = None
        rows = [(name, opts, sc) for name, opts in specs]
        if sc is not team:
            rows.append(("ekf, launches known", {}, team))
        for name, opts, scenario in rows:
            times, cpu, ranges, node = _time(name.split(",")[0], opts, scenario,
                                             range(args.seeds))
            med, med_cpu = float(np.median(times)), float(np.median(cpu))
            ref = med_cpu if ref is None else ref
            per_range = 1e6 * med_cpu / float(np.median(ranges))
            print(f"| {name} | {med:.3f} ({min(times):.3f}-{max(times):.3f}) | {med_cpu:.3f} | "
                  f"{per_range:.2f} | {med_cpu / ref:.1f} | {np.median(node):.3f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
