"""``phalanx plan predict|suggest|serve``: the mission planner (:mod:`phalanx.plan`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from phalanx.commands import argtypes


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="mission planner: predict a plan's error, suggest a better plan, plan in a browser",
        description="Predict, improve and interactively edit a node plan and drive.",
    )
    plan_sub = p.add_subparsers(dest="plan_command", metavar="ACTION", required=True)
    pr = plan_sub.add_parser(
        "predict",
        help="predicted rover and node RMSE percentiles, ellipses, what dominates the error",
        description=(
            "Covariance analysis of the estimator along the planned drive (no Monte Carlo): "
            "rover and node RMSE median, 75th and 95th percentile, each node's predicted 95 % "
            "ellipse, the nodes and the stretch of the drive that dominate the error. Writes "
            "prediction.png and prediction.json to --out."
        ),
    )
    pr.add_argument("scenario", help="scenario TOML file or built-in name")
    _common(pr)
    pr.set_defaults(func=run_predict)

    sg = plan_sub.add_parser(
        "suggest",
        help="suggest anchors, extra nodes and a changed drive that cut the predicted error",
        description=(
            "Greedy (lazy) anchor choice, greedy extra nodes from launch points along the drive "
            "x targets within 40 m, and a CMA-ES drive search from the current drive and the "
            "thesis §5.5 strategies, under one path-length budget and the launch and "
            "communication constraints. Writes suggested.toml (phalanx simulate runs it), "
            "before_after.png, suggestion.json and, with --verify-runs, verify.csv."
        ),
    )
    sg.add_argument("scenario", help="scenario TOML file or built-in name")
    sg.add_argument("--anchors", type=argtypes.at_least(0), default=0,
                    help="nodes to anchorize (default 0)")
    sg.add_argument("--add-nodes", type=argtypes.at_least(0), default=0,
                    help="nodes to add (default 0)")
    sg.add_argument("--drive", action="store_true", help="optimize the drive's waypoints")
    sg.add_argument("--move-targets", action="store_true",
                    help="with --drive, also move the launch targets")
    sg.add_argument("--budget-m", type=argtypes.non_negative_float, default=None,
                    help="longest drive (m); default: the current drive's length")
    sg.add_argument("--rover-weight", type=argtypes.non_negative_float, default=0.0,
                    help="weight of the rover mean-square error in the objective (default 0)")
    sg.add_argument("--no-coverage", action="store_true",
                    help="do not require the rover to stay in range of a launched node")
    sg.add_argument("--max-evals", type=argtypes.at_least(1), default=120,
                    help="objective evaluations of each CMA-ES run of the drive search "
                    "(default 120)")
    sg.add_argument("--restarts", type=argtypes.at_least(1, 10), default=1,
                    help="with --drive, CMA-ES runs from the best R starts (current drive, "
                    "§5.5 strategies; default 1)")
    sg.add_argument("--rounds", type=argtypes.at_least(1, 10), default=1,
                    help="with --drive, drive-then-anchors rounds (default 1)")
    sg.add_argument("--verify-runs", type=argtypes.at_least(0, 1_000_000), default=0,
                    help="Monte Carlo runs before and after (same seeds) to check the "
                    "prediction (default 0: none)")
    _common(sg)
    sg.set_defaults(func=run_suggest)

    sv = plan_sub.add_parser(
        "serve",
        help="local web page to plan in (place nodes, drag waypoints, see predictions live)",
        description=(
            "Start the planner's web page on 127.0.0.1 (offline: every asset ships with "
            "phalanx). Saved plans go to --out only. Needs the 'plan' extra."
        ),
    )
    sv.add_argument("scenario", nargs="?", default=None,
                    help="scenario TOML file or built-in name to open first (default: a menu)")
    sv.add_argument("--port", type=argtypes.at_least(1, 65535), default=8050,
                    help="port (default 8050)")
    sv.add_argument("--host", default="127.0.0.1",
                    help="interface (default 127.0.0.1: this machine only)")
    sv.add_argument("--out", type=argtypes.out_folder, default=Path("out"),
                    help="the only folder the page writes to (default ./out)")
    sv.set_defaults(func=run_serve)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimator", default=None, type=argtypes.name,
                   help="ekf or ukf (default: the scenario's)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   type=argtypes.key_value,
                   help="estimator option (JSON value) added to the scenario's [estimator] "
                   "options, repeatable, e.g. --option node_height=state")
    p.add_argument("--draws", type=argtypes.at_least(1, 1000), default=4,
                   help="geometry draws the prediction averages over (default 4)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the draws (default 0)")
    p.add_argument("--out", type=argtypes.out_folder, default=Path("out"),
                   help="output folder (default ./out)")


def print_prediction(pred) -> None:  # noqa: ANN001
    """The prediction as a table on stdout."""
    def row(label: str, q) -> str:  # noqa: ANN001
        if q is None:
            return f"{label:12s} n/a (no node outside the anchors)"
        return f"{label:12s} median {q.median_m:.3f} m   p75 {q.p75_m:.3f} m   p95 {q.p95_m:.3f} m"

    print(f"scenario     {pred.scenario}   estimator {pred.estimator}   "
          f"({pred.draws} geometry draws, {pred.elapsed_s:.2f} s)")
    print(row("rover RMSE", pred.rover_rmse))
    print(row("node RMSE", pred.node_rmse))
    if pred.node_rmse_3d is not None:  # on terrain the row above is horizontal
        print(row("node 3-D", pred.node_rmse_3d))
    print("node  x [m]    y [m]   95 % ellipse a x b [m]  angle  share  role")
    for i in range(pred.node_xy.shape[0]):
        a, b, ang = pred.ellipse_95(i)
        role = "anchor" if pred.anchors[i] else ""
        print(f"{i:4d} {pred.node_xy[i, 0]:7.1f} {pred.node_xy[i, 1]:8.1f}   "
              f"{a:7.3f} x {b:6.3f}       {ang:6.1f}  {100 * pred.node_share[i]:4.0f} %  {role}")
    dom = ", ".join(f"{i} ({100 * pred.node_share[i]:.0f} %)" for i in pred.dominant_nodes())
    print(f"dominant     nodes {dom or 'n/a'}; rover error largest on "
          f"{pred.stretch_m[0]:.0f}-{pred.stretch_m[1]:.0f} m of the drive "
          f"({100 * pred.stretch_share:.0f} % of its mean-square error)")
    if pred.map_nees_per_dof == pred.map_nees_per_dof:  # NaN: no scored node
        print(f"consistency  predicted map NEES/dof {pred.map_nees_per_dof:.2f} (1: the filter's "
              "covariance is its error; above: it claims less error than it has)")


def run_predict(args: argparse.Namespace) -> int:
    from phalanx.commands.simulate import with_options
    from phalanx.io.atomic import write_figures, write_json
    from phalanx.plan import predict
    from phalanx.plan.figures import prediction_figure
    from phalanx.scenario import load_scenario

    scenario = with_options(load_scenario(args.scenario), dict(args.option))
    pred = predict(scenario, estimator=args.estimator, draws=args.draws, seed=args.seed)
    print_prediction(pred)
    write_json(args.out / "prediction.json", pred.as_dict())
    written = write_figures(
        args.out, {"prediction": prediction_figure(pred, scenario.ranging.comm_range_m)})
    print(f"written      {args.out / 'prediction.json'}, {', '.join(map(str, written))}")
    return 0


def _progress_bar():  # noqa: ANN202
    from tqdm import tqdm

    bar = tqdm(total=100, unit="%", leave=False, bar_format="{desc} {bar} {n_fmt}%")

    def update(stage: str, fraction: float) -> None:
        bar.set_description(stage)
        bar.n = int(100 * fraction)
        bar.refresh()

    return bar, update


def run_suggest(args: argparse.Namespace) -> int:
    from phalanx.commands.simulate import with_options
    from phalanx.io.atomic import atomic_write_bytes, write_figures, write_json
    from phalanx.plan.figures import before_after_figure
    from phalanx.plan.suggest import suggest
    from phalanx.plan.toml import scenario_toml
    from phalanx.plan.verify import verify_table
    from phalanx.scenario import load_scenario

    scenario = with_options(load_scenario(args.scenario), dict(args.option))
    bar, update = _progress_bar()
    with bar:
        result = suggest(
            scenario, anchors=args.anchors, add_nodes=args.add_nodes, drive=args.drive,
            budget_m=args.budget_m, rover_weight=args.rover_weight,
            coverage=False if args.no_coverage else None, move_targets=args.move_targets,
            seed=args.seed, max_evals=args.max_evals, progress=update,
            restarts=args.restarts, rounds=args.rounds,
        )
    for line in result.log:
        print(line)
    print(f"objective    {result.objective_before:.4f} m -> {result.objective_after:.4f} m "
          f"({result.evaluations} evaluations, {result.elapsed_s:.1f} s)")
    print("before:")
    print_prediction(result.before)
    print("after:")
    print_prediction(result.after)
    out = args.out
    atomic_write_bytes(out / "suggested.toml", scenario_toml(result.scenario).encode())
    summary = {
        "anchors": result.anchors, "added_nodes": result.added_nodes,
        "drive_start": result.drive_start, "budget_m": result.budget_m,
        "objective_before_m": result.objective_before,
        "objective_after_m": result.objective_after,
        "before": result.before.as_dict(), "after": result.after.as_dict(),
        "log": result.log,
    }
    if args.verify_runs > 0:
        table = verify_table(scenario, result, args.verify_runs, args.seed)
        atomic_write_bytes(out / "verify.csv", table.encode())
        print(table, end="")
        summary["verify_csv"] = table
    write_json(out / "suggestion.json", summary)
    written = write_figures(out, {"before_after": before_after_figure(
        result.before, result.after, scenario.ranging.comm_range_m)})
    print(f"written      {out / 'suggested.toml'}, {', '.join(map(str, written))}, "
          f"{out / 'suggestion.json'}")
    return 0


def run_serve(args: argparse.Namespace) -> int:
    from phalanx.errors import ConfigError
    from phalanx.scenario import load_scenario

    try:
        from phalanx.plan.web.app import serve
    except ImportError as exc:  # pragma: no cover - the extra is missing
        raise ConfigError(f"phalanx plan serve needs {exc.name}: pip install 'phalanx[plan]'") \
            from None
    initial = load_scenario(args.scenario) if args.scenario else None
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"phalanx planner on http://{args.host}:{args.port}/  (Ctrl-C stops; saves go to "
          f"{args.out})")
    serve(args.out, initial, args.host, args.port)
    return 0
