"""A team on terrain: the team simulation on the map (ground odometry, landings on the
surface, 3-D ranges between antennas, the ground blocking rover-node, node-node and
rover-rover links), the team estimators with the map's heights, 3-D metrics per rover."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from phalanx.estimators import make_estimator
from phalanx.models.ranging import MemberHeights
from phalanx.scenario.model import Scenario
from phalanx.simulation.run import estimator_setup
from phalanx.simulation.team import simulate_team, simulate_team_truth, team_setup
from phalanx.simulation.truth import simulate_truth

NOISE_FREE = {"sigma_range_m": 0.0, "sigma_odometry_scale": 0.0, "sigma_speed_mps": 0.0,
              "gyro_drift_dph": 0.0, "gyro_arw_deg_per_sqrt_h": 0.0,
              "sigma_launch_range_fraction": 0.0, "sigma_launch_azimuth_deg": 0.0,
              "sigma_anchor_m": 0.0}
CRATER = {"kind": "crater", "seed": 3, "crater": {"centre_xy_m": [20.0, 6.0], "radius_m": 15.0,
                                                   "depth_m": 4.0, "rim_height_m": 1.5}}
"""A crater under the drives, deep enough that its rim blocks links (antennas 0.5 m)."""


def _rover(y: float, legs_m: float = 40.0, nodes: int = 3, anchor: bool = True,
           dt_s: float = 1.0) -> dict:
    """A rover starting at (0, y), east ``legs_m`` then 8 m north, launching ``nodes``
    nodes along its way to alternate sides (the first an anchor when ``anchor``)."""
    return {"start_xy_m": (0.0, y), "dt_s": dt_s, "speed_mps": 0.5,
            "waypoints_m": [(legs_m, y), (legs_m, y + 8.0)],
            "nodes": [{"launch_at_distance_m": legs_m * (i + 0.5) / nodes, "range_m": 8.0,
                       "azimuth_deg": 90.0 if i % 2 else -90.0, "anchor": anchor and i == 0}
                      for i in range(nodes)]}


def _team(rovers: list[dict], terrain=None, noise=None, team=None) -> Scenario:
    doc: dict = {"name": "team_terrain", "rovers": rovers, "terrain": terrain or CRATER}
    doc |= {k: v for k, v in (("noise", noise), ("team", team)) if v is not None}
    return Scenario.model_validate(doc)


def _single(rover: dict, **more) -> Scenario:
    drive = {k: v for k, v in rover.items() if k != "nodes"}
    return Scenario.model_validate({"name": "single_terrain", "rover": drive,
                                    "nodes": rover["nodes"], "terrain": CRATER, **more})


@pytest.mark.parametrize("blocked", ["drop", "nlos"])
def test_one_rover_team_on_terrain_is_the_single_rover_run(blocked):
    """A team of one on terrain draws the single rover's map, true drive, landings, anchor
    fixes and heights exactly, and ranges the same pairs at the same steps, their values
    equal when the range noise is off. (With range noise on the values differ: the single
    rover's simulation draws a bias and a scale error per radio before the range noise,
    which the team model does not have; the NLOS excess, drawn last, differs for the same
    reason.) The team estimators (team setup of one) on the single rover's stream give the
    single rover's numbers."""
    rover = _rover(0.0)
    terrain = CRATER | {"blocked": blocked}
    quiet = {"sigma_range_m": 0.0}
    one = _team([rover], terrain, noise=quiet)
    single = _single(rover, noise=quiet).model_copy(update={"terrain": one.terrain})
    ref, ref_stream = simulate_truth(single, np.random.default_rng(7))
    truth, stream, _ = simulate_team_truth(one, np.random.default_rng(7))
    np.testing.assert_array_equal(truth.terrain.heights_m, ref.terrain.heights_m)
    np.testing.assert_array_equal(truth.team_poses[:, 0], ref.rover_poses)
    np.testing.assert_array_equal(truth.node_xy, ref.node_xy)
    np.testing.assert_array_equal(truth.node_z_m, ref.node_z_m)
    np.testing.assert_array_equal(truth.rover_z_m[:, 0], ref.rover_z_m)
    np.testing.assert_array_equal(stream.odometry, ref_stream.odometry)
    assert stream.deployments == ref_stream.deployments
    for col in ("range_step", "range_member", "range_other"):
        np.testing.assert_array_equal(getattr(stream, col), getattr(ref_stream, col))
    if blocked == "drop":
        np.testing.assert_allclose(stream.range_m, ref_stream.range_m, rtol=0, atol=1e-12)
    else:  # the same links carry an excess of at least nlos_bias_m
        excess = np.abs(stream.range_m - ref_stream.range_m) > 0
        assert excess.any() and not excess.all()
    noisy = _single(rover).model_copy(update={"terrain": one.terrain})
    run_truth, run_stream = simulate_truth(noisy, np.random.default_rng(3))
    team_truth, _, told = simulate_team_truth(_team([rover], terrain), np.random.default_rng(3))
    told_setup = team_setup(_team([rover], terrain), team_truth, told)
    for name in ("ekf", "ukf"):
        ref_out = make_estimator(name, estimator_setup(noisy, run_truth)).run(run_stream)
        out = make_estimator(name, told_setup).run(run_stream)
        np.testing.assert_allclose(out.rover_pose, ref_out.rover_pose, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out.final.node_xy, ref_out.final.node_xy, rtol=0,
                                   atol=1e-9)
        np.testing.assert_allclose(out.final.map_cov, ref_out.final.map_cov, rtol=0,
                                   atol=1e-9)
        np.testing.assert_allclose(out.final.node_z_m, ref_out.final.node_z_m, atol=1e-9)


