"""An experiment on the crater's joint map NEES (docs/terrain.md "EKF divergence", the
map's consistency): the static node pairs' ranges withheld from the EKF while it runs and
applied once at the end, relinearized, as one iterated update of every pair's mean range.

    python benchmarks/bench_crater_pair_summary.py [--seeds 30] [--iterations 10]

Per crater seed: the thesis EKF (``ekf``; the first-estimate rows have nothing to do
without node-node ranges) runs on the stream without its node-node ranges; each pair's
ranges are summarized by their count ``n`` and mean, variance ``sigma^2 / n`` (exact for
independent Gaussian ranges of one fixed separation); at the end all pairs' means update
the filter's final state jointly, Gauss-Newton relinearized at each iterate (the iterated
EKF's measurement update, :func:`phalanx.models.ranging.lifted_range_jacobian` on the
map). Printed: the joint map NEES (16 dof, anchors included, as
``bench_crater_fej_rows.py``) after the update and before it (the rover's ranges only), the
node RMSE after (anchors excluded), the online rover's final and time-averaged NEES, the
runs that diverged (time-averaged rover NEES above 20) and the rover RMSE, as
``bench_crater_fej_rows.py --summary`` prints them for ``ekf_fej``; then the seeds whose
map NEES exceeds 40 or node RMSE 0.5 m.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np


def _pair_summaries(stream) -> dict[tuple[int, int], tuple[int, float, int]]:
    """Per node pair ``(a, b)``, ``a < b``: the count and mean of its ranges and the step of
    its first (for the antennas' known height offsets)."""
    pair = (stream.range_member >= 0) & (stream.range_other >= 0)
    out: dict[tuple[int, int], list] = {}
    for a, b, z, step in zip(stream.range_member[pair], stream.range_other[pair],
                             stream.range_m[pair], stream.range_step[pair], strict=True):
        entry = out.setdefault((int(min(a, b)), int(max(a, b))), [0, 0.0, int(step)])
        entry[0] += 1
        entry[1] += float(z)
    return {k: (n, total / n, step) for k, (n, total, step) in out.items()}


def _iterated_pair_update(x0, p0, cols_a, cols_b, z, var, dz, terrain, iterations):
    """The iterated EKF update of the state ``x0`` (n,), ``p0`` (n, n) with the ranges
    ``z`` (m,) between the nodes at columns ``cols_a``, ``cols_b`` (variances ``var``):
    ``x_(i+1) = x0 + K_i (z - h(x_i) - H_i (x0 - x_i))``; Joseph-form covariance at the
    last iterate. Returns the state, the covariance and the iterations taken."""
    from phalanx.models.ranging import lifted_range_jacobian

    m, n = z.shape[0], x0.shape[0]
    rows = np.arange(m)
    x, r = x0.copy(), np.diag(var)
    for it in range(1, iterations + 1):  # noqa: B007 (the count taken is returned)
        xy_a = np.stack([x[cols_a], x[cols_a + 1]], -1)
        xy_b = np.stack([x[cols_b], x[cols_b + 1]], -1)
        d, grad_a, grad_b = lifted_range_jacobian(xy_a, xy_b, dz, terrain)
        h = np.zeros((m, n))
        for c, g in ((cols_a, grad_a), (cols_b, grad_b)):
            h[rows, c] += g[:, 0]
            h[rows, c + 1] += g[:, 1]
        gain = np.linalg.solve(h @ p0 @ h.T + r, h @ p0).T
        new = x0 + gain @ (z - d - h @ (x0 - x))
        step, x = float(np.abs(new - x).max()), new
        if step < 1e-10:
            break
    keep = np.eye(n) - gain @ h
    return x, keep @ p0 @ keep.T + gain @ r @ gain.T, it


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--iterations", type=int, default=10)
    args = parser.parse_args()

    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.metrics.consistency import nees, pose_error
    from phalanx.metrics.errors import node_rmse, rover_rmse, sample_steps
    from phalanx.scenario import load_scenario
    from phalanx.simulation.run import estimator_seed, estimator_setup
    from phalanx.simulation.truth import simulate_truth

    base = load_scenario("crater")
    sc = base.model_copy(update={"estimator": base.estimator.model_copy(
        update={"name": "ekf", "options": {}})})
    rows = []
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)  # the draws of simulate(sc, seed)
        truth, stream = simulate_truth(sc, rng)
        setup = estimator_setup(sc, truth, estimator_seed(rng))
        rover_only = (stream.range_member < 0) | (stream.range_other < 0)
        fields = {f: getattr(stream, f)[rover_only] for f in
                  ("range_step", "range_member", "range_other", "range_t_s", "range_m")}
        if stream.range_sigma_m is not None:
            fields["range_sigma_m"] = stream.range_sigma_m[rover_only]
        ekf = ExtendedKalmanFilter(setup)
        out = ekf.run(replace(stream, **fields))
        st, ids = ekf.state, ekf.state.node_ids
        x, p = st.x[:st.n].copy(), st.P[:st.n, :st.n].copy()
        summaries = _pair_summaries(stream)
        iterations = 0
        if summaries:
            pairs = list(summaries)
            counts = np.array([summaries[k][0] for k in pairs], dtype=float)
            x, p, iterations = _iterated_pair_update(
                x, p, np.array([st.column(a) for a, _ in pairs]),
                np.array([st.column(b) for _, b in pairs]),
                np.array([summaries[k][1] for k in pairs]),
                stream.sigma_range_m**2 / counts,
                setup.range_offsets(np.array([summaries[k][2] for k in pairs]),
                                    np.array([a for a, _ in pairs]),
                                    np.array([b for _, b in pairs])),
                setup.terrain, args.iterations)
        cols = np.array([st.column(i) for i in ids])
        sel = np.stack([cols, cols + 1], -1).ravel()
        true = truth.node_xy[np.array(ids)]
        err = (true - np.stack([x[cols], x[cols + 1]], -1)).ravel()
        before = (true - out.final.node_xy).ravel()
        idx = sample_steps(truth.times_s.shape[0] - 1, sc.metrics.rover_samples)[1:]
        step_nees = nees(pose_error(truth.rover_poses[idx], out.rover_pose[idx]),
                         out.rover_cov[idx])
        nodes = truth.node_xy.copy()
        nodes[np.array(ids)] = np.stack([x[cols], x[cols + 1]], -1)
        rows.append((float(err @ np.linalg.solve(p[np.ix_(sel, sel)], err)),
                     float(before @ np.linalg.solve(out.final.map_cov, before)),
                     node_rmse(truth.node_xy, nodes, truth.anchorized),
                     float(step_nees[-1]), float(np.mean(step_nees)),
                     rover_rmse(truth.rover_poses[:, :2], out.rover_pose[:, :2],
                                sc.metrics.rover_samples), iterations))
    r = np.array(rows)

    def quartiles(v: np.ndarray) -> str:
        return "{1:.3g} [{0:.3g}, {2:.3g}]".format(*np.percentile(v, [25, 50, 75]))

    print(f"crater, ekf without node-node ranges + one iterated pair update at the end, "
          f"{args.seeds} seeds: joint map NEES ({err.size} dof) {quartiles(r[:, 0])}, mean "
          f"{r[:, 0].mean():.1f} (before the update {quartiles(r[:, 1])}); node RMSE "
          f"{quartiles(r[:, 2])} m; rover NEES final mean {r[:, 3].mean():.2f}, "
          f"time-averaged {r[:, 4].mean():.2f}; diverged {int(np.sum(r[:, 4] > 20.0))}/"
          f"{args.seeds}; rover RMSE {quartiles(r[:, 5])} m; iterations at most "
          f"{int(r[:, 6].max())}")
    for seed, row in enumerate(rows):
        if row[0] > 40.0 or row[2] > 0.5:
            print(f"  seed {seed}: map NEES {row[0]:.1f} (before {row[1]:.1f}), node RMSE "
                  f"{row[2]:.2f} m, {row[6]} iterations")


if __name__ == "__main__":
    main()
