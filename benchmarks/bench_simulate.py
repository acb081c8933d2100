"""Time one run of the default scenario (15 nodes, 180 m, ~2100 steps) on one core.

Prints runs per second, the mean time per scalar range update, and the split between ground
truth simulation and the EKF, against two references: the SPEC.md figure (a straightforward
NumPy EKF: 0.44 s for a 1000-step 15-node drive with ~17,600 ranges, ~25 us per range), and a
measured one, the dense NumPy implementation of the thesis equations that the tests use
(``tests/reference_ekf.py``: full F, G, H matrices, stacked per-member update, Joseph form)
run on the same stream. Also times the same EKF driven event by event (Python dispatch per
event, compiled kernels per event) to show what the whole-stream compiled loop saves.

    python benchmarks/bench_simulate.py [--repeat 20] [--only-3d]

``--only-3d`` runs the last table alone (the 3-D EKF against the 2-D EKF per range).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

SPEC_REFERENCE_US_PER_RANGE = 25.0


def run_dense_reference(stream, setup) -> float:
    """Seconds for the dense NumPy thesis EKF over ``stream`` (scale state, full augmentation)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import reference_ekf as ref

    from phalanx.events import ROVER, NodeLaunched, Odometry, Ranges

    x = np.concatenate([setup.initial_pose, [1.0]])
    P = np.zeros((4, 4))
    P[3, 3] = setup.sigma_odometry_scale**2
    col: dict[int, int] = {ROVER: 0}
    var_v, var_w = setup.sigma_speed_mps**2, setup.sigma_turn_rate_radps**2
    start = time.perf_counter()
    for event in stream:
        if isinstance(event, Odometry):
            x, P = ref.predict(x, P, 4, event.speed_mps, event.turn_rate_radps, event.dt_s,
                               var_v, var_w)
        elif isinstance(event, NodeLaunched):
            col[event.node] = x.shape[0]
            x, P = ref.augment(x, P, event.range_m, event.azimuth_rad,
                               event.sigma_range_m**2, event.sigma_azimuth_rad**2)
        elif isinstance(event, Ranges):
            cols_b = [col[int(o)] for o in event.others]
            x, P, _ = ref.update_member(x, P, col[event.member], cols_b,
                                        np.asarray(event.range_m), event.sigma_m**2)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--only-3d", action="store_true",
                        help="only the 3-D against 2-D EKF table")
    args = parser.parse_args()
    if args.only_3d:
        from phalanx.scenario import load_scenario

        ekf_3d_table(load_scenario(args.scenario), args.repeat)
        return

    from phalanx.estimators.base import Estimator
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import estimator_setup, simulate
    from phalanx.simulation.truth import simulate_truth

    scenario = load_scenario(args.scenario)
    simulate(scenario, seed=0)  # compile (numba cache) and warm up

    truth_s, ekf_s, event_s, ranges = [], [], [], []
    total_s = []
    for seed in range(args.repeat):
        t0 = time.perf_counter()
        truth, stream = simulate_truth(scenario, np.random.default_rng(seed))
        t1 = time.perf_counter()
        setup = estimator_setup(scenario, truth)
        ExtendedKalmanFilter(setup).run(stream)
        t2 = time.perf_counter()
        truth_s.append(t1 - t0)
        ekf_s.append(t2 - t1)
        ranges.append(stream.range_m.size)
        t3 = time.perf_counter()
        simulate(scenario, seed=seed)
        total_s.append(time.perf_counter() - t3)
        if seed < 3:
            t4 = time.perf_counter()
            Estimator.run(ExtendedKalmanFilter(setup), stream)
            event_s.append(time.perf_counter() - t4)

    dense_s = run_dense_reference(stream, setup)
    n_ranges = statistics.mean(ranges)
    n_steps = stream.n_steps
    us_per_range = statistics.median(ekf_s) / n_ranges * 1e6
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, NumPy {np.__version__}")
    print(f"scenario {args.scenario}: {scenario.n_nodes} nodes, {n_steps} steps, "
          f"{n_ranges:.0f} scalar ranges per run, {args.repeat} runs, one core")
    print("| measure | value |")
    print("|---|---|")
    print(f"| whole simulate() incl. metrics, median | {statistics.median(total_s) * 1e3:.1f} ms |")
    print(f"| runs per second (one core) | {1.0 / statistics.median(total_s):.1f} |")
    print(f"| ground truth + measurements | {statistics.median(truth_s) * 1e3:.1f} ms |")
    print(f"| EKF, compiled whole-stream loop | {statistics.median(ekf_s) * 1e3:.1f} ms |")
    print(f"| EKF time per scalar range update | {us_per_range:.2f} us |")
    print(f"| EKF, event-by-event dispatch | {statistics.median(event_s) * 1e3:.1f} ms |")
    dense_us = dense_s / stream.range_m.size * 1e6
    print(f"| dense NumPy thesis EKF (measured, 1 run) | {dense_s * 1e3:.0f} ms, "
          f"{dense_us:.1f} us per range -> speed-up {dense_us / us_per_range:.0f}x |")
    print(f"| SPEC reference (NumPy EKF) per range | {SPEC_REFERENCE_US_PER_RANGE:.0f} us "
          f"-> speed-up {SPEC_REFERENCE_US_PER_RANGE / us_per_range:.0f}x |")
    terrain_table(scenario, args.repeat)
    ekf_3d_table(scenario, args.repeat)


