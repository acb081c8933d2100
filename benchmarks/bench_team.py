"""Team timings: the joint EKF for 1-4 rovers sharing 12 nodes (the ``team`` study's
generator), its cost per range against the state size, and the single-rover EKF on the
default scenario (the reference for "keeps its speed": run this script once with
``PYTHONPATH`` pointing at the code before the team changes and once at the current code,
on the same machine, and compare ``default_ekf_us_per_range``).

    python benchmarks/bench_team.py [--repeat 5] [--single-only] [--crb-runs 150]
        [--smoother-poses 2500 --smoother-estimators "ekf,isam2,isam2(fixed_lag_s=30),batch"
         --smoother-rovers 1,2,4 --smoother-seed 5]
        [--tiers PATH --tiers-estimators ekf,isam2 --tiers-seeds 0-4]
        [--tiers-start-prior PATH]
        [--lane-crb 1x2500:40,2x2500:30]
        [--terrain docs/examples/team_crater.toml --terrain-estimators ekf,ukf,isam2
         --terrain-seeds 10]
        [--simulate 4x2500:12,4x2500:40 --simulate-terrain docs/examples/team_crater.toml]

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


def _timed(fn, repeat: int, clock=time.perf_counter) -> tuple[float, float, float]:
    """Seconds of ``fn`` on ``clock`` (wall by default): median, min, max of ``repeat``
    runs after one warm-up (compilation)."""
    fn()
    times = []
    for _ in range(repeat):
        start = clock()
        fn()
        times.append(clock() - start)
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
        state = est.layout.rover_size + 2 * len(stream.deployments)
        med, lo, hi = _timed(lambda s=setup, st=stream: make_estimator("ekf", s).run(st),
                             repeat)
        n = stream.range_m.shape[0]
        rr = int(np.sum((stream.range_member < 0) & (stream.range_other < 0)))
        print(f"{n_rovers:>6}  {state:>5}  {stream.n_steps:>5}  {n:>6}  {rr:>11}  "
              f"{1e3 * med:7.1f} ({1e3 * lo:.1f}-{1e3 * hi:.1f})  {1e6 * med / n:8.3f}")


def smoothers(poses: int, estimators: str, team_sizes: tuple[int, ...], seed: int) -> None:
    """One timed run each (the smoothers compile nothing; ``--repeat`` does not apply) of
    the joint estimators (``"isam2,isam2(fixed_lag_s=30)"``: the grammar of ``phalanx
    compare --estimators``) on :func:`~phalanx.simulation.team.lane_team`: wall and CPU time
    (the CPU time is the figure to compare on a shared machine), the pooled rover RMSE of
    the online and, for the smoothers, the smoothed paths, and the node RMSE, beside the
    run's posterior Cramér-Rao bound on the node RMSE."""
    from dataclasses import replace

    from phalanx.estimators import make_estimator
    from phalanx.experiments.compare import parse_estimator_specs
    from phalanx.metrics.crb import posterior_crb
    from phalanx.simulation.team import lane_team, simulate_team_truth, team_metrics, team_setup

    print(f"joint smoothers, {poses} poses per rover, seed {seed}")
    print("estimator                rovers  steps  ranges  rover-rover  wall_s   cpu_s  "
          "cpu_us/range  rover_rmse  smoothed  node_rmse")
    for n_rovers in team_sizes:
        sc = lane_team(n_rovers, poses)
        truth, stream, told = simulate_team_truth(sc, np.random.default_rng(seed))
        n = stream.range_m.shape[0]
        rr = int(np.sum((stream.range_member < 0) & (stream.range_other < 0)))
        bound = posterior_crb(sc.noise, truth, stream).node_rmse_bound_m
        print(f"{n_rovers} rovers: node RMSE bound (posterior CRB) {bound:.4f} m")
        for spec in parse_estimator_specs(estimators, sc):
            setup = replace(team_setup(sc, truth, told), options=spec.options)
            if spec.name == "ekf":
                make_estimator(spec.name, setup).run(stream)  # compile
            start, cpu = time.perf_counter(), time.process_time()
            out = make_estimator(spec.name, setup).run(stream)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
            m = team_metrics(truth, out)
            smoothed = out.extras.get("smoothed_team_pose", out.team_pose)
            if spec.name == "batch" or n_rovers == 1:  # the batch reports smoothed paths
                smoothed = out.team_pose
            print(f"{spec.label:<23}  {n_rovers:>6}  {stream.n_steps:>5}  {n:>6}  {rr:>11}  "
                  f"{wall:6.1f}  {cpu:6.1f}  {1e6 * cpu / n:8.1f}  "
                  f"{m.pooled_rover_rmse_m:10.3f}  {_path_rmse(truth, smoothed):>8}  "
                  f"{m.node_rmse_m:9.3f}", flush=True)


