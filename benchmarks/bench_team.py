"""Team timings: the joint EKF for 1-4 rovers sharing 12 nodes (the ``team`` study's
generator), its cost per range against the state size, and the single-rover EKF on the
default scenario (the reference for "keeps its speed": run this script once with
``PYTHONPATH`` pointing at the code before the team changes and once at the current code,
on the same machine, and compare ``default_ekf_us_per_range``).

    python benchmarks/bench_team.py [--repeat 5] [--single-only]

Every figure is the median of ``--repeat`` timed runs after one warm-up run (numba
compilation excluded), with the min-max spread.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np


def _timed(fn, repeat: int) -> tuple[float, float, float]:
    fn()  # warm-up (compilation)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times), max(times)


def single_rover(repeat: int) -> None:
    import phalanx
    from phalanx.estimators import make_estimator
    from phalanx.simulation.run import estimator_setup
    from phalanx.simulation.truth import simulate_truth

    sc = phalanx.load_scenario("default")
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = estimator_setup(sc, truth)
    med, lo, hi = _timed(lambda: make_estimator("ekf", setup).run(stream), repeat)
    n = stream.range_m.shape[0]
    print(f"default_ekf_us_per_range {1e6 * med / n:.3f}  (min {1e6 * lo / n:.3f}, max "
          f"{1e6 * hi / n:.3f}; {n} ranges, {stream.n_steps} steps)")


def team(repeat: int) -> None:
    from phalanx.estimators import make_estimator
    from phalanx.experiments.generators import team as team_generator
    from phalanx.simulation.team import simulate_team_truth, team_setup

    print("rovers  state  steps  ranges  rover-rover  run_ms (min-max)      us/range")
    for n_rovers in (1, 2, 3, 4):
        sc = team_generator({"n_rovers": n_rovers, "n_nodes": 12}, np.random.default_rng(7))
        truth, stream, told = simulate_team_truth(sc, np.random.default_rng(11))
        setup = team_setup(sc, truth, told)
        est = make_estimator("ekf", setup)
        state = est.rover_size + 2 * len(stream.deployments)
        med, lo, hi = _timed(lambda s=setup, st=stream: make_estimator("ekf", s).run(st),
                             repeat)
        n = stream.range_m.shape[0]
        rr = int(np.sum((stream.range_member < 0) & (stream.range_other < 0)))
        print(f"{n_rovers:>6}  {state:>5}  {stream.n_steps:>5}  {n:>6}  {rr:>11}  "
              f"{1e3 * med:7.1f} ({1e3 * lo:.1f}-{1e3 * hi:.1f})  {1e6 * med / n:8.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--single-only", action="store_true")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}")
    single_rover(args.repeat)
    if not args.single_only:
        team(args.repeat)


if __name__ == "__main__":
    main()
