"""Plaza 2 (CMU ranging radios): every estimator in both modes, beside GTSAM's own example.

For each estimator and mode: beacon RMSE, path RMSE against RTK ground truth, time per run
(median of ``--repeat`` runs after one warm-up) and per range. Also GTSAM's range-SLAM
example approach (``RangeISAMExample_plaza2``: iSAM2, odometry sigmas (0.05 m, 0.01 m,
0.1 rad) per DR record, a Tukey(15) robust range model on sigma 100 m, first pose from GT
with pi + GT heading, batch LM after the first 150 ranges, then an iSAM2 update every 25
ranges), re-implemented faithfully here with one change the issue names: each landmark starts
from its first range (the rover position plus the range along the rover heading) instead of
a random draw, so the run is deterministic.

Usage::

    python benchmarks/bench_plaza.py                       # all estimators, print table
    python benchmarks/bench_plaza.py --write-docs          # and update docs/benchmarks.md
    python benchmarks/bench_plaza.py --estimators ekf ukf  # a subset

Slow estimators (minutes per run on this machine) run once, without repeats.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import re
import statistics
import time
from pathlib import Path

import numpy as np

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import evaluate_recording
from phalanx.errors import ConfigError
from phalanx.estimators import available_estimators

ROOT = Path(__file__).resolve().parents[1]
# the shared data folder beside the checkout (a git worktree may sit one level deeper)
PLAZA = next((d / "shared" / "data" for d in ROOT.parents if (d / "shared" / "data").is_dir()),
             ROOT.parent / "shared" / "data") / "plaza2" / "Plaza2_.mat"
DOCS = ROOT / "docs" / "benchmarks.md"
HEADING = "## Real data: Plaza 2"
# GTSAM smoothers: one pose per 5 odometry records keeps them to seconds (documented)
OPTIONS: dict[str, dict[str, object]] = {
    "batch": {"pose_every": 5},
}
SLOW = {"ekf_batch"}
UNKNOWN_SKIP = {
    "ekf_batch": "not run (slow: one replay per beacon; --slow-unknown)",
}


def gtsam_example(recording) -> dict[str, float]:
    """GTSAM's RangeISAMExample_plaza2 approach on the recording (see module doc)."""
    import gtsam

    nm = gtsam.noiseModel
    prior_noise = nm.Diagonal.Sigmas(np.array([1.0, 1.0, math.pi]))
    odo_noise = nm.Diagonal.Sigmas(np.array([0.05, 0.01, 0.1]))
    range_noise = nm.Robust.Create(nm.mEstimator.Tukey.Create(15), nm.Isotropic.Sigma(1, 100.0))
    loose = nm.Isotropic.Sigma(2, 1000.0)
    od = recording.odometry
    dist = od[:, 1] * od[:, 2]
    dth = od[:, 1] * od[:, 3]
    steps = recording.range_steps()
    start, cpu_start = time.perf_counter(), time.process_time()
    isam = gtsam.ISAM2()
    graph = gtsam.NonlinearFactorGraph()
    initial = gtsam.Values()
    pose0 = gtsam.Pose2(*recording.start_pose)
    graph.add(gtsam.PriorFactorPose2(0, pose0, prior_noise))
    initial.insert(0, pose0)
    last = pose0
    k_range, count, initialized = 0, 0, False
    seen: set[int] = set()
    n = recording.n_ranges
    for i in range(1, recording.n_steps + 1):
        rel = gtsam.Pose2(dist[i - 1], 0.0, dth[i - 1])
        graph.add(gtsam.BetweenFactorPose2(i - 1, i, rel, odo_noise))
        last = last.compose(rel)
        initial.insert(i, last)
        while k_range < n and 0 <= steps[k_range] <= i:
            j = int(recording.range_to[k_range])
            key = gtsam.symbol("L", j)
            r = float(recording.range_m[k_range])
            graph.add(gtsam.RangeFactor2D(i, key, r, range_noise))
            if j not in seen:
                seen.add(j)
                p = np.array([last.x(), last.y()]) + r * np.array(
                    [math.cos(last.theta()), math.sin(last.theta())])
                initial.insert(key, gtsam.Point2(*p))
                graph.add(gtsam.PriorFactorPoint2(key, gtsam.Point2(*p), loose))
            k_range += 1
            count += 1
        if k_range > 150 and count > 25:
            if not initialized:
                initial = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
                initialized = True
            isam.update(graph, initial)
            result = isam.calculateEstimate()
            last = result.atPose2(i)
            graph = gtsam.NonlinearFactorGraph()
            initial = gtsam.Values()
            count = 0
    isam.update(graph, initial)
    result = isam.calculateEstimate()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    est = np.array([[result.atPose2(i).x(), result.atPose2(i).y()]
                    for i in range(recording.n_steps + 1)])
    path_err = np.linalg.norm(est - recording.true_poses[:, :2], axis=1)
    lm = np.array([np.asarray(result.atPoint2(gtsam.symbol("L", int(b))))
                   for b in recording.beacon_ids])
    beacon_err = np.linalg.norm(lm - recording.beacon_xy, axis=1)
    return {
        "beacon_rmse_m": float(np.sqrt(np.mean(beacon_err**2))),
        "path_rmse_m": float(np.sqrt(np.mean(path_err**2))),
        "wall_time_s": wall,
        "time_per_range_us": 1e6 * wall / n,
        "cpu_time_s": cpu,
    }


