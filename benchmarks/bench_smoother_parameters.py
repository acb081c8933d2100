"""The smoothers' odometry parameters on Plaza 2 (deployed mode): one variable per run
(``odometry_parameters = "shared"``, the batch's default) against a chain of one per
keyframe (``"chain"``, iSAM2's default and the batch's from 0eb121c until this change),
side by side in one run: CPU time (``time.process_time``, which a loaded machine inflates
less than wall time), beacon and path RMSE.

``batch`` runs the whole recording (``pose_every = 5`` as in bench_plaza.py); ``ekf_batch``
runs the first ``--share`` of it (its chain version takes more than 13 minutes on the whole
recording), ``--full-hybrid`` adds ekf_batch on the whole recording with the default.

Usage::

    python benchmarks/bench_smoother_parameters.py [--share 0.25] [--full-hybrid]
"""

from __future__ import annotations

import argparse
import os
import time

from bench_plaza import PLAZA, cut

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import evaluate_recording


def measure(recording, estimator: str, options: dict[str, object]) -> str:
    t0 = time.process_time()
    res = evaluate_recording(recording, estimator, "deployed", options=options)
    cpu = time.process_time() - t0
    extra = res.output.extras.get("n_reoptimizations")
    reopt = "" if extra is None else f", {extra} re-optimizations"
    return (f"| {estimator} | {recording.n_steps} | {options} | {cpu:.1f} | "
            f"{res.beacon_rmse_m:.2f} | {res.path_rmse_m:.2f}{reopt} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--share", type=float, default=0.25)
    parser.add_argument("--full-hybrid", action="store_true")
    args = parser.parse_args()
    plaza = load_cmu(PLAZA)
    print(f"load average {os.getloadavg()[0]:.1f} at the start")
    print("| estimator | steps | options | CPU [s] | beacon RMSE [m] | path RMSE [m] |")
    print("|---|---|---|---|---|---|")
    for chain in ("shared", "chain"):
        print(measure(plaza, "batch", {"pose_every": 5, "odometry_parameters": chain}),
              flush=True)
    part = cut(plaza, args.share)
    for chain in ("shared", "chain"):
        print(measure(part, "ekf_batch", {"smoother": {"odometry_parameters": chain}}),
              flush=True)
    if args.full_hybrid:
        print(measure(plaza, "ekf_batch", {}), flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
