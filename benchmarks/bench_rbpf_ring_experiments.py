"""Experiments on mhekf's rings in unknown mode on the Plaza 2 variants (issue 11, the whole
solution rotated about the start): variants of the ring initialisation that the library
does not carry, patched into the bank in this process only, each counted against the
online goal (1 m beacon / 1.5 m path RMSE) on the 13 variants of
``benchmarks/bench_plaza_variants.py``. Documented in docs/benchmarks.md ("Plaza 2 and its
held-out-style variants"); none beat the default by more than the spread of the ring
grid's luck (``--grid-offset``), so none is in the library.

    python benchmarks/bench_rbpf_ring_experiments.py                      # the default
    python benchmarks/bench_rbpf_ring_experiments.py --grid-offset 0.5    # grid turned
    python benchmarks/bench_rbpf_ring_experiments.py --window 20 --spread 5 --gn 5
    python benchmarks/bench_rbpf_ring_experiments.py --iterations 3      # IEKF bank

* ``--grid-offset F``: every ring's modes turned by ``F`` times their spacing (the default
  grid starts at the rover's heading, an arbitrary choice): how much of a count is the
  grid's luck.
* ``--window W --spread D --gn K``: a ring from rover ranges opens only once ``W`` rover
  ranges to the node have been seen from positions spreading at least ``D`` m (largest
  std), those ranges spent on the initialisation (refused by the filter, as the delayed
  initialisation's); each mode is then refined by ``K`` Gauss-Newton iterations over them
  (node position only, the rover positions of the best hypothesis when each range came) and
  placed from the current rover pose at its refined range and azimuth (the launch
  augmentation, the ring's variances).
* ``--iterations N``: every hypothesis' range update iterated ``N`` times (the EKF's
  ``ekf_iterated_update_group``: Gauss-Newton at each range, so each mode is refined as
  the ranges come), the weights from the first pass.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from bench_plaza import PLAZA
from bench_plaza_variants import variants

from phalanx.datasets import load_cmu
from phalanx.datasets.evaluate import evaluate_recording
from phalanx.estimators import _ekf_kernels as kern
from phalanx.estimators import _gaussian_sum
from phalanx.estimators import mhekf as bank_module
from phalanx.events import ROVER


def turn_grid(offset: float) -> None:
    """Every ring's modes turned by ``offset`` times their spacing."""
    ring = _gaussian_sum.ring_modes

    def turned(radius_m: float, spacing_m: float, max_modes: int) -> _gaussian_sum.ModeSet:
        r = ring(radius_m, spacing_m, max_modes)
        return _gaussian_sum.ModeSet(r.azimuth_rad + offset * 2.0 * math.pi / r.size,
                                     r.log_weight, r.var_azimuth_rad2)

    bank_module.ring_modes = turned


def iterate_updates(iterations: int) -> None:
    """Each hypothesis' update iterated (the EKF's kernel); weights from the first pass."""
    plain = bank_module._bank_update

    def iterated(X, P, h, n, col_a, col_b, z, var, gate, huber, tukey, cal, nu2_cap,  # noqa: N803
                 x_lin, p, out, XF, first_col, z_col, *lifted):  # noqa: N803
        X0, P0 = X.copy(), P.copy()  # noqa: N806
        plain(X, P, h, n, col_a, col_b, z, var, gate, huber, tukey, cal, nu2_cap, x_lin, p,
              out, XF, first_col, z_col, *lifted)
        cap = X.shape[1]
        scratch = (np.empty(cap), np.empty((cap, cap)))
        terrain = (lifted + (None, None, None))[:3]
        for i in range(h):
            X[i], P[i] = X0[i], P0[i]
            kern.ekf_iterated_update_group(
                X[i], P[i], n, col_a, col_b, z, var, gate, huber, tukey, cal, iterations,
                x_lin, p, *scratch, *terrain, None if XF is None else XF[i], first_col, z_col)

    bank_module._bank_update = iterated


