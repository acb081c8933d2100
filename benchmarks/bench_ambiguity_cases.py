"""Individual runs of one ``ambiguity`` case outside the study's seeds: per run the final node
RMSE of each estimator (and its worst node), then the median, the share above 1 m and the
worst run. For looking at failures one by one and for choosing an estimator default on
seeds the study does not use.

    python benchmarks/bench_ambiguity_cases.py launch_45deg --estimators ekf,mhekf \
        --runs 32 --seed0 5000 [--options '{"mhekf": {"report": "mixture"}}']

Run ``i`` draws the scenario (generator ``ambiguity``, 5 nodes, 2 blind where the case has
blind drops), its truth and the estimator seed from ``default_rng(seed0 + i)``.

``--mirror`` (with ``mhekf``): for each run above 1 m, its worst node against the mirror
image of the truth across the line fitted through the true rover positions the node was
ranged from: the distance of the estimate to that mirror image, how far those positions
stray from the line (the std across it: 0 for a straight stretch, which no range can
tell from its reflection), and the final weight of the hypotheses that hold the node
within 1 m of the truth and of the mirror image.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np


def node_errors(truth, final) -> np.ndarray:  # noqa: ANN001
    """(N,) final error of every true node; inf for a node without an estimate."""
    ids = list(final.node_ids)
    return np.array([np.linalg.norm(final.node_xy[ids.index(i)] - truth.node_xy[i])
                     if i in ids else np.inf for i in range(truth.node_xy.shape[0])])


def mirror_report(truth, stream, est, node: int) -> str:  # noqa: ANN001
    """The worst node of an ``mhekf`` run against its mirror image (module doc)."""
    from phalanx.events import ROVER

    ranged = ((stream.range_member == ROVER) & (stream.range_other == node)) | (
        (stream.range_member == node) & (stream.range_other == ROVER))
    where = truth.rover_poses[np.unique(stream.range_step[ranged]), :2]
    centre = where.mean(axis=0)
    _, sv, vt = np.linalg.svd(where - centre, full_matrices=False)
    along = vt[0]
    rel = truth.node_xy[node] - centre
    mirror = centre + 2.0 * (rel @ along) * along - rel
    col = est.column(node)
    hyp = est.X[:, col:col + 2]
    w = est.weights()
    near_truth = w[np.linalg.norm(hyp - truth.node_xy[node], axis=1) < 1.0].sum()
    near_mirror = w[np.linalg.norm(hyp - mirror, axis=1) < 1.0].sum()
    best = hyp[int(np.argmax(w))]
    return (f"node {node}: estimate {np.linalg.norm(best - mirror):.2f} m from the mirror image "
            f"({np.linalg.norm(truth.node_xy[node] - mirror):.1f} m from the truth); ranging "
            f"positions {sv[-1] / np.sqrt(where.shape[0]):.2f} m off their line; weight near "
            f"the truth {near_truth:.2f}, near the mirror {near_mirror:.2f}, "
            f"{est.size} hypotheses")


def main() -> None:
    from phalanx.estimators import make_estimator_for
    from phalanx.experiments.generators import ambiguity
    from phalanx.simulation.run import estimator_seed, estimator_setup
    from phalanx.simulation.truth import simulate_truth

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case")
    parser.add_argument("--estimators", default="ekf,mhekf,rbpf")
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--seed0", type=int, default=1000)
    parser.add_argument("--options", default="{}", help="JSON: {estimator: {option: value}}")
    parser.add_argument("--mirror", action="store_true",
                        help="mhekf runs above 1 m: the worst node against its mirror image")
    args = parser.parse_args()
    names = args.estimators.split(",")
    options = json.loads(args.options)
    print(f"# case {args.case}, runs {args.seed0}..{args.seed0 + args.runs - 1}, options "
          f"{options}, load average {os.getloadavg()[0]:.1f}")
    rmse: dict[str, list[float]] = {n: [] for n in names}
    for i in range(args.runs):
        rng = np.random.default_rng(args.seed0 + i)
        scenario = ambiguity({"case": args.case, "n_nodes": 5, "n_blind": 2}, rng)
        truth, stream = simulate_truth(scenario, rng)
        seed = estimator_seed(rng)
        row = []
        for name in names:
            setup = replace(estimator_setup(scenario, truth, seed),
                            options=options.get(name, {}))
            start = time.perf_counter()
            est = make_estimator_for(name, setup, stream)
            out = est.run(stream)
            err = node_errors(truth, out.final)
            rmse[name].append(float(np.sqrt(np.mean(err**2))))
            row.append(f"{name} {rmse[name][-1]:8.3f} m (worst node {int(np.argmax(err))}: "
                       f"{err.max():.2f} m, {time.perf_counter() - start:.1f} s)")
            if args.mirror and name == "mhekf" and rmse[name][-1] > 1.0:
                row.append(mirror_report(truth, stream, est, int(np.argmax(err))))
        print(f"run {args.seed0 + i}: " + " | ".join(row), flush=True)
    for name in names:
        r = np.array(rmse[name])
        print(f"{name}: median {np.median(r):.3f} m, above 1 m {100 * np.mean(r > 1.0):.1f} %, "
              f"worst {r.max():.2f} m")


if __name__ == "__main__":
    main()
