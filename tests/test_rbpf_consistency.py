"""Consistency of ``rbpf``'s weighted mixture (final map NEES against chi-square bounds).

Measured on the built-in ``baseline`` scenario (8 nodes, 16 dof; seeds 0-7;
``python benchmarks/bench_rbpf_consistency.py --runs 8 --particles 100 1000 3000 10000``,
2026-12-15, load 7-9): mean map NEES 5099 at 100 particles (the default), 30.1 at 1000,
21.9 at 3000 and 19.8 at 10,000, against the 95 % interval of the mean 12.3-20.2 (the EKF
on the same seeds: 18.8). FastSLAM's path degeneracy makes the mixture overconfident at
any count the speed goal allows (docs/estimators.md, "Where they fail"); with 10,000
particles it is inside. About 8 s CPU per run: behind ``-m heavy``.
"""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.metrics.consistency import chi2_mean_interval
from phalanx.scenario import load_scenario
from phalanx.scenario.model import EstimatorConfig
from phalanx.simulation.run import simulate

SEEDS = range(8)


def _map_nees(particles: int) -> tuple[float, int]:
    base = load_scenario("baseline")
    sc = base.model_copy(update={"estimator": EstimatorConfig(
        name="rbpf", options={"particles": particles})})
    metrics = [simulate(sc, seed=seed).metrics for seed in SEEDS]
    return float(np.mean([m.map_nees for m in metrics])), metrics[0].map_nees_dof


@pytest.mark.heavy
def test_mixture_map_nees_inside_its_bounds_with_many_particles():
    """With 10,000 particles the weighted mixture's final map NEES lies inside the 95 %
    chi-square interval of the mean over 8 seeded baseline runs (measured 19.8 in
    12.3-20.2); the same check fails at 1000 particles (30.1), so a mixture covariance
    that much too small fails it."""
    mean, dof = _map_nees(10_000)
    lo, hi = chi2_mean_interval(dof, len(SEEDS))
    assert dof == 16
    assert lo < mean < hi, f"mean map NEES {mean:.1f} outside [{lo:.1f}, {hi:.1f}]"
