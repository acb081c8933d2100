"""iSAM2's final map is consistent: its NEES over seeded runs lies inside the chi-square
interval of its degrees of freedom.

Without the convergence at :meth:`Isam2Smoother.finalize` the map iSAM2 left was one
Gauss-Newton step from linearization points up to its thresholds old (1 m for positions)
and overconfident: mean map NEES 3.2 per degree of freedom on the flat seeds below (0.8 to
8.4 per seed), 2.2 on rough terrain, against 0.95-1.05 converged (docs/terrain.md "iSAM2's
final map"). With a fixed lag the window's own final gave 3.0-3.6 per dof (3.3 with the
window converged: its marginal priors keep the linearization at which their keyframes left),
the whole graph converged 0.92 (docs/terrain.md "The fixed-lag final")."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import small_scenario
from scipy.stats import chi2

from phalanx.scenario import EstimatorConfig
from phalanx.scenario.model import TerrainConfig
from phalanx.simulation.run import simulate


def _map_nees(scenario, seeds: range) -> tuple[float, int]:
    """Sum of the final map NEES (every node's ``x, y`` jointly) over ``seeds`` and its
    degrees of freedom."""
    total, dof = 0.0, 0
    for seed in seeds:
        res = simulate(scenario, seed=seed)
        final = res.output.final
        err = (res.truth.node_xy[np.array(final.node_ids)] - final.node_xy).ravel()
        total += float(err @ np.linalg.solve(final.map_cov, err))
        dof += err.size
    return total, dof


def _assert_inside_chi2(total: float, dof: int) -> None:
    lo, hi = chi2.ppf([0.005, 0.995], dof)
    assert lo < total < hi, f"map NEES {total / dof:.2f} per dof, 99 % interval " \
                            f"[{lo / dof:.2f}, {hi / dof:.2f}]"


def test_isam2_final_map_nees_inside_chi2_flat():
    """Six seeds of the small flat scenario (60 dof; measured 1.05 per dof)."""
    sc = small_scenario(estimator=EstimatorConfig(name="isam2"))
    _assert_inside_chi2(*_map_nees(sc, range(6)))


@pytest.mark.heavy
@pytest.mark.parametrize(("node_height", "lag"), [("map", None), ("state", None),
                                                  ("map", 30.0), ("map", "auto")])
def test_isam2_final_map_nees_inside_chi2_rough(node_height, lag):
    """Eight seeds of the small rough-terrain scenario (80 dof; measured 0.95 per dof with
    ``"map"``, with a fixed lag too)."""
    options = {"node_height": node_height} | ({} if lag is None else {"fixed_lag_s": lag})
    sc = small_scenario(terrain=TerrainConfig(kind="rough", antenna_height_m=0.5),
                        estimator=EstimatorConfig(name="isam2", options=options))
    _assert_inside_chi2(*_map_nees(sc, range(8)))


@pytest.mark.parametrize("lag", [30.0, pytest.param("auto", marks=pytest.mark.heavy)])
def test_fixed_lag_isam2_final_map_nees_inside_chi2_flat(lag):
    """The same six seeds with ``fixed_lag_s`` (measured 1.04 per dof for both lags; the
    window's own final: 3.97 with 30 s, 3.22 with ``"auto"``)."""
    sc = small_scenario(estimator=EstimatorConfig(name="isam2",
                                                  options={"fixed_lag_s": lag}))
    _assert_inside_chi2(*_map_nees(sc, range(6)))


def test_fixed_lag_final_is_the_plain_isam2_final():
    """Over the whole graph the fixed lag's final is the plain iSAM2's converged one (the
    same optimum from another start: measured 5e-5 m at seed 5), and so are the smoothed
    paths of the keyframes that left the window (their estimates when they left are cm off
    it)."""
    plain, lag = (simulate(small_scenario(estimator=EstimatorConfig(
        name="isam2", options=options)), seed=5).output
        for options in ({}, {"fixed_lag_s": 30.0}))
    np.testing.assert_allclose(lag.final.node_xy, plain.final.node_xy, atol=2e-4)
    np.testing.assert_allclose(lag.final.map_cov, plain.final.map_cov, atol=1e-6)
    np.testing.assert_allclose(lag.extras["smoothed_rover_pose"],
                               plain.extras["smoothed_rover_pose"], atol=2e-4)
