"""iSAM2's final convergence (:meth:`Isam2Smoother.finalize`): two Gauss-Newton steps
relinearized at the estimate give Levenberg-Marquardt's converged map and marginals, and a
graph on which the steps do not contract goes to Levenberg-Marquardt.

Measured on the small scenario, seeds 0-2, against Levenberg-Marquardt's convergence: the
two steps leave the map within 1e-8 m and the marginal stds within 5e-5 (relative);
iSAM2's own estimate is 0.9-3.6 cm and 2.5-10 % off (docs/benchmarks.md, Plaza section,
for Plaza 2)."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from conftest import small_scenario

import phalanx.estimators.factor_graph as fg
from phalanx.scenario import EstimatorConfig
from phalanx.simulation.run import simulate


def _final(seed: int, **options):
    sc = small_scenario(estimator=EstimatorConfig(name="isam2", options=options))
    return simulate(sc, seed=seed).output.final


def _std(final) -> np.ndarray:
    return np.sqrt(np.diag(final.map_cov))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_two_gauss_newton_steps_give_levenberg_marquardts_final(seed, monkeypatch):
    fast = _final(seed)
    own = _final(seed, converge_final=False)
    monkeypatch.setattr(fg, "gauss_newton_steps", lambda *args: None)  # the LM path
    converged = _final(seed)
    assert np.abs(fast.node_xy - converged.node_xy).max() < 1e-6
    assert np.abs(_std(fast) / _std(converged) - 1.0).max() < 2e-4
    # the steps matter: iSAM2's own map is off the converged one by centimetres
    assert np.abs(own.node_xy - converged.node_xy).max() > 5e-3
    assert np.abs(_std(own) / _std(converged) - 1.0).max() > 1e-2


def _atan_graph(x0: float) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """One residual ``atan(x)``: Gauss-Newton overshoots from ``|x0|`` above about 1.39
    (the steps grow), Levenberg-Marquardt converges to 0."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        x = float(values.atVector(this.keys()[0])[0])
        if jac is not None:
            jac[0] = np.array([[1.0 / (1.0 + x * x)]])
        return np.array([math.atan(x)])

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], error))
    values = gtsam.Values()
    values.insert(0, np.array([x0]))
    return graph, values


def test_gauss_newton_steps_refuse_a_growing_step():
    graph, values = _atan_graph(2.0)
    assert fg.gauss_newton_steps(graph, values, 2) is None
    assert abs(fg.levenberg_marquardt(graph, values, 100).atVector(0)[0]) < 1e-3


def test_gauss_newton_steps_converge_where_they_contract():
    graph, values = _atan_graph(0.5)
    stepped = fg.gauss_newton_steps(graph, values, 4)
    assert stepped is not None
    # Newton on atan converges cubically near 0: 0.5 -> -0.08 -> 3e-4 -> 0
    assert abs(stepped[0].atVector(0)[0]) < 1e-9
