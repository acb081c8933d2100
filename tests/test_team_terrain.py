"""A team on terrain: the team simulation on the map (ground odometry, landings on the
surface, 3-D ranges between antennas, the ground blocking rover-node, node-node and
rover-rover links), the team estimators with the map's heights, 3-D metrics per rover."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.estimators import make_estimator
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


def test_noise_free_team_on_terrain_recovers_the_truth():
    """Every noise off: each rover's joint EKF estimate, every node and every height equal
    the truth, while the crater's rim blocks some links of each kind (rover "north" drives
    outside the rim, rover "south" across the floor)."""
    sc = _team([_rover(0.0), _rover(24.0, anchor=False)], noise=NOISE_FREE,
               team={"sigma_rover_range_m": 0.0})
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
    from scipy.stats import chi2

    from phalanx.metrics.consistency import nees, pose_error

    gentle = {"kind": "crater", "seed": 3, "crater": {"centre_xy_m": [10.0, 6.0],
                                                     "radius_m": 15.0, "depth_m": 2.0,
                                                     "rim_height_m": 0.7}}
    rovers = [_rover(12.0 * r, legs_m=20.0, nodes=2, anchor=r == 0, dt_s=2.0) for r in (0, 1)]
    sc = _team(rovers, gentle)
    runs = 100
    rover_nees = np.zeros((runs, 2))
    map_nees, map_dof = np.zeros(runs), 0
    for seed in range(runs):
        res = simulate_team(sc, seed=seed)
        for r in range(2):
            pose, cov = res.output.rover_track(r)
            rover_nees[seed, r] = nees(pose_error(res.truth.rover_poses(r)[-1], pose[-1]),
                                       cov[-1])
        map_nees[seed], map_dof = res.metrics.map_nees, res.metrics.map_nees_dof
    for dof, values in ((3, rover_nees[:, 0]), (3, rover_nees[:, 1]), (map_dof, map_nees)):
        lo, hi = chi2.ppf([0.005, 0.995], dof * runs) / runs
        assert lo <= values.mean() <= hi, (dof, values.mean(), lo, hi)


def test_team_setup_on_terrain_carries_the_map():
    """The team estimators are told the map, the antenna height and the launch mode."""
    sc = _team([_rover(0.0)], CRATER | {"antenna_height_m": 1.5, "launch": "ballistic"})
    truth, _, told = simulate_team_truth(sc, np.random.default_rng(0))
    setup = team_setup(sc, truth, told)
    assert setup.terrain is truth.terrain and setup.antenna_height_m == 1.5
    assert setup.launch_mode == "ballistic" and setup.lifted