@pytest.mark.parametrize("node_height", ["map", "state"])
def test_noise_free_team_on_terrain_recovers_the_truth(node_height):
    """Every noise off: each rover's joint EKF estimate, every node and every height equal
    the truth (node heights from the map, or estimated as states), while the crater's rim
    blocks some links of each kind (the second rover drives outside the rim, the first
    across the floor)."""
    sc = _team([_rover(0.0), _rover(24.0, anchor=False)], noise=NOISE_FREE,
               team={"sigma_rover_range_m": 0.0})
    sc = sc.model_copy(update={"estimator": sc.estimator.model_copy(
        update={"options": {"node_height": node_height}})})
    res = simulate_team(sc, seed=2)
    for r in range(2):
        steps = res.truth.rover_steps[r]
        np.testing.assert_allclose(res.output.rover_track(r)[0][steps],
                                   res.truth.rover_poses(r), atol=1e-9)
    ids = list(res.output.final.node_ids)
    np.testing.assert_allclose(res.output.final.node_xy, res.truth.node_xy[ids], atol=1e-9)
    np.testing.assert_allclose(res.output.final.node_z_m, res.truth.node_z_m[ids], atol=1e-9)
    m = res.metrics
    assert m.node_rmse_3d_m == pytest.approx(0.0, abs=1e-8)
    assert max(m.rover_rmse_3d_m) == pytest.approx(0.0, abs=1e-8)
    flat = simulate_team_truth(sc.model_copy(update={"terrain": None}),
                               np.random.default_rng(2))[1]
    kinds = [_link_kinds(s) for s in (res.stream, flat)]
    for kind in ("rover-node", "node-node", "rover-rover"):  # the rim blocks some of each
        assert 0 < kinds[0][kind] < kinds[1][kind], (kind, kinds)


def _link_kinds(stream) -> dict[str, int]:
    a, b = stream.range_member < 0, stream.range_other < 0
    return {"rover-node": int(np.sum(a ^ b)), "node-node": int(np.sum(~a & ~b)),
            "rover-rover": int(np.sum(a & b))}


