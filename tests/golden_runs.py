"""Golden runs: every built-in scenario through every estimator (and the option variants
that take other code paths), fingerprinted, so that a refactoring that must not change the
numbers (composition around the shared Gaussian state, the model functions in the
smoothers and the bound) is held to the values of the code before it to 1e-9.

``python tests/golden_runs.py [PATTERN ...]`` rewrites the cases matching the patterns
(``fnmatch``, e.g. ``'quick/*/batch'``) (all without an
argument) in ``tests/data/golden_runs.json``: do that only on purpose, after a change that
is meant to change the numbers, and say so in the commit. The drives are coarsened
(``dt_s = 5``) so that the whole set runs in about a minute.
"""

from __future__ import annotations

import fnmatch
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN = Path(__file__).parent / "data" / "golden_runs.json"

SOLO = ("anchored", "articulation", "baseline", "collinear", "dead_reckoning", "default",
        "flip")
ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "ekf": ("ekf", {}),
    "iekf": ("ekf", {"iterations": 3}),
    "ekf_calibrated": ("ekf", {"calibrate_range": True}),
    "ekf_robust": ("ekf", {"huber_k": 2.0, "gate_sigma": 4.0}),
    "ekf_thesis": ("ekf_thesis", {}),
    "ekf_fej": ("ekf_fej", {}),
    "ukf": ("ukf", {}),
    "ukf_linear": ("ukf", {"launch_augmentation": "linear", "calibrate_range": True}),
    "ekf_batch": ("ekf_batch", {"period_s": 400.0}),
    "isam2": ("isam2", {}),
    "batch": ("batch", {}),
    "mhekf": ("mhekf", {}),
    "rbpf": ("rbpf", {}),
    "rbpf_sampled": ("rbpf", {"pose": "sampled"}),
}
TEAM_ESTIMATORS = ("ekf", "ukf")
QUICK_DT_S = 5.0
SAMPLES = 12


def _scenario(name: str, options: dict[str, Any]) -> Any:
    from phalanx.scenario.loader import load_scenario

    sc = load_scenario(name)
    if sc.rover is not None:
        sc = sc.model_copy(update={"rover": sc.rover.model_copy(update={"dt_s": QUICK_DT_S})})
    if options:
        est = sc.estimator.model_copy(update={"options": {**sc.estimator.options, **options}})
        sc = sc.model_copy(update={"estimator": est})
    return sc


def _sampled(a: np.ndarray) -> list[float]:
    a = np.asarray(a, dtype=float)
    if a.shape[0] == 0:
        return []
    idx = np.unique(np.linspace(0, a.shape[0] - 1, SAMPLES).round().astype(int))
    return a[idx].ravel().tolist()


def fingerprint(output: Any) -> dict[str, Any]:
    """The numbers of one run that a refactoring must keep."""
    final = output.final
    out = {
        "rover_pose": _sampled(output.rover_pose),
        "rover_pose_sum": float(np.sum(output.rover_pose)),
        "rover_cov": _sampled(output.rover_cov.reshape(-1, 9)),
        "rover_cov_sum": float(np.sum(output.rover_cov)),
        "final_pose": np.asarray(final.rover_pose, dtype=float).tolist(),
        "final_pose_cov": np.asarray(final.rover_cov, dtype=float).ravel().tolist(),
        "node_xy": np.asarray(final.node_xy, dtype=float).ravel().tolist(),
        "map_cov_diag": np.diag(final.map_cov).tolist(),
        "map_cov_sum": float(np.sum(final.map_cov)),
        "nis_sum": float(np.sum(output.nis)),
        "nis_dof_sum": float(np.sum(output.nis_dof)),
        "used": int(output.n_ranges_used),
        "rejected": int(output.n_ranges_rejected),
        "extras": {k: float(v) for k, v in sorted(output.extras.items())
                   if isinstance(v, (int, float)) and not isinstance(v, bool)},
    }
    if output.team_pose is not None:
        out["team_pose_sum"] = float(np.sum(output.team_pose))
        out["team_cov_sum"] = float(np.sum(output.team_cov))
    return out


def cases() -> list[str]:
    """Case ids ``quick/scenario/estimator`` (and ``quick/scenario/crb``)."""
    out = [f"quick/{s}/{e}" for s in SOLO for e in ESTIMATORS]
    out += [f"quick/{s}/crb" for s in SOLO]
    out += [f"quick/team/{e}" for e in TEAM_ESTIMATORS] + ["quick/team/crb"]
    return out


def run_case(case: str) -> dict[str, Any]:
    """The fingerprint of one case id (a run that fails: its error class and message)."""
    from phalanx.errors import PhalanxError

    try:
        return _run_case(case)
    except (PhalanxError, RuntimeError) as exc:  # a failure is part of the behaviour kept
        return {"error": f"{type(exc).__name__}: {exc}"}


def _run_case(case: str) -> dict[str, Any]:
    from phalanx.metrics.crb import posterior_crb
    from phalanx.simulation.run import simulate
    from phalanx.simulation.team import simulate_team, simulate_team_truth

    _, scenario, what = case.split("/")
    if what == "crb":
        sc = _scenario(scenario, {})
        if scenario == "team":
            from phalanx._meta import make_rng

            truth, stream, _ = simulate_team_truth(sc, make_rng(0))
        else:
            res = simulate(sc, 0, "ekf")
            truth, stream = res.truth, res.stream
        crb = posterior_crb(sc.noise, truth, stream)
        return {"node_cov": crb.node_cov.ravel().tolist()}
    name, options = ESTIMATORS[what] if scenario != "team" else (what, {})
    sc = _scenario(scenario, options)
    if scenario == "team":
        return fingerprint(simulate_team(sc, 0, name).output)
    return fingerprint(simulate(sc, 0, name).output)


def compare(got: Any, want: Any, path: str = "", rtol: float = 1e-9, atol: float = 1e-9
            ) -> list[str]:
    """Differences between two fingerprints beyond ``atol + rtol |want|``."""
    if isinstance(want, str):
        return [] if got == want else [f"{path}: {got!r} != {want!r}"]
    if isinstance(want, dict):
        if set(got) != set(want):
            return [f"{path}: keys {sorted(got)} != {sorted(want)}"]
        return [d for k in want for d in compare(got[k], want[k], f"{path}.{k}", rtol, atol)]
    g, w = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    if g.shape != w.shape:
        return [f"{path}: shape {g.shape} != {w.shape}"]
    bad = ~(np.abs(g - w) <= atol + rtol * np.abs(w)) & ~(np.isnan(g) & np.isnan(w))
    if bad.any():
        i = int(np.flatnonzero(bad.ravel())[0])
        return [f"{path}[{i}]: {g.ravel()[i]!r} != {w.ravel()[i]!r} ({int(bad.sum())} entries)"]
    return []


def main(patterns: list[str]) -> None:
    data = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
    for case in cases():
        if not patterns or any(fnmatch.fnmatch(case, p) for p in patterns):
            print(case, flush=True)
            data[case] = run_case(case)
    lines = [f"{json.dumps(k)}: {json.dumps(data[k])}" for k in sorted(data)]
    GOLDEN.write_text("{\n" + ",\n".join(lines) + "\n}\n")  # one case a line: small diffs


if __name__ == "__main__":
    main(sys.argv[1:])
