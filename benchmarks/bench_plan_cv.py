"""Real EKF runs inside the prediction, with the analysis as a control variate: tried on
the development plans (docs/benchmarks.md, "Mission planner").

For K seeded runs of a plan, the EKF's realized RMSE ``r_i`` is paired with the analysis'
realized RMSE ``a_i`` for the *same* noise draw, and the percentiles of ``r`` are estimated
against the analysis' distribution of ``a``, known precisely from many cheap samples. Two
versions of ``a``:

* ``lin``: the filter's first-order response to the run (``plan.verify.first_order_response``;
  its distribution: the linearized analysis of the planned geometry);
* ``mod``: that response plus the analysis' second-order bias by error source with the run's
  own launch factors (each launched node's squared, normalized launch error over 2, the
  Exp(1) factor the prediction draws; an Exp(1) draw for the rover source), i.e. the
  prediction's own sample for this run (its distribution: the prediction's, planned geometry).

Estimators of a percentile ``q`` from K pairs (subsets of the runs): ``plain`` (the K runs'
own percentile), ``ratio`` (``q(A) mean(r) / mean(a)``), ``qratio`` (``q(A) q(r) / q(a)``),
``regress`` (``log r = alpha + beta log a + e`` fitted on the K pairs, then ``q`` of
``exp(alpha + beta log A + e*)`` with ``A`` from the analysis' distribution and ``e*`` the
fitted residuals resampled), ``regress_lin`` (the same without logs). Scored against the
percentile of all the plan's runs (the pairs' own runs among them).

    python benchmarks/bench_plan_cv.py collect --runs 300 --out OUT [--first 0 --plans 26]
    python benchmarks/bench_plan_cv.py evaluate --out OUT --k 8,16,32
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_plan import PLAN_SETS, accuracy_plans  # noqa: E402

from phalanx.plan import predict  # noqa: E402
from phalanx.plan.prediction import MAX_CLONES, _rmse_samples, nominal_analysis  # noqa: E402
from phalanx.plan.verify import first_order_response  # noqa: E402
from phalanx.simulation.run import simulate  # noqa: E402

DIST_SAMPLES = 20000
FIELDS = ("plan", "seed", "r_node", "r_rover", "lin_node", "lin_rover", "mod_node", "mod_rover")


def launch_factors(result, seed: int) -> np.ndarray:  # noqa: ANN001
    """The second-order sources' factors of one run: an Exp(1) draw for the rover (its own
    error's size is not a launch draw), then per launch (deployment order) the squared
    normalized launch error over 2 (Exp(1) distributed)."""
    truth, stream = result.truth, result.stream
    out = [float(np.random.default_rng([seed, 99]).exponential())]
    for dep, step in zip(stream.deployments, stream.deployment_steps, strict=True):
        pose = truth.rover_poses[step]
        v = truth.node_xy[dep.node] - pose[:2]
        if dep.sigma_range_m <= 0.0 or dep.sigma_azimuth_rad <= 0.0:
            out.append(1.0)
            continue
        d_beta = (math.atan2(v[1], v[0]) - pose[2] - dep.azimuth_rad + math.pi) % (2 * math.pi)
        z_rho = (math.hypot(*v) - dep.range_m) / dep.sigma_range_m
        z_beta = (d_beta - math.pi) / dep.sigma_azimuth_rad
        out.append(0.5 * (z_rho**2 + z_beta**2))
    return np.array(out)


def clone_steps(analysis) -> np.ndarray:  # noqa: ANN001
    """The rover sample steps the analysis carries jointly (its clones)."""
    stride = max(1, math.ceil(analysis.sample_steps.size / MAX_CLONES))
    return analysis.sample_steps[::stride]


def collect(runs: int, out: Path, plan_set: str, first: int, limit: int | None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"pairs_{first}.csv"
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(FIELDS)
        for plan in accuracy_plans(plan_set)[first:limit]:
            start = time.process_time()
            nominal = nominal_analysis(plan, clones=True)
            steps = clone_steps(nominal)
            keep = np.flatnonzero(nominal.scored)
            cols = np.stack([2 * keep, 2 * keep + 1], axis=1).ravel()
            for seed in range(runs):
                run = simulate(plan, seed=seed)
                lin = first_order_response(plan, seed)
                factors = np.ones(nominal.node_err_bias.shape[1])
                own = launch_factors(run, seed)
                factors[:own.size] = own
                node = lin.node_error_m.ravel() + nominal.node_err_bias @ factors
                mod_node = math.sqrt(np.sum(node[cols] ** 2) / keep.size) if keep.size \
                    else math.nan
                rover = lin.rover_error_m[steps].ravel() + nominal.clone_bias @ factors
                writer.writerow([plan.name, seed, run.metrics.node_rmse_m,
                                 run.metrics.rover_rmse_m, lin.node_rmse_m, lin.rover_rmse_m,
                                 mod_node, math.sqrt(np.sum(rover**2) / steps.size)])
            fh.flush()
            print(f"{plan.name:36s} {time.process_time() - start:6.1f} s CPU  load "
                  f"{os.getloadavg()[0]:.1f}", flush=True)


def distributions(plan) -> dict[str, np.ndarray]:  # noqa: ANN001
    """Samples of the analysis' distributions of ``a`` (planned geometry): ``lin`` without
    and ``mod`` with the second-order bias, node and rover."""
    nominal = nominal_analysis(plan, clones=True)
    rng = np.random.default_rng(1)
    keep = np.flatnonzero(nominal.scored)
    cols = np.stack([2 * keep, 2 * keep + 1], axis=1).ravel()
    per = nominal.clone_cov.shape[0] // 2
    out = {}
    for name, scale in (("lin", 0.0), ("mod", 1.0)):
        if keep.size:
            out[f"{name}_node"] = _rmse_samples(nominal.node_err_cov[np.ix_(cols, cols)],
                                                scale * nominal.node_err_bias[cols],
                                                keep.size, rng, DIST_SAMPLES)
        out[f"{name}_rover"] = _rmse_samples(nominal.clone_cov, scale * nominal.clone_bias,
                                             per, rng, DIST_SAMPLES)
    return out


def estimates(r: np.ndarray, a: np.ndarray, dist: np.ndarray, q: float,
              rng: np.random.Generator) -> dict[str, float]:
    """Every estimator's percentile ``q`` of ``r`` from the pairs ``(r, a)``."""
    qa = float(np.percentile(dist, q))
    draw = dist[:4000]
    log_a, log_r = np.log(a), np.log(r)
    beta = np.cov(log_a, log_r)[0, 1] / np.var(log_a, ddof=1)
    alpha = log_r.mean() - beta * log_a.mean()
    res = log_r - alpha - beta * log_a
    beta_lin = np.cov(a, r)[0, 1] / np.var(a, ddof=1)
    alpha_lin = r.mean() - beta_lin * a.mean()
    res_lin = r - alpha_lin - beta_lin * a
    pick = rng.integers(0, r.size, draw.size)
    return {
        "plain": float(np.percentile(r, q)),
        "ratio": qa * r.mean() / a.mean(),
        "qratio": qa * np.percentile(r, q) / np.percentile(a, q),
        "regress": float(np.percentile(np.exp(alpha + beta * np.log(draw) + res[pick]), q)),
        "regress_lin": float(np.percentile(alpha_lin + beta_lin * draw + res_lin[pick], q)),
    }


