"""The posterior Cramer-Rao bound on terrain (``phalanx.metrics.crb``): the one model's ground
motion, landings over the map and 3-D ranges between antennas, node heights as states.

Checks: on a level map the flat bound to 1e-9 (one rover in both launch modes, a team,
height states); the terrain rows' Jacobians against central differences of the model
functions; information never hurts (more ranges, a known height); and three Monte Carlo
checks against an estimator that uses the same model: ballistic launches on a ridge
(launch-dominated), ranges across a steep ridge against the same runs on level ground
(paired), and the built-in crater.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from phalanx.estimators import make_estimator
from phalanx.metrics.crb import (
    _terrain_launch_rows,
    _terrain_range_rows,
    launch_options,
    posterior_crb,
)
from phalanx.metrics.run import compute_metrics
from phalanx.models.deployment import terrain_launch_range
from phalanx.models.motion import ground_motion_step, ground_track_residual_jacobians
from phalanx.models.ranging import member_range
from phalanx.models.terrain import flat_terrain, rough
from phalanx.scenario.model import NodePlan, RoverConfig, Scenario
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

EPS = 1e-6


def _short(**terrain) -> Scenario:
    """A 30 m drive with a bend, four nodes launched 6 m off its first leg, ranges."""
    nodes = [NodePlan(launch_at_distance_m=2.0 + 6.0 * i, range_m=6.0,
                      azimuth_deg=90.0 if i % 2 == 0 else -90.0) for i in range(4)]
    return Scenario(name="short", rover=RoverConfig(speed_mps=0.2,
                                                    waypoints_m=[(24.0, 0.0), (24.0, -6.0)]),
                    nodes=nodes, terrain=terrain or None)


def _on_level_map(truth, height_m: float = 7.3):
    """The flat run's truth on a level map ``height_m`` up (same poses, nodes, stream)."""
    level = flat_terrain((-200.0, 200.0, -200.0, 200.0), height_m)
    rover_xy = truth.team_poses[..., :2] if hasattr(truth, "team_poses") else \
        truth.rover_poses[:, :2]
    return dataclasses.replace(truth, terrain=level, node_z_m=level.height(truth.node_xy),
                               rover_z_m=level.height(rover_xy))