def _path_rmse(truth, team_pose) -> str:
    """Pooled position RMSE (m) of a team's paths (K+1, R, 3) against the truth, printed
    ("-": one rover, whose smoothed path is reported at its keyframes only)."""
    if team_pose is None:
        return "-"
    d = team_pose[:, :, :2] - truth.team_poses[:, :, :2]
    return f"{np.sqrt(np.mean(np.sum(d**2, axis=2))):.3f}"


def crb(runs: int) -> None:
    """A 4-rover team (8 nodes, the test scenario of tests/test_team.py): RMS over ``runs``
    seeds of the joint EKF's node RMSE against the RMS of its posterior CRB."""
    import math
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_team import _team_scenario

    from phalanx.metrics.crb import posterior_crb
    from phalanx.simulation.team import simulate_team

    sc = _team_scenario(4)
    err2, bound2 = [], []
    for seed in range(runs):
        res = simulate_team(sc, seed=seed)
        err2.append(res.metrics.node_rmse_m**2)
        bound2.append(posterior_crb(sc.noise, res.truth, res.stream).node_rmse_bound_m**2)
    e, b = math.sqrt(np.mean(err2)), math.sqrt(np.mean(bound2))
    print(f"4 rovers, {runs} runs: node RMSE {e:.4f} m, CRB {b:.4f} m, ratio {e / b:.3f}")


def lane_crb(cases: str) -> None:
    """The joint EKF's node RMSE against the posterior CRB over seeds on
    :func:`~phalanx.simulation.team.lane_team` (``"1x2500:40,2x2500:30"``: rovers x poses :
    seeds 0..N-1): RMS over the runs of each, their ratio and the mean map NEES."""
    from phalanx.estimators import make_estimator
    from phalanx.metrics.crb import posterior_crb
    from phalanx.simulation.team import lane_team, simulate_team_truth, team_metrics, team_setup

    for case in cases.split(","):
        size, runs = case.split(":")
        n_rovers, poses = (int(v) for v in size.split("x"))
        sc = lane_team(n_rovers, poses)
        err2, bound2, nees = [], [], []
        for seed in range(int(runs)):
            truth, stream, told = simulate_team_truth(sc, np.random.default_rng(seed))
            m = team_metrics(truth, make_estimator("ekf", team_setup(sc, truth, told)).run(
                stream))
            err2.append(m.node_rmse_m**2)
            bound2.append(posterior_crb(sc.noise, truth, stream).node_rmse_bound_m**2)
            nees.append(m.map_nees)
        e, b = np.sqrt(np.mean(err2)), np.sqrt(np.mean(bound2))
        print(f"lane_team({n_rovers}, {poses}), {runs} seeds: joint EKF node RMSE {e:.4f} m, "
              f"CRB {b:.4f} m, ratio {e / b:.3f}, mean map NEES {np.mean(nees):.1f} "
              f"({m.map_nees_dof} dof)", flush=True)


