"""Plaza 2 variants (phalanx.datasets.variants): the same defaults on recordings derived
from Plaza 2 that differ where held-out recordings differ (issue 10): a 45 s initial
standstill (as the held-out recording has; Plaza 2: 21 s), a dropped beacon (each of
the four in turn), starts 30 to 200 s into the drive (``STARTS_S``).

For every variant, estimator and mode: beacon and path RMSE against RTK ground truth, dead
reckoning's path RMSE, the rotation of the best rigid alignment, and the share of steps
whose position error lies inside the estimator's own 3-sigma ellipse, and the median NIS of
single ranges over the chi-square(1) median (1 for honest range noise).

Usage::

    python benchmarks/bench_plaza_variants.py                      # ekf, ukf, isam2
    python benchmarks/bench_plaza_variants.py --estimators ekf     # a subset
    python benchmarks/bench_plaza_variants.py --time-based         # the pre-0eb121c noise
    python benchmarks/bench_plaza_variants.py --standstill-sigma   # range sigma as before
    python benchmarks/bench_plaza_variants.py --sweep 2.5 --estimators ekf ukf  # 90 starts
    python benchmarks/bench_plaza_variants.py --sweep 2.5 --estimators ekf --no-hold
    python benchmarks/bench_plaza_variants.py --sweep 2.5 --estimators ekf --fit-path
    python benchmarks/bench_plaza_variants.py --sweep 2.5 --estimators ekf --heading-walk-scale 0.25

``--sweep STEP``: unknown mode on Plaza 2 started every ``STEP`` s from 20 to 242.5 s into the
drive (``SWEEP_S``), a denser sample of starts while driving than the seven fixed ones; per
estimator the share within the goals (EKF: 1.5 m beacon and path RMSE; best online: 1 m and
1.5 m), the starts whose path RMSE is no worse than dead reckoning's, and the median, 90th
percentile and largest beacon / path RMSE. ``--no-hold``: the delayed initialization
without the held linearization of placed beacons (as before it). ``--fit-path``: with the
path fit (``fit_path = true``: placed beacons refitted jointly with the dead-reckoned
path's odometry errors). The sweep also prints the rotation of the best rigid alignment
per start and counts the starts within the EKF goal once beacons and path are aligned (what
is missed that is only the frame's rotation). ``--heading-walk-scale F``: a diagnosis, not
a setting: the odometry model's heading random walks times ``F`` (docs/datasets.md, "What
the remaining misses are").
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace

from bench_plaza import PLAZA

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import RealDataNoise, evaluate_recording
from phalanx.datasets.recording import standstill_range_spread
from phalanx.datasets.variants import drop_beacon, later_start, longer_standstill

STARTS_S = (30.0, 45.0, 60.0, 90.0, 120.0, 150.0, 200.0)
"""Later starts: in the middle of the drive, no standstill to calibrate anything from."""
SWEEP_S = (20.0, 245.0)
"""First and (excluded) last start of ``--sweep``."""


def variants(recording) -> dict[str, object]:
    """Name -> recording: the original and its variants."""
    out: dict[str, object] = {"plaza2": recording,
                              "standstill 45 s": longer_standstill(recording, 24.0)}
    for b in recording.beacon_ids:
        out[f"without beacon {b}"] = drop_beacon(recording, int(b))
    for start in STARTS_S:
        out[f"start at {start:g} s"] = later_start(recording, start)
    return out


def standstill_sigma(rec) -> float:
    """The range sigma before the driving spread: the standstill spread, else the loader's."""
    spread = standstill_range_spread(rec).sigma_m
    return spread if math.isfinite(spread) else rec.sigma_range_m


def row(name: str, rec, estimator: str, mode: str, noise: RealDataNoise | None,
        sigma_range_m: float | None = None) -> str:
    t0 = time.process_time()
    res = evaluate_recording(rec, estimator, mode, noise=noise, sigma_range_m=sigma_range_m)
    cpu = time.process_time() - t0
    return (f"| {name} | {estimator} | {mode} | {res.beacon_rmse_m:.2f} | {res.path_rmse_m:.2f}"
            f" | {res.dead_reckoning_rmse_m:.2f} | "
            f"{math.degrees(res.alignment_rotation_rad):+.1f} | "
            f"{res.inside_3sigma:.0%} | {res.nis_median_ratio:.2f} | {res.sigma_range_m:.2f} | "
            f"{cpu:.1f} |")


