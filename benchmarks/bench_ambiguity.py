"""Tails of the ``ambiguity`` study: per estimator (all cases pooled, and per case) the
median, 95th and 99th percentile of the final node RMSE and the share of runs above 1 m and
10 m. A run whose estimator left a node without an estimate (the delayed initialisation
never accepted it) has no node RMSE and counts as above 10 m. Also checks the goals of
issue 11 (best of rbpf/mhekf: 99th percentile <= half the EKF's, share > 1 m cut >= 5x,
median within 10 % of the EKF's).

    phalanx experiment run ambiguity --out studies/ambiguity
    python benchmarks/bench_ambiguity.py studies/ambiguity \
        --out docs/reproduction/ambiguity/tails.md
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

ESTIMATORS = ("ekf", "ukf", "isam2", "rbpf", "mhekf")


def tails(values: np.ndarray) -> dict[str, float]:
    """Median, p95, p99 and shares above 1 m / 10 m; NaN (no estimate) counts as a failure."""
    failed = ~np.isfinite(values)
    filled = np.where(failed, np.inf, values)

    def pct(q: float) -> float:  # an order statistic: no interpolation with an inf
        return float(np.percentile(filled, q, method="higher"))

    return {
        "runs": float(values.size),
        "median": pct(50),
        "p95": pct(95),
        "p99": pct(99),
        "above_1m": float(np.mean(filled > 1.0)),
        "above_10m": float(np.mean(filled > 10.0)),
        "no_estimate": float(np.mean(failed)),
    }


def bootstrap_ci(values: np.ndarray, resamples: int = 2000) -> dict[str, tuple[float, float]]:
    """95 % percentile-bootstrap intervals (runs resampled with replacement, seeded) of the
    median and of the share above 1 m; NaN (no estimate) counts as a failure."""
    filled = np.where(np.isfinite(values), values, np.inf)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, filled.size, (resamples, filled.size))
    draws = filled[idx]
    medians = np.percentile(draws, 50, axis=1, method="higher")
    shares = np.mean(draws > 1.0, axis=1)
    return {"median": tuple(np.percentile(medians, [2.5, 97.5])),
            "above_1m": tuple(np.percentile(shares, [2.5, 97.5]))}


def _fmt(v: float) -> str:
    return "inf" if math.isinf(v) else f"{v:.3f}"


def _table(rows: dict[str, dict[str, float]]) -> list[str]:
    out = ["| estimator | runs | median [m] | p95 [m] | p99 [m] | > 1 m | > 10 m | no estimate |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, t in rows.items():
        out.append(f"| {name} | {int(t['runs'])} | {_fmt(t['median'])} | {_fmt(t['p95'])} | "
                   f"{_fmt(t['p99'])} | {100 * t['above_1m']:.1f} % | "
                   f"{100 * t['above_10m']:.1f} % | {100 * t['no_estimate']:.1f} % |")
    return out


def main() -> None:
    from phalanx.experiments.report import column
    from phalanx.experiments.storage import read_results

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--estimators", default=",".join(ESTIMATORS),
                        help="comma-separated; only runs that all of them finished count")
    parser.add_argument("--runs", type=int, default=None,
                        help="use only run indices below this (the same count per case)")
    args = parser.parse_args()
    table = read_results(args.study)
    est = np.asarray(column(table, "estimator"))
    case = np.asarray(column(table, "case"))
    run = np.asarray(column(table, "run_index"))
    rmse = np.asarray(column(table, "node_rmse_m"), dtype=float)
    names = [e for e in args.estimators.split(",") if e in set(est)]
    # only the (case, run) pairs that every estimator has: the same seeded runs for all
    pairs = [set(zip(case[est == e], run[est == e], strict=True)) for e in names]
    common = set.intersection(*pairs) if pairs else set()
    if args.runs is not None:
        common = {(c, r) for c, r in common if r < args.runs}
    keep = np.array([(c, r) in common for c, r in zip(case, run, strict=True)], dtype=bool)
    est, case, rmse = est[keep], case[keep], rmse[keep]
    lines = [f"# Tails of the ambiguity study ({args.study.name})", "",
             f"{len(common)} seeded runs, each estimated by all of {', '.join(names)}.", "",
             "All cases pooled:", ""]
    pooled = {e: tails(rmse[est == e]) for e in names}
    lines += _table(pooled)
    lines += ["", "Spread (95 % bootstrap intervals over the pooled runs, 2000 resamples):", ""]
    for e in names:
        ci = bootstrap_ci(rmse[est == e])
        lines.append(f"* {e}: median {_fmt(ci['median'][0])}-{_fmt(ci['median'][1])} m, "
                     f"> 1 m {100 * ci['above_1m'][0]:.1f}-{100 * ci['above_1m'][1]:.1f} %")
    if "ekf" in pooled:
        ref = pooled["ekf"]
        lines += ["", "Goals (issue 11) against the EKF, pooled:", ""]
        for e in ("rbpf", "mhekf"):
            if e not in pooled:
                continue
            t = pooled[e]
            cut = ref["above_1m"] / t["above_1m"] if t["above_1m"] > 0 else math.inf
            ratio = (f"{t['p99'] / ref['p99']:.2f}" if math.isfinite(ref["p99"])
                     else "n/a: the EKF left a node without an estimate")
            lines.append(
                f"* {e}: p99 {_fmt(t['p99'])} m vs EKF {_fmt(ref['p99'])} m (ratio "
                f"{ratio}, goal <= 0.5); share > 1 m "
                f"{100 * t['above_1m']:.1f} % vs {100 * ref['above_1m']:.1f} % (cut "
                f"{cut:.1f}x, goal >= 5x); median {_fmt(t['median'])} m vs "
                f"{_fmt(ref['median'])} m ({100 * (t['median'] / ref['median'] - 1):+.0f} %, "
                "goal within 10 %)")
    for c in dict.fromkeys(case.tolist()):
        lines += ["", f"## case {c}", ""]
        lines += _table({e: tails(rmse[(est == e) & (case == c)]) for e in names})
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