def tiers_variants(path: str, estimators: str, seeds: range) -> None:
    """The default ``phalanx evaluate`` (matched odometry noise) and the file's stated noise
    on a team recording and its held-out-style variants
    (:func:`~phalanx.datasets.team.team_variants`): per rover the dead reckoning, the joint
    estimate (seeds of the landmark prior noise: first seed, then the mean and max over
    ``seeds``) and the estimator on that rover alone (first seed)."""
    from phalanx.datasets import load_recording
    from phalanx.datasets.team import evaluate_team, team_variants

    original = load_recording(path)
    print("recording        estimator noise    factor  robot  dead_reck  joint  "
          "(mean, max over seeds)  alone  joint<dr  joint<alone")
    for rec in (original, *team_variants(original)):
        for name in estimators.split(","):
            for noise in ("matched", "stated"):
                start, cpu = time.perf_counter(), time.process_time()
                runs = [evaluate_team(rec, name, seed=s, odometry_noise=noise,
                                      alone=s == seeds[0]) for s in seeds]
                wall, cpu = time.perf_counter() - start, time.process_time() - cpu
                first = runs[0]
                for i, r in enumerate(first.rovers):
                    joint = [run.rovers[i].path_rmse_m for run in runs]
                    print(f"{rec.name:<16} {name:<9} {noise:<8} {first.noise_factor:7.4g}  "
                          f"{r.name:<5}  {r.dead_reckoning_rmse_m:9.3f}  {joint[0]:5.3f}  "
                          f"({np.mean(joint):.3f}, {max(joint):.3f})  "
                          f"{r.alone_path_rmse_m:13.3f}  "
                          f"{max(joint) < r.dead_reckoning_rmse_m!s:>8}  "
                          f"{joint[0] < r.alone_path_rmse_m!s:>11}", flush=True)
                print(f"  {len(runs)} seeds: {wall:.1f} s wall, {cpu:.1f} s CPU; landmark "
                      f"RMSE max {max(run.beacon_rmse_m for run in runs):.3f} m", flush=True)


def terrain_team(path: str, estimators: str, seeds: int) -> None:
    """A team scenario on its terrain, the same flat (``terrain`` removed) and with antennas
    8 m tall (the same map and ground motion, the rim no longer blocking): per estimator the
    mean, median and range over ``seeds`` of the pooled rover RMSE, the node RMSE (horizontal
    and 3-D), the map NEES, the rovers' mean pose NEES (3 dof) and the ranges used, with wall
    and CPU time per run."""
    from phalanx.scenario import load_scenario
    from phalanx.simulation.team import simulate_team

    base = load_scenario(path)
    tall = base.terrain.model_copy(update={"antenna_height_m": 8.0}) if base.terrain else None
    cases = {"terrain": base, "flat": base.model_copy(update={"terrain": None}),
             "tall antennas": base.model_copy(update={"terrain": tall})}
    print(f"{base.name}: {seeds} seeds; mean / median (min-max)")
    for name in estimators.split(","):
        for label, sc in cases.items():
            start, cpu = time.perf_counter(), time.process_time()
            m = [simulate_team(sc, seed=s, estimator=name).metrics for s in range(seeds)]
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
            cols = {"rover RMSE": [r.pooled_rover_rmse_m for r in m],
                    "node RMSE": [r.node_rmse_m for r in m],
                    "node 3-D": [r.node_rmse_3d_m or np.nan for r in m],
                    "map NEES": [r.map_nees for r in m],
                    "rover NEES": [float(np.mean(r.rover_nees_mean)) for r in m],
                    "ranges": [r.n_ranges_used for r in m]}
            text = "  ".join(f"{k} {np.mean(v):.3f} / {np.median(v):.3f} "
                             f"({min(v):.3f}-{max(v):.3f})" for k, v in cols.items())
            print(f"{name:<6} {label:<13} {text}  ({m[0].map_nees_dof} dof)  "
                  f"{wall / seeds:.2f} s wall, {cpu / seeds:.2f} s CPU per run", flush=True)