def cut(recording, share: float):
    """The first ``share`` of the recording's steps with their ranges (a shorter drive)."""
    from dataclasses import replace

    k = int(recording.n_steps * share)
    keep = recording.range_t_s <= recording.times_s[k]
    return replace(
        recording, times_s=recording.times_s[: k + 1], odometry=recording.odometry[:k],
        true_poses=recording.true_poses[: k + 1], range_t_s=recording.range_t_s[keep],
        range_from=recording.range_from[keep], range_to=recording.range_to[keep],
        range_m=recording.range_m[keep], dead_reckoning_file=None)


def scaling(recording, shares=(0.25, 0.5, 0.75, 1.0), repeat: int = 3,
            options: dict[str, object] | None = None) -> str:
    """isam2 (deployed, defaults and ``options``) and GTSAM's example approach on the
    recording cut at ``shares``, alternating, ``repeat`` times each: the median CPU time
    (process time, robust to a loaded machine) of the estimation itself (isam2: its run on
    the event stream, without loading, the range-sigma estimate from the drive and the
    scoring; the example: its loop) and per range, the ratio of the medians, and both
    beacon / path RMSE [m]."""
    lines = ["| share of Plaza 2 | steps | ranges | isam2 CPU [s] (spread) | per range [us] | "
             "isam2 beacon / path [m] | GTSAM example CPU [s] (spread) | per range [us] | "
             "example beacon / path [m] | ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for share in shares:
        rec = cut(recording, share)
        ours, ref = [], []
        for _ in range(repeat):
            res = evaluate_recording(rec, "isam2", "deployed", options=options)
            ours.append(res.cpu_time_s)
            example = gtsam_example(rec)
            ref.append(example["cpu_time_s"])
        n = rec.n_ranges
        a, b = statistics.median(ours), statistics.median(ref)
        lines.append(
            f"| {share:.0%} | {rec.n_steps} | {n} | {a:.2f} ({min(ours):.2f}-{max(ours):.2f}) "
            f"| {1e6 * a / n:.0f} | {res.beacon_rmse_m:.2f} / {res.path_rmse_m:.2f} "
            f"| {b:.2f} ({min(ref):.2f}-{max(ref):.2f}) | {1e6 * b / n:.0f} "
            f"| {example['beacon_rmse_m']:.2f} / {example['path_rmse_m']:.2f} | {a / b:.2f} |")
    return "\n".join(lines)


def consistency(recording, names=("ekf", "ukf", "isam2")) -> str:
    """Real-data NEES (rover position vs RTK ground truth, 2 dof) and NIS: per dof, and the
    median over single ranges against the chi-square(1) median (robust to NLOS ranges)."""
    lines = ["| estimator | mode | mean NEES (2 dof) | inside 3 sigma | NIS per dof | "
             "median NIS / chi2(1) median |",
             "|---|---|---|---|---|---|"]
    for mode in ("deployed", "unknown"):
        for name in names:
            res = evaluate_recording(recording, name, mode)
            out = res.output
            err = out.rover_pose[:, :2] - recording.true_poses[:, :2]
            nees = np.einsum("ki,kij,kj->k", err, np.linalg.inv(out.rover_cov[:, :2, :2]), err)
            nis = float(out.nis.sum() / max(out.nis_dof.sum(), 1))
            lines.append(f"| {name} | {mode} | {np.mean(nees):.2f} | {res.inside_3sigma:.0%} | "
                         f"{nis:.2f} | {res.nis_median_ratio:.2f} |")
    return "\n".join(lines)


def run_one(
    recording, name: str, mode: str, repeat: int, plain: bool = False
) -> dict[str, object]:
    opts = OPTIONS.get(name)
    times = []
    result = None
    reps = 1 if name in SLOW else repeat
    kw = {"robust": False, "standstill_bias": False} if plain else {}
    start = time.perf_counter()
    try:
        if name not in SLOW:  # warm-up: JIT compilation, imports
            evaluate_recording(recording, name, mode, options=opts, **kw)
        for _ in range(reps):
            result = evaluate_recording(recording, name, mode, options=opts, **kw)
            times.append(result.wall_time_s)
    except ConfigError as exc:  # a documented refusal: say how fast and why
        return {"estimator": name, "mode": mode,
                "error": f"refused after {time.perf_counter() - start:.2f} s: {exc}"[:200]}
    except Exception as exc:  # report, do not hide, an estimator that fails on real data
        return {"estimator": name, "mode": mode, "error": f"{type(exc).__name__}: {exc}"[:160]}
    assert result is not None
    wall = statistics.median(times)
    ex = result.output.extras
    return {
        "estimator": f"{name} (plain)" if plain else name,
        "mode": mode,
        "beacon_rmse_m": result.beacon_rmse_m,
        "path_rmse_m": result.path_rmse_m,
        "dead_reckoning_rmse_m": result.dead_reckoning_rmse_m,
        "aligned_beacon_rmse_m": result.aligned_beacon_rmse_m,
        "aligned_path_rmse_m": result.aligned_path_rmse_m,
        "rotation_deg": math.degrees(result.alignment_rotation_rad),
        "wall_time_s": wall,
        "time_per_range_us": 1e6 * wall / result.n_ranges,
        "used": result.n_ranges_used,
        "rejected": result.n_ranges_rejected,
        "options": ", ".join(f"{k}={v}" for k, v in result.options.items())
        or "none; raw odometry (no standstill bias removal)",
        "range_scale_error": ex.get("range_scale_error"),
    }


def seed_sweep(recording, names: list[str], n_seeds: int) -> str:
    """Deployed mode over ``n_seeds`` draws of the beacon prior noise: the frame comes from
    four 1 m priors, so the draw matters."""
    out = [
        f"Deployed mode over {n_seeds} draws of the prior noise (seeds 0..{n_seeds - 1}):",
        "",
        "| estimator | beacon RMSE median / max [m] | path RMSE median / max [m] | "
        "aligned beacon median [m] |",
        "|---|---|---|---|",
    ]
    for name in names:
        res = [evaluate_recording(recording, name, "deployed", seed=s) for s in range(n_seeds)]
        b = [r.beacon_rmse_m for r in res]
        p = [r.path_rmse_m for r in res]
        a = [r.aligned_beacon_rmse_m for r in res]
        out.append(f"| {name} | {statistics.median(b):.2f} / {max(b):.2f} | "
                   f"{statistics.median(p):.2f} / {max(p):.2f} | {statistics.median(a):.2f} |")
    return "\n".join(out)


def table(rows: list[dict[str, object]], ref: dict[str, float]) -> str:
    out = [
        "| estimator | mode | beacon RMSE [m] | path RMSE [m] | aligned beacon / path [m] "
        "(rotation) | time per run [s] | per range [us] | ranges used / rejected | options |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            what = (r["error"] if str(r["error"]).startswith(("not run", "refused"))
                    else f"fails: {r['error']}")
            out.append(f"| {r['estimator']} | {r['mode']} | {what} | | | | | | |")
            continue
        out.append(
            f"| {r['estimator']} | {r['mode']} | {r['beacon_rmse_m']:.2f} | "
            f"{r['path_rmse_m']:.2f} | {r['aligned_beacon_rmse_m']:.2f} / "
            f"{r['aligned_path_rmse_m']:.2f} ({r['rotation_deg']:+.1f} deg) | "
            f"{r['wall_time_s']:.3f} | {r['time_per_range_us']:.0f} | "
            f"{r['used']} / {r['rejected']} | {r['options']} |"
        )
    out.append(
        f"| GTSAM example approach (iSAM2, Tukey) | unknown | {ref['beacon_rmse_m']:.2f} | "
        f"{ref['path_rmse_m']:.2f} | | {ref['wall_time_s']:.3f} | "
        f"{ref['time_per_range_us']:.0f} | 1816 / - | see text |"
    )
    return "\n".join(out)


def write_docs(section: str) -> None:
    text = DOCS.read_text() if DOCS.exists() else "# Benchmarks\n"
    pattern = re.compile(rf"^{re.escape(HEADING)}[^\n]*\n.*?(?=^## |\Z)", re.S | re.M)
    section = section.rstrip("\n") + "\n\n"
    if pattern.search(text):
        text = pattern.sub(lambda _: section, text)
    else:
        text = text.rstrip("\n") + "\n\n" + section.rstrip("\n") + "\n"
    DOCS.write_text(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--estimators", nargs="*", default=None)
    parser.add_argument("--modes", nargs="*", default=["deployed", "unknown"])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--write-docs", action="store_true")
    parser.add_argument("--seeds", type=int, default=10,
                        help="prior-noise draws for the deployed-mode sweep (EKF, UKF)")
    parser.add_argument("--no-reference", action="store_true")
    parser.add_argument("--scaling", action="store_true",
                        help="only: isam2 vs GTSAM's example on Plaza 2 cut at 25/50/75/100 %%, "
                        "and real-data NEES/NIS")
    parser.add_argument("--slow-unknown", action="store_true",
                        help="also run batch and ekf_batch in unknown mode (each replay of "
                        "the history costs another full run)")
    args = parser.parse_args()
    recording = load_cmu(PLAZA)
    if args.scaling:
        print(f"load average {os.getloadavg()[0]:.1f} at the start")
        print(scaling(recording, repeat=args.repeat))
        print(f"\nisam2 with update_ranges = 25 (the example's cadence), load average "
              f"{os.getloadavg()[0]:.1f}:")
        print(scaling(recording, repeat=args.repeat, options={"update_ranges": 25}))
        print(f"load average {os.getloadavg()[0]:.1f} at the end")
        print()
        print(consistency(recording))
        return
    names = args.estimators or available_estimators()
    rows = []
    for mode in args.modes:
        for name in names:
            if name in UNKNOWN_SKIP and mode == "unknown" and not args.slow_unknown:
                rows.append({"estimator": name, "mode": mode, "error": UNKNOWN_SKIP[name]})
                continue
            t0 = time.perf_counter()
            row = run_one(recording, name, mode, args.repeat)
            rows.append(row)
            print(f"{name:10s} {mode:9s} {row.get('beacon_rmse_m', row.get('error'))} "
                  f"{row.get('path_rmse_m', '')}  ({time.perf_counter() - t0:.1f} s)", flush=True)
    if "ekf" in names:
        for mode in args.modes:
            rows.append(run_one(recording, "ekf", mode, args.repeat, plain=True))
    ref = ({"beacon_rmse_m": math.nan, "path_rmse_m": math.nan, "wall_time_s": math.nan,
            "time_per_range_us": math.nan} if args.no_reference else gtsam_example(recording))
    print(f"GTSAM example: {ref}")
    md = table(rows, ref)
    sweep_names = [n for n in ("ekf", "ukf") if n in names]
    if sweep_names and "deployed" in args.modes and args.seeds > 1:
        md += "\n\n" + seed_sweep(recording, sweep_names, args.seeds)
    print(md)
    if args.write_docs:
        date = time.strftime("%Y-%m-%d")
        section = (
            f"{HEADING} (`benchmarks/bench_plaza.py`)\n\n"
            f"Measured {date} on {platform.processor() or platform.machine()}, "
            f"{platform.system()}, Python {platform.python_version()}, one core "
            f"(load average {os.getloadavg()[0]:.1f} at the end); time per run is the median of "
            f"{args.repeat} runs after a warm-up (estimators marked slow: one run).\n\n"
            + md + "\n\n" + NOTES + "\n\n" + goal_note(rows) + "\n\n"
            + speed_note(rows, ref) + "\n"
        )
        write_docs(section)
        print(f"updated {DOCS}")


NOTES = """\
Dead reckoning from the raw odometry has a path RMSE of 31.6 m on this file (a turn-rate
bias of -0.0070 rad/s, visible while the robot stands still for its first 17 s). All runs
but the "plain" ones use the real-data defaults of `phalanx.datasets.evaluate`
(docs/datasets.md): the standstill turn-rate bias removed, process noise from the
documented wheel-odometry random walks, the range sigma from the recording's own standstill
(0.44 m, docs/datasets.md), Huber k = 2 and a 5-sigma gate
where the estimator accepts them, and the common range scale and bias as states (priors
10 %, 1 m) where it accepts that. Plaza 2's ranges
are about 7 % long (the calibrated filters find +0.067 to +0.071): estimators without range
calibration turn that into an odometry scale of about 1.07 and a map 7 % too large, which
is most of their error here. "plain" is the EKF as it is (compiled whole-stream loop, no
robust weights, no calibration, raw odometry).

Deployed mode: beacon priors are the surveyed positions plus N(0, 1 m^2) noise per axis
(seed 0 in the main table; the sweep shows other draws: with four 1 m priors the frame
itself moves by about half a metre from draw to draw). Unknown mode: beacons have no prior;
`DelayedInitialization` buffers their ranges, multilaterates them (robust, range scale and
bias fitted, flip ambiguity tested; the beacons can be placed only after the first turn,
about 46 s in) and replays the history
with the beacons present; the odometry fixes the metric scale (no odometry scale state).
The path RMSE includes the first 46 s before any beacon is placed, as output at the time.
"aligned" applies the rigid transform that best fits the estimated path to the ground truth
(ATE-style) to path and beacons. In unknown mode only the start pose fixes the frame; the
estimation runs with the start pose fixed and its uncertainty is composed into the
covariances afterwards (docs/datasets.md, "The frame in unknown mode"), which keeps the
filters from turning the whole solution (before: 2 to 5 degrees).

The GTSAM example itself reaches 5.6 m beacon and 3.7 m path RMSE here (the issue quotes
roughly 4-5 m and 3 m; its random landmark start is replaced by the first-range start
here)."""


ONLINE = ("ekf", "ukf", "isam2", "ekf_batch")


def goal_note(rows: list[dict[str, object]]) -> str:
    """Goal status from this run: best online estimator in unknown mode."""
    cands = [r for r in rows if r["mode"] == "unknown" and r["estimator"] in ONLINE
             and "error" not in r]
    if not cands:
        return ""
    best = min(cands, key=lambda r: float(r["beacon_rmse_m"]))
    met = float(best["beacon_rmse_m"]) < 1.0 and float(best["path_rmse_m"]) < 1.5
    return (
        "Goal status (this run): the best online estimator in unknown mode is "
        f"{best['estimator']} with {best['beacon_rmse_m']:.2f} m beacon and "
        f"{best['path_rmse_m']:.2f} m path RMSE: the goal (below 1 m and 1.5 m, settings not "
        f"tuned to the file) is {'met' if met else 'not met'}. The defaults used are the "
        "documented generic ones of docs/datasets.md (that range calibration and the "
        "standstill bias removal are on at all was decided after checking this file against "
        "its ground truth); the held-out-style variants below check them off this file."
    )


def speed_note(rows: list[dict[str, object]], ref: dict[str, float]) -> str:
    """The speed comparison, from this run's figures."""
    per = {(r["estimator"], r["mode"]): r["time_per_range_us"] for r in rows if "error" not in r}
    ekf = per.get(("ekf", "deployed"))
    plain = per.get(("ekf (plain)", "deployed"))
    isam = per.get(("isam2", "deployed"))
    ex = ref["time_per_range_us"]
    if ekf is None or plain is None or isam is None or math.isnan(ex):
        return ""
    return (
        f"Speed per range (deployed mode, this run): GTSAM example approach {ex:.0f} us "
        f"(its C++ iSAM2 updated every 25 ranges); phalanx EKF with range calibration, "
        f"robust weights and gating {ekf:.1f} us (compiled whole-stream loop: "
        f"{ex / ekf:.0f}x faster than the example, {isam / ekf:.0f}x faster than phalanx's "
        f"isam2 estimator at {isam:.0f} us); the plain EKF {plain:.1f} us. Per-range times of "
        "a 1-2 ms run are dominated by fixed per-run costs."
    )


if __name__ == "__main__":
    main()
