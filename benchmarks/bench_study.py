"""Monte Carlo study throughput: runs per second on 1 and 2 workers, and the suite's wall time.

Usage::

    python benchmarks/bench_study.py                 # 15-node scaling + suite estimate
    python benchmarks/bench_study.py --runs 200 --sample 5
    python benchmarks/bench_study.py --measure-suite 1000 --out studies/  # the real thing

1. Scaling: the built-in ``baseline`` study's 15-node configuration, ``--runs`` runs through
   :func:`phalanx.experiments.runner.run_study` (storage included) on 1 and on 2 local
   workers; efficiency = rate(2) / (2 rate(1)).
2. Suite: for every built-in study (:func:`builtin_study_names`) and every configuration,
   ``--sample`` runs are timed in this process (CPU time of generation, simulation,
   metrics); the suite's wall time at 1000 runs per configuration on 2 workers is
   estimated as the sum over configurations of ``1000 x mean CPU time per run`` divided by
   ``2 x utilization`` (a busy machine makes the measured speed-up meaningless, the CPU
   time and the utilization much less so).
   ``--measure-suite N`` instead runs every built-in study at N runs per configuration into
   ``--out`` (resumable) and reports the measured wall time.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from phalanx.experiments.runner import (
    DEFAULT_CHUNK_RUNS,
    Chunk,
    ChunkResult,
    run_chunk,
    run_study,
    simulate_row,
)
from phalanx.experiments.study import builtin_study_names, load_study


def scaling(runs: int, workers_list: list[int]) -> dict[int, tuple[float, float]]:
    """Per worker count: runs per second of the baseline 15-node configuration, and the
    utilization: summed chunk time in the workers / (workers x wall time), i.e. the share of
    the workers' time spent generating and simulating rather than starting, waiting,
    communicating and storing (a figure that other load on the machine changes less than
    the speed-up)."""
    study = load_study("baseline")
    rates = {}
    for workers in workers_list:
        out = Path(tempfile.mkdtemp(prefix="bench_study_"))
        try:
            busy = [0.0]

            def add(result: ChunkResult, path: Path, busy: list[float] = busy) -> None:
                busy[0] += result.wall_s

            start = time.perf_counter()
            summary = run_study(study, out / "s", runs=runs, workers=workers,
                                configs=["n_nodes=15"], on_chunk=add)
            wall = time.perf_counter() - start
            rates[workers] = (summary.n_runs_done / wall, busy[0] / (workers * wall))
        finally:
            shutil.rmtree(out, ignore_errors=True)
    return rates


def suite_estimate(sample: int) -> list[tuple[str, int, float, float]]:
    """Per built-in study: (name, configurations, mean CPU s per run, CPU s for 1000
    runs/config).

    CPU time (``time.process_time``) rather than wall time, so that other load on the
    machine inflates the estimate little. Time per run = simulation (truth, estimator,
    metrics) over ``sample`` runs plus the generator's time times the generations per run
    (1 with a new placement every run; ``min(chunk, placements) / chunk`` with
    ``placements``, as chunks cache their placements), plus, in a study with ``crb_runs``,
    the bound's time times the share of runs that compute it (``crb_runs / 1000``).
    """
    rows = []
    for name in builtin_study_names():
        study = load_study(name)
        configs = study.configurations()
        total = 0.0
        for config in configs:
            gen, sim, crb, scenarios = [], [], [], {}
            plain = study.model_copy(update={"crb_runs": 0})
            for run_index in range(sample):
                placement = config.placement_index(study, run_index)
                if placement not in scenarios:
                    start = time.process_time()
                    scenarios[placement] = config.scenario(study, run_index)
                    gen.append(time.process_time() - start)
                start = time.process_time()
                simulate_row(plain, config, run_index, scenarios[placement])
                sim.append(time.process_time() - start)
                if study.crb_runs:
                    start = time.process_time()
                    simulate_row(study, config, run_index, scenarios[placement])
                    crb.append(time.process_time() - start - sim[-1])
            per_run = 1.0
            if study.placements:
                per_run = min(DEFAULT_CHUNK_RUNS, study.placements) / DEFAULT_CHUNK_RUNS
            total += sum(sim) / len(sim) + per_run * sum(gen) / len(gen)
            if crb:
                total += min(study.crb_runs, 1000) / 1000.0 * max(0.0, sum(crb) / len(crb))
        rows.append((name, len(configs), total / len(configs), total * 1000.0))
    return rows


def measure_suite(runs: int, out: Path, workers: int) -> list[tuple[str, int, float]]:
    """Run every built-in study at ``runs`` per configuration; wall time per study."""
    rows = []
    for name in builtin_study_names():
        study = load_study(name)
        start = time.perf_counter()
        summary = run_study(study, out / name, runs=runs, workers=workers)
        rows.append((name, summary.n_runs_done, time.perf_counter() - start))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=120, help="runs per scaling measurement")
    parser.add_argument("--sample", type=int, default=3, help="timed runs per configuration")
    parser.add_argument("--measure-suite", type=int, default=None, metavar="N",
                        help="really run the whole suite at N runs per configuration")
    parser.add_argument("--out", type=Path, default=Path("studies"),
                        help="study folders for --measure-suite")
    parser.add_argument("--utilization", type=float, default=None,
                        help="skip the scaling runs and estimate with this utilization (a "
                             "busy machine cannot measure it; 0.98 was measured idle)")
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    run_chunk(load_study("baseline"), Chunk(load_study("baseline").configurations()[-1], 0, 1))

    if args.utilization is None:
        rates = scaling(args.runs, [1, 2])
        eff = rates[2][0] / (2 * rates[1][0])
        print(f"\n| baseline, 15 nodes, {args.runs} runs | runs/s | efficiency | utilization |")
        print("|---|---|---|---|")
        print(f"| 1 worker | {rates[1][0]:.1f} | 1.00 | {rates[1][1]:.2f} |")
        print(f"| 2 workers | {rates[2][0]:.1f} | {eff:.2f} | {rates[2][1]:.2f} |")
        util = rates[2][1]
    else:
        util = args.utilization

    if args.measure_suite:
        rows = measure_suite(args.measure_suite, args.out, 2)
        print(f"\n| study | runs | wall time [s] |  (measured, {args.measure_suite} runs/config)")
        print("|---|---|---|")
        for name, n, wall in rows:
            print(f"| {name} | {n} | {wall:.0f} |")
        print(f"| **suite** | {sum(r[1] for r in rows)} | {sum(r[2] for r in rows):.0f} |")
        return

    rows = suite_estimate(args.sample)
    print(f"\n| study | configurations | mean CPU time per run [ms] | 1000 runs/config, 1 core "
          f"[s] | on 2 workers (utilization {util:.2f}) [min] |")
    print("|---|---|---|---|---|")
    for name, n, mean_s, total_s in rows:
        print(f"| {name} | {n} | {1000 * mean_s:.1f} | {total_s:.0f} | "
              f"{total_s / (2 * util) / 60:.1f} |")
    one_core = sum(r[3] for r in rows)
    n_runs = 1000 * sum(r[1] for r in rows)
    print(f"| **suite** | {sum(r[1] for r in rows)} ({n_runs} runs) | "
          f"{1000 * one_core / n_runs:.1f} | {one_core:.0f} | {one_core / (2 * util) / 60:.1f} |")


if __name__ == "__main__":
    main()