def test_rover_rover_range_on_terrain_matches_central_differences():
    """The compiled update of a 3-D range between two rovers on terrain (both heights from
    the map) is the EKF update with the Jacobian of ``lifted_range`` by central
    differences, and ``lifted_range_jacobian`` is that derivative."""
    from phalanx.estimators import _ekf_kernels as kern
    from phalanx.estimators.ekf import kernel_terrain
    from phalanx.models.ranging import lifted_range, lifted_range_jacobian
    from phalanx.simulation.terrain import scenario_terrain

    terrain = scenario_terrain(_team([_rover(0.0)]), np.random.default_rng(0))
    rng = np.random.default_rng(4)
    n = 10  # two motion blocks of 4 (pose, scale), one node
    x = rng.normal(0.0, 1.0, n)
    x[[0, 1, 4, 5, 8, 9]] = [12.3, 3.4, 22.6, 9.2, 18.7, 2.45]  # crater slopes, inside cells
    a_ = rng.normal(size=(n, n))
    P = a_ @ a_.T / n + 0.1 * np.eye(n)  # noqa: N806
    col_a, col_b, var = 4, 0, 0.04

    def h(v):
        return float(lifted_range(v[col_a:col_a + 2], v[col_b:col_b + 2], 0.0, terrain))

    eps = 1e-6
    H = np.array([(h(x + eps * e) - h(x - eps * e)) / (2 * eps) for e in np.eye(n)])  # noqa: N806
    d, g_a, g_b = lifted_range_jacobian(x[col_a:col_a + 2], x[col_b:col_b + 2], 0.0, terrain)
    np.testing.assert_allclose(H[col_a:col_a + 2], g_a, atol=1e-7)
    np.testing.assert_allclose(H[col_b:col_b + 2], g_b, atol=1e-7)
    assert abs(H[col_a:col_a + 2] - H[col_b:col_b + 2] * -1).max() > 1e-3  # slopes differ
    z = h(x) + 0.3
    S = H @ P @ H + var  # noqa: N806
    K = P @ H / S  # noqa: N806
    x_ref = x + K * (z - h(x))
    IKH = np.eye(n) - np.outer(K, H)  # noqa: N806
    P_ref = IKH @ P @ IKH.T + var * np.outer(K, K)  # noqa: N806
    xk, Pk = x.copy(), P.copy()  # noqa: N806
    nis, dof, used, _ = kern.ekf_update_group(
        xk, Pk, n, np.array([col_a]), np.array([col_b]), np.array([z]), var, np.inf, 0.0, 0.0,
        -1, np.empty(n), np.empty(n), np.zeros(1), *kernel_terrain(terrain))
    assert (dof, used) == (1, 1) and nis == pytest.approx((z - d) ** 2 / S, rel=1e-6)
    keep = [0, 1, 3, 4, 5, 6, 7, 8, 9]  # the heading column of rover 1 is wrapped
    np.testing.assert_allclose(xk[keep], x_ref[keep], atol=1e-7)
    np.testing.assert_allclose(Pk, P_ref, atol=1e-7)


def test_a_ridge_between_rovers_blocks_their_links():
    """Two rovers driving on either side of a ridge: with ``blocked = "drop"`` they never
    range each other while the ridge stands between them; with ``"nlos"`` those ranges
    come, each longer than its true 3-D distance by at least ``nlos_bias_m``."""
    ridge = {"kind": "ridge", "seed": 1, "ridge": {"point_xy_m": [0.0, 6.0], "azimuth_deg": 0.0,
                                                  "height_m": 5.0, "half_width_m": 2.0}}
    rovers = [_rover(0.0, nodes=1), _rover(12.0, nodes=1, anchor=False)]
    counts = {}
    for blocked in ("drop", "nlos"):
        sc = _team(rovers, ridge | {"blocked": blocked}, noise={"sigma_range_m": 0.01},
                   team={"sigma_rover_range_m": 0.01})
        truth, stream, _ = simulate_team_truth(sc, np.random.default_rng(1))
        both = (stream.range_member < 0) & (stream.range_other < 0)
        counts[blocked] = int(both.sum())
        step = stream.range_step[both]
        lift = sc.terrain.antenna_height_m
        ends = [np.column_stack([truth.team_poses[step, r, :2], truth.rover_z_m[step, r] + lift])
                for r in (0, 1)]
        excess = stream.range_m[both] - np.linalg.norm(ends[0] - ends[1], axis=1)
        if blocked == "nlos":
            assert np.sum(excess > sc.terrain.nlos_bias_m - 0.05) > 0.5 * both.sum()
    assert counts["drop"] < 0.5 * counts["nlos"]


def test_team_on_terrain_nees_within_chi_square_bounds():
    """Over 100 seeded runs of a small two-rover team on a gentle crater, ranging each
    other, the mean NEES of each rover's final pose (3 dof) and of the map (non-anchor
    nodes) lie inside their two-sided 99 % chi-square intervals."""
    from team_checks import assert_team_nees_in_bounds

    gentle = {"kind": "crater", "seed": 3, "crater": {"centre_xy_m": [10.0, 6.0],
                                                     "radius_m": 15.0, "depth_m": 2.0,
                                                     "rim_height_m": 0.7}}
    rovers = [_rover(12.0 * r, legs_m=20.0, nodes=2, anchor=r == 0, dt_s=2.0) for r in (0, 1)]
    assert_team_nees_in_bounds(_team(rovers, gentle), runs=100)