def evaluate(out: Path, ks: list[int], subsets: int, plan_set: str) -> None:
    # a plan's runs are consecutive rows from seed 0 (the dev set repeats some names)
    rows: dict[int, list[dict]] = {}
    for path in sorted(out.glob("pairs_*.csv")):
        index = int(path.stem.split("_")[1]) - 1
        with path.open() as fh:
            for row in csv.DictReader(fh):
                index += row["seed"] == "0"
                rows.setdefault(index, []).append(row)
    plans = accuracy_plans(plan_set)
    scores: dict[tuple, list[np.ndarray]] = {}
    per_plan = []
    corr: dict[str, list[float]] = {}
    for index, runs in sorted(rows.items()):
        plan = plans[index]
        name = plan.name
        if runs[0]["plan"] != name:
            raise SystemExit(f"{out}: plan {index} is {name}, the pairs say {runs[0]['plan']}")
        dist = distributions(plan)
        pred = predict(plan)
        line = {"plan": name, "runs": len(runs)}
        for metric, current in (("node", pred.node_rmse), ("rover", pred.rover_rmse)):
            r_all = np.array([float(x[f"r_{metric}"]) for x in runs])
            for variant in ("lin", "mod"):
                a_all = np.array([float(x[f"{variant}_{metric}"]) for x in runs])
                ok = np.isfinite(r_all) & np.isfinite(a_all) & (r_all > 0) & (a_all > 0)
                if ok.sum() < 50 or f"{variant}_{metric}" not in dist:
                    continue
                r_ok, a_ok = r_all[ok], a_all[ok]
                rank = np.corrcoef(np.argsort(np.argsort(r_ok)), np.argsort(np.argsort(a_ok)))
                corr.setdefault(f"{metric} {variant} pearson", []).append(
                    float(np.corrcoef(r_ok, a_ok)[0, 1]))
                corr.setdefault(f"{metric} {variant} spearman", []).append(float(rank[0, 1]))
                line[f"{metric}_{variant}_spearman"] = float(rank[0, 1])
                for q, label in ((50, "median"), (75, "p75")):
                    ref = float(np.percentile(r_ok, q))
                    line[f"{metric}_{label}_mc_m"] = ref
                    if variant == "lin" and current is not None:
                        value = current.median_m if q == 50 else current.p75_m
                        scores.setdefault((0, metric, label, "current model"), []).append(
                            np.array([value / ref - 1]))
                    for k in ks:
                        rng = np.random.default_rng([k, q, len(per_plan)])
                        errs: dict[str, list[float]] = {}
                        for _ in range(subsets):
                            idx = rng.choice(r_ok.size, k, replace=False)
                            for est, v in estimates(r_ok[idx], a_ok[idx], dist[
                                    f"{variant}_{metric}"], q, rng).items():
                                if est != "plain" or variant == "lin":
                                    errs.setdefault(est, []).append(v / ref - 1)
                        for est, e in errs.items():
                            label_e = est if est == "plain" else f"{est}[{variant}]"
                            scores.setdefault((k, metric, label, label_e), []).append(
                                np.array(e))
                            line[f"{metric}_{label}_k{k}_{label_e}_within10"] = float(
                                np.mean(np.abs(e) <= 0.10))
        per_plan.append(line)
        print(f"{name:36s} scored ({len(runs)} runs)", flush=True)
    print(f"\n{len(per_plan)} plans; runs per plan {sorted({r['runs'] for r in per_plan})}; "
          f"{subsets} random subsets of K pairs per plan; load {os.getloadavg()[0]:.1f}")
    for key, values in sorted(corr.items()):
        print(f"correlation of r with a, {key:22s}: median {np.median(values):+.2f} "
              f"(quartiles {np.percentile(values, 25):+.2f} .. {np.percentile(values, 75):+.2f})")
    print("\nshare of plans within 10 % (mean over subsets) / median |error| / median spread "
          "(std over subsets) of the estimate")
    cols = [("node", "median"), ("node", "p75"), ("rover", "median"), ("rover", "p75")]
    print(f"{'K':>3s} {'estimator':18s} " + "".join(f"{m + ' ' + q:>26s}" for m, q in cols))
    for key in sorted({(k[0], k[3]) for k in scores}):
        cells = []
        for metric, label in cols:
            es = scores.get((key[0], metric, label, key[1]), [])
            within = np.mean([np.mean(np.abs(e) <= 0.10) for e in es])
            med = np.median([np.median(np.abs(e)) for e in es])
            spread = np.median([np.std(e) for e in es])
            cells.append(f"{within:6.0%} {med:6.3f} sd {spread:5.3f}")
        print(f"{key[0] or '-':>3} {key[1]:18s} " + "".join(f"{c:>26s}" for c in cells))
    keys = sorted({k for r in per_plan for k in r}, key=lambda k: (k != "plan", k))
    with (out / "plan_control_variate.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(per_plan)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["collect", "evaluate"])
    parser.add_argument("--runs", type=int, default=300)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/plan_cv"))
    parser.add_argument("--set", choices=sorted(PLAN_SETS), default="dev", dest="plan_set")
    parser.add_argument("--first", type=int, default=0)
    parser.add_argument("--plans", type=int, default=None, help="stop before this plan index")
    parser.add_argument("--k", default="8,16,32", help="evaluate: pairs per prediction")
    parser.add_argument("--subsets", type=int, default=200)
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    if args.what == "collect":
        collect(args.runs, args.out, args.plan_set, args.first, args.plans)
    else:
        evaluate(args.out, [int(k) for k in args.k.split(",")], args.subsets, args.plan_set)


if __name__ == "__main__":
    main()
