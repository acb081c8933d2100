"""Estimators against the posterior Cramer-Rao bound on terrain (docs/terrain.md "The bound
on terrain").

    python benchmarks/bench_crb_terrain.py [--seeds 20] [--estimators ekf,batch,isam2]
        [--cases crater,rough,flat] [--node-height state]

Cases: the built-in ``crater`` (its ``ekf_fej`` in place of ``ekf``); the terrain baseline
study's scenario on rough ground (generator ``baseline``, 15 nodes, 2 anchors, a new
placement and map per seed, ``terrain = "rough"``) and the same placements flat (paired:
the map draws from its own generator, so every other draw of a seed is shared). For each
case and estimator over seeds ``0..N-1``: the node RMSE (median [25th, 75th percentile]),
the bound's (the same), the ratio ``sqrt(mean RMSE^2) / sqrt(mean bound^2)`` with its 95 %
paired bootstrap interval (1: at the bound), the median per-seed ratio, and the CPU time
per run of the estimator and of the bound (median [min-max]). ``--node-height state``: the
estimators with node heights as states (their option ``node_height = "state"``) against the
bound with them, on the 3-D node RMSE (terrain cases only).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

CASES = ("crater", "rough", "flat")
BASELINE = {"n_nodes": 15, "n_anchors": 2}
"""The terrain baseline study's larger placement (``terrain_rough``: 15 nodes, 2 anchors)."""


def scenario(case: str, seed: int):
    """The case's scenario for ``seed`` (the baseline's placement drawn from the seed)."""
    from phalanx.experiments.generators import baseline
    from phalanx.scenario.loader import load_scenario

    if case == "crater":
        return load_scenario("crater")
    params = {**BASELINE, "terrain": "rough" if case == "rough" else "flat"}
    return baseline(params, np.random.default_rng([seed, 208001]))


def estimator_name(case: str, estimator: str) -> str:
    """The crater names its own EKF (``ekf_fej``: first-estimate Jacobians)."""
    return "ekf_fej" if case == "crater" and estimator == "ekf" else estimator


def _quartiles(values: np.ndarray) -> str:
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return f"{med:.3f} [{q1:.3f}, {q3:.3f}]"


def _spread(values: np.ndarray) -> str:
    return f"{np.median(values):.3f} [{values.min():.3f}-{values.max():.3f}]"


def run_case(case: str, estimator: str, seeds: int, node_height: str = "map"
             ) -> dict[str, np.ndarray]:
    """Per seed: node RMSE, bound (3-D with height states), estimator and bound CPU s."""
    from phalanx.metrics.crb import launch_options, posterior_crb
    from phalanx.simulation.run import simulate

    name = estimator_name(case, estimator)
    out: dict[str, list[float]] = {"rmse": [], "bound": [], "cpu_est": [], "cpu_crb": []}
    for seed in range(seeds):
        sc = scenario(case, seed)
        if node_height == "state":
            options = {**sc.estimator.options, "node_height": "state"}
            sc = sc.model_copy(update={"estimator": sc.estimator.model_copy(
                update={"options": options})})
        start = time.process_time()
        res = simulate(sc, seed, name)
        out["cpu_est"].append(time.process_time() - start)
        start = time.process_time()
        bound = posterior_crb(sc.noise, res.truth, res.stream, node_height=node_height,
                              **launch_options(sc.terrain))
        out["cpu_crb"].append(time.process_time() - start)
        if node_height == "state":
            out["rmse"].append(res.metrics.node_rmse_3d_m)
            out["bound"].append(bound.node_rmse_3d_bound_m)
        else:
            out["rmse"].append(res.metrics.node_rmse_m)
            out["bound"].append(bound.node_rmse_bound_m)
    return {k: np.array(v) for k, v in out.items()}


def main() -> None:
    from phalanx.experiments.findings import bootstrap_interval, crb_ratio

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--estimators", default="ekf,batch,isam2")
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--node-height", choices=("map", "state"), default="map")
    args = parser.parse_args()
    print(f"| case | estimator | node RMSE [m] | bound [m] | ratio (95 %) | median "
          f"per-seed ratio | CPU s estimator | CPU s bound |  ({args.seeds} seeds)")
    print("|---|---|---|---|---|---|---|---|")
    for case in args.cases.split(","):
        for estimator in args.estimators.split(","):
            r = run_case(case, estimator, args.seeds, args.node_height)
            lo, hi = bootstrap_interval(crb_ratio, r["rmse"], r["bound"], paired=True)
            name = estimator_name(case, estimator)
            if args.node_height == "state":
                name += " (heights as states, 3-D)"
            print(f"| {case} | {name} | {_quartiles(r['rmse'])} | {_quartiles(r['bound'])} | "
                  f"{crb_ratio(r['rmse'], r['bound']):.3f} ({lo:.3f}-{hi:.3f}) | "
                  f"{np.median(r['rmse'] / r['bound']):.3f} | {_spread(r['cpu_est'])} | "
                  f"{_spread(r['cpu_crb'])} |", flush=True)


if __name__ == "__main__":
    main()