def _rmse(est, truth) -> float:
    """Horizontal path RMSE (m) of ``est`` against ``truth`` (each (K, >=2))."""
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))


def tiers_start_prior(path: str) -> None:
    """What keeps the matching's NIS below 1 on the later starts of a team recording: the
    joint EKF's NIS/dof and path RMSE per robot at odometry-noise factors 1 .. 1/256 with
    the defaults and with one prior at a time narrowed to what the variant knows (every
    rover starts at its true pose: start std 0.1 mm / 0.01 mrad, or the heading's alone; the
    landmark prior 5 cm; the odometry scale fixed), then the default evaluation with each
    start prior: picked factor, per robot joint / dead reckoning (seed 0)."""
    from dataclasses import replace

    from phalanx.datasets import load_recording
    from phalanx.datasets.evaluate import RealDataNoise
    from phalanx.datasets.recording import remove_standstill_biases
    from phalanx.datasets.team import (
        _joint_run,
        _scale_reference,
        evaluate_team,
        team_later_start,
    )

    rec = load_recording(path)
    base = RealDataNoise()
    pinned = replace(base, sigma_start_xy_m=1e-4, sigma_start_heading_rad=1e-5)
    heading = replace(base, sigma_start_heading_rad=1e-5)
    priors = {"defaults": (base, 1.0, "state"), "start pinned": (pinned, 1.0, "state"),
              "heading pinned": (heading, 1.0, "state"),
              "landmark prior 0.05 m": (base, 0.05, "state"), "scale fixed": (base, 1.0, "fixed")}
    factors = (1.0, 0.25, 0.0625, 0.03125, 0.015625, 0.0078125, 0.00390625)
    cases = {"full": rec, "30 s late": team_later_start(rec, 30.0),
             "60 s late": team_later_start(rec, 60.0)}
    print("recording   prior                  factor  NIS/dof  path RMSE per robot "
          "(* below its dead reckoning)")
    for label, r in cases.items():
        used, opts = remove_standstill_biases(r), _scale_reference(r, "ekf", {}, True)
        dr = [_rmse(r.rover_dead_reckoning(i), r.rover_true_poses(i))
              for i in range(r.n_rovers)]
        print(f"{label:<11} dead reckoning " + " ".join(f"{v:.3f}" for v in dr))
        for name, (noise, prior_m, scale) in priors.items():
            for f in factors:
                out = _joint_run(used, "ekf", prior_m, 0, opts, noise, True, scale, f)[0]
                path = [_rmse(out.rover_track(i)[0][r.rover_steps(i)], r.rover_true_poses(i))
                        for i in range(r.n_rovers)]
                goal = "  goal" if all(p < d for p, d in zip(path, dr, strict=True)) else ""
                print(f"{label:<11} {name:<22} 1/{1 / f:<5g} "
                      f"{float(out.nis.sum() / out.nis_dof.sum()):.3f}    " + " ".join(
                          f"{p:.3f}{'*' if p < d else ' '}" for p, d in zip(path, dr,
                                                                            strict=True))
                      + goal, flush=True)
    for label, r in cases.items():
        for name in ("defaults", "start pinned", "heading pinned"):
            ev = evaluate_team(r, "ekf", noise=priors[name][0], alone=False)
            met = all(x.path_rmse_m < x.dead_reckoning_rmse_m for x in ev.rovers)
            print(f"{label:<11} {name:<15} factor {ev.noise_factor:.4g}  " + "  ".join(
                f"{x.name} {x.path_rmse_m:.3f}/{x.dead_reckoning_rmse_m:.3f}"
                for x in ev.rovers) + f"  goal {met}", flush=True)


