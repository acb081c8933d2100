"""``phalanx simulate`` and ``phalanx scenarios``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from phalanx.commands import argtypes
from phalanx.commands.text import num

if TYPE_CHECKING:
    from phalanx.plots.team import TerrainView
    from phalanx.scenario.model import Scenario
    from phalanx.simulation.team import TeamSimulationResult


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate one drive and estimate it; print a summary, write figures",
        description=(
            "Simulate one run of a scenario (a TOML file or a built-in name; default: the "
            "built-in 'default'), run an estimator on it, print the summary and write the map "
            "and error figures plus summary.json to the output folder."
        ),
    )
    p.add_argument("scenario", nargs="?", default="default", type=argtypes.name,
                   help="scenario TOML file or built-in name (see 'phalanx scenarios')")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="run seed (default 0)")
    p.add_argument("--estimator", default=None, type=argtypes.name,
                   help="estimator name overriding the scenario's (see 'phalanx estimators')")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   type=argtypes.key_value,
                   help="estimator option (JSON value) added to the scenario's "
                   "[estimator] options, repeatable, e.g. --option node_height=state")
    p.add_argument("--out", type=argtypes.out_folder, default=Path("out"),
                   help="output folder for figures and summary.json (default ./out)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=run_simulate)

    s = sub.add_parser("scenarios", help="list the built-in scenarios",
                       description="List the built-in scenarios with their descriptions.")
    s.set_defaults(func=run_scenarios)


def with_options(scenario: Scenario, options: dict[str, object]) -> Scenario:
    """``scenario`` with ``options`` over its ``[estimator] options`` (the estimator
    validates them when it is built)."""
    if not options:
        return scenario
    config = scenario.estimator
    return scenario.model_copy(update={"estimator": config.model_copy(
        update={"options": {**config.options, **options}})})


def metres(value: float | None) -> str:
    """A length for printed text: ``0.123 m``, or ``n/a`` without a unit."""
    return num(value, unit="m")


def run_simulate(args: argparse.Namespace) -> int:
    from phalanx.io.results import write_simulation
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import simulate

    scenario = with_options(load_scenario(args.scenario), dict(args.option))
    if scenario.rover is None:
        return _simulate_team(args, scenario)
    result = simulate(scenario, seed=args.seed, estimator=args.estimator)
    written = write_simulation(result, args.out, plots=not args.no_plots)
    m = result.metrics
    about = f"  ({scenario.description})" if scenario.description else ""
    print(f"scenario        {scenario.name}{about}")
    print(f"estimator       {result.estimator}   seed {args.seed}")
    n = num
    print(f"nodes/anchors   {m.n_nodes} / {m.n_anchors}")
    print(f"rover RMSE      {metres(m.rover_rmse_m)}   "
          f"(dead reckoning {metres(m.dead_reckoning_rmse_m)},"
          f" max {metres(m.rover_max_error_m)})")
    print(f"node RMSE       {metres(m.node_rmse_m)}   (non-anchor nodes, final)")
    print(f"ranges used     {m.n_ranges_used}  (rejected {m.n_ranges_rejected})")
    print(f"NEES rover      {n(m.rover_nees_mean, '.2f')} (3 dof)   map {n(m.map_nees, '.1f')} "
          f"({m.map_nees_dof} dof)   NIS/dof {n(m.nis_per_dof, '.2f')}")
    print(f"collinearity    {n(m.collinearity, '.2f')}   "
          f"momentary {n(m.mean_momentary_collinearity, '.2f')}"
          f"   articulation points {m.n_articulation_points}")
    print(f"wall time       {result.wall_time_s:.3f} s")
    print(f"written         {', '.join(str(p) for p in written)}")
    return 0


def _simulate_team(args: argparse.Namespace, scenario: Scenario) -> int:
    """``phalanx simulate`` on a ``[[rovers]]`` scenario: the joint estimate, per rover."""
    from phalanx.io.atomic import write_figures, write_json
    from phalanx.simulation.team import simulate_team

    result = simulate_team(scenario, seed=args.seed, estimator=args.estimator)
    m, truth, n = result.metrics, result.truth, num
    out = args.out
    written = [out / "summary.json"]
    write_json(written[0], result.summary() | {"scenario_config": scenario.model_dump()})
    if not args.no_plots:
        from phalanx.plots.team import team_figures

        rovers = range(truth.n_rovers)
        names = [r.name or str(i) for i, r in enumerate(scenario.team_rovers)]
        written += write_figures(out, team_figures(
            f"{scenario.name}: joint {result.estimator}", names, result.stream,
            result.output.team_pose, truth.rover_steps, [truth.rover_poses(r) for r in rovers],
            [truth.planned[truth.rover_steps[r], r] for r in rovers], truth.node_xy,
            result.output.final.node_xy, result.output.final.node_covs(),
            _team_ground(result)))
    print(f"scenario        {scenario.name}  (team of {truth.n_rovers}; {scenario.description})")
    print(f"estimator       joint {result.estimator}   seed {args.seed}   start "
          f"{scenario.team.start}   rover-to-rover ranges {m.n_rover_ranges}")
    print("rover  RMSE       dead reckoning   NEES (3 dof)")
    for r, rover in enumerate(scenario.team_rovers):
        label = rover.name or str(r)
        rmse, dead = metres(m.rover_rmse_m[r]), metres(m.dead_reckoning_rmse_m[r])
        print(f"{label:<6} {rmse:>9}  {dead:>11}   "
              f"{n(m.rover_nees_mean[r], '.2f'):>8}")
    print(f"rover RMSE      {metres(m.pooled_rover_rmse_m)}   (pooled)")
    print(f"node RMSE       {metres(m.node_rmse_m)}   (non-anchor nodes, final)   map NEES "
          f"{n(m.map_nees, '.1f')} ({m.map_nees_dof} dof)")
    if m.rover_rmse_3d_m is not None:
        per_rover = " / ".join(n(e) for e in m.rover_rmse_3d_m)
        print(f"3-D RMSE        rovers {per_rover} m (pooled {n(m.pooled_rover_rmse_3d_m)} m)"
              f"   nodes {n(m.node_rmse_3d_m)} m   (terrain {truth.terrain.name})")
    print(f"ranges used     {m.n_ranges_used}  (rejected {m.n_ranges_rejected})")
    print(f"wall time       {result.wall_time_s:.3f} s")
    print(f"written         {', '.join(str(p) for p in written)}")
    return 0


def _team_ground(result: TeamSimulationResult) -> TerrainView | None:
    """The terrain under a team run's map (``None`` when flat): the node-node links within
    communication range and their line of sight."""
    import numpy as np

    from phalanx.plots.team import TerrainView
    from phalanx.simulation.terrain import node_links

    truth, config = result.truth, result.scenario.terrain
    if truth.terrain is None or config is None:
        return None
    comm = result.scenario.ranging.comm_range_m
    nodes = np.column_stack([truth.node_xy, truth.node_z_m + config.antenna_height_m])
    pairs, seen = node_links(truth.terrain, nodes, comm, config.clearance_m)
    return TerrainView(truth.terrain, truth.node_xy, pairs, seen, 10.0 + comm)


def run_scenarios(args: argparse.Namespace) -> int:
    from phalanx.scenario.loader import builtin_scenario_description, builtin_scenario_names

    for name in builtin_scenario_names():
        print(f"{name:16s} {builtin_scenario_description(name)}")
    return 0
