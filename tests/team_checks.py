"""Checks shared by the team tests (tests/test_team*.py)."""

from __future__ import annotations

import numpy as np


def assert_team_nees_in_bounds(scenario, runs: int) -> None:
    """Over ``runs`` seeded runs of a two-rover ``scenario``, the mean NEES of each rover's
    final pose (3 dof) and of the map (non-anchor nodes) lie inside their two-sided 99 %
    chi-square intervals."""
    from scipy.stats import chi2

    from phalanx.metrics.consistency import nees, pose_error
    from phalanx.simulation.team import simulate_team

    rover_nees = np.zeros((runs, 2))
    map_nees, map_dof = np.zeros(runs), 0
    for seed in range(runs):
        res = simulate_team(scenario, seed=seed)
        for r in range(2):
            pose, cov = res.output.rover_track(r)
            true = res.truth.rover_poses(r)[-1]
            rover_nees[seed, r] = nees(pose_error(true, pose[-1]), cov[-1])
        map_nees[seed], map_dof = res.metrics.map_nees, res.metrics.map_nees_dof
    for dof, values in ((3, rover_nees[:, 0]), (3, rover_nees[:, 1]), (map_dof, map_nees)):
        lo, hi = chi2.ppf([0.005, 0.995], dof * runs) / runs
        assert lo <= values.mean() <= hi, (dof, values.mean(), lo, hi)


def range_key(stream, rover_steps) -> list[tuple]:
    """Every range of ``stream`` as its two ends (robot and its own pose index, or -1 and
    the landmark) and its value: the step a range attaches to may differ between a
    simulation and its pyfg file (the reader uses the later pose's step), the poses may
    not. ``rover_steps[r]``: the team steps of rover ``r``'s own poses."""
    def end(m, k):
        return (-1, int(m)) if m >= 0 else (
            int(-1 - m), int(np.searchsorted(rover_steps[-1 - m], k, side="right")) - 1)
    return sorted((*sorted([end(a, k), end(b, k)]), round(float(z), 12)) for k, a, b, z in
                  zip(stream.range_step, stream.range_member, stream.range_other,
                      stream.range_m, strict=True))