def simulate(cases: str, terrain_path: str, repeat: int) -> None:
    """CPU per team simulation (truth and event stream, no estimator): lane teams
    ``RxPOSES:NODES`` and a team scenario file on its terrain. Run once with ``PYTHONPATH``
    at the code before a change and once after, on the same machine."""
    from phalanx.scenario.loader import load_scenario
    from phalanx.simulation.team import lane_team, simulate_team_truth

    scenarios = []
    for case in filter(None, cases.split(",")):
        size, nodes = case.split(":")
        rovers, poses = (int(v) for v in size.split("x"))
        scenarios.append((f"lane {rovers}x{poses}, {nodes} nodes",
                          lane_team(rovers, poses, int(nodes))))
    if terrain_path:
        scenarios.append((terrain_path, load_scenario(terrain_path)))
    print("simulation                         steps   ranges  cpu_s median (min-max)")
    for name, sc in scenarios:
        _, stream, _ = simulate_team_truth(sc, np.random.default_rng(1))
        med, lo, hi = _timed(lambda s=sc: simulate_team_truth(s, np.random.default_rng(1)),
                             repeat, time.process_time)
        print(f"{name:<34} {stream.n_steps:>5}  {stream.range_m.shape[0]:>7}  "
              f"{med:.3f} ({lo:.3f}-{hi:.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--single-only", action="store_true")
    ap.add_argument("--crb-runs", type=int, default=0,
                    help="also the 4-rover node RMSE against its CRB over this many seeds")
    ap.add_argument("--smoother-poses", type=int, default=0,
                    help="also the joint isam2/batch (and ekf) on 1-4 rovers of this many "
                         "poses each (the issue's figure: 2500)")
    ap.add_argument("--smoother-estimators", default="ekf,isam2,isam2(fixed_lag_s=30),batch")
    ap.add_argument("--smoother-rovers", default="1,2,4")
    ap.add_argument("--smoother-seed", type=int, default=5)
    ap.add_argument("--lane-crb", default="",
                    help="also the joint EKF against the CRB over seeds on lane teams, e.g. "
                         "1x2500:40,2x2500:30")
    ap.add_argument("--tiers", default="",
                    help="also the default evaluation of this team recording (e.g. "
                         "../shared/data/tiers/tiers.pyfg) and its held-out-style variants")
    ap.add_argument("--tiers-estimators", default="ekf")
    ap.add_argument("--tiers-seeds", default="0-4", help="seeds FIRST-LAST")
    ap.add_argument("--tiers-start-prior", default="",
                    help="also what keeps the matching's NIS low on the later starts of this "
                         "team recording (the start, landmark and scale priors)")
    ap.add_argument("--terrain", default="",
                    help="also this team scenario on its terrain, flat and with tall antennas "
                         "(e.g. docs/examples/team_crater.toml)")
    ap.add_argument("--terrain-estimators", default="ekf,ukf,isam2")
    ap.add_argument("--terrain-seeds", type=int, default=10)
    ap.add_argument("--simulate", default="",
                    help="also the CPU per team simulation of lane teams ROVERSxPOSES:NODES, "
                         "e.g. 4x2500:12,4x2500:40")
    ap.add_argument("--simulate-terrain", default="",
                    help="with --simulate: also this team scenario on its terrain")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}")
    single_rover(args.repeat)
    if not args.single_only:
        team(args.repeat)
    if args.crb_runs:
        crb(args.crb_runs)
    if args.smoother_poses:
        smoothers(args.smoother_poses, args.smoother_estimators,
                  tuple(int(r) for r in args.smoother_rovers.split(",")), args.smoother_seed)
    if args.lane_crb:
        lane_crb(args.lane_crb)
    if args.tiers:
        first, last = (int(v) for v in args.tiers_seeds.split("-"))
        tiers_variants(args.tiers, args.tiers_estimators, range(first, last + 1))
    if args.tiers_start_prior:
        tiers_start_prior(args.tiers_start_prior)
    if args.terrain:
        terrain_team(args.terrain, args.terrain_estimators, args.terrain_seeds)
    if args.simulate or args.simulate_terrain:
        simulate(args.simulate, args.simulate_terrain, args.repeat)


if __name__ == "__main__":
    main()
