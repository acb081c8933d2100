"""The smoothers' odometry parameters: one variable per run in the batch (few variables,
fast LM), a chain of one per keyframe in iSAM2 (an update's cost does not grow with the
run), as ``odometry_parameters = "auto"`` chooses; either can be asked for."""

from __future__ import annotations

import gtsam
import pytest
from conftest import small_scenario

from phalanx.simulation.run import simulate


def _scale_variables(est) -> int:
    values = est.values if hasattr(est, "values") else est.isam.calculateEstimate()
    return sum(gtsam.Symbol(k).chr() == ord("s") for k in values.keys())


@pytest.mark.parametrize("name, chain, want_many", [
    ("batch", "auto", False), ("batch", "chain", True), ("isam2", "auto", True),
    ("isam2", "shared", False)])
def test_parameter_variables(name, chain, want_many, monkeypatch):
    seen = {}
    from phalanx.estimators import factor_graph

    cls = factor_graph.BatchSmoother if name == "batch" else factor_graph.Isam2Smoother
    original = cls.finalize

    def spy(self):
        out = original(self)
        seen["n"] = _scale_variables(self)
        return out

    monkeypatch.setattr(cls, "finalize", spy)
    sc = small_scenario()
    sc = sc.model_copy(update={"estimator": sc.estimator.model_copy(
        update={"options": {"odometry_parameters": chain}})})
    simulate(sc, 0, name)
    assert (seen["n"] > 10) if want_many else seen["n"] == 1