def test_team_setup_on_terrain_carries_the_map():
    """The team estimators are told the map, the antenna height and the launch mode."""
    sc = _team([_rover(0.0)], CRATER | {"antenna_height_m": 1.5, "launch": "ballistic"})
    truth, _, told = simulate_team_truth(sc, np.random.default_rng(0))
    setup = team_setup(sc, truth, told)
    assert setup.terrain is truth.terrain and setup.antenna_height_m == 1.5
    assert setup.launch_mode == "ballistic" and setup.lifted


def test_node_height_states_for_a_team_need_the_map():
    """``node_height = "state"`` for a team: on terrain the rovers' heights are the map's;
    without a map (a 3-D recording's known heights are one rover's) it is refused."""
    from phalanx.errors import ConfigError

    sc = _team([_rover(0.0), _rover(24.0, anchor=False)])
    truth, _, told = simulate_team_truth(sc, np.random.default_rng(0))
    setup = replace(team_setup(sc, truth, told), options={"node_height": "state"})
    assert make_estimator("ekf", setup).layout.node_width == 3
    with pytest.raises(ConfigError, match="for a team needs the map"):
        make_estimator("ekf", replace(setup, terrain=None, heights=MemberHeights()))


def _export(tmp_path, sc: Scenario, seed: int):
    """``phalanx export`` of a team scenario on terrain: the file and the simulation."""
    import tomli_w

    from phalanx.cli import main

    src = tmp_path / "team.toml"
    src.write_bytes(tomli_w.dumps(sc.model_dump(exclude_defaults=True)).encode())
    out = tmp_path / "team.pyfg"
    assert main(["export", str(src), "--seed", str(seed), "--out", str(out)]) == 0
    return out, simulate_team(sc, seed=seed)


def test_team_on_terrain_exports_as_3d_pyfg_and_reads_back(tmp_path, capsys):
    """A team on terrain exports as a 3-D multi-robot pyfg (``VERTEX_SE3:QUAT`` per robot,
    ``EDGE_SE3:QUAT`` odometry, 3-D ranges): read back, every robot's poses and antenna
    heights, the landmarks' and every range (robot-robot and robot-landmark, at the same
    poses) are the simulation's; the ranges are the distances between their vertices; the
    joint EKF on the file beats each robot's dead reckoning."""
    from phalanx.datasets import to_stream
    from phalanx.datasets.team import evaluate_team
    from phalanx.io.pyfg import read_pyfg

    sc = _team([_rover(0.0), _rover(24.0, anchor=False)])
    out, res = _export(tmp_path, sc, seed=3)
    text = out.read_text()
    assert "EDGE_SE3:QUAT" in text and " B1 " in text and "VERTEX_SE2" not in text
    rec = read_pyfg(out)
    truth, lift = res.truth, sc.terrain.antenna_height_m
    assert rec.robots == ("A", "B") and rec.is_3d and rec.true_z_m.shape == (rec.n_steps + 1, 2)
    for r in range(2):
        steps = rec.rover_steps(r)
        np.testing.assert_allclose(rec.rover_true_poses(r), truth.rover_poses(r), atol=1e-12)
        np.testing.assert_allclose(rec.true_z_m[steps, r],
                                   truth.rover_z_m[truth.rover_steps[r], r] + lift, atol=1e-12)
    np.testing.assert_allclose(rec.beacon_z_m, truth.node_z_m[rec.beacon_ids] + lift,
                               atol=1e-12)
    from team_checks import range_key

    back, s = to_stream(rec, "unknown"), res.stream
    assert range_key(back, [rec.rover_steps(r) for r in range(2)]) == range_key(
        s, truth.rover_steps)
    both = (back.range_member < 0) & (back.range_other < 0)
    assert both.sum() == res.metrics.n_rover_ranges > 0
    step = back.range_step[both]
    ends = [np.column_stack([rec.team_true_poses[step, -1 - m, :2],
                             rec.true_z_m[step, -1 - m]])
            for m in (back.range_member[both], back.range_other[both])]
    resid = back.range_m[both] - np.linalg.norm(ends[0] - ends[1], axis=1)
    assert np.std(resid) < 1.2 * sc.team.sigma_rover_range_m
    ev = evaluate_team(rec, "ekf", alone=False)
    for r in ev.rovers:
        assert r.path_rmse_m < r.dead_reckoning_rmse_m and r.path_rmse_3d_m >= r.path_rmse_m
    assert ev.beacon_rmse_3d_m >= ev.beacon_rmse_m
    from phalanx.cli import main

    capsys.readouterr()
    assert main(["evaluate", str(out), "--no-alone", "--no-plots", "--out",
                 str(tmp_path / "ev")]) == 0
    printed = capsys.readouterr().out
    assert "team of 2: A, B" in printed and "3-D RMSE        robots" in printed


