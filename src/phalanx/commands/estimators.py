"""``phalanx estimators`` and ``phalanx compare``."""

from __future__ import annotations

import argparse

from phalanx.commands import argtypes
from phalanx.commands.text import num


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("estimators", help="list the available estimators",
                       description="List every registered estimator, one line each.")
    e.set_defaults(func=run_estimators)

    c = sub.add_parser(
        "compare",
        help="run several estimators on the same seeded simulations",
        description=(
            "Simulate RUNS seeded runs of a scenario once each and run every estimator on the "
            "same ground truth and measurements; print error percentiles, NEES and time per "
            "run, and write compare.png/.svg, summary.json and runs.csv to --out."
        ),
    )
    c.add_argument("scenario", type=argtypes.name, help="scenario TOML file or built-in name")
    c.add_argument("--runs", type=argtypes.at_least(1, 100_000), default=200,
                   help="simulations (default 200)")
    c.add_argument("--estimators", default=None, type=argtypes.estimator_list,
                   help="comma-separated names, each optionally with options, e.g. "
                        "'ekf,ukf,isam2(robust=tukey)' (default: all available)")
    c.add_argument("--seed", type=argtypes.seed, default=0, help="base seed (default 0)")
    c.add_argument("--workers", type=argtypes.at_least(1), default=1,
                   help="processes (default 1)")
    c.add_argument("--out", type=argtypes.out_folder, default=None,
                   help="output folder (default: none)")
    c.set_defaults(func=run_compare)


def _available() -> list[tuple[str, str]]:
    from phalanx.errors import ConfigError
    from phalanx.estimators import available_estimators, estimator_summary

    rows = []
    for name in available_estimators():
        try:
            summary, missing = estimator_summary(name)
        except ConfigError as exc:
            summary, missing = f"(unavailable: {exc})", None
        if missing is not None:
            summary = (f"(unavailable: needs the optional package '{missing}': pip install "
                       f"'phalanx[{missing}]')")
        rows.append((name, summary))
    return rows


def run_estimators(args: argparse.Namespace) -> int:
    for name, summary in _available():
        print(f"{name:12s} {summary}")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from phalanx.experiments.compare import compare, parse_estimator_specs
    from phalanx.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    text = args.estimators or ",".join(
        name for name, s in _available() if not s.startswith("(unavailable"))
    specs = parse_estimator_specs(text, scenario)
    with tqdm(total=args.runs, desc="runs", unit="run") as bar:
        result = compare(scenario, specs, runs=args.runs, seed=args.seed,
                         workers=args.workers, progress=lambda i: bar.update(i - bar.n))
    rows = result.summary()
    print(f"scenario {scenario.name}: {result.runs} runs, seed {args.seed}, same truth and "
          "measurements for every estimator")
    print(f"{'estimator':28s} {'node RMSE [m] p5/p25/p50/p75/p95':>36s}  "
          f"{'rover RMSE p50/p95':>18s}  {'NEES r/3':>8s} {'map/dof':>7s}  "
          f"{'s/run':>7s} {'us/range':>8s}")
    for r in rows:
        node = "/".join(num(r[f"node_rmse_m_p{p}"]) for p in (5, 25, 50, 75, 95))
        rover = f"{num(r['rover_rmse_m_p50'])}/{num(r['rover_rmse_m_p95'])}"
        print(f"{r['estimator']:28s} {node:>36s}  {rover:>18s}  "
              f"{num(r['rover_nees_mean'] / 3, '6.3f'):>8s} "
              f"{num(r['map_nees_per_dof'], '6.3f'):>7s}  "
              f"{num(r['time_per_run_s'], '7.3f')} {num(r['time_per_range_us'], '8.1f')}")
    if args.out is not None:
        from phalanx.io.atomic import atomic_write_bytes, write_figures, write_json
        from phalanx.plots.compare import compare_figure

        write_figures(args.out, {"compare": compare_figure(result)}, dpi=120,
                      formats=("png", "svg"))
        meta = {"scenario": scenario.name, "runs": result.runs, "seed": args.seed,
                "config_hash": result.config_hash, "version": result.version,
                "estimators": [{"label": s.label, "name": s.name, "options": s.options}
                               for s in result.specs],
                "summary": rows}
        write_json(args.out / "summary.json", meta)
        fields = list(result.metrics[result.labels[0]][0].as_dict())
        lines = [",".join(["estimator", "run", *fields, "wall_time_s"])]
        for label in result.labels:
            for i, m in enumerate(result.metrics[label]):
                vals = [str(v) for v in m.as_dict().values()]
                lines.append(",".join([f'"{label}"', str(i), *vals,
                                       str(result.wall_time_s[label][i])]))
        atomic_write_bytes(args.out / "runs.csv", ("\n".join(lines) + "\n").encode())
        print(f"written {args.out}/compare.png, compare.svg, summary.json, runs.csv")
    return 0
