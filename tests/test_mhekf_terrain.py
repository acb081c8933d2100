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
from phalanx.scenario.model import NodePlan, TerrainConfig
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


@pytest.mark.parametrize("fej", [True, False])
def test_bank_on_terrain_is_the_ekf_event_by_event(fej):
    """One hypothesis on rough terrain, every event through the bank's handlers (ground
    motion step, landings on the map, 3-D ranges linearized per hypothesis, node-node
    rows at the first estimates or relinearized): the EKF's event-by-event numbers with
    the same ``first_estimate_jacobians`` to 1e-9."""
    sc = small_scenario(terrain=ROUGH)
    truth, stream = simulate_truth(sc, np.random.default_rng(3))
    setup = replace(estimator_setup(sc, truth), options={"first_estimate_jacobians": fej})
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


def test_sampled_paths_refuse_terrain():
    """rbpf's sampled paths have no 3-D range model: one clear error naming the way out."""
    sc = small_scenario(terrain=ROUGH)
    truth, _ = simulate_truth(sc, np.random.default_rng(0))
    setup = replace(estimator_setup(sc, truth), options={"pose": "sampled"})
    with pytest.raises(ConfigError, match="pose = 'gaussian'"):
        estimator_class("rbpf")(setup)