def refine_rings(window: int, spread_m: float, gn_iterations: int) -> None:
    """Rings from rover ranges wait for a window and refine each mode (module doc)."""
    cls = bank_module.MultiHypothesisEkf
    append = cls._append_modes

    def initialize_pending(self, event):
        others = np.asarray(event.others)
        keep = np.ones(others.shape[0], dtype=bool)
        seen = self.__dict__.setdefault("_window", {})
        best = int(np.argmax(self.logw))
        for i, other in enumerate(others.tolist()):
            node = other if event.member == ROVER else event.member
            partner = event.member if event.member != ROVER else other
            if node not in self.pending and partner not in self.pending:
                continue
            keep[i] = False
            if ROVER in (event.member, other) and node in self.pending:
                rows = seen.setdefault(node, [])
                rows.append((self.X[best, :2].copy(), float(event.range_m[i])))
                pts = np.array([a for a, _ in rows])
                std = math.sqrt(np.linalg.eigvalsh(np.cov(pts.T))[-1]) if len(rows) > 2 else 0.0
                if len(rows) >= window and std >= spread_m and \
                        self._ring_fits(float(event.range_m[i])):
                    self._refine = (pts, np.array([z for _, z in rows]))
                    self._add_ring(node, float(event.range_m[i]), event.sigma_m**2)
                    self._refine = None
                    del seen[node]
                    self.stats.used += 1
                    continue
            self.ranges_before_init += 1
            self.stats.rejected += 1
        return keep

    def append_modes(self, src, mode, modes, range_m, var_range, launch=None, rover=0):
        window_fit = getattr(self, "_refine", None)
        if window_fit is None or launch is not None or self.width != 2:
            return append(self, src, mode, modes, range_m, var_range, launch, rover)
        pts, z = window_fit
        X = self.X[src].copy()  # noqa: N806
        P = self.P[src].copy()  # noqa: N806
        for r in range(src.size):
            pose = X[r, :3]
            bearing = pose[2] + modes.azimuth_rad[mode[r]]
            node = pose[:2] + range_m * np.array([math.cos(bearing), math.sin(bearing)])
            for _ in range(gn_iterations):
                d = node - pts
                dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
                jac = d / dist[:, None]
                node = node + np.linalg.solve(jac.T @ jac + 1e-6 * np.eye(2),
                                              jac.T @ (z - dist))
            d = node - pose[:2]
            kern.ekf_add_launched(X[r], P[r], self.n, 0, float(np.hypot(*d)),
                                  float(math.atan2(d[1], d[0]) - pose[2]), var_range,
                                  modes.var_azimuth_rad2, self._full)
        self.X, self.P = X, P
        if self.XF is not None:
            self.XF = np.ascontiguousarray(self.XF[src])
            self.XF[:, self.n:self.n + 2] = X[:, self.n:self.n + 2]
        self.n += 2
        self.n_splits += 1

    cls._initialize_pending = initialize_pending
    cls._append_modes = append_modes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid-offset", type=float, default=0.0)
    parser.add_argument("--window", type=int, default=1)
    parser.add_argument("--spread", type=float, default=0.0)
    parser.add_argument("--gn", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--estimators", default="mhekf")
    args = parser.parse_args()
    if args.grid_offset:
        turn_grid(args.grid_offset)
    if args.iterations > 1:
        iterate_updates(args.iterations)
    if args.window > 1 or args.gn:
        refine_rings(args.window, args.spread, args.gn)
    rec = load_cmu(PLAZA)
    print(f"# {vars(args)}, load average {os.getloadavg()[0]:.1f}")
    for name in args.estimators.split(","):
        within = 0
        for variant, recording in variants(rec).items():
            cpu = time.process_time()
            res = evaluate_recording(recording, name, "unknown")
            ok = res.beacon_rmse_m <= 1.0 and res.path_rmse_m <= 1.5
            within += ok
            print(f"{name} {variant}: {res.beacon_rmse_m:.2f} / {res.path_rmse_m:.2f} m, "
                  f"{math.degrees(res.alignment_rotation_rad):+.1f} deg{' *' if ok else ''}"
                  f" ({time.process_time() - cpu:.1f} s)", flush=True)
        print(f"{name}: within the online goal on {within} of 13", flush=True)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