def test_noise_free_team_3d_pyfg_recovers_the_paths(tmp_path):
    """A noise-free team on terrain written as 3-D pyfg (range std 0.1 mm: a pyfg variance
    must be positive): the integrated 3-D odometry gives every robot's true height, and the
    joint EKF (stated noise, odometry scale fixed, landmark priors of 1 mm) finds every path
    within 6 mm (4.4 / 2.5 mm measured); the same file read as 2-D (heights dropped: the
    flat range model on 3-D ranges) is off by about 1 m."""
    from phalanx.datasets.team import evaluate_team
    from phalanx.io.pyfg import read_pyfg

    sc = _team([_rover(0.0), _rover(24.0, anchor=False)],
               noise=NOISE_FREE | {"sigma_range_m": 1e-4}, team={"sigma_rover_range_m": 1e-4})
    out, _ = _export(tmp_path, sc, seed=2)
    rec = read_pyfg(out)
    np.testing.assert_allclose(rec.rover_z_m, rec.true_z_m, atol=1e-9)
    opts = {"sigma_prior_m": 1e-3, "alone": False, "odometry_noise": "stated", "robust": False,
            "odometry_scale": "fixed"}
    ev = evaluate_team(rec, "ekf", **opts)
    assert max(r.path_rmse_m for r in ev.rovers) < 0.006
    assert ev.beacon_rmse_3d_m < 1e-3
    flat = evaluate_team(replace(rec, rover_z_m=None, true_z_m=None, beacon_z_m=None), "ekf",
                         **opts)
    assert min(r.path_rmse_m for r in flat.rovers) > 0.5


def test_team_variants_of_a_3d_recording_keep_each_robots_heights(tmp_path):
    """The held-out-style variants of a 3-D team recording (a later start, each robot
    dropped in turn, thinned ranges) keep every remaining robot's heights with its poses."""
    from phalanx.datasets.team import team_variants
    from phalanx.io.pyfg import read_pyfg

    sc = _team([_rover(0.0, legs_m=70.0), _rover(24.0, legs_m=70.0, anchor=False),
                _rover(-12.0, legs_m=70.0, anchor=False)])
    out, _ = _export(tmp_path, sc, seed=1)
    rec = read_pyfg(out)
    variants = team_variants(rec)
    assert len(variants) == 2 + 3 + 2  # 30 and 60 s late, each robot dropped, 2 thinned
    for v in variants:
        assert v.rover_z_m.shape == v.true_z_m.shape == (v.n_steps + 1, v.n_rovers)
        for r, name in enumerate(v.robots):
            src = rec.robots.index(name)
            truth = v.rover_true_poses(r)
            k = [int(np.flatnonzero((rec.team_true_poses[:, src] == p).all(axis=1))[-1])
                 for p in truth[-3:]]
            np.testing.assert_array_equal(v.true_z_m[v.rover_steps(r)[-3:], r],
                                          rec.true_z_m[k, src])