@pytest.mark.parametrize("mode", ["along_ground", "ballistic"])
def test_level_map_gives_the_flat_bound(mode):
    """On a level map every terrain row reduces to the flat one: the same bound to 1e-9,
    also with height states (which then decouple: the prior alone bounds the height)."""
    truth, stream = simulate_truth(_short(), np.random.default_rng(3))
    assert stream.range_m.size > 500
    flat = posterior_crb(_short().noise, truth, stream)
    level = _on_level_map(truth)
    on_map = posterior_crb(_short().noise, level, stream, launch_mode=mode)
    np.testing.assert_allclose(on_map.node_cov, flat.node_cov, rtol=0.0, atol=1e-9)
    assert on_map.node_rmse_3d_bound_m == pytest.approx(flat.node_rmse_bound_m, abs=1e-9)
    state = posterior_crb(_short().noise, level, stream, launch_mode=mode, node_height="state",
                          sigma_node_height_m=0.3)
    np.testing.assert_allclose(state.node_cov, flat.node_cov, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(state.node_cov_3d[:, 2, 2], 0.09, rtol=1e-9)
    np.testing.assert_allclose(state.node_cov_3d[:, :2, 2], 0.0, atol=1e-12)


def test_level_map_gives_the_flat_bound_of_a_team():
    """A team (rover-rover ranges, launches from several rovers) on a level map."""
    from phalanx.scenario.loader import load_scenario
    from phalanx.simulation.team import simulate_team_truth

    sc = load_scenario("team")
    sc = sc.model_copy(update={"rover": sc.rover.model_copy(update={"dt_s": 5.0})}) \
        if sc.rover is not None else sc
    truth, stream, _ = simulate_team_truth(sc, np.random.default_rng(0))
    assert np.any((stream.range_member < 0) & (stream.range_other < 0))
    flat = posterior_crb(sc.noise, truth, stream)
    on_map = posterior_crb(sc.noise, _on_level_map(truth, -4.0), stream)
    np.testing.assert_allclose(on_map.node_cov, flat.node_cov, rtol=0.0, atol=1e-9)


def _rough_map():
    return rough(np.random.default_rng(3), (-80.0, 80.0, -80.0, 80.0), 1.0, 2.0, 6.0)


def _central(fun, x: np.ndarray) -> np.ndarray:
    """Central differences (out, n) of ``fun`` at ``x`` (n,)."""
    cols = []
    for i in range(x.shape[0]):
        step = np.zeros_like(x)
        step[i] = EPS
        cols.append((np.asarray(fun(x + step)) - np.asarray(fun(x - step))) / (2.0 * EPS))
    return np.stack(cols, axis=-1)


def test_ground_track_rows_against_central_differences():
    """The motion rows: zero at the model's own step (``ground_motion_step``), Jacobians
    w.r.t. both poses and the distance equal to central differences on rough ground."""
    terrain = _rough_map()
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = np.array([*rng.uniform(-30.0, 30.0, 2), rng.uniform(-math.pi, math.pi)])
        dist = rng.uniform(0.05, 1.0)
        to = ground_motion_step(pose, dist, rng.normal(0.0, 0.1), 1.0, terrain)
        res, jac_from, jac_to, jac_dist = ground_track_residual_jacobians(pose, to, dist,
                                                                          terrain)
        np.testing.assert_allclose(res, 0.0, atol=1e-12)
        # the residual of (pose_from, position_to, distance) stacked in one vector
        at = np.r_[pose, to[:2], dist]

        def residual(v, heading_to=to[2]):
            return ground_track_residual_jacobians(v[:3], np.r_[v[3:5], heading_to], v[5],
                                                   terrain)[0]

        numeric = _central(residual, at)
        np.testing.assert_allclose(jac_from, numeric[:, :3], atol=1e-6)
        np.testing.assert_allclose(jac_to, numeric[:, 3:5], atol=1e-7)
        np.testing.assert_allclose(jac_dist, numeric[:, 5], atol=1e-7)


@pytest.mark.parametrize("mode", ["along_ground", "ballistic"])
def test_launch_rows_against_central_differences(mode):
    """The launch rows read the landing backwards: the launch range the landing implies
    (``terrain_launch_range``) lands there again, and the rows are ``J_l^-1 [I, -dL/dpose]``
    with ``J_l = dL/d(rho, beta)`` and ``dL/dpose`` from central differences of the model's
    ``terrain_landing_point`` (the inverse itself steps where the along-ground profile's
    sample count does, so it is not differenced)."""
    from phalanx.models.deployment import terrain_landing_point

    terrain = _rough_map()
    rng = np.random.default_rng(2)
    for _ in range(12):
        pose = np.array([*rng.uniform(-20.0, 20.0, 2), rng.uniform(-math.pi, math.pi)])
        rho, beta = rng.uniform(3.0, 40.0), rng.uniform(-math.pi, math.pi)
        land = terrain_landing_point(pose[:2], pose[2] + beta, rho, terrain, mode)
        bearing, rho_back = terrain_launch_range(pose[:2], land, terrain, mode)
        assert rho_back == pytest.approx(rho, abs=1e-3)  # the profile's count steps: <1 mm
        np.testing.assert_allclose(
            terrain_landing_point(pose[:2], bearing, rho_back, terrain, mode), land,
            atol=1e-9)
        beta_back = bearing - pose[2]

        def landing(v):
            return terrain_landing_point(v[:2], v[2] + v[4], v[3], terrain, mode)

        numeric = _central(landing, np.r_[pose, rho_back, beta_back])
        jac_point = np.linalg.inv(numeric[:, 3:])
        jac_pose, jac_rows = _terrain_launch_rows(pose, land, terrain, mode, math.pi / 4)
        np.testing.assert_allclose(jac_rows, jac_point, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(jac_pose, -jac_point @ numeric[:, :3], rtol=1e-5,
                                   atol=1e-6)


def test_range_rows_against_central_differences():
    """The 3-D range rows (antennas on the map; a node's height its own with height
    states) against central differences of ``member_range`` with ``z = h(x, y)``."""
    terrain = _rough_map()
    rng = np.random.default_rng(4)
    xy_a, xy_b = rng.uniform(-30.0, 30.0, (2, 40, 2))
    member_a = np.where(rng.random(40) < 0.5, -1, 3)
    member_b = np.full(40, 5)
    for states in (False, True):
        vals = _terrain_range_rows(terrain, xy_a, member_a, xy_b, member_b, states)
        for r in range(40):
            node_a, node_b = states and member_a[r] >= 0, states

            def rng_of(v, r=r, node_a=node_a, node_b=node_b):
                z_a = v[2] if node_a else terrain.height(v[:2])
                z_b = v[5] if node_b else terrain.height(v[3:5])
                return member_range(v[:2], z_a, v[3:5], z_b)

            at = np.r_[xy_a[r], terrain.height(xy_a[r]), xy_b[r], terrain.height(xy_b[r])]
            np.testing.assert_allclose([v[r] for v in vals], _central(rng_of, at),
                                       atol=1e-7)


def test_more_information_never_widens_the_bound():
    """On the crater: the ranges of the whole run bound every node at least as tightly as
    those of its first half (each node's covariance difference positive semidefinite),
    and a known height (the map's) at least as tightly as an estimated one; with a tiny
    height prior the estimated height gives the map's bound."""
    res = simulate(_crater(), 0, "ekf_fej")
    truth, stream = res.truth, res.stream
    full = posterior_crb(_crater().noise, truth, stream)
    half = stream.range_step < stream.range_step.max() // 2
    first = dataclasses.replace(stream, **{name: getattr(stream, name)[half] for name in (
        "range_step", "range_member", "range_other", "range_t_s", "range_m")})
    part = posterior_crb(_crater().noise, truth, first)
    state = posterior_crb(_crater().noise, truth, stream, node_height="state")
    tight = posterior_crb(_crater().noise, truth, stream, node_height="state",
                          sigma_node_height_m=1e-5)
    for j in np.flatnonzero(full.scored):
        assert np.linalg.eigvalsh(part.node_cov[j] - full.node_cov[j]).min() > -1e-12
        assert np.linalg.eigvalsh(state.node_cov[j] - full.node_cov[j]).min() > -1e-12
    assert part.node_rmse_bound_m > 1.05 * full.node_rmse_bound_m
    assert state.node_rmse_3d_bound_m > 1.2 * full.node_rmse_3d_bound_m
    np.testing.assert_allclose(tight.node_cov, full.node_cov, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(tight.node_cov_3d, full.node_cov_3d, rtol=1e-3, atol=1e-8)


def _crater() -> Scenario:
    from phalanx.scenario.loader import load_scenario

    return load_scenario("crater")


def _ridge(mode: str = "along_ground", height_m: float = 10.0, **scenario) -> Scenario:
    """The short drive beside a ridge along +x whose crest is 8 m to the left."""
    ridge = {"point_xy_m": (0.0, 8.0), "azimuth_deg": 0.0, "height_m": height_m,
             "half_width_m": 4.0, "roughness_m": 0.0}
    return _short(kind="ridge", seed=1, launch=mode, ridge=ridge).model_copy(update=scenario)


def _node_nees(sc: Scenario, seeds: range, flat_too: bool = False):
    """Mean over seeds and nodes of the EKF's final node error against each node's bound,
    ``e^T C^-1 e`` (2 for an efficient estimator), and against the flat model's bound."""
    own, flat = [], []
    for seed in seeds:
        truth, stream = simulate_truth(sc, np.random.default_rng(seed))
        final = make_estimator("ekf", estimator_setup(sc, truth)).run(stream).final
        bound = posterior_crb(sc.noise, truth, stream, **launch_options(sc.terrain))
        planar = posterior_crb(sc.noise, dataclasses.replace(truth, terrain=None), stream)
        for i, j in enumerate(final.node_ids):
            err = final.node_xy[i] - truth.node_xy[j]
            own.append(err @ np.linalg.solve(bound.node_cov[j], err))
            flat.append(err @ np.linalg.solve(planar.node_cov[j], err))
    return float(np.mean(own)), float(np.mean(flat)), len(own)


def test_ballistic_launches_on_a_ridge_meet_the_bound():
    """No ranges: each node's error is its launch's, 12 m shots at 45 degrees from the
    crest of a 6 m ridge down its flanks (slopes up to 20 degrees: they land long). The EKF
    lands each node over the map at its estimated pose, as the bound's launch rows do, so
    its error against the bound is chi-square with 2 dof per node: over 100 seeds x 4 nodes
    the mean must be inside the 99 % interval of the mean, [1.74, 2.26] (measured 2.006).
    The flat model's bound (launch range taken as the horizontal reach) gives 2.44 on the
    same runs, outside."""
    from phalanx.scenario.model import RangingConfig

    nodes = [NodePlan(launch_at_distance_m=2.0 + 4.0 * i, range_m=12.0,
                      azimuth_deg=90.0 if i % 2 == 0 else -90.0) for i in range(4)]
    ridge = {"point_xy_m": (0.0, 0.0), "azimuth_deg": 0.0, "height_m": 6.0,
             "half_width_m": 8.0}
    sc = Scenario(name="ridge_launches", rover=RoverConfig(speed_mps=0.2,
                                                           waypoints_m=[(16.0, 0.0)]),
                  nodes=nodes, ranging=RangingConfig(comm_range_m=0.01),
                  terrain={"kind": "ridge", "seed": 1, "launch": "ballistic", "ridge": ridge})
    own, flat, n = _node_nees(sc, range(100))
    half_width = 2.576 * math.sqrt(2.0 * 2.0 / n)
    assert abs(own - 2.0) < half_width, own
    assert abs(flat - 2.0) > half_width, flat  # the check can tell the flat bound


def test_ranges_across_a_steep_ridge_paired_with_level_ground():
    """Ranges between antennas at different heights (nodes up to 6.8 m above the rover on a
    10 m ridge) carry less horizontal information than the flat model's. The EKF's mean
    squared node error over the bound's mean on the ridge, divided by the same ratio on
    the same runs with the ridge levelled (the terrain draws from its own generator, so
    every other draw is shared), must be 1 within the paired spread: measured 0.975,
    bootstrap 1-99 % [0.936, 1.017] over 100 seeds; with the flat model's bound on the
    ridge 1.129 [1.084, 1.179]."""
    ratios = {}
    for label, height in (("ridge", 10.0), ("level", 0.0)):
        sc = _ridge(height_m=height)
        err, own, flat = [], [], []
        for seed in range(100):
            truth, stream = simulate_truth(sc, np.random.default_rng(seed))
            out = make_estimator("ekf", estimator_setup(sc, truth)).run(stream)
            err.append(compute_metrics(sc, truth, out).node_rmse_m ** 2)
            own.append(posterior_crb(sc.noise, truth, stream).node_rmse_bound_m ** 2)
            flat.append(posterior_crb(sc.noise, dataclasses.replace(truth, terrain=None),
                                      stream).node_rmse_bound_m ** 2)
        ratios[label] = (np.mean(err) / np.mean(own), np.mean(err) / np.mean(flat))
    paired = ratios["ridge"][0] / ratios["level"][0]
    assert 0.93 < paired < 1.03, ratios
    assert ratios["ridge"][1] / ratios["level"][0] > 1.06, ratios  # the flat bound fails


def test_crater_bound_is_below_the_filters_error():
    """The built-in crater, ekf_fej over seeds 0-29: its mean squared node error is above
    the bound's mean (measured 1.78x; the crater's rim node leaves some seeds poorly
    determined, and the bound says so: 2.07 m at seed 1 where the filter is 3.55 m off),
    and the median per-seed ratio of the squares is 1.35 (an efficient estimator 1; a
    bound twice too high would put it near 0.7)."""
    sc = _crater()
    err, bound = [], []
    for seed in range(30):
        res = simulate(sc, seed, "ekf_fej")
        err.append(res.metrics.node_rmse_m ** 2)
        bound.append(posterior_crb(sc.noise, res.truth, res.stream).node_rmse_bound_m ** 2)
    err, bound = np.array(err), np.array(bound)
    assert 1.2 < err.mean() / bound.mean() < 2.5
    assert 1.0 < np.median(err / bound) < 1.8
