"""``phalanx experiment list|run`` and ``phalanx report``: Monte Carlo studies."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phalanx.commands import argtypes


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experiment",
        help="Monte Carlo studies: list the built-in ones, run one (resumable)",
        description=(
            "Monte Carlo studies of many seeded simulations per configuration "
            "(docs/experiments.md). 'list' shows the built-in studies; 'run' runs one into a "
            "study folder and can be interrupted and rerun to finish."
        ),
    )
    p.set_defaults(func=lambda args: (p.print_help(sys.stderr), 2)[1])
    ps = p.add_subparsers(dest="experiment_command", metavar="ACTION")

    ls = ps.add_parser("list", help="the built-in studies, one line each",
                       description="List the built-in studies with their descriptions.")
    ls.set_defaults(func=run_list)

    r = ps.add_parser(
        "run",
        help="run (or resume) a study into a folder",
        description=(
            "Run a study (built-in name or TOML file) into the folder --out: one Parquet "
            "file per finished chunk plus study.json. Interrupted (Ctrl-C, kill), run the "
            "same command again: finished chunks are kept and only the rest runs. Results "
            "are identical whatever the workers, backend or resumes."
        ),
    )
    r.add_argument("study", type=argtypes.name,
                   help="study TOML file or built-in name (see 'phalanx experiment "
                                 "list')")
    r.add_argument("--runs", type=argtypes.at_least(1, 1_000_000), default=None,
                   help="simulations per configuration (default: the study's 'runs')")
    r.add_argument("--out", type=argtypes.out_folder, default=None,
                   help="study folder (default: ./studies/<study name>)")
    r.add_argument("--workers", type=argtypes.at_least(1), default=None,
                   help="local worker processes (default: all cores; 1: in this process)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS", type=argtypes.scheduler_address,
                   help="run on a Dask cluster at ADDRESS, e.g. tcp://HOST:8786 "
                        "(needs phalanx[dask] on every worker)")
    r.add_argument("--configs", action="append", default=None, metavar="KEY=V1,V2",
                   help="only configurations whose swept KEY (or 'estimator') is one of "
                        "the values; repeat for several keys")
    r.add_argument("--chunk-runs", type=argtypes.at_least(1), default=None,
                   help="runs per stored chunk (default: up to 50; results do not depend on "
                        "it)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--report", action="store_true", help="write the report when done")
    r.set_defaults(func=run_experiment)

    rep = sub.add_parser(
        "report",
        help="figures, tables and findings of a study folder",
        description=(
            "Regenerate the report of a study folder from its stored results only: "
            "percentile tables, the study's figures (PNG and SVG), report.md and a "
            "self-contained report.html, and the thesis findings checks."
        ),
    )
    rep.add_argument("folder", type=argtypes.existing_folder,
                     help="study folder written by 'experiment run'")
    rep.add_argument("--out", type=argtypes.out_folder, default=None,
                     help="report folder (default: FOLDER/report)")
    rep.add_argument("--note", default=None,
                     help="a paragraph for the report's header (e.g. the commit and machine "
                          "that computed the results)")
    rep.set_defaults(func=run_report)


def run_list(args: argparse.Namespace) -> int:
    from phalanx.experiments.study import builtin_study_names, load_study

    names = builtin_study_names()
    if not names:
        print("no built-in studies are installed")
    for name in names:
        study = load_study(name)
        n = len(study.configurations())
        print(f"{name:24s} {n:4d} configs x {study.runs} runs  {study.description}")
    return 0


def run_experiment(args: argparse.Namespace) -> int:
    import time

    from phalanx.experiments.runner import run_study
    from phalanx.experiments.study import load_study

    study = load_study(args.study)
    out = args.out or Path("studies") / study.name
    bar = None

    def on_plan(summary, chunks) -> None:  # type: ignore[no-untyped-def]
        nonlocal bar
        todo = summary.n_runs_total - summary.n_runs_skipped
        where = args.scheduler or f"{args.workers or 'all'} local worker(s)"
        print(f"study {study.name}: {summary.n_configurations} configurations, "
              f"{summary.n_runs_total} runs, {summary.n_runs_skipped} already stored, "
              f"{todo} to run in {len(chunks)} chunks on {where}; folder {summary.folder}")
        if todo and not args.no_progress:
            from tqdm import tqdm

            bar = tqdm(total=todo, unit="run", smoothing=0.05, dynamic_ncols=True)

    def on_chunk(result, path) -> None:  # type: ignore[no-untyped-def]
        if bar is not None:
            bar.update(result.chunk.n_runs)

    start = time.perf_counter()
    try:
        summary = run_study(study, out, runs=args.runs, workers=args.workers,
                            scheduler=args.scheduler, configs=args.configs,
                            chunk_runs=args.chunk_runs, on_plan=on_plan, on_chunk=on_chunk)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    rate = summary.n_runs_done / wall if wall > 0 else float("nan")
    print(f"done: {summary.n_runs_done} runs in {wall:.1f} s ({rate:.1f} runs/s); "
          f"results in {summary.folder}")
    if args.report:
        return run_report(argparse.Namespace(folder=summary.folder, out=None))
    return 0


def run_report(args: argparse.Namespace) -> int:
    from phalanx.experiments.report import build_report

    report = build_report(args.folder, args.out, getattr(args, "note", None))
    print(f"report of {report.n_rows} runs in {len(report.stats)} configurations: "
          f"{report.folder / 'report.html'}")
    for f in report.findings:
        verdict = {True: "reproduced", False: "NOT reproduced", None: "undecided"}[f.reproduced]
        print(f"  [{verdict}] {f.statement}: {f.evidence}")
    print(f"figures: {len(report.figures)} files in {report.folder / 'figures'}")
    return 0
