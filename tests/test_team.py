"""A team of rovers: the multi-robot pyfg reader (TIERS), rover ids in the event stream, the
joint EKF (a team of one is the single rover; a passive second rover changes nothing; rover
order changes nothing but labels)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from phalanx.datasets import to_stream
from phalanx.estimators import make_estimator
from phalanx.events import EventStream, rover_member

TIERS = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiers" / "tiers.pyfg"
if not TIERS.exists():
    TIERS = Path("/work/shared/data/tiers/tiers.pyfg")

needs_tiers = pytest.mark.skipif(not TIERS.exists(), reason=f"TIERS recording not at {TIERS}")


@pytest.fixture(scope="module")
def tiers():
    from phalanx.io.pyfg import read_pyfg

    return read_pyfg(TIERS)


@needs_tiers
def test_tiers_reader_counts_and_repeated_timestamps(tiers):
    """Four robots of 2442 poses each, one landmark, every range kept; poses that repeat
    their predecessor's time (20, 2, 22, 22 of them) merge into that step, every other pose
    is a step of its own with its own dt."""
    assert tiers.robots == ("A", "B", "C", "D") and tiers.n_rovers == 4
    assert tiers.n_ranges == 7789 and tiers.beacon_ids.tolist() == [0]
    raw = {}
    for line in TIERS.read_text().splitlines():
        tok = line.split()
        if tok[0] == "VERTEX_SE2":
            raw.setdefault(tok[2][0], []).append((float(tok[1]), *map(float, tok[3:6])))
    repeats = {"A": 20, "B": 2, "C": 22, "D": 22}
    assert tiers.n_steps == sum(2441 - n for n in repeats.values())
    assert np.all(tiers.odometry[:, 1] > 0) and np.all(np.diff(tiers.times_s) >= 0)
    for r, letter in enumerate(tiers.robots):
        table = np.array(raw[letter])
        assert table.shape[0] == 2442
        assert int(np.sum(np.diff(table[:, 0]) == 0)) == repeats[letter]
        steps = tiers.rover_steps(r)
        assert steps.shape == (2442 - repeats[letter],)
        # each step ends at the last pose of its time: its truth and time are that pose's
        last = np.concatenate([np.flatnonzero(np.diff(table[:, 0]) > 0), [table.shape[0] - 1]])
        np.testing.assert_array_equal(tiers.rover_true_poses(r)[1:], table[last[1:], 1:])
        own = tiers.odometry[tiers.rovers_of_steps == r]
        np.testing.assert_array_equal(own[:, 0], table[last[1:], 0])
        np.testing.assert_allclose(own[:, 1], np.diff(table[last, 0]))
    stream = to_stream(tiers, "unknown")
    members = np.concatenate([stream.range_member, stream.range_other])
    assert stream.n_rovers == 4 and set(np.unique(members)) == {-4, -3, -2, -1, 0}
    robot_robot = int(np.sum(stream.range_other < 0))
    assert robot_robot == 1310 + 770 + 764 + 703 + 599 + 567
    # each range is applied at a step where both ends' true positions fit it (UWB noise 4 cm)
    truth = tiers.team_true_poses

    def position(member, step):
        return truth[step, -1 - member, :2] if member < 0 else tiers.beacon_xy[member]

    res = [z - np.linalg.norm(position(a, k) - position(b, k)) for k, a, b, z in
           zip(stream.range_step, stream.range_member, stream.range_other, stream.range_m,
               strict=True)]
    assert abs(np.mean(res)) < 0.005 and np.std(res) < 0.045


def _single_run():
    import phalanx

    return phalanx.simulate(phalanx.load_scenario("anchored"), seed=5)


def _with_passive_rover(stream: EventStream) -> EventStream:
    """The same stream as a team of two whose second rover never moves and never ranges."""
    return replace(stream, n_rovers=2)


@pytest.mark.parametrize("options", [{}, {"calibrate_range": True, "gyro_bias_state": True}])
def test_passive_second_rover_changes_nothing(options):
    """Two rovers whose second never moves and never ranges give exactly the numbers of the
    first rover alone (compiled and event-by-event loops)."""
    from phalanx.simulation.run import estimator_setup

    run = _single_run()
    setup = replace(estimator_setup(run.scenario, run.truth), options=options)
    team_setup = replace(setup, initial_pose=np.array([setup.initial_pose, [5.0, 5.0, 1.0]]),
                         initial_cov=np.zeros((6, 6)))
    for iterations in (1, 2):
        opts = options | {"iterations": iterations}
        ref = make_estimator("ekf", replace(setup, options=opts)).run(run.stream)
        team = make_estimator("ekf", replace(team_setup, options=opts)).run(
            _with_passive_rover(run.stream))
        np.testing.assert_array_equal(team.rover_pose, ref.rover_pose)
        np.testing.assert_array_equal(team.team_pose[:, 0], ref.rover_pose)
        np.testing.assert_array_equal(team.final.node_xy, ref.final.node_xy)
        np.testing.assert_array_equal(team.final.map_cov, ref.final.map_cov)
        np.testing.assert_array_equal(team.nis, ref.nis)
        assert np.all(team.team_pose[:, 1] == [5.0, 5.0, 1.0])


def test_single_rover_estimator_refuses_a_team():
    """An estimator without team support says so instead of mixing rovers up."""
    from phalanx.errors import ConfigError
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.simulation.run import estimator_setup

    run = _single_run()
    setup = estimator_setup(run.scenario, run.truth)
    # a stand-in, so that the check does not depend on which registered estimators handle teams
    one_rover = type("OneRover", (ExtendedKalmanFilter,), {"name": "one_rover",
                                                           "supports_team": False})
    with pytest.raises(ConfigError, match="'one_rover' handles one rover"):
        one_rover(setup).run(_with_passive_rover(run.stream))
    with pytest.raises(ConfigError, match="2 rovers but the estimator setup 1"):
        make_estimator("ekf", setup).run(_with_passive_rover(run.stream))


def _tiers_head(path: Path, out: Path, poses: int, rename: dict[str, str]) -> Path:
    """The first ``poses`` poses of each TIERS robot (and their edges and ranges), robots
    renamed by ``rename``."""
    keep = []
    for line in path.read_text().splitlines():
        tok = line.split()
        names = tok[2:4] if tok[0] in ("EDGE_SE2", "EDGE_RANGE") else tok[2:3]
        if tok[0] == "VERTEX_XY":
            names = []
        if any(n[0] != "L" and int(n[1:]) >= 100 + poses for n in names):
            continue
        for i in (2, 3):
            if i < len(tok) and tok[i][0] in rename:
                tok[i] = rename[tok[i][0]] + tok[i][1:]
        keep.append(" ".join(tok))
    out.write_text("\n".join(keep) + "\n")
    return out


def _joint(rec, estimator="ekf"):
    from phalanx.datasets.evaluate import real_data_setup

    setup = real_data_setup(rec, odometry_scale="inflate")
    assert setup.n_rovers == 4 and setup.initial_cov.shape == (12, 12)
    return make_estimator(estimator, setup).run(to_stream(rec, "deployed",
                                                          rng=np.random.default_rng(0)))


@needs_tiers
@pytest.mark.parametrize(("estimator", "atol"), [("ekf", 1e-9), ("isam2", 1e-6)])
def test_swapping_rovers_changes_only_labels(tmp_path, estimator, atol):
    """Robots A and C swapped in the file: every rover's estimate and the map are the same,
    under the swapped labels (to rounding: simultaneous steps run in another order; the
    joint iSAM2 to its solver's rounding: another elimination order)."""
    from phalanx.io.pyfg import read_pyfg

    poses = 400 if estimator == "ekf" else 300
    a = read_pyfg(_tiers_head(TIERS, tmp_path / "a.pyfg", poses, {}))
    b = read_pyfg(_tiers_head(TIERS, tmp_path / "b.pyfg", poses, {"A": "C", "C": "A"}))
    out_a, out_b = _joint(a, estimator), _joint(b, estimator)
    perm = [2, 1, 0, 3]
    for r in range(4):
        np.testing.assert_allclose(
            out_a.team_pose[a.rover_steps(r), r],
            out_b.team_pose[b.rover_steps(perm[r]), perm[r]], atol=atol)
    np.testing.assert_allclose(out_a.final.node_xy, out_b.final.node_xy, atol=atol)
    assert rover_member(2) == -3


@needs_tiers
def test_evaluate_tiers_joint_beats_dead_reckoning_and_alone(tmp_path, capsys):
    """``phalanx evaluate tiers.pyfg`` with the defaults: per-robot path RMSE, landmark RMSE,
    dead reckoning and each robot alone; the innovations reject the file's stated odometry
    noise (NIS/dof 0.55) and the matched factor (1/128) makes every robot's joint path beat
    both its dead reckoning and the same estimator on that robot alone (the issue's goal)."""
    import json

    from phalanx.cli import main

    out = tmp_path / "tiers"
    assert main(["evaluate", str(TIERS), "--out", str(out), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "team of 4: A, B, C, D" in text and "landmark RMSE" in text
    assert "odometry noise  matched: factor 1/128" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_rovers"] == 4 and summary["n_ranges_used"] == 7789
    assert summary["noise_factor"] == 2.0**-7
    assert 0.5 < summary["noise_nis_per_dof"]["1"] < 0.6
    # measured 0.041 / 0.027 / 0.032 / 0.028 m (dead reckoning 0.072 / 0.078 / 0.139 /
    # 0.048 m; stated noise 0.173 / 0.093 / 0.153 / 0.207 m)
    bound = {"A": 0.046, "B": 0.031, "C": 0.037, "D": 0.032}
    for name, r in summary["rovers"].items():
        assert r["path_rmse_m"] < min(bound[name], r["dead_reckoning_rmse_m"]), name
        assert r["path_rmse_m"] < r["alone_path_rmse_m"], name
    assert summary["beacon_rmse_m"] < 0.01  # measured 0.004 m


@needs_tiers
def test_range_scale_pinned_without_two_surveyed_beacons(tiers):
    """The range scale needs a length reference besides the odometry: with TIERS' single
    landmark the real-data range calibration keeps only the bias (the scale pinned), with
    two surveyed beacons it estimates both, and a user's own ``sigma_range_scale`` wins."""
    from phalanx.datasets.team import PINNED_RANGE_SCALE, _scale_reference

    pinned = _scale_reference(tiers, "isam2", {}, robust=True)
    assert pinned == {"sigma_range_scale": PINNED_RANGE_SCALE}
    assert _scale_reference(tiers, "isam2", {"sigma_range_scale": 0.05}, True) == {
        "sigma_range_scale": 0.05}
    assert _scale_reference(tiers, "ekf", {}, robust=False) == {}
    two = replace(tiers, beacon_ids=np.array([0, 1]),
                  beacon_xy=np.vstack([tiers.beacon_xy, [[3.0, 4.0]]]))
    assert _scale_reference(two, "ekf", {}, robust=True) == {}
    unsurveyed = replace(two, beacon_xy=np.array([tiers.beacon_xy[0], [np.nan, np.nan]]))
    assert _scale_reference(unsurveyed, "ekf", {}, robust=True) == pinned


@needs_tiers
def test_unknown_mode_team_places_the_landmark_from_every_rover(tiers):
    """Unknown mode on a team: the landmark, of no given position, is multilaterated from
    the ranges of all four robots against each robot's own estimate and placed within 5 cm
    of its survey, and then every range is used; no robot alone, whose own positions spread
    too little (TIERS' arena is a few metres across), ever places it."""
    from phalanx.datasets import evaluate_recording
    from phalanx.datasets.recording import rover_alone
    from phalanx.datasets.team import evaluate_team

    init = {"min_spread_m": 1.5}
    ev = evaluate_team(tiers, "ekf", mode="unknown", alone=False, init_options=init,
                       odometry_noise="stated")
    assert ev.mode == "unknown" and ev.beacon_error_m[0] < 0.05
    assert ev.n_ranges_used == 7789 and list(ev.output.extras["initialized_at_s"]) == [0]
    alone = evaluate_recording(rover_alone(tiers, 3), "ekf", "unknown", init_options=init)
    assert np.isnan(alone.beacon_error_m[0]) and not alone.output.extras["initialized_at_s"]


# --- simulated teams -------------------------------------------------------------------------
def _team_scenario(rovers: int = 2, noise=None, team=None, nodes_per_rover: int = 2,
                   legs_m: float = 30.0):
    """A small team: rover ``r`` starts at (0, 12 r) and drives east then back north-west,
    launching ``nodes_per_rover`` nodes along its way (the first rover's first one an
    anchor)."""
    from phalanx.scenario.model import Scenario

    spec = []
    for r in range(rovers):
        y = 12.0 * r
        nodes = [{"launch_at_distance_m": legs_m * (i + 0.5) / nodes_per_rover, "range_m": 8.0,
                  "azimuth_deg": 90.0 if i % 2 else -90.0, "anchor": r == 0 and i == 0}
                 for i in range(nodes_per_rover)]
        spec.append({"start_xy_m": (0.0, y), "dt_s": 2.0, "speed_mps": 0.5,
                     "waypoints_m": [(legs_m, y), (legs_m, y + 8.0)], "nodes": nodes})
    doc = {"name": f"team{rovers}", "rovers": spec}
    if noise is not None:
        doc["noise"] = noise
    if team is not None:
        doc["team"] = team
    return Scenario.model_validate(doc)


def test_team_ranges_carry_each_radios_bias():
    """``sigma_radio_bias_m`` reaches a team's ranges (it was ignored): with every other
    noise off, a pair's ranges are off the true distance by one constant, the sum of its
    two radios' biases, which differs between pairs; off, every range is exact."""
    from phalanx._meta import make_rng
    from phalanx.simulation.team import simulate_team_truth

    def errors(noise):
        sc = _team_scenario(2, noise=noise, team={"sigma_rover_range_m": 0.0})
        truth, stream, _ = simulate_team_truth(sc, make_rng(4))
        pos = {rover_member(r): truth.team_poses[:, r, :2] for r in range(2)}
        pos |= {int(j): np.broadcast_to(truth.node_xy[j], truth.team_poses[:, 0, :2].shape)
                for j in range(truth.node_xy.shape[0])}
        err: dict[tuple[int, int], list[float]] = {}
        for k, a, b, z in zip(stream.range_step, stream.range_member, stream.range_other,
                              stream.range_m, strict=True):
            d = float(np.linalg.norm(pos[int(a)][k] - pos[int(b)][k]))
            err.setdefault((int(a), int(b)), []).append(float(z) - d)
        return err

    exact = errors(NOISE_FREE)
    assert max(abs(e) for v in exact.values() for e in v) < 1e-9
    biased = errors(NOISE_FREE | {"sigma_radio_bias_m": 0.5})
    offsets = np.array([np.mean(v) for v in biased.values()])
    assert max(np.ptp(v) for v in biased.values()) < 1e-9  # one constant per pair
    assert np.ptp(offsets) > 0.1 and np.abs(offsets).max() > 0.1


def test_rover_to_rover_range_update_matches_central_differences():
    """The compiled range update between two rovers' blocks is the EKF update with the
    Jacobian of ``||p_a - p_b||`` by central differences (state of two rovers, a node)."""
    from phalanx.estimators import _ekf_kernels as kern

    rng = np.random.default_rng(4)
    n = 10  # two motion blocks of 4 (pose, scale), one node
    x = rng.normal(0.0, 5.0, n)
    a_ = rng.normal(size=(n, n))
    P = a_ @ a_.T / n + 0.1 * np.eye(n)
    col_a, col_b, z, var = 4, 0, np.linalg.norm(x[4:6] - x[0:2]) + 0.3, 0.04

    def h(v):
        return np.linalg.norm(v[col_a:col_a + 2] - v[col_b:col_b + 2])

    H = np.array([(h(x + 1e-6 * e) - h(x - 1e-6 * e)) / 2e-6 for e in np.eye(n)])
    S = H @ P @ H + var
    K = P @ H / S
    x_ref = x + K * (z - h(x))
    IKH = np.eye(n) - np.outer(K, H)
    P_ref = IKH @ P @ IKH.T + var * np.outer(K, K)
    xk, Pk = x.copy(), P.copy()
    nis, dof, used, rejected = kern.ekf_update_group(
        xk, Pk, n, np.array([col_a]), np.array([col_b]), np.array([z]), var, np.inf, 0.0, 0.0,
        -1, np.empty(n), np.empty(n))
    assert (dof, used, rejected) == (1, 1, 0)
    assert nis == pytest.approx((z - h(x)) ** 2 / S, rel=1e-6)
    np.testing.assert_allclose(xk[[0, 1, 3, 4, 5, 6, 7, 8, 9]],
                               x_ref[[0, 1, 3, 4, 5, 6, 7, 8, 9]], atol=1e-7)
    np.testing.assert_allclose(Pk, P_ref, atol=1e-7)


NOISE_FREE = {"sigma_range_m": 0.0, "sigma_odometry_scale": 0.0, "sigma_speed_mps": 0.0,
              "gyro_drift_dph": 0.0, "gyro_arw_deg_per_sqrt_h": 0.0,
              "sigma_launch_range_fraction": 0.0, "sigma_launch_azimuth_deg": 0.0,
              "sigma_anchor_m": 0.0}


@pytest.mark.parametrize("rovers", [2, 3])
def test_noise_free_team_recovers_the_truth(rovers):
    """Every noise off, rover-to-rover ranges exact: each rover's joint estimate and every
    node equal the truth."""
    from phalanx.simulation.team import simulate_team

    sc = _team_scenario(rovers, noise=NOISE_FREE, team={"sigma_rover_range_m": 0.0})
    res = simulate_team(sc, seed=2)
    for r in range(rovers):
        steps = res.truth.rover_steps[r]
        np.testing.assert_allclose(res.output.rover_track(r)[0][steps],
                                   res.truth.rover_poses(r), atol=1e-9)
    np.testing.assert_allclose(res.output.final.node_xy,
                               res.truth.node_xy[list(res.output.final.node_ids)], atol=1e-9)
    assert res.metrics.n_rover_ranges > 0 and res.stream.n_rovers == rovers


def test_team_nees_within_chi_square_bounds():
    """Over 200 seeded runs of a small two-rover team ranging each other, the mean NEES of
    each rover's final pose (3 dof) and of the map (non-anchor nodes) lie
    inside their two-sided 99 % chi-square intervals."""
    from team_checks import assert_team_nees_in_bounds

    assert_team_nees_in_bounds(_team_scenario(2, legs_m=20.0), runs=200)


def test_team_pyfg_export_round_trips(tmp_path, capsys):
    """``phalanx export`` of a team scenario writes a multi-robot pyfg file; reading it back
    gives every rover's poses, odometry and start, the landmarks, and every range (robot-robot
    and robot-landmark) at the right poses."""
    import tomli_w

    from phalanx.cli import main
    from phalanx.io.pyfg import read_pyfg
    from phalanx.simulation.team import simulate_team

    sc = _team_scenario(3)
    doc = sc.model_dump(exclude_defaults=True)
    src = tmp_path / "team.toml"
    src.write_bytes(tomli_w.dumps(doc).encode())
    out = tmp_path / "team.pyfg"
    assert main(["export", str(src), "--seed", "3", "--out", str(out)]) == 0
    res = simulate_team(sc, seed=3)
    rec = read_pyfg(out)
    assert rec.robots == ("A", "B", "C") and rec.n_rovers == 3
    np.testing.assert_array_equal(rec.start_poses, res.truth.start_poses)
    np.testing.assert_array_equal(rec.beacon_xy, res.truth.node_xy[rec.beacon_ids])
    s = res.stream
    for r in range(3):
        np.testing.assert_array_equal(rec.rover_true_poses(r), res.truth.rover_poses(r))
        np.testing.assert_allclose(rec.odometry[rec.rovers_of_steps == r],
                                   s.odometry[s.odometry_rover == r], rtol=1e-12, atol=1e-12)
    back = to_stream(rec, "unknown")
    from team_checks import range_key

    assert range_key(back, [rec.rover_steps(r) for r in range(3)]) == range_key(
        s, res.truth.rover_steps)
    assert int(np.sum(back.range_other < 0)) == res.metrics.n_rover_ranges


def test_ukf_estimates_the_team_jointly():
    """The UKF carries every rover as well: on 30 seeded two-rover runs its pooled rover and
    node RMSE are within 25 % of the EKF's and its rover NEES is near 3 (3 dof)."""
    from phalanx.simulation.team import simulate_team

    sc = _team_scenario(2, legs_m=20.0)
    ekf, ukf = [], []
    for seed in range(30):
        for est, out in (("ekf", ekf), ("ukf", ukf)):
            m = simulate_team(sc, seed=seed, estimator=est).metrics
            out.append((m.pooled_rover_rmse_m, m.node_rmse_m, np.mean(m.rover_nees_mean)))
    e, u = np.median(ekf, axis=0), np.median(ukf, axis=0)
    assert np.all(np.abs(u[:2] / e[:2] - 1.0) < 0.25), (e, u)
    assert 2.0 < u[2] < 4.5


def test_team_crb_passive_rover_and_four_rover_efficiency():
    """The posterior CRB of a team: a second rover that never moves and never ranges leaves
    the single rover's bound unchanged; a 4-rover team's EKF node RMSE (RMS over 60 seeded
    runs) lies within 5 % below to 20 % above its bound (150 runs: 7 % above, see
    docs/benchmarks.md)."""
    from phalanx.metrics.crb import posterior_crb
    from phalanx.simulation.team import simulate_team

    run = _single_run()
    alone = posterior_crb(run.scenario.noise, run.truth, run.stream)
    team = _with_passive_rover(run.stream)
    # a team truth with the same first rover and a second one standing at (5, 5)
    from phalanx.simulation.team import TeamTruth

    steps = np.arange(run.truth.rover_poses.shape[0])
    still = np.broadcast_to([5.0, 5.0, 1.0], run.truth.rover_poses.shape)
    truth = TeamTruth(run.truth.times_s, np.stack([run.truth.rover_poses, still], axis=1),
                      np.stack([run.truth.planned_poses, still], axis=1),
                      (steps, np.zeros(1, dtype=np.int64)), run.truth.node_xy,
                      np.zeros(run.truth.node_xy.shape[0], dtype=np.int64),
                      run.truth.anchor_steps, np.array([run.truth.rover_poses[0], still[0]]))
    both = posterior_crb(run.scenario.noise, truth, team)
    np.testing.assert_allclose(both.node_cov, alone.node_cov, rtol=1e-9, atol=1e-15)

    sc = _team_scenario(4)
    err2, bound2 = [], []
    for seed in range(60):
        res = simulate_team(sc, seed=seed)
        err2.append(res.metrics.node_rmse_m**2)
        bound2.append(posterior_crb(sc.noise, res.truth, res.stream).node_rmse_bound_m**2)
    ratio = math.sqrt(np.mean(err2) / np.mean(bound2))
    assert 0.95 < ratio < 1.2, ratio


def test_rover_alone_on_its_own_data_and_the_team_beats_it():
    """``rover_alone``: a team of one alone is the run itself (bit-identical); a rover of a
    three-rover team alone keeps only its own odometry, nodes and ranges; over 12 seeded
    runs every rover's median path RMSE in the joint EKF is below its median alone (the
    shared nodes and the rover-to-rover ranges help)."""
    from phalanx.simulation.run import make_rng
    from phalanx.simulation.team import (
        alone_rover_rmse,
        rover_alone,
        simulate_team_truth,
        team_metrics,
        team_setup,
    )

    sc1 = _team_scenario(1)
    truth, stream, told = simulate_team_truth(sc1, make_rng(3))
    setup = team_setup(sc1, truth, told)
    alone, one = rover_alone(stream, setup, 0)
    ref, got = make_estimator("ekf", setup).run(stream), make_estimator("ekf", one).run(alone)
    np.testing.assert_array_equal(got.rover_pose, ref.rover_pose)
    np.testing.assert_array_equal(got.final.map_cov, ref.final.map_cov)

    sc = _team_scenario(3, legs_m=20.0)
    joint, solo = [], []
    for seed in range(12):
        truth, stream, told = simulate_team_truth(sc, make_rng(seed))
        setup = team_setup(sc, truth, told)
        alone, one = rover_alone(stream, setup, 2)
        own = {int(n) for n in np.flatnonzero(truth.node_rover == 2)}
        assert alone.n_steps == truth.rover_steps[2].shape[0] - 1 and alone.n_rovers == 1
        assert set(alone.node_ids) == own
        members = np.concatenate([alone.range_member, alone.range_other])
        assert set(members[members >= 0].tolist()) <= own and members.min() == -1
        joint.append(team_metrics(truth, make_estimator("ekf", setup).run(stream)).rover_rmse_m)
        solo.append(alone_rover_rmse(truth, stream, setup, "ekf"))
    assert np.all(np.median(joint, axis=0) < np.median(solo, axis=0)), (joint, solo)


def _blind_team():
    """The three-rover test team with a blind drop by every rover: rover 1's first node
    knows its launch range only, rover 0's second and rover 2's second nothing."""
    from phalanx.scenario.model import Scenario

    doc = _team_scenario(3).model_dump(exclude_unset=True)
    doc["rovers"][1]["nodes"][0]["blind"] = "range_only"
    doc["rovers"][0]["nodes"][1]["blind"] = "unknown"
    doc["rovers"][2]["nodes"][1]["blind"] = "unknown"
    return _team_scenario(3), Scenario.model_validate(doc)


def test_blind_drops_in_a_team_are_placed_from_every_rovers_ranges():
    """Blind drops by any rover of a simulated team join without a prior (``NodePrior``
    naming the dropping rover; before, a team's ``blind`` was silently ignored) and the
    delayed initialization places them from the whole team's ranges. Over 12 seeds the
    joint EKF places every node in every run, the blind nodes within 0.25 m (measured
    worst 0.16 m), and the medians of node and rover RMSE stay within 30 % / 25 % of the
    same runs with the launches known (measured 1.02 / 1.10). The joint iSAM2 places them
    too (one seed)."""
    from phalanx.events import NodePrior
    from phalanx.simulation.team import simulate_team

    known, blind = _blind_team()
    rover, node = {"known": [], "blind": []}, {"known": [], "blind": []}
    for seed in range(12):
        for label, sc in (("known", known), ("blind", blind)):
            res = simulate_team(sc, seed=seed)
            rover[label].append(res.metrics.pooled_rover_rmse_m)
            node[label].append(res.metrics.node_rmse_m)
            assert sorted(res.output.final.node_ids) == list(range(6))
        priors = {(d.node, d.rover) for d in res.stream.deployments if isinstance(d, NodePrior)}
        assert priors == {(1, 0), (2, 1), (5, 2)}
        ids = list(res.output.final.node_ids)
        err = np.linalg.norm(res.output.final.node_xy - res.truth.node_xy[ids], axis=1)
        assert max(err[ids.index(n)] for n, _ in priors) < 0.25
    assert np.median(node["blind"]) < 1.3 * np.median(node["known"])
    assert np.median(rover["blind"]) < 1.25 * np.median(rover["known"])
    res = simulate_team(blind, seed=0, estimator="isam2")
    assert sorted(res.output.final.node_ids) == list(range(6))
    assert res.metrics.node_rmse_m < 0.1
