"""The predicted tail where the EKF's linearization error makes it overconfident.

The plan is the fourth development plan of ``benchmarks/bench_plan.py accuracy --set dev`` (the
baseline generator, 10 nodes), the set the tail's one coefficient was calibrated on; its
Monte Carlo below is a fresh one (seeds 1000-1399, the stored dev set has seeds 0-149).
"""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.experiments import generators as gen
from phalanx.plan import predict, prediction
from phalanx.plan.verify import monte_carlo

MC_RUNS, MC_SEED = 400, 1000
MC_PERCENTILES_M = {  # (median, p75) of 400 EKF runs, seeds 1000-1399 (test_stored_... below)
    "node": (0.0918741855, 0.1720396526),
    "rover": (0.1384865982, 0.2265003363),
}
"""Their own sampling error (bootstrap, 500 resamples): median 5.5 % / 4.4 %, p75 6.3 % /
4.5 % (node / rover); the Monte Carlo's map NEES/dof median is 1.38."""


def _plan():
    return gen.baseline({"n_nodes": 10}, np.random.default_rng(103))


def test_overconfident_filter_gets_the_monte_carlo_tail(monkeypatch):
    """With the tail model the 75th percentiles are within 12 % of the Monte Carlo, the
    medians within 10 %; without it (the Gaussian analysis alone) both 75th percentiles are
    more than 15 % low (measured -19 % and -23 %), the medians unchanged within 2 %."""
    plan = _plan()
    pred = predict(plan)
    assert pred.map_nees_per_dof > 3.0  # the analysis sees the overconfidence
    for p, (median, p75) in ((pred.node_rmse, MC_PERCENTILES_M["node"]),
                             (pred.rover_rmse, MC_PERCENTILES_M["rover"])):
        assert p.median_m == pytest.approx(median, rel=0.10)
        assert p.p75_m == pytest.approx(p75, rel=0.12)
    monkeypatch.setattr(prediction, "TAIL_SPREAD_PER_LOG_NEES", 0.0)
    gaussian = predict(plan)
    for p, g, (_, p75) in ((pred.node_rmse, gaussian.node_rmse, MC_PERCENTILES_M["node"]),
                           (pred.rover_rmse, gaussian.rover_rmse, MC_PERCENTILES_M["rover"])):
        assert g.p75_m < 0.85 * p75
        assert g.median_m == pytest.approx(p.median_m, rel=0.02)


def test_tail_leaves_linear_and_consistent_analyses_alone(monkeypatch):
    """Without second-order terms the ratio is 1 and nothing is widened (the closed-form
    tests' analysis); where the linearization error is small (a collinear study plan)
    the percentiles move by less than 2 %."""
    plan = _plan()
    linear = predict(plan, draws=2, second_order=False)
    collinear = predict(gen.collinear({"c_group": "1.0", "path": "side"},
                                      np.random.default_rng(5)), draws=2)
    monkeypatch.setattr(prediction, "TAIL_SPREAD_PER_LOG_NEES", 0.0)
    assert predict(plan, draws=2, second_order=False).node_rmse == linear.node_rmse
    plain = predict(gen.collinear({"c_group": "1.0", "path": "side"},
                                  np.random.default_rng(5)), draws=2)
    for a, b in ((collinear.node_rmse, plain.node_rmse),
                 (collinear.rover_rmse, plain.rover_rmse)):
        assert a.p75_m == pytest.approx(b.p75_m, rel=0.02)


@pytest.mark.heavy
def test_stored_monte_carlo_is_the_simulators():
    """The stored percentiles are what the simulator and EKF give today (about 40 s)."""
    mc = monte_carlo(_plan(), MC_RUNS, seed=MC_SEED)
    for m, (median, p75) in ((mc.node, MC_PERCENTILES_M["node"]),
                             (mc.rover, MC_PERCENTILES_M["rover"])):
        assert (m.median_m, m.p75_m) == pytest.approx((median, p75), rel=1e-6)
