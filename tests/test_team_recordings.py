"""Team recordings: the default odometry-noise choice (innovations, not the file's figure,
when they reject it) and the held-out-style variants of a team recording (a robot dropped,
a later start, fewer ranges)."""

from __future__ import annotations

import numpy as np
import pytest
from test_team import TIERS, needs_tiers

from phalanx.datasets.team import (
    drop_robot,
    evaluate_team,
    team_later_start,
    team_variants,
    thin_ranges,
)


@pytest.fixture(scope="module")
def tiers():
    from phalanx.io.pyfg import read_pyfg

    return read_pyfg(TIERS)


@pytest.fixture(scope="module")
def honest(tmp_path_factory):
    """A simulated two-rover team exported as pyfg: its stated noise is the truth's."""
    from phalanx.cli import main
    from phalanx.io.pyfg import read_pyfg

    out = tmp_path_factory.mktemp("honest") / "team.pyfg"
    assert main(["export", "team", "--seed", "1", "--out", str(out)]) == 0
    return read_pyfg(out)


def test_matched_noise_keeps_a_stated_noise_the_innovations_accept(honest):
    """With the truth's noise stated, the default keeps it: the same run as ``"stated"``.
    (Always taking the factor whose NIS/dof is closest to 1 picked 1/8 on this file, NIS/dof
    1.00 against 0.98, and doubled the path error: 0.35 / 0.27 m against 0.14 / 0.12 m.)"""
    ev = evaluate_team(honest, "ekf", alone=False)
    stated = evaluate_team(honest, "ekf", alone=False, odometry_noise="stated")
    assert ev.noise_factor == 1.0 and len(ev.noise_nis_per_dof) == 13
    # the NIS hardly moves with the factor here (0.94-1.02 over 16 to 1/256)
    assert max(ev.noise_nis_per_dof) < 1.05 and min(ev.noise_nis_per_dof) > 0.9
    for a, b in zip(ev.rovers, stated.rovers, strict=True):
        assert a.path_rmse_m == b.path_rmse_m
    assert max(r.path_rmse_m for r in ev.rovers) < 0.15  # measured 0.135 / 0.123 m


@needs_tiers
def test_matched_factor_for_the_estimator_comes_from_the_ekf(tiers):
    """The factor is picked with the EKF's innovations for any estimator (the UKF here),
    and options the EKF does not take (none here besides the shared ones) are left out."""
    ev = evaluate_team(thin_ranges(tiers, 8), "ukf", alone=False)
    ekf = evaluate_team(thin_ranges(tiers, 8), "ekf", alone=False)
    assert ev.noise_factor == ekf.noise_factor < 1
    assert ev.noise_nis_per_dof == ekf.noise_nis_per_dof


@needs_tiers
def test_drop_robot_keeps_the_others_data(tiers):
    """Dropping robot B: three robots with their own poses, truth and odometry unchanged,
    every range without B kept (members renumbered), none with B."""
    v = drop_robot(tiers, 1)
    assert v.robots == ("A", "C", "D") and v.n_rovers == 3
    for new, old in ((0, 0), (1, 2), (2, 3)):
        np.testing.assert_array_equal(v.rover_true_poses(new), tiers.rover_true_poses(old))
        np.testing.assert_array_equal(v.rover_dead_reckoning(new),
                                      tiers.rover_dead_reckoning(old))
    without_b = (tiers.range_from != -2) & (tiers.range_to != -2)
    assert v.n_ranges == int(without_b.sum())
    np.testing.assert_array_equal(v.range_m, tiers.range_m[without_b])
    assert set(np.unique(np.concatenate([v.range_from, v.range_to]))) == {-3, -2, -1, 0}
    # each range is at the step of the same poses: the truth there gives the same distance
    old_steps, new_steps = tiers.range_steps()[without_b], v.range_steps()

    def dist(rec, steps, a, b):
        p = [rec.team_true_poses[steps, -1 - m, :2] if m < 0 else rec.beacon_xy[[m] * len(
            steps)] for m in (a, b)]
        return np.linalg.norm(p[0] - p[1], axis=1)

    for a, b in ((-1, 0), (-1, -2), (-2, -3)):  # A-L0, A-C, C-D in the new numbering
        old_a, old_b = (a if a >= -1 else a - 1), (b if b >= -1 else b - 1)
        sel = (v.range_from == a) & (v.range_to == b)
        assert sel.any()
        old_sel = (tiers.range_from[without_b] == old_a) & (tiers.range_to[without_b] == old_b)
        np.testing.assert_array_equal(dist(v, new_steps[sel], a, b),
                                      dist(tiers, old_steps[old_sel], old_a, old_b))
    with pytest.raises(Exception, match="at least two must stay"):
        drop_robot(drop_robot(v, 0), 0)


