"""The mission planner against Monte Carlo: prediction accuracy, suggestion quality, timing.

``accuracy``: >= 50 plans drawn from the built-in studies' generators (baseline,
anchorization = baseline with anchors, collinear, trajectory); for each, the predicted median
and 75th percentile of node and rover RMSE (``phalanx.plan.predict``, 4 geometry draws) against
an N-run Monte Carlo of the default EKF (seeds 0..N-1). Writes ``plan_accuracy.csv`` and the
scatter plot ``plan_accuracy.png``.

``suggest``: >= 20 plans with 2 anchors each (10 trajectory placements with the greedy §5.5
drive, 10 baseline placements of 10 nodes); Monte Carlo median and 95th percentile of node
RMSE (same seeds everywhere) for the anchor heuristics (every k-th = the generators' own
choice, random, farthest point), the best thesis §5.5 trajectory strategy (trajectory plans),
the exhaustive optimum of the predicted objective, and ``phalanx.plan.suggest`` (2 anchors +
drive with 60 evaluations, and with the launch targets too: ``SUGGEST_VARIANTS``; budget =
the plan's own drive length), with the rover's median and 95th percentile beside. Writes
``plan_suggest.csv``.

``timing``: seconds (wall and CPU) per predict and per suggest (2 anchors, drive with 40
evaluations) for 5, 15 and 50 nodes, against the time of one Monte Carlo run of the same plan
(the reference: what a prediction replaces), best of 3.

    python benchmarks/bench_plan.py accuracy [--runs 200] [--out benchmarks/out]
    python benchmarks/bench_plan.py accuracy --set heldout --runs 1000 \
        --reuse-mc docs/planner_bench/plan_accuracy_heldout.csv   # re-score, no new runs
    python benchmarks/bench_plan.py suggest [--runs 200]
    python benchmarks/bench_plan.py timing [--sizes 5,15,50]
    python benchmarks/bench_plan.py report [--runs N]   # summaries + plot from the CSVs
    python benchmarks/bench_plan.py seed-spread [--scenarios default,baseline --seeds 8]
    python benchmarks/bench_plan.py heights [--runs 200]
    python benchmarks/bench_plan.py ceiling --set heldout [--ceiling-plans 0,2,10,13]
    python benchmarks/bench_plan.py accuracy --reuse-mc CSV --max-clones 100   # no thinning

``heights``: node heights as states (EKF ``node_height = "state"``) on the built-in baseline
over rough ground (two seeded maps, links the ground blocks dropped, and one NLOS plan):
predicted against Monte Carlo (seeds 0.. and 1000..) horizontal and 3-D node RMSE and
rover RMSE, median and 75th percentile, with the map-height analysis' 3-D median beside.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import time
from pathlib import Path

import numpy as np

from phalanx.experiments import generators as gen
from phalanx.experiments.findings import wilson_interval
from phalanx.plan import predict, suggest
from phalanx.plan.suggest import (
    Objective,
    drive_polyline,
    every_kth_anchors,
    exhaustive_anchors,
    farthest_point_anchors,
    random_anchors,
    with_anchors,
    with_world_targets,
)
from phalanx.plan.verify import monte_carlo
from phalanx.scenario import NodePlan, RoverConfig, Scenario

PLAN_SETS = {"dev": (0, 2020), "heldout": (1000, 7)}
"""Seed offset of the generators' placements and the trajectory placement seed of each
plan set: ``dev`` are the plans the prediction was developed on, ``heldout`` the same
generators with other seeds (never looked at while changing the model)."""


def accuracy_plans(plan_set: str = "dev") -> list[Scenario]:
    """52 plans: 12 baseline, 12 anchorization, 12 collinear, 16 trajectory."""
    off, placement_seed = PLAN_SETS[plan_set]
    plans = []
    for i, n in enumerate([3, 5, 8, 10, 12, 15] * 2):
        plans.append(gen.baseline({"n_nodes": n}, np.random.default_rng(off + 100 + i)))
    for i, (n, a) in enumerate([(n, a) for n in (5, 8, 10, 15) for a in (1, 2, 3)]):
        plans.append(gen.baseline({"n_nodes": n, "n_anchors": a},
                                  np.random.default_rng(off + 200 + i)))
    for i, (c, path) in enumerate([(c, p) for c in ("0.0-0.3", "0.3-0.6", "0.6-0.9", "1.0")
                                   for p in ("side", "through", "zigzag")]):
        plans.append(gen.collinear({"c_group": c, "path": path},
                                   np.random.default_rng(off + 300 + i)))
    for p in range(4):
        for s in gen.STRATEGIES:
            plans.append(gen.trajectory({"placement": p, "strategy": s,
                                         "placement_seed": placement_seed},
                                        np.random.default_rng(0)))
    return plans


def _rel(a: float, b: float) -> float:
    return (a - b) / b if b else math.nan


def run_accuracy(runs: int, out: Path, limit: int | None = None, plan_set: str = "dev",
                 resume: bool = False, first: int = 0, reuse_mc: Path | None = None) -> None:
    path = out / "plan_accuracy.csv"
    rows = _read(path) if resume and path.is_file() else []
    start = time.perf_counter()
    plans = accuracy_plans(plan_set)[first:limit]
    if [r["plan"] for r in rows] != [p.name for p in plans[:len(rows)]]:
        raise SystemExit(f"{path}: not a partial run of these plans; remove it or drop --resume")
    if reuse_mc is not None:
        _rescore(plans, _read(reuse_mc), reuse_mc, path)
        rows = _read(path)
        _summary_accuracy(rows, runs, time.perf_counter() - start)
        _scatter(rows, out / "plan_accuracy.png", runs)
        return
    for i, plan in enumerate(plans):
        if i < len(rows):
            continue  # done in an earlier (resumed) invocation
        pred = predict(plan)
        mc = monte_carlo(plan, runs, seed=0)
        boot = np.random.default_rng(i)
        row = {"plan": plan.name, "n_nodes": plan.n_nodes, "predict_s": pred.elapsed_s,
               "pred_map_nees_per_dof": pred.map_nees_per_dof,
               "mc_map_nees_per_dof_median": float(np.nanmedian(mc.map_nees_per_dof))
               if np.isfinite(mc.map_nees_per_dof).any() else math.nan}
        for metric, p, m, values in (
            ("node", pred.node_rmse, mc.node, mc.node_rmse_m[np.isfinite(mc.node_rmse_m)]),
            ("rover", pred.rover_rmse, mc.rover, mc.rover_rmse_m),
        ):
            if p is None or m is None:
                continue
            for q, pv, mv, pct in (("median", p.median_m, m.median_m, 50),
                                   ("p75", p.p75_m, m.p75_m, 75)):
                resampled = [np.percentile(boot.choice(values, values.size), pct)
                             for _ in range(200)]
                row[f"{metric}_{q}_pred_m"] = pv
                row[f"{metric}_{q}_mc_m"] = mv
                row[f"{metric}_{q}_rel"] = _rel(pv, mv)
                row[f"{metric}_{q}_mc_se_rel"] = float(np.std(resampled)) / mv
        rows.append(row)
        print(f"{i + 1:3d} {plan.name:40s} node median {row.get('node_median_rel', math.nan):+.3f} "
              f"p75 {row.get('node_p75_rel', math.nan):+.3f}  rover median "
              f"{row['rover_median_rel']:+.3f} p75 {row['rover_p75_rel']:+.3f}  MC map NEES/dof "
              f"{row['mc_map_nees_per_dof_median']:.2f}", flush=True)
        _write(path, rows)  # after every plan: partial results count, --resume goes on
    _summary_accuracy(rows, runs, time.perf_counter() - start)
    _scatter(rows, out / "plan_accuracy.png", runs)


def _rescore(plans: list[Scenario], stored: list[dict], source: Path, path: Path) -> None:
    """The current predictions against the Monte Carlo columns (``*_mc_m``, ``*_mc_se_rel``,
    the MC's map NEES) of an earlier accuracy CSV of the same plans, in the same order: the
    Monte Carlo does not depend on the prediction, so a changed prediction is re-scored in
    seconds instead of re-running the Monte Carlo."""
    if [r["plan"] for r in stored] != [p.name for p in plans]:
        raise SystemExit(f"{source}: its plans are not these plans (same --set, --first, "
                         "--plans as the run that wrote it)")
    rows = []
    for old, plan in zip(stored, plans, strict=True):
        pred = predict(plan)
        row = {k: v for k, v in old.items() if "_mc_" in k or k.startswith("mc_")}
        row.update(plan=plan.name, n_nodes=plan.n_nodes, predict_s=pred.elapsed_s,
                   pred_map_nees_per_dof=pred.map_nees_per_dof)
        for metric, p in (("node", pred.node_rmse), ("rover", pred.rover_rmse)):
            for q, value in (("median", None if p is None else p.median_m),
                             ("p75", None if p is None else p.p75_m)):
                if value is None or f"{metric}_{q}_mc_m" not in row:
                    continue
                row[f"{metric}_{q}_pred_m"] = value
                row[f"{metric}_{q}_rel"] = _rel(value, row[f"{metric}_{q}_mc_m"])
        rows.append(row)
    _write(path, rows)


def _summary_accuracy(rows: list[dict], runs: int, wall_s: float) -> None:
    print(f"\n{len(rows)} plans, {runs} Monte Carlo runs each, {wall_s:.0f} s")
    consistent = [r for r in rows if r["mc_map_nees_per_dof_median"] <= 1.2]
    for subset, label in ((rows, "all plans"), (consistent, "EKF consistent (map NEES/dof "
                                                             "median <= 1.2)")):
        print(f"-- {label}: {len(subset)}")
        for key in ("node_median", "node_p75", "rover_median", "rover_p75"):
            rel = np.array([r[f"{key}_rel"] for r in subset if f"{key}_rel" in r])
            se = np.array([r[f"{key}_mc_se_rel"] for r in subset if f"{key}_rel" in r])
            if not rel.size:
                continue
            shares = []
            for tol in (0.10, 0.20):
                hits = int(np.sum(np.abs(rel) <= tol))
                lo, hi = wilson_interval(hits, rel.size)
                shares.append(f"within {tol:.0%}: {hits / rel.size:4.0%} [{lo:.0%}, {hi:.0%}]")
            print(f"{key:13s} {'  '.join(shares)} of {rel.size}  "
                  f"median |error| {np.median(np.abs(rel)):.3f}  bias {np.median(rel):+.3f}  "
                  f"worst {rel[np.argmax(np.abs(rel))]:+.3f}  (MC's own std error: median "
                  f"{np.median(se):.3f})")


def _scatter(rows: list[dict], path: Path, runs: int) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.6))
    for ax, metric in zip(fig.subplots(1, 2), ("node", "rover"), strict=True):
        for q, marker in (("median", "o"), ("p75", "^")):
            mc = np.array([r[f"{metric}_{q}_mc_m"] for r in rows if f"{metric}_{q}_mc_m" in r])
            pr = np.array([r[f"{metric}_{q}_pred_m"] for r in rows if f"{metric}_{q}_mc_m" in r])
            ax.scatter(mc, pr, marker=marker, s=18, label=f"{q}")
        lim = ax.get_xlim()[1]
        xs = np.linspace(0, lim, 2)
        ax.plot(xs, xs, color="k", lw=0.8, label="equal")
        ax.fill_between(xs, 0.9 * xs, 1.1 * xs, color="0.85", label="+-10 %")
        ax.set_xlabel(f"Monte Carlo {metric} RMSE [m] ({runs} runs)")
        ax.set_ylabel(f"predicted {metric} RMSE [m]")
        ax.set_title(f"{metric} RMSE, {len(rows)} plans")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def suggest_plans(plan_set: str = "dev") -> list[Scenario]:
    off, placement_seed = PLAN_SETS[plan_set]
    plans = [gen.trajectory({"placement": p, "strategy": "greedy",
                             "placement_seed": placement_seed}, np.random.default_rng(0))
             for p in range(10)]
    plans += [gen.baseline({"n_nodes": 10, "n_anchors": 2}, np.random.default_rng(off + 500 + i))
              for i in range(10)]
    return plans


SUGGEST_VARIANTS = {
    "suggest": {"max_evals": 60},
    "suggest_targets": {"max_evals": 300, "move_targets": True, "restarts": 2, "rounds": 2},
}
"""The two suggestions each plan gets (``suggest`` options besides 2 anchors + drive with
the plan's own drive length as budget): the drive only, and the drive with the launch
targets, a longer search (2 CMA-ES starts x 300 evaluations, 2 drive-anchor rounds)."""


def run_suggest(runs: int, out: Path, limit: int | None = None, plan_set: str = "dev",
                resume: bool = False, first: int = 0) -> None:
    path = out / "plan_suggest.csv"
    rows = _read(path) if resume and path.is_file() else []
    for i, plan in enumerate(suggest_plans(plan_set)[:limit]):
        if i < first + len(rows):
            continue  # another process's share, or done in an earlier (resumed) invocation
        plan = with_world_targets(plan)
        k = sum(n.anchor for n in plan.nodes)
        bare = with_anchors(plan.model_copy(update={"nodes": [
            n.model_copy(update={"anchor": False}) for n in plan.nodes]}), set())
        objective = Objective()
        variants = {
            "every_kth": with_anchors(bare, set(every_kth_anchors(bare, k))),
            "random": with_anchors(bare, set(random_anchors(bare, k, np.random.default_rng(i)))),
            "farthest": with_anchors(bare, set(farthest_point_anchors(bare, k))),
            "exhaustive": with_anchors(bare, set(exhaustive_anchors(bare, k, objective)[0])),
        }
        if plan.name.startswith("trajectory"):
            best = None
            for s in gen.STRATEGIES:
                drv = gen.trajectory({"placement": int(plan.name.split("-p")[1].split("-")[0]),
                                      "strategy": s,
                                      "placement_seed": PLAN_SETS[plan_set][1]},
                                     np.random.default_rng(0))
                mc = monte_carlo(drv, runs, seed=0)
                if best is None or mc.node.median_m < best[0].node.median_m:
                    best = (mc, s)
            best_strategy = best
        row = {"plan": plan.name, "anchors": k}
        for name, options in SUGGEST_VARIANTS.items():
            start = time.perf_counter()
            sug = suggest(bare, anchors=k, drive=True, seed=i,
                          budget_m=drive_polyline(plan).length_m, **options)
            row[f"{name}_s"] = time.perf_counter() - start
            row[f"{name}_objective_m"] = sug.objective_after
            variants[name] = sug.scenario
        per_run = {}
        for name, sc in variants.items():
            mc = monte_carlo(sc, runs, seed=0)
            per_run[name] = mc.node_rmse_m
            row[f"{name}_median_m"] = mc.node.median_m
            row[f"{name}_p95_m"] = mc.node.p95_m
            row[f"{name}_rover_median_m"] = mc.rover.median_m
            row[f"{name}_rover_p95_m"] = mc.rover.p95_m
        if plan.name.startswith("trajectory"):
            per_run["strategy"] = best_strategy[0].node_rmse_m
            row["strategy_median_m"] = best_strategy[0].node.median_m
            row["strategy_p95_m"] = best_strategy[0].node.p95_m
            row["strategy_rover_median_m"] = best_strategy[0].rover.median_m
            row["strategy_rover_p95_m"] = best_strategy[0].rover.p95_m
            row["strategy"] = best_strategy[1]
        heur = {h: row[f"{h}_median_m"] for h in ("every_kth", "random", "farthest", "strategy")
                if f"{h}_median_m" in row}
        best_name = min(heur, key=heur.get)
        row["best_heuristic"] = best_name
        row["best_heuristic_median_m"] = heur[best_name]
        thesis = min(("every_kth", "strategy"), key=lambda h: heur.get(h, math.inf))
        row["best_thesis_heuristic"] = thesis
        for name, suffix in (("suggest", ""), ("suggest_targets", "_targets")):
            row[f"cut{suffix}_vs_best_heuristic"] = 1 - row[f"{name}_median_m"] / heur[best_name]
            row[f"cut{suffix}_vs_thesis"] = 1 - row[f"{name}_median_m"] / heur[thesis]
            row[f"cut{suffix}_lo"], row[f"cut{suffix}_hi"] = _paired_cut_interval(
                per_run[name], per_run[best_name], i)
            row[f"{name}_better_runs"] = float(np.nanmean(per_run[name] < per_run[best_name]))
        rows.append(row)
        print(f"{i + 1:3d} {plan.name:36s} best heuristic {heur[best_name]:.3f} m ({best_name}) "
              f"exhaustive {row['exhaustive_median_m']:.3f} m  suggest "
              f"{row['suggest_median_m']:.3f} m, cut {row['cut_vs_best_heuristic']:+.0%} "
              f"[{row['cut_lo']:+.0%}, {row['cut_hi']:+.0%}] ({row['suggest_s']:.1f} s)  with "
              f"targets {row['suggest_targets_median_m']:.3f} m, cut "
              f"{row['cut_targets_vs_best_heuristic']:+.0%} [{row['cut_targets_lo']:+.0%}, "
              f"{row['cut_targets_hi']:+.0%}] ({row['suggest_targets_s']:.1f} s)  rover median "
              f"{row[best_name + '_rover_median_m']:.3f} / {row['suggest_rover_median_m']:.3f} "
              f"/ {row['suggest_targets_rover_median_m']:.3f} m  load "
              f"{os.getloadavg()[0]:.1f}", flush=True)
        _write(path, rows)
    _summary_suggest(rows, runs)


CEILING_SEARCHES = {
    "drive": {"max_evals": 60},
    "drive, long": {"max_evals": 300, "restarts": 4, "rounds": 2},
    "drive + targets": SUGGEST_VARIANTS["suggest_targets"],
    "drive + targets, long": {"max_evals": 300, "move_targets": True, "restarts": 4,
                              "rounds": 3},
}
"""The searches of ``ceiling``: the two of ``suggest`` and each with a longer search."""


def run_ceiling(indices: list[int], plan_set: str) -> None:
    """How far the model's own objective lets a suggestion go below the heuristics at the
    same budget: per plan, the predicted objective (no Monte Carlo) of the heuristics, the
    exhaustive anchor pair on the current drive, and ``suggest`` with and without moved
    launch targets, each also with a longer search (``CEILING_SEARCHES``)."""
    plans = suggest_plans(plan_set)
    for i in indices:
        plan = with_world_targets(plans[i])
        k = sum(n.anchor for n in plan.nodes)
        bare = with_anchors(plan.model_copy(update={"nodes": [
            n.model_copy(update={"anchor": False}) for n in plan.nodes]}), set())
        budget = drive_polyline(plan).length_m
        objective = Objective()
        heur = {"every_kth": objective(with_anchors(bare, set(every_kth_anchors(bare, k)))),
                "farthest": objective(with_anchors(bare, set(farthest_point_anchors(bare, k))))}
        longer = {}
        if plan.name.startswith("trajectory"):
            for s in gen.STRATEGIES:
                drv = with_world_targets(gen.trajectory(
                    {"placement": int(plan.name.split("-p")[1].split("-")[0]), "strategy": s,
                     "placement_seed": PLAN_SETS[plan_set][1]}, np.random.default_rng(0)))
                heur[s] = objective(drv)
                longer[s] = drive_polyline(drv).length_m / budget - 1
        best = min(heur, key=heur.get)
        exhaustive = exhaustive_anchors(bare, k, objective)[1]
        cells = [f"{h} {v:.4f}" + (f" (+{longer[h]:.0%} longer)" if longer.get(h, 0) > 1e-3
                                   else "") for h, v in heur.items()]
        print(f"{i:2d} {plan.name} budget {budget:.1f} m; {', '.join(cells)}; exhaustive "
              f"anchors {exhaustive:.4f} ({1 - exhaustive / heur[best]:+.0%})", flush=True)
        for name, options in CEILING_SEARCHES.items():
            start = time.process_time()
            sug = suggest(bare, anchors=k, drive=True, seed=i, budget_m=budget, **options)
            cut = 1 - sug.objective_after / heur[best]
            print(f"   {name:22s} {sug.objective_after:.4f} m ({cut:+.0%} vs {best}), "
                  f"{sug.evaluations} analyses, "
                  f"{time.process_time() - start:.0f} s CPU, load {os.getloadavg()[0]:.1f}",
                  flush=True)


def _paired_cut_interval(after: np.ndarray, before: np.ndarray, seed: int) -> tuple[float, float]:
    """95 % bootstrap interval of ``1 - median(after) / median(before)``, resampling the seeds
    (the two arrays are runs with the same seeds, so they are resampled together)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, after.size, (1000, after.size))
    cuts = 1 - np.nanmedian(after[idx], axis=1) / np.nanmedian(before[idx], axis=1)
    lo, hi = np.percentile(cuts, [2.5, 97.5])
    return float(lo), float(hi)


def _summary_suggest(rows: list[dict], runs: int) -> None:
    print(f"\n{len(rows)} plans, {runs} runs")
    for suffix, label in (("", "suggest (anchors + drive)"),
                          ("_targets", "suggest (anchors + drive + launch targets)")):
        for against in ("best_heuristic", "thesis"):
            key = f"cut{suffix}_vs_{against}"
            if not all(key in r for r in rows):
                continue
            cuts = np.array([r[key] for r in rows])
            q25, q75 = np.percentile(cuts, [25, 75])
            print(f"{label} vs {against.replace('_', ' ')}: median cut {np.median(cuts):+.0%} "
                  f"(quartiles {q25:+.0%} .. {q75:+.0%}, range {cuts.min():+.0%} .. "
                  f"{cuts.max():+.0%}), >= 30 % on {np.sum(cuts >= 0.30)} of {cuts.size}, "
                  f"better on {np.sum(cuts > 0)}, worse on {np.sum(cuts < 0)}")
        if all(f"cut{suffix}_lo" in r for r in rows):
            print(f"  paired 95 % interval (vs best heuristic) above 0 on "
                  f"{sum(r[f'cut{suffix}_lo'] > 0 for r in rows)} plans, above 30 % on "
                  f"{sum(r[f'cut{suffix}_lo'] > 0.3 for r in rows)}, below 0 on "
                  f"{sum(r[f'cut{suffix}_hi'] < 0 for r in rows)}")
    for h in ("every_kth", "random", "farthest", "strategy", "exhaustive", "suggest",
              "suggest_targets"):
        vals = [r[f"{h}_median_m"] for r in rows if f"{h}_median_m" in r]
        if not vals:
            continue
        p95 = [r[f"{h}_p95_m"] for r in rows if f"{h}_p95_m" in r]
        rover = [r[f"{h}_rover_median_m"] for r in rows if f"{h}_rover_median_m" in r]
        rover95 = [r[f"{h}_rover_p95_m"] for r in rows if f"{h}_rover_p95_m" in r]
        extra = (f", rover median {np.median(rover):.3f} m, rover p95 {np.median(rover95):.3f} m"
                 if rover else "")
        secs = [r[f"{h}_s"] for r in rows if f"{h}_s" in r]
        extra += f", {np.median(secs):.1f} s per plan" if secs else ""
        print(f"{h:15s} median over plans of the MC node median {np.median(vals):.3f} m, "
              f"node p95 {np.median(p95):.3f} m{extra} ({len(vals)} plans)")


def _read(path: Path) -> list[dict]:
    def value(v: str) -> object:
        try:
            return float(v)
        except ValueError:
            return v

    with path.open() as fh:
        return [{k: value(v) for k, v in row.items() if v != ""} for row in csv.DictReader(fh)]


def run_report(runs: int, out: Path) -> None:
    """Summaries and the scatter plot from the CSVs (also of a run stopped part-way)."""
    if (out / "plan_accuracy.csv").is_file():
        rows = _read(out / "plan_accuracy.csv")
        _summary_accuracy(rows, runs, math.nan)
        _scatter(rows, out / "plan_accuracy.png", runs)
    if (out / "plan_suggest.csv").is_file():
        _summary_suggest(_read(out / "plan_suggest.csv"), runs)
    if (out / "plan_accuracy.csv").is_file():
        _summary_spread(_read(out / "plan_accuracy.csv"))


def _summary_spread(rows: list[dict]) -> None:
    """Where the 75th percentiles miss: the spread ratio p75 / median of the prediction
    against the Monte Carlo's, for the plans whose EKF is consistent (map NEES/dof median
    <= 1.2) and the others, and how the p75 error follows the filter's inconsistency."""
    nees = np.array([r["mc_map_nees_per_dof_median"] for r in rows], dtype=float)
    for metric in ("node", "rover"):
        have = [r for r in rows if f"{metric}_p75_pred_m" in r]
        keep = np.array([f"{metric}_p75_pred_m" in r for r in rows])

        def col(key: str, subset: list[dict] = have) -> np.ndarray:
            return np.array([r[key] for r in subset], dtype=float)

        gap = (col(f"{metric}_p75_pred_m") / col(f"{metric}_median_pred_m")) / (
            col(f"{metric}_p75_mc_m") / col(f"{metric}_median_mc_m")) - 1.0
        consistent = nees[keep] <= 1.2
        ok = np.isfinite(nees[keep]) & (nees[keep] > 0)
        corr = np.corrcoef(col(f"{metric}_p75_rel")[ok], np.log(nees[keep][ok]))[0, 1]
        print(f"{metric:5s} spread p75/median predicted over MC - 1, median: consistent "
              f"{np.median(gap[consistent]):+.3f} ({consistent.sum()} plans), the others "
              f"{np.median(gap[~consistent]):+.3f} ({(~consistent).sum()}); correlation of "
              f"the p75 error with log map NEES/dof {corr:+.2f}")


def ladder(n_nodes: int) -> Scenario:
    """``n_nodes`` nodes 8 m off a zigzag drive, one every 9 m (timing only)."""
    legs = max(1, math.ceil(n_nodes * 9.0 / 60.0))
    wps = [(60.0 * ((j + 1) % 2), 20.0 * (j + 1)) for j in range(legs)]
    scenario = Scenario(name=f"ladder-{n_nodes}", rover=RoverConfig(waypoints_m=wps))
    nodes = [NodePlan(launch_at_distance_m=2.0 + 9.0 * i, range_m=8.0,
                      azimuth_deg=90.0 if i % 2 == 0 else -90.0) for i in range(n_nodes)]
    return scenario.model_copy(update={"nodes": nodes})


TIMING_PLANS = ("5", "15", "50")
"""Plan sizes of the timing table: ladders of 5 and 50 nodes, the built-in default (15)."""


def run_timing(sizes: tuple[str, ...] = TIMING_PLANS, with_suggest: bool = True) -> None:
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import simulate

    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    predict(load_scenario("baseline"))  # compile
    plans = {"5": ("5 nodes", ladder(5)), "15": ("15 nodes (default)", load_scenario("default")),
             "50": ("50 nodes", ladder(50))}
    for label, plan in (plans[s] for s in sizes):
        t_pred = min((_timed(lambda p=plan: predict(p)) for _ in range(3)), key=lambda t: t[1])
        t_mc = min((_timed(lambda p=plan: simulate(p, seed=0)) for _ in range(3)),
                   key=lambda t: t[1])
        sug = ""
        if with_suggest:
            evaluations: list[int] = []
            t_sug = _timed(lambda p=plan, out=evaluations: out.append(
                suggest(p, anchors=2, drive=True, max_evals=40).evaluations))
            sug = (f"  suggest(2 anchors + drive, 40 evals) {t_sug[0]:6.1f} s (CPU "
                   f"{t_sug[1]:6.1f} s, {evaluations[0]} objective evaluations)")
        steps = plan_steps(plan)
        print(f"{label:20s} {steps:5d} steps  predict {t_pred[0]:6.2f} s (CPU {t_pred[1]:6.2f} s)"
              f"{sug}  one MC run {t_mc[0]:6.3f} s (CPU {t_mc[1]:6.3f} s, 1000 runs "
              f"{1000 * t_mc[1]:6.0f} s CPU)  load {os.getloadavg()[0]:.1f}", flush=True)


def run_seed_spread(names: list[str], seeds: int) -> None:
    """How much the prediction moves with its own seed (geometry draws and percentile
    sampling): median, p75, range and relative standard deviation over ``seeds`` seeds."""
    from phalanx.scenario import load_scenario

    for name in names:
        preds = [predict(load_scenario(name), seed=s) for s in range(seeds)]
        for metric in ("node_rmse", "rover_rmse"):
            for q in ("median_m", "p75_m"):
                v = np.array([getattr(getattr(p, metric), q) for p in preds])
                print(f"{name:10s} {metric:10s} {q:8s} mean {v.mean():.4f} m  range "
                      f"{v.min():.4f}-{v.max():.4f}  sd/mean {v.std() / v.mean():.3f}")
    print(f"load {os.getloadavg()[0]:.1f} at the end")


def run_heights(runs: int) -> None:
    """Node heights as states: prediction against Monte Carlo (module docstring)."""
    from phalanx.scenario import load_scenario
    from phalanx.scenario.model import TerrainConfig

    base = load_scenario("baseline")
    states = base.estimator.model_copy(update={"options": {"node_height": "state"}})
    for seed, blocked in ((3, "drop"), (7, "drop"), (3, "nlos")):
        plan = base.model_copy(update={"estimator": states, "terrain": TerrainConfig(
            kind="rough", seed=seed, blocked=blocked)})
        pred = predict(plan)
        as_map = predict(plan.model_copy(update={"estimator": base.estimator}))
        for mc_seed in (0, 1000):
            mc = monte_carlo(plan, runs, seed=mc_seed)
            cells = [f"{getattr(p, q) / getattr(m, q) - 1:+.1%}"
                     for p, m in ((pred.node_rmse, mc.node), (pred.node_rmse_3d, mc.node_3d),
                                  (pred.rover_rmse, mc.rover)) for q in ("median_m", "p75_m")]
            print(f"rough seed {seed} {blocked:4s} MC seeds {mc_seed}-{mc_seed + runs - 1}: "
                  f"node {cells[0]} / {cells[1]}  3-D {cells[2]} / {cells[3]}  rover "
                  f"{cells[4]} / {cells[5]}  (MC 3-D median {mc.node_3d.median_m:.3f} m; "
                  f"map-height analysis 3-D median "
                  f"{as_map.node_rmse_3d.median_m / mc.node_3d.median_m - 1:+.1%}; map "
                  f"NEES/dof median {np.nanmedian(mc.map_nees_per_dof):.2f})  "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)


def plan_steps(plan: Scenario) -> int:
    from phalanx.scenario.plan import plan_drive

    return plan_drive(plan.rover).n_steps


def _timed(fn) -> tuple[float, float]:
    """Wall and CPU seconds of one call (the CPU time is what a shared machine's load does
    not inflate)."""
    start, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - start, time.process_time() - cpu


def _write(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k != "plan", k))
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["accuracy", "suggest", "timing", "report",
                                         "seed-spread", "heights", "ceiling"])
    parser.add_argument("--runs", type=int, default=200, help="Monte Carlo runs per plan")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out"))
    parser.add_argument("--plans", type=int, default=None, help="only the first N plans (smoke)")
    parser.add_argument("--first", type=int, default=0,
                        help="accuracy, suggest: start at this plan (split a run over processes; "
                             "the seeds stay those of the plan's place in the whole set)")
    parser.add_argument("--set", choices=sorted(PLAN_SETS), default="dev", dest="plan_set",
                        help="plan set: dev (developed on) or heldout (other seeds)")
    parser.add_argument("--sizes", default=",".join(TIMING_PLANS),
                        help="timing: plan sizes, comma separated (of 5,15,50)")
    parser.add_argument("--scenarios", default="default,baseline,collinear",
                        help="seed-spread: built-in scenarios, comma separated")
    parser.add_argument("--ceiling-plans", default="0,2,10,13",
                        help="ceiling: indices of the suggestion plans, comma separated")
    parser.add_argument("--seeds", type=int, default=8, help="seed-spread: predict seeds")
    parser.add_argument("--predict-only", action="store_true",
                        help="timing: predict and the MC reference only, no suggest")
    parser.add_argument("--resume", action="store_true",
                        help="go on after the plans already in the output CSV")
    parser.add_argument("--max-clones", type=int, default=None,
                        help="accuracy: the analysis' rover clones (plan.prediction."
                             "MAX_CLONES; default its own), to measure what the thinning does")
    parser.add_argument("--reuse-mc", type=Path, default=None, metavar="CSV",
                        help="accuracy: re-score the current predictions against the Monte "
                             "Carlo columns of this earlier plan_accuracy.csv (no new runs)")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    if args.max_clones is not None:
        from phalanx.plan import prediction

        prediction.MAX_CLONES = args.max_clones
    if args.what == "accuracy":
        run_accuracy(args.runs, args.out, args.plans, args.plan_set, args.resume, args.first,
                     args.reuse_mc)
    elif args.what == "suggest":
        run_suggest(args.runs, args.out, args.plans, args.plan_set, args.resume, args.first)
    elif args.what == "ceiling":
        run_ceiling([int(i) for i in args.ceiling_plans.split(",")], args.plan_set)
    elif args.what == "report":
        run_report(args.runs, args.out)
    elif args.what == "seed-spread":
        run_seed_spread(args.scenarios.split(","), args.seeds)
    elif args.what == "heights":
        run_heights(args.runs)
    else:
        run_timing(tuple(args.sizes.split(",")), not args.predict_only)


if __name__ == "__main__":
    main()