def sweep(recording, estimators: list[str], step_s: float, init_options,
          noise: RealDataNoise | None = None) -> str:
    """Unknown mode from every ``step_s`` s of :data:`SWEEP_S`: prints per start and
    estimator the beacon / path RMSE and the rotation of the best rigid alignment; returns
    a summary table, a line per estimator and one for the best of them. The last two
    columns say how much of what is missed is a rigid motion of the whole solution (the
    frame, which in unknown mode only the start pose fixes): the starts within the EKF goal
    after the best rigid alignment of beacons and path, and the median size of its
    rotation."""
    import numpy as np

    starts = np.arange(*SWEEP_S, step_s)
    print("| start [s] | " + " | ".join(f"{e} beacon / path [m], rotation [deg]"
                                        for e in estimators) + " |")
    print("|---|" + "---|" * len(estimators))
    got: dict[str, list[tuple[float, ...]]] = {e: [] for e in estimators}
    for start in starts:
        rec = later_start(recording, float(start))
        cells = []
        for e in estimators:
            res = evaluate_recording(rec, e, "unknown", noise=noise, init_options=init_options)
            rotation_deg = math.degrees(res.alignment_rotation_rad)
            got[e].append((res.beacon_rmse_m, res.path_rmse_m, res.dead_reckoning_rmse_m,
                           res.aligned_beacon_rmse_m, res.aligned_path_rmse_m, rotation_deg))
            cells.append(f"{res.beacon_rmse_m:.2f} / {res.path_rmse_m:.2f}, {rotation_deg:+.1f}")
        print(f"| {start:g} | " + " | ".join(cells) + " |", flush=True)
    lines = ["", "| estimator | starts | within 1.5 / 1.5 m | within 1 / 1.5 m | path <= dead "
             "reckoning | median | 90th percentile | largest | within 1.5 / 1.5 m aligned | "
             "median rotation [deg] |", "|---|---|---|---|---|---|---|---|---|---|"]
    runs = np.array([got[e] for e in estimators])  # (estimators, starts, 6)
    best_online = int(np.sum(np.any((runs[..., 0] <= 1.0) & (runs[..., 1] <= 1.5), axis=0)))
    for e, vals in got.items():
        a = np.array(vals)
        ekf_goal = int(np.sum((a[:, 0] <= 1.5) & (a[:, 1] <= 1.5)))
        best_goal = int(np.sum((a[:, 0] <= 1.0) & (a[:, 1] <= 1.5)))
        below_dr = int(np.sum(a[:, 1] <= a[:, 2]))
        aligned_goal = int(np.sum((a[:, 3] <= 1.5) & (a[:, 4] <= 1.5)))
        med, p90, top = (np.median(a, axis=0), np.percentile(a, 90, axis=0), a.max(axis=0))
        lines.append(f"| {e} | {len(a)} | {ekf_goal} | {best_goal} | {below_dr} | "
                     f"{med[0]:.2f} / {med[1]:.2f} | {p90[0]:.2f} / {p90[1]:.2f} | "
                     f"{top[0]:.2f} / {top[1]:.2f} | {aligned_goal} | "
                     f"{np.median(np.abs(a[:, 5])):.2f} |")
    lines.append(f"| best of {', '.join(estimators)} | {len(starts)} | | {best_online} | | | | "
                 "| | |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--estimators", nargs="*", default=["ekf", "ukf", "isam2"])
    parser.add_argument("--modes", nargs="*", default=["deployed", "unknown"])
    parser.add_argument("--time-based", action="store_true",
                        help="the time-based odometry noise used before the motion-scaled "
                        "model (RealDataNoise.time_based) instead of the defaults")
    parser.add_argument("--standstill-sigma", action="store_true",
                        help="the range sigma of before the driving spread (the standstill "
                        "spread, else the loader's value) instead of the default")
    parser.add_argument("--sweep", type=float, metavar="STEP",
                        help="unknown mode started every STEP s of the drive (see above)")
    parser.add_argument("--no-hold", action="store_true",
                        help="without the held linearization of placed beacons")
    parser.add_argument("--fit-path", action="store_true",
                        help="with the path fit of placed beacons (fit_path = true)")
    parser.add_argument("--heading-walk-scale", type=float, metavar="F",
                        help="a diagnosis, not a setting: the heading random walks of the "
                        "odometry model (per metre and per radian turned) times F")
    args = parser.parse_args()
    noise = RealDataNoise.time_based() if args.time_based else None
    if args.heading_walk_scale is not None:
        base, f = noise or RealDataNoise(), args.heading_walk_scale
        noise = replace(base, q_heading_rad_per_sqrt_m=f * base.q_heading_rad_per_sqrt_m,
                        q_turn_rad_per_sqrt_rad=f * base.q_turn_rad_per_sqrt_rad)
    recording = load_cmu(PLAZA)
    print(f"load average {os.getloadavg()[0]:.1f} at the start")
    if args.sweep:
        init = ({"hold_linearization": False} if args.no_hold else {}) | (
            {"fit_path": True} if args.fit_path else {})
        print(sweep(recording, args.estimators, args.sweep, init or None, noise))
        print(f"load average {os.getloadavg()[0]:.1f} at the end")
        return
    print("| variant | estimator | mode | beacon RMSE [m] | path RMSE [m] | dead reckoning "
          "[m] | rotation [deg] | inside own 3 sigma | median NIS / chi2 median | range sigma "
          "[m] | CPU [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, rec in variants(recording).items():
        for mode in args.modes:
            for estimator in args.estimators:
                sigma = standstill_sigma(rec) if args.standstill_sigma else None
                print(row(name, rec, estimator, mode, noise, sigma), flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