@needs_tiers
def test_later_start_starts_every_robot_at_its_true_pose(tiers):
    v = team_later_start(tiers, 30.0)
    assert v.times_s[0] >= tiers.times_s[0] + 30.0
    for r in range(4):
        np.testing.assert_array_equal(v.rover_true_poses(r)[0], v.start_poses[r])
        np.testing.assert_array_equal(v.rover_true_poses(r)[-1], tiers.rover_true_poses(r)[-1])
    assert v.n_ranges == int(np.sum(tiers.range_steps() >= tiers.n_steps - v.n_steps))
    assert v.range_steps().min() >= 0


@needs_tiers
def test_default_meets_the_goal_on_tiers_variants(tiers):
    """The default evaluation on held-out-style variants of TIERS (not the ones the default
    was written for): with any one robot dropped, or every 2nd / 4th range only, every
    robot's joint path beats its dead reckoning and the same estimator on that robot alone
    (seed 0; measured margins: the closest, robot D without robot A, 0.044 m against its
    0.048 m dead reckoning). The later starts do not (see docs/team.md)."""
    names = []
    for v in team_variants(tiers):
        if "@" in v.name:
            continue
        names.append(v.name)
        ev = evaluate_team(v, "ekf")
        for r in ev.rovers:
            assert r.path_rmse_m < r.dead_reckoning_rmse_m, (v.name, r.name)
            assert r.path_rmse_m < r.alone_path_rmse_m, (v.name, r.name)
        assert ev.noise_factor < 1
    assert names == ["tiers-A", "tiers-B", "tiers-C", "tiers-D", "tiers/ranges2",
                     "tiers/ranges4"]


def test_variants_refuse_what_they_cannot_make(honest):
    with pytest.raises(Exception, match="at least two must stay"):
        drop_robot(honest, 0)
    with pytest.raises(Exception, match="outside the recording"):
        team_later_start(honest, 1e6)
    with pytest.raises(Exception, match="every must be 1 or more"):
        thin_ranges(honest, 0)
    same = thin_ranges(honest, 1)
    np.testing.assert_array_equal(same.range_m, honest.range_m)
    np.testing.assert_array_equal(same.range_steps(), honest.range_steps())
    half = thin_ranges(honest, 2)
    np.testing.assert_array_equal(half.range_m, honest.range_m[::2])
    np.testing.assert_array_equal(half.range_steps(), honest.range_steps()[::2])


@needs_tiers
def test_smoother_relinearizes_at_a_fraction_of_the_ranges(tiers, honest):
    """A team recording's ranges set the smoother's position relinearization threshold:
    5 % of the median range where that is below the 1 m default (TIERS: 4.9 m, 0.25 m);
    not for a recording of outdoor ranges (the simulated team: 20 m), not for the EKF, and
    never over the user's own value."""
    from phalanx.datasets.team import _relinearization

    assert _relinearization(tiers, "isam2", {}) == {
        "relinearize_position_m": pytest.approx(0.05 * float(np.median(tiers.range_m)))}
    assert 0.24 < _relinearization(tiers, "isam2", {})["relinearize_position_m"] < 0.25
    assert _relinearization(honest, "isam2", {}) == {}
    assert _relinearization(tiers, "ekf", {}) == {}
    assert _relinearization(tiers, "isam2", {"relinearize_position_m": 2.0}) == {
        "relinearize_position_m": 2.0}


@pytest.mark.heavy
@needs_tiers
@pytest.mark.parametrize("seed", [1, 3])
def test_tiers_joint_isam2_beats_dead_reckoning_on_other_seeds(tiers, seed):
    """With the relinearization threshold from the ranges the joint isam2 meets the goal on
    the seeds where the 1 m default did not (seed 1: robot D 0.057 m, seed 3: A 0.099 m and
    D 0.078 m against 0.072 / 0.048 m; now at most 0.048 / 0.044 m, measured)."""
    ev = evaluate_team(tiers, "isam2", seed=seed, alone=False)
    bound = {"A": 0.052, "B": 0.031, "C": 0.042, "D": 0.047}
    for r in ev.rovers:
        assert r.path_rmse_m < min(bound[r.name], r.dead_reckoning_rmse_m), r.name