def test_team_crater_example_simulates_on_its_hillshade(tmp_path, capsys):
    """``phalanx simulate docs/examples/team_crater.toml``: the joint EKF per rover with its
    3-D errors, the map on the crater's hillshade with the node links (some blocked)."""
    from pathlib import Path

    from phalanx.cli import main

    example = Path(__file__).resolve().parents[1] / "docs" / "examples" / "team_crater.toml"
    assert main(["simulate", str(example), "--seed", "1", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "team of 2" in printed and "(terrain crater)" in printed
    summary = __import__("json").loads((tmp_path / "summary.json").read_text())
    assert summary["node_rmse_3d_m"] >= summary["node_rmse_m"] > 0
    assert summary["rover0_rmse_3d_m"] >= summary["rover0_rmse_m"] > 0
    assert (tmp_path / "map.png").exists()
    from phalanx.commands.simulate import _team_ground
    from phalanx.plots.team import team_figures
    from phalanx.scenario import load_scenario

    res = simulate_team(load_scenario(example), seed=1)
    truth, out = res.truth, res.output
    ground = _team_ground(res)
    assert ground is not None and (~ground.node_seen).any() and ground.node_seen.any()
    fig = team_figures("t", ["south", "north"], res.stream, out.team_pose, truth.rover_steps,
                       [truth.rover_poses(r) for r in range(2)], [None, None], truth.node_xy,
                       out.final.node_xy, out.final.node_covs(), ground)["map"]
    ax = fig.axes[0]
    labels = [c.get_label() for c in ax.collections]
    assert ax.images and "node-node link blocked" in labels and "node-node link in sight" in labels
    flat = simulate_team(load_scenario("team"), seed=1)
    assert _team_ground(flat) is None


@pytest.mark.parametrize("seed", range(3))
def test_smoothers_rover_rover_range_factor_on_terrain_matches_central_differences(seed):
    """The smoothers' 3-D range factor between two rovers' keyframes on terrain (each antenna
    at its body offset since the keyframe, both heights from the map): its residual is the
    calibrated ``lifted_range`` minus the range, and its Jacobians (each Pose2 tangent, the
    calibration), as GTSAM's CustomFactor reports them, are the central differences."""
    gtsam = pytest.importorskip("gtsam", reason="the smoothers need phalanx[gtsam]")
    from phalanx.estimators.factor_graph import _lifted_range_factor
    from phalanx.models.numerical import numerical_jacobian
    from phalanx.models.ranging import lifted_range
    from phalanx.simulation.terrain import scenario_terrain

    terrain = scenario_terrain(_team([_rover(0.0)]), np.random.default_rng(0))
    rng = np.random.default_rng(seed)
    pose_a = np.array([*rng.uniform([8.0, 0.0], [30.0, 12.0]), rng.uniform(-np.pi, np.pi)])
    pose_b = np.array([*rng.uniform([8.0, 0.0], [30.0, 12.0]), rng.uniform(-np.pi, np.pi)])
    off_a, off_b = rng.normal(0.0, 1.0, 2), rng.normal(0.0, 1.0, 2)
    cal, z = np.array([rng.normal(0.0, 0.3), rng.normal(0.0, 0.02)]), 9.0
    factor = _lifted_range_factor(gtsam.noiseModel.Isotropic.Sigma(1, 0.1), [1, 2, 3], z,
                                  (off_a, off_b), 0.0, terrain)

    def world(pose, off):
        c, s = np.cos(pose[2]), np.sin(pose[2])
        return pose[:2] + np.array([[c, -s], [s, c]]) @ off

    def values(pa, pb, c):
        v = gtsam.Values()
        v.insert(1, gtsam.Pose2(*pa))
        v.insert(2, gtsam.Pose2(*pb))
        v.insert(3, np.asarray(c, dtype=float))
        return v

    def res(pa, pb, c):
        return factor.unwhitenedError(values(pa, pb, c))

    expected = (1 + cal[1]) * lifted_range(world(pose_a, off_a), world(pose_b, off_b), 0.0,
                                           terrain) + cal[0] - z
    assert res(pose_a, pose_b, cal)[0] == pytest.approx(float(expected), abs=1e-12)
    jac = factor.linearize(values(pose_a, pose_b, cal)).jacobian()[0] * 0.1  # unwhitened

    def retract(pose, delta):
        p = gtsam.Pose2(*pose).compose(gtsam.Pose2.Expmap(delta))
        return np.array([p.x(), p.y(), p.theta()])

    num = np.hstack([
        numerical_jacobian(lambda d: res(retract(pose_a, d), pose_b, cal), np.zeros(3)),
        numerical_jacobian(lambda d: res(pose_a, retract(pose_b, d), cal), np.zeros(3)),
        numerical_jacobian(lambda c: res(pose_a, pose_b, c), cal)])
    np.testing.assert_allclose(jac, num, atol=2e-6)
