"""mhekf and rbpf (Gaussian particles) on terrain: the EKF's 3-D range model with heights
from the map, the ground motion step and launches landing on the map, per hypothesis."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.errors import ConfigError
from phalanx.estimators import estimator_class
from phalanx.estimators.base import Estimator
from phalanx.estimators.ekf import ExtendedKalmanFilter
from phalanx.estimators.mhekf import MultiHypothesisEkf
from phalanx.scenario.model import EstimatorConfig, NodePlan, TerrainConfig
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

ROUGH = TerrainConfig(kind="rough", seed=2, antenna_height_m=0.5)


def _blind(blind: str):
    """The small scenario on rough ground with its third node a blind drop."""
    sc = small_scenario(terrain=ROUGH)
    nodes = list(sc.nodes)
    nodes[2] = NodePlan(launch_at_distance_m=nodes[2].launch_at_distance_m,
                        range_m=nodes[2].range_m, azimuth_deg=nodes[2].azimuth_deg, blind=blind)
    return sc.model_copy(update={"nodes": nodes})


def _with(sc, name: str, **options):
    """``sc`` run by estimator ``name`` with ``options``."""
    return sc.model_copy(update={"estimator": EstimatorConfig(name=name, options=options)})


@pytest.mark.parametrize(("fej", "height"), [(True, "map"), (False, "map"), (True, "state")])
def test_bank_on_terrain_is_the_ekf_event_by_event(fej, height):
    """One hypothesis on rough terrain, every event through the bank's handlers (ground
    motion step, landings on the map, 3-D ranges linearized per hypothesis, node-node
    rows at the first estimates or relinearized, node heights from the map or as states):
    the EKF's event-by-event numbers with the same options to 1e-9."""
    sc = small_scenario(terrain=ROUGH)
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = replace(estimator_setup(sc, truth), options={"first_estimate_jacobians": fej,
                                                         "node_height": height})
    bank = Estimator.run(MultiHypothesisEkf(setup), stream)
    ekf = Estimator.run(ExtendedKalmanFilter(setup), stream)
    for got, want in ((bank.rover_pose, ekf.rover_pose), (bank.rover_cov, ekf.rover_cov),
                      (bank.final.node_xy, ekf.final.node_xy),
                      (bank.final.map_cov, ekf.final.map_cov), (bank.nis, ekf.nis),
                      (bank.rover_z_m, ekf.rover_z_m),
                      (bank.final.node_z_m, ekf.final.node_z_m)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert np.ptp(truth.rover_z_m) > 1.0 and bank.n_ranges_used > 1000


@pytest.mark.parametrize("blind", ["range_only", "unknown"])
def test_blind_drop_on_terrain_near_the_ekf(blind):
    """A blind drop on rough ground: mhekf's and rbpf's rings (from the launch range or
    the first 3-D range) resolve; over 3 seeds every node RMSE stays within 0.1 m of the
    EKF's with its delayed initialisation and below 0.5 m (no divergence), heights from the
    map reported."""
    sc = _blind(blind)
    for seed in range(3):
        ekf = simulate(sc, seed=seed, estimator="ekf").metrics
        for name in ("mhekf", "rbpf"):
            res = simulate(sc, seed=seed, estimator=name)
            m = res.metrics
            assert res.output.extras["never_initialized"] == []
            assert m.node_rmse_m < min(ekf.node_rmse_m + 0.1, 0.5), (name, seed, m.node_rmse_m,
                                                                     ekf.node_rmse_m)
            assert m.node_rmse_3d_m is not None and res.output.rover_z_m is not None


@pytest.mark.parametrize("name", ["mhekf", "rbpf"])
def test_height_states_are_the_ekf_s(name):
    """``node_height = "state"`` through the whole run (the EKF's compiled loop with one
    hypothesis): ``ekf --option node_height=state`` to 1e-9 (both with first-estimate
    Jacobians, the bank's default on terrain: ``ekf_fej``), heights estimated (they differ
    from the map-height run's by more than 1 mm: the option is not ignored)."""
    sc = small_scenario(terrain=ROUGH)
    got = simulate(_with(sc, name, node_height="state"), seed=1).output
    want = simulate(_with(sc, "ekf_fej", node_height="state"), seed=1).output
    for a, b in ((got.rover_pose, want.rover_pose), (got.final.node_xy, want.final.node_xy),
                 (got.final.node_z_m, want.final.node_z_m),
                 (got.final.node_cov_3d, want.final.node_cov_3d), (got.nis, want.nis)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    on_map = simulate(sc, seed=1, estimator=name).output.final.node_z_m
    assert np.abs(got.final.node_z_m - on_map).max() > 1e-3


@pytest.mark.parametrize("blind", ["range_only", "unknown"])
def test_rings_with_height_states(blind):
    """A blind drop on rough ground with node heights as states: every mode of the ring
    gets its height from the map at its own position (chained through its ``x, y``), the
    ring resolves (node RMSE within 0.1 m of the map-height run's, below 0.5 m, over 3
    seeds) and every height ends within 0.5 m of the truth."""
    sc = _blind(blind)
    for seed in range(3):
        for name in ("mhekf", "rbpf"):
            res = simulate(_with(sc, name, node_height="state"), seed=seed)
            on_map = simulate(sc, seed=seed, estimator=name).metrics
            assert res.output.extras["never_initialized"] == []
            assert res.metrics.node_rmse_m < min(on_map.node_rmse_m + 0.1, 0.5), (
                name, seed, res.metrics.node_rmse_m, on_map.node_rmse_m)
            f = res.output.final
            z_true = res.truth.node_z_m[np.array(f.node_ids)]
            assert np.abs(f.node_z_m - z_true).max() < 0.5, (name, seed)


@pytest.mark.parametrize("on_terrain", [True, False])
def test_arc_modes_with_heights_are_the_ekf_s_launches(on_terrain):
    """A wide launch arc with node heights as states, on terrain or in a 3-D recording
    (known rover height 1.3 m, no map): each mode's new ``x, y, z`` rows and covariance
    equal the EKF's launch handler's for a launch at that mode's azimuth and width (the
    landing on the map and its height chained through it; without a map the rover's
    ground height, uncorrelated)."""
    from phalanx.estimators._gaussian_sum import arc_modes
    from phalanx.estimators.base import EstimatorSetup
    from phalanx.events import NodeLaunched
    from phalanx.models.ranging import MemberHeights
    from phalanx.models.terrain import rough

    pose_cov = np.diag([0.3, 0.2, 0.01])
    where = ({"terrain": rough(np.random.default_rng(3), (-80, 80, -80, 80), 1.0, 2.0, 6.0),
              "antenna_height_m": 0.5} if on_terrain
             else {"heights": MemberHeights(rover_m=1.3, node_m=0.4)})
    setup = EstimatorSetup(initial_pose=np.array([3.0, -2.0, 0.7]), initial_cov=pose_cov,
                           sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01,
                           options={"node_height": "state"}, **where)
    bank = MultiHypothesisEkf(setup)
    launch = NodeLaunched(0.0, 1, 12.0, 0.3, 0.5, 1.0)  # 57 deg std: an arc of modes
    bank.add_launched_node(launch)
    assert bank.size >= 3 and bank.n == bank.ekf.layout.rover_size + 3
    modes = arc_modes(launch.azimuth_rad, launch.sigma_azimuth_rad, launch.range_m,
                      bank.options.ring_spacing_m, bank.options.max_ring_modes)
    assert bank.size == modes.size  # one hypothesis per mode, in order (none pruned)
    n = bank.n
    for h in range(bank.size):
        ekf = ExtendedKalmanFilter(setup)
        ekf.add_launched_node(replace(launch, azimuth_rad=float(modes.azimuth_rad[h]),
                                      sigma_azimuth_rad=np.sqrt(modes.var_azimuth_rad2)))
        np.testing.assert_allclose(bank.X[h, :n], ekf.state.x[:n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(bank.P[h, :n, :n], ekf.state.P[:n, :n], rtol=0, atol=1e-12)


def test_sampled_paths_refuse_terrain():
    """rbpf's sampled paths have no 3-D range model: one clear error naming the way out."""
    sc = small_scenario(terrain=ROUGH)
    truth, _ = simulate_truth(sc, np.random.default_rng(0))
    setup = replace(estimator_setup(sc, truth), options={"pose": "sampled"})
    with pytest.raises(ConfigError, match="pose = 'gaussian'"):
        estimator_class("rbpf")(setup)
