"""``phalanx plan predict|suggest|serve``: the mission planner (:mod:`phalanx.plan`)."""

from __future__ import annotations

import argparse
from pathlib import Path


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
            "rover and node RMSE median, 75th and 95th percentile, each node's predicted 95 %% "
            "ellipse, the nodes and the stretch of the drive that dominate the error. Writes "
            "prediction.png and prediction.json to --out."
        ),
    )
    pr.add_argument("scenario", help="scenario TOML file or built-in name")
    _common(pr)
    pr.set_defaults(func=run_predict)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimator", default=None, help="ekf or ukf (default: the scenario's)")
    p.add_argument("--draws", type=int, default=4,
                   help="geometry draws the prediction averages over (default 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default ./out)")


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


def run_predict(args: argparse.Namespace) -> int:
    from phalanx.io.atomic import write_figures, write_json
    from phalanx.plan import predict
    from phalanx.plan.figures import prediction_figure
    from phalanx.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    pred = predict(scenario, estimator=args.estimator, draws=args.draws, seed=args.seed)
    print_prediction(pred)
    write_json(args.out / "prediction.json", pred.as_dict())
    written = write_figures(
        args.out, {"prediction": prediction_figure(pred, scenario.ranging.comm_range_m)})
    print(f"written      {args.out / 'prediction.json'}, {', '.join(map(str, written))}")
    return 0
