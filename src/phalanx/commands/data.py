"""``phalanx evaluate`` (an estimator on a recording) and ``phalanx export`` (to pyfg)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from phalanx.commands import argtypes
from phalanx.commands.text import num

if TYPE_CHECKING:
    from phalanx.datasets.recording import Recording


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="run an estimator on a recorded drive (CMU .mat/_DR.txt, .pyfg) and score it",
        description=(
            "Load a recording (CMU ranging-radio NAME.mat or NAME_DR.txt/NAME_TD.txt, or a "
            "pyfg file), run an estimator on its odometry and ranges, and print beacon RMSE, "
            "path RMSE against ground truth, dead-reckoning RMSE, ranges used and rejected, "
            "and time. Writes map.png, error.png and summary.json to --out."
        ),
    )
    p.add_argument("file", type=Path, help="recording: NAME.mat, NAME_DR.txt, NAME_TD.txt or "
                   "NAME.pyfg")
    p.add_argument("--estimator", default="ekf", type=argtypes.name,
                   help="estimator name (default ekf; see "
                   "'phalanx estimators')")
    p.add_argument("--mode", choices=["deployed", "unknown"], default="deployed",
                   help="deployed: beacons start from their surveyed position plus noise of "
                   "--sigma-prior; unknown: beacons are initialised from the ranges "
                   "(default deployed)")
    p.add_argument("--sigma-prior", type=argtypes.non_negative_float, default=1.0,
                   help="std (m) of the beacon prior noise in deployed mode (default 1.0)")
    p.add_argument("--seed", type=argtypes.seed, default=0,
                   help="seed of the prior noise (default 0)")
    p.add_argument("--plain", action="store_true",
                   help="no real-data options (robust weights, gating, range calibration, "
                   "standstill turn-rate bias): the estimator as it is")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   type=argtypes.key_value,
                   help="estimator option (JSON value), repeatable, e.g. --option huber_k=1.5")
    p.add_argument("--init-option", action="append", default=[], metavar="KEY=VALUE",
                   type=argtypes.key_value,
                   help="option of the unknown-mode initialisation (phalanx.estimators."
                   "initialization.InitOptions), e.g. --init-option min_ranges=30")
    p.add_argument("--out", type=argtypes.out_folder, default=Path("out"),
                   help="output folder for figures and summary.json (default ./out)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--odometry-noise", choices=["stated", "matched"], default="matched",
                   help="team recordings: the odometry sigmas the file states, or those "
                   "scaled by the factor whose joint EKF innovations fit best (NIS/dof "
                   "nearest 1; ranges only, no ground truth; see phalanx.datasets.team) "
                   "(default matched)")
    p.add_argument("--no-alone", action="store_true",
                   help="team recordings: skip running each robot alone for comparison")
    p.set_defaults(func=run_evaluate)

    x = sub.add_parser(
        "export",
        help="simulate a scenario and write it in another tool's format (pyfg)",
        description=(
            "Simulate one run of a scenario (TOML file or built-in name) with --seed, or rerun "
            "a stored run (an output folder of 'phalanx simulate' with its summary.json: same "
            "scenario, same seed, same numbers), and write its ground truth and measurements "
            "as a pyfg file for PyFactorGraph/CORA."
        ),
    )
    x.add_argument("scenario", type=argtypes.name,
                   help="scenario TOML file, built-in name, or run folder")
    x.add_argument("--format", choices=["pyfg"], default="pyfg", help="output format (pyfg)")
    x.add_argument("--seed", type=argtypes.seed, default=None,
                   help="run seed (default: the run folder's seed, else 0)")
    x.add_argument("--out", type=argtypes.out_file, required=True,
                   help="output file, e.g. run.pyfg")
    x.set_defaults(func=run_export)


def run_evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from phalanx.datasets import load_recording
    from phalanx.datasets.evaluate import evaluate_recording
    from phalanx.io.atomic import write_figures, write_json

    recording = load_recording(args.file)
    if recording.n_rovers > 1:
        return _evaluate_team(args, recording)
    result = evaluate_recording(
        recording, args.estimator, args.mode, sigma_prior_m=args.sigma_prior, seed=args.seed,
        options=dict(args.option), robust=not args.plain,
        standstill_bias=not args.plain, init_options=dict(args.init_option),
    )
    out: Path = args.out
    written = [out / "summary.json"]
    summary = result.summary() | {"source": recording.source, "notes": list(recording.notes)}
    write_json(written[0], summary)
    if not args.no_plots:
        from phalanx.plots.recording import recording_figures

        written += write_figures(out, recording_figures(result))
    per_beacon = "  ".join(f"{b}: {num(e, '.2f')}" for b, e in zip(result.beacon_ids,
                                                           result.beacon_error_m, strict=True))
    print(f"recording       {recording.name}  ({recording.n_steps} odometry steps, "
          f"{recording.n_ranges} ranges, {len(recording.beacon_ids)} beacons)")
    for note in recording.notes:
        print(f"  note          {note}")
    print(f"estimator       {result.estimator}   mode {result.mode}"
          + (f"   sigma prior {args.sigma_prior} m, seed {args.seed}"
             if result.mode == "deployed" else ""))
    print(f"range sigma     {num(result.sigma_range_m, '.3f', unit='m')}   "
          f"({result.sigma_range_source})")
    missing = [b for b, xy in zip(result.beacon_ids, result.beacon_xy, strict=True)
               if np.isnan(xy).any()]
    if missing:
        print(f"beacon RMSE     n/a: beacons {missing} never initialised (too few ranges, or a "
              f"rover path too straight to tell a beacon from its mirror image)   "
              f"({per_beacon})")
    else:
        print(f"beacon RMSE     {num(result.beacon_rmse_m, unit='m')}   ({per_beacon})"
              + (f"   (3-D, with the height error: {num(result.beacon_rmse_3d_m, unit='m')})"
                 if result.recording.is_3d else ""))
    print(f"path RMSE       {num(result.path_rmse_m, unit='m')}"
          + (f"   (3-D, with the integrated height: {num(result.path_rmse_3d_m, unit='m')})"
             if result.recording.is_3d else ""))
    print(f"aligned         beacon {num(result.aligned_beacon_rmse_m, unit='m')}, path "
          f"{num(result.aligned_path_rmse_m, unit='m')} after the best rigid fit of the path to GT "
          f"(rotation {num(math.degrees(result.alignment_rotation_rad), '+.2f', unit='deg')})")
    print(f"dead reckoning  {num(result.dead_reckoning_rmse_m, unit='m')}   (path RMSE of the raw "
          "odometry, for reference)")
    print(f"ranges used     {result.n_ranges_used}  (rejected {result.n_ranges_rejected} of "
          f"{result.n_ranges})")
    inside = result.inside_3sigma
    print(f"consistency     {num(100 * inside if math.isfinite(inside) else None, '.0f')} % of "
          f"the steps inside the estimator's own 3 sigma (99.7 % expected); median range NIS "
          f"{num(result.nis_median_ratio, '.2f')} x its chi-square median")
    ex = result.output.extras
    if "range_scale_error" in ex:
        print(f"calibration     range scale error {num(ex['range_scale_error'], '+.4f')}, bias "
              f"{num(ex['range_bias_m'], '+.3f', unit='m')}, "
              f"odometry scale {num(ex.get('odometry_scale', 1.0), '.4f')}")
    print(f"wall time       {result.wall_time_s:.3f} s   "
          f"({num(result.time_per_range_us, '.1f', unit='us')} per range)")
    print(f"written         {', '.join(str(p) for p in written)}")
    return 0


def _beacon_covs(result: Any) -> Any:
    """(N, 2, 2) final covariance of each beacon in recording order (NaN: never placed)."""
    import numpy as np

    final = result.output.final
    slot = {node: i for i, node in enumerate(final.node_ids)}
    covs = final.node_covs()
    return np.array([covs[slot[b]] if b in slot else np.full((2, 2), np.nan)
                     for b in result.beacon_ids]).reshape(-1, 2, 2)


def _evaluate_team(args: argparse.Namespace, recording: Recording) -> int:
    """``phalanx evaluate`` on a team recording: the joint estimate, per robot."""
    from phalanx.datasets.team import evaluate_team
    from phalanx.io.atomic import write_figures, write_json

    result = evaluate_team(
        recording, args.estimator, sigma_prior_m=args.sigma_prior, seed=args.seed,
        options=dict(args.option), robust=not args.plain,
        odometry_noise=args.odometry_noise, alone=not args.no_alone, mode=args.mode,
        init_options=dict(args.init_option),
    )
    out: Path = args.out
    written = [out / "summary.json"]
    write_json(written[0], result.summary() | {"source": recording.source,
                                               "notes": list(recording.notes)})
    if not args.no_plots:
        from phalanx.plots.team import team_figures

        rovers = range(recording.n_rovers)
        written += write_figures(out, team_figures(
            f"{recording.name}: joint {result.estimator}", recording.robots, result.stream,
            result.output.team_pose, [recording.rover_steps(r) for r in rovers],
            [recording.rover_true_poses(r) for r in rovers],
            [recording.rover_dead_reckoning(r) for r in rovers], recording.beacon_xy,
            result.beacon_xy, _beacon_covs(result)))
    print(f"recording       {recording.name}  (team of {recording.n_rovers}: "
          f"{', '.join(recording.robots)}; {recording.n_steps} odometry steps, "
          f"{recording.n_ranges} ranges, {len(recording.beacon_ids)} landmarks)")
    for note in recording.notes:
        print(f"  note          {note}")
    prior = f"   sigma prior {args.sigma_prior} m" if args.mode == "deployed" else ""
    print(f"estimator       joint {result.estimator}   mode {args.mode}{prior}, seed "
          f"{args.seed}")
    print(f"odometry noise  {args.odometry_noise}: {_noise_line(result)}")
    print("robot  poses   path RMSE   dead reckoning   alone")
    for r in result.rovers:
        alone = "" if args.no_alone else num(r.alone_path_rmse_m, ".3f", unit="m")
        print(f"{r.name:<6} {r.n_poses:>5}   {num(r.path_rmse_m, '.3f', unit='m'):>9}   "
              f"{num(r.dead_reckoning_rmse_m, '.3f', unit='m'):>11}      {alone}")
    print(f"path RMSE       {num(result.path_rmse_m, '.3f', unit='m')}   "
          "(all robots' poses pooled)")
    per = "  ".join(f"L{b}: {num(e, '.3f')}" for b, e in zip(result.beacon_ids,
                                                          result.beacon_error_m, strict=True))
    print(f"landmark RMSE   {num(result.beacon_rmse_m, '.3f', unit='m')}   ({per})")
    if recording.is_3d:
        per_robot = " / ".join(num(r.path_rmse_3d_m, ".3f") for r in result.rovers)
        print(f"3-D RMSE        robots {per_robot} m (the integrated heights)   landmarks "
              f"{num(result.beacon_rmse_3d_m, '.3f', unit='m')}")
    print(f"ranges used     {result.n_ranges_used}  (rejected {result.n_ranges_rejected} of "
          f"{result.n_ranges})")
    print(f"wall time       {result.wall_time_s:.3f} s   ({result.time_per_range_us:.1f} us per "
          "range, joint run)")
    print(f"written         {', '.join(str(p) for p in written)}")
    return 0


def _noise_line(result: Any) -> str:
    """The odometry-noise factor of a team evaluation and the innovations that chose it."""
    from phalanx.datasets.team import MATCHING_ESTIMATOR, NOISE_FACTORS

    f = result.noise_factor
    factor = f"{f:g}" if f >= 1 else f"1/{1 / f:g}"
    if not result.noise_nis_per_dof:
        return f"factor {factor} of the stated sigmas"
    nis = dict(zip(NOISE_FACTORS, result.noise_nis_per_dof, strict=False))
    return (f"factor {factor} of the stated sigmas (joint {MATCHING_ESTIMATOR} NIS/dof "
            f"{num(nis[f], '.2f')}; {num(nis[1.0], '.2f')} with the stated)")


def run_export(args: argparse.Namespace) -> int:
    from phalanx.io.pyfg import write_pyfg
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import simulate

    run_dir = Path(args.scenario)
    seed = args.seed
    if run_dir.is_dir():
        from phalanx.errors import DataError
        from phalanx.scenario import Scenario
        from phalanx.scenario.loader import validate_mapping

        summary_path = run_dir / "summary.json"
        try:
            stored = json.loads(summary_path.read_text())
            config = stored["scenario_config"]
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(f"{summary_path}: not a stored run (need summary.json with "
                            f"scenario_config): {exc}") from None
        scenario = validate_mapping(Scenario, config, str(summary_path))
        if seed is None:
            seed = stored.get("seed")
            if not isinstance(seed, int):
                raise DataError(f"{summary_path}: the run has no integer seed; give --seed")
    else:
        scenario = load_scenario(args.scenario)
    seed = 0 if seed is None else seed
    if scenario.rover is None:
        from phalanx.simulation.team import simulate_team

        result: Any = simulate_team(scenario, seed=seed)
    else:
        result = simulate(scenario, seed=seed)
    path = write_pyfg(result, args.out)
    print(f"scenario        {scenario.name}   seed {seed}")
    print(f"written         {path}  ({result.stream.n_steps + 1} poses, "
          f"{len(result.stream.node_ids)} landmarks, {result.stream.range_m.shape[0]} ranges)")
    return 0
