"""Node heights as states (estimator option ``node_height = "state"``) against the map's
heights (``"map"``): node and rover errors on terrain, and beacons placed in 3-D from a
3-D pyfg recording without a map (docs/terrain.md "Node heights as states").

    python benchmarks/bench_node_height.py [--seeds 30] [--crater-seeds 20] [--pyfg-seeds 10]
    python benchmarks/bench_node_height.py --smoothers [--seeds 12] [--crater-seeds 6]
    python benchmarks/bench_node_height.py --pyfg-only --pyfg-estimator isam2 [--pyfg-seeds 6]
    python benchmarks/bench_node_height.py --smoother-cost [--seeds 5]
    python benchmarks/bench_node_height.py --isam2-converge [--seeds 8] [--crater-seeds 6]
    python benchmarks/bench_node_height.py --isam2-converge --fixed-lag 30 [--seeds 12]

Tables: (1) the small rough-terrain scenario of the tests (60 m drive with one bend, five
nodes, a new map per run) with ``ekf``, and the built-in ``crater`` with its ``ekf_fej``:
medians and quartiles of the node RMSE (horizontal, 3-D), the nodes' height RMSE and the
rover RMSE, per option; (2) a square loop on rough ground around four launched nodes,
written by ``write_pyfg`` (what ``phalanx export`` writes) and evaluated in unknown mode:
with height states, and with the heights dropped (the flat model) as the reference; the
height RMSE beside that of every beacon at the rover's median height.
``--smoothers``: table (1) for ``isam2`` and ``batch`` instead, with the mean final map
NEES (horizontal, ``x, y`` of every node jointly; with height states also 3-D) beside its
degrees of freedom. ``--smoother-cost``: wall time per run of ``isam2`` and ``batch`` on the
small rough scenario, ``"map"`` and ``"state"`` interleaved seed by seed (median and range).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

LOOP_SCENARIO = Path(__file__).resolve().parents[1] / "docs" / "examples" / "rough_loop.toml"
"""The 3-D loop scenario of the node-height checks (shared with the other of test/benchmark)."""


def _quartiles(values: list[float]) -> str:
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return f"{med:.3f} [{q1:.3f}, {q3:.3f}]"


def accuracy_table(seeds: int, crater_seeds: int, smoothers: bool = False) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import small_scenario

    from phalanx.scenario import EstimatorConfig, load_scenario
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.run import simulate

    def scenario(which: str, node_height: str, name: str | None):
        if which == "small rough":
            return small_scenario(
                terrain=TerrainConfig(kind="rough", antenna_height_m=0.5),
                estimator=EstimatorConfig(name=name or "ekf",
                                          options={"node_height": node_height}))
        sc = load_scenario("crater")
        update: dict = {"options": {"node_height": node_height}}
        if name is not None:
            update["name"] = name
        return sc.model_copy(update={"estimator": sc.estimator.model_copy(update=update)})

    names = ("isam2", "batch") if smoothers else (None,)
    print("| case | node RMSE horizontal | node RMSE 3-D | height RMSE | rover RMSE |"
          + (" map NEES horizontal (dof) | map NEES 3-D (dof) |" if smoothers else ""))
    print("|---|---|---|---|---|" + ("---|---|" if smoothers else ""))
    for which, runs in (("small rough", seeds), ("crater", crater_seeds)):
        for name in names:
            for node_height in ("map", "state"):
                sc = scenario(which, node_height, name)
                rows, nees = [], []
                for seed in range(runs):
                    res = simulate(sc, seed=seed)
                    final, truth = res.output.final, res.truth
                    order = np.array(final.node_ids)
                    dz = truth.node_z_m[order] - final.node_z_m
                    rows.append((res.metrics.node_rmse_m, res.metrics.node_rmse_3d_m,
                                 float(np.sqrt(np.mean(dz**2))), res.metrics.rover_rmse_m))
                    err = np.column_stack([truth.node_xy[order] - final.node_xy, dz])
                    flat = err[:, :2].ravel()
                    full = np.nan if final.node_cov_3d is None else float(
                        err.ravel() @ np.linalg.solve(final.node_cov_3d, err.ravel()))
                    nees.append((float(flat @ np.linalg.solve(final.map_cov, flat)), full))
                cols = list(zip(*rows, strict=True))
                line = (f"| {which}, {sc.estimator.name}, {runs} seeds, {node_height} | "
                        + " | ".join(_quartiles(list(c)) for c in cols) + " |")
                if smoothers:
                    n = len(order)
                    h, f = (np.array(c) for c in zip(*nees, strict=True))
                    line += (f" {np.mean(h):.2f} (median {np.median(h):.2f}) ({2 * n}) | "
                             + ("- |" if np.isnan(f).all() else
                                f"{np.mean(f):.2f} (median {np.median(f):.2f}) ({3 * n}) |"))
                print(line, flush=True)


def isam2_converge_table(seeds: int, crater_seeds: int, lag: str | None = None) -> None:
    """``isam2``'s mean (median) [quartiles] final map NEES per degree of freedom with its
    own final estimate (``converge_final = false``) and the converged one (the default),
    and the median wall time per run (the two interleaved seed by seed), on the small rough
    scenario, the same on flat ground, and the built-in ``crater``; with ``lag``
    (``fixed_lag_s``, a number of seconds or ``auto``) on the small flat and rough
    scenarios and the built-in ``baseline``."""
    import time

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import small_scenario

    from phalanx.scenario import EstimatorConfig, load_scenario
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.run import simulate

    def scenario(which: str, options: dict):
        if which in ("crater", "baseline"):
            sc = load_scenario(which)
            est = sc.estimator.model_copy(update={
                "name": "isam2", "options": {**sc.estimator.options, **options}})
            return sc.model_copy(update={"estimator": est})
        terrain = TerrainConfig(kind="rough", antenna_height_m=0.5) if which == "rough" else None
        return small_scenario(terrain=terrain,
                              estimator=EstimatorConfig(name="isam2", options=options))

    lag_option = {} if lag is None else {"fixed_lag_s": lag if lag == "auto" else float(lag)}
    print(f"fixed_lag_s: {lag}")
    print("| case | seeds | map NEES per dof, iSAM2's own | converged | wall s per run, own | "
          "converged |")
    print("|---|---|---|---|---|---|")
    if lag is None:
        cases = [("small flat", "map", seeds), ("small rough", "map", seeds),
                 ("small rough", "state", seeds), ("crater", "map", crater_seeds),
                 ("crater", "state", crater_seeds)]
    else:
        cases = [("small flat", "map", seeds), ("baseline", "map", seeds),
                 ("small rough", "map", seeds)]
    for which, node_height, runs in cases:
        nees: dict[bool, list[float]] = {False: [], True: []}
        wall: dict[bool, list[float]] = {False: [], True: []}
        for seed in range(runs):
            for converge in (False, True):
                sc = scenario(which.split()[-1], {"node_height": node_height,
                                                  "converge_final": converge, **lag_option})
                start = time.perf_counter()
                res = simulate(sc, seed=seed)
                wall[converge].append(time.perf_counter() - start)
                final = res.output.final
                err = (res.truth.node_xy[np.array(final.node_ids)] - final.node_xy).ravel()
                nees[converge].append(float(err @ np.linalg.solve(final.map_cov, err))
                                      / err.size)
        cells = [f"{np.mean(nees[c]):.2f} ({_quartiles(nees[c])})" for c in (False, True)]
        times = [f"{np.median(wall[c]):.2f}" for c in (False, True)]
        print(f"| {which}, {node_height} | {runs} | {cells[0]} | {cells[1]} | {times[0]} | "
              f"{times[1]} |", flush=True)


def smoother_cost(seeds: int) -> None:
    import time

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import small_scenario

    from phalanx.scenario import EstimatorConfig
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.run import simulate

    cases = [(name, node_height) for name in ("isam2", "batch") for node_height in
             ("map", "state")]
    times: dict[tuple[str, str], list[float]] = {case: [] for case in cases}
    for seed in range(seeds):
        for name, node_height in cases:
            sc = small_scenario(terrain=TerrainConfig(kind="rough", antenna_height_m=0.5),
                                estimator=EstimatorConfig(
                                    name=name, options={"node_height": node_height}))
            start = time.perf_counter()
            simulate(sc, seed=seed)
            times[(name, node_height)].append(time.perf_counter() - start)
    print("| estimator | node heights | wall time per run (median [min-max]) | ratio |")
    print("|---|---|---|---|")
    for name, node_height in cases:
        t = np.array(times[(name, node_height)])
        ref = np.median(times[(name, "map")])
        print(f"| {name} | {node_height} | {np.median(t):.2f} s [{t.min():.2f}-{t.max():.2f}] | "
              f"{np.median(t) / ref:.2f} |")


def pyfg_table(seeds: int, estimator: str = "ekf") -> None:
    from phalanx.datasets.evaluate import evaluate_recording
    from phalanx.io.pyfg import read_pyfg, write_pyfg
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import simulate

    with tempfile.TemporaryDirectory() as tmp:
        scenario = load_scenario(str(LOOP_SCENARIO))
        rows, placed = [], [0, 0]
        for seed in range(seeds):
            path = write_pyfg(simulate(scenario, seed=seed), Path(tmp) / f"{seed}.pyfg")
            rec = read_pyfg(path)
            state = evaluate_recording(rec, estimator, mode="unknown",
                                       options={"node_height": "state"})
            flat = evaluate_recording(replace(rec, rover_z_m=None, beacon_z_m=None), "ekf",
                                      mode="unknown")
            final = state.output.final
            slot = [list(rec.beacon_ids).index(b) for b in final.node_ids]
            dz = final.node_z_m - rec.beacon_z_m[slot]
            naive = np.median(rec.rover_z_m) - rec.beacon_z_m
            placed[0] += int(np.isfinite(state.beacon_rmse_m))
            placed[1] += int(np.isfinite(flat.beacon_rmse_m))
            rows.append((state.beacon_rmse_m, flat.beacon_rmse_m,
                         float(np.sqrt(np.mean(dz**2))), float(np.sqrt(np.mean(naive**2)))))
            print(f"seed {seed}: " + ", ".join(f"{v:.3f}" for v in rows[-1]), flush=True)
    cols = [list(c) for c in zip(*rows, strict=True)]
    print()
    print(f"3-D pyfg loop, unknown mode, {estimator} (flat model: ekf), {seeds} seeds "
          "(median [quartiles]; a run with a beacon left unplaced counts as inf)")
    print("| measure | value |")
    print("|---|---|")
    print(f"| runs with every beacon placed, height states / flat model | {placed[0]} / "
          f"{placed[1]} |")
    print(f"| beacon RMSE horizontal, height states | {_quartiles(cols[0])} m |")
    print(f"| beacon RMSE horizontal, flat model (heights dropped) | {_quartiles(cols[1])} m |")
    print(f"| beacon height RMSE, height states | {_quartiles(cols[2])} m |")
    print(f"| beacon height RMSE, every beacon at the rover's median height | "
          f"{_quartiles(cols[3])} m |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--crater-seeds", type=int, default=20)
    parser.add_argument("--pyfg-seeds", type=int, default=10)
    parser.add_argument("--pyfg-estimator", default="ekf",
                        help="the estimator with height states of table (2), e.g. isam2")
    parser.add_argument("--pyfg-only", action="store_true", help="table (2) only")
    parser.add_argument("--smoother-cost", action="store_true",
                        help="wall time of isam2 and batch, map and state heights")
    parser.add_argument("--smoothers", action="store_true",
                        help="table (1) for isam2 and batch with the map NEES (no pyfg table)")
    parser.add_argument("--isam2-converge", action="store_true",
                        help="isam2's map NEES with its own final estimate and converged")
    parser.add_argument("--fixed-lag", default=None,
                        help="--isam2-converge with fixed_lag_s (seconds or auto)")
    args = parser.parse_args()
    if args.isam2_converge:
        isam2_converge_table(args.seeds, args.crater_seeds, args.fixed_lag)
        return
    if args.smoother_cost:
        smoother_cost(args.seeds)
        return
    if args.smoothers:
        accuracy_table(args.seeds, args.crater_seeds, smoothers=True)
        return
    if not args.pyfg_only:
        accuracy_table(args.seeds, args.crater_seeds)
        print()
    pyfg_table(args.pyfg_seeds, args.pyfg_estimator)


if __name__ == "__main__":
    main()