def ekf_3d_table(scenario, repeat: int) -> None:
    """The 3-D EKF (terrain map: heights and slopes at every range, ground motion step,
    launches along the ground) against the 2-D EKF per scalar range, interleaved in one
    run: on the same flat stream with a level map (the model's own cost, same ranges) and
    on rough terrain (its own stream), there also with first-estimate Jacobians for the
    node-node ranges, and with node heights as states (``node_height = "state"``: three
    columns per node). Goal: within 2x of the 2-D EKF per range."""
    from dataclasses import replace

    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.models.terrain import flat_terrain
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.run import estimator_setup
    from phalanx.simulation.truth import simulate_truth

    rough = scenario.model_copy(update={"terrain": TerrainConfig(kind="rough", seed=1)})
    level = flat_terrain((-500.0, 500.0, -500.0, 500.0))
    rows = {"2-D EKF, flat stream": [], "3-D EKF, same flat stream, level map": [],
            "3-D EKF, rough terrain stream": [],
            "3-D ekf_fej (first-estimate Jacobians), rough terrain stream": [],
            "3-D EKF, node heights as states, rough terrain stream": []}
    for seed in range(repeat + 1):  # the first pass compiles
        truth, stream = simulate_truth(scenario, np.random.default_rng(seed))
        setup = estimator_setup(scenario, truth)
        t_truth, t_stream = simulate_truth(rough, np.random.default_rng(seed))
        rough_setup = estimator_setup(rough, t_truth)
        fej = replace(rough_setup, options={**rough_setup.options,
                                            "first_estimate_jacobians": True})
        z_state = replace(rough_setup, options={**rough_setup.options,
                                                "node_height": "state"})
        cases = [(setup, stream), (replace(setup, terrain=level), stream),
                 (rough_setup, t_stream), (fej, t_stream), (z_state, t_stream)]
        for times, (case_setup, case_stream) in zip(rows.values(), cases, strict=True):
            t0 = time.perf_counter()
            ExtendedKalmanFilter(case_setup).run(case_stream)
            if seed > 0:
                times.append((time.perf_counter() - t0) / case_stream.range_m.size * 1e6)
    flat = statistics.median(rows["2-D EKF, flat stream"])
    print()
    print(f"3-D vs 2-D EKF per scalar range ({repeat} runs each, interleaved; median, "
          "[25th-75th percentile])")
    print("| EKF | per scalar range | ratio to 2-D |")
    print("|---|---|---|")
    for name, times in rows.items():
        q1, q3 = np.percentile(times, [25, 75])
        print(f"| {name} | {statistics.median(times):.3f} us [{q1:.3f}-{q3:.3f}] | "
              f"{statistics.median(times) / flat:.2f} |")


def terrain_table(scenario, repeat: int) -> None:
    """The same scenario on terrain against itself flat, runs interleaved (same seeds, same
    load): rough ground (a new map per run, drawn from the run's seed) and a crater (one
    map), each with line-of-sight blocking; goal: within 2x of the flat run."""
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.run import simulate
    from phalanx.simulation.truth import simulate_truth

    centre = scenario.rover.waypoints_m[0] if scenario.rover.waypoints_m else (0.0, 0.0)
    worlds = {
        "flat": scenario,
        "rough (new map per run)": scenario.model_copy(
            update={"terrain": TerrainConfig(kind="rough")}),
        "crater (one map)": scenario.model_copy(update={"terrain": TerrainConfig(
            kind="crater", seed=1, crater={"centre_xy_m": (centre[0] / 2, centre[1] / 2)})}),
    }
    for world in worlds.values():
        simulate(world, seed=0)  # compile the terrain kernels, read caches
    total = {name: [] for name in worlds}
    truth = {name: [] for name in worlds}
    ranges = {name: [] for name in worlds}
    for seed in range(repeat):
        for name, world in worlds.items():
            t0 = time.perf_counter()
            _, stream = simulate_truth(world, np.random.default_rng(seed))
            t1 = time.perf_counter()
            simulate(world, seed=seed)
            total[name].append(time.perf_counter() - t1)
            truth[name].append(t1 - t0)
            ranges[name].append(stream.range_m.size)
    flat = statistics.median(total["flat"])
    print()
    print(f"terrain vs flat ({repeat} runs each, interleaved; median, "
          "[25th-75th percentile] of simulate())")
    print("| world | simulate() | ratio to flat | truth + measurements | ranges per run |")
    print("|---|---|---|---|---|")
    for name in worlds:
        q1, q3 = np.percentile(total[name], [25, 75]) * 1e3
        print(f"| {name} | {statistics.median(total[name]) * 1e3:.1f} ms [{q1:.1f}-{q3:.1f}] | "
              f"{statistics.median(total[name]) / flat:.2f} | "
              f"{statistics.median(truth[name]) * 1e3:.1f} ms | "
              f"{statistics.mean(ranges[name]):.0f} |")


if __name__ == "__main__":
    main()
