"""Consistency of ``rbpf``'s weighted mixture (final map NEES against chi-square bounds).

Measured on the built-in ``baseline`` scenario (8 nodes, 16 dof;
``python benchmarks/bench_rbpf_consistency.py --runs 16 --particles 100 --sampled 100``,
2026-12-15, load about 6): with the default Gaussian particles (100) the mean map NEES over
seeds 0-15 is 17.3, inside the 95 % interval of the mean 13.3-18.9 (the EKF's: the same
runs give the same numbers, since without ambiguity every particle is the same Kalman
filter); sampled paths (FastSLAM, ``pose = "sampled"``) at 100 particles give 4231 on the
same seeds. Sampled paths get inside only at 10,000 particles (seeds 0-7: 19.8 in
12.3-20.2; 5099 at 100, 30.1 at 1000, 21.9 at 3000), about 8 s CPU per run: ``-m heavy``.
"""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.metrics.consistency import chi2_mean_interval
from phalanx.scenario import load_scenario
from phalanx.scenario.model import EstimatorConfig
from phalanx.simulation.run import simulate


def _map_nees(options: dict, seeds: range, scenario: str = "baseline") -> tuple[float, int]:
    base = load_scenario(scenario)
    sc = base.model_copy(update={"estimator": EstimatorConfig(name="rbpf", options=options)})
    metrics = [simulate(sc, seed=seed).metrics for seed in seeds]
    return float(np.mean([m.map_nees for m in metrics])), metrics[0].map_nees_dof


def test_default_mixture_map_nees_inside_its_bounds():
    """The default rbpf (100 Gaussian particles): the mean final map NEES over 16 seeded
    baseline runs lies inside the 95 % chi-square interval of the mean (measured 17.3 in
    13.3-18.9); the same check on 100 sampled paths fails (4231: the FastSLAM mixture
    this replaced as the default)."""
    seeds = range(16)
    lo, hi = chi2_mean_interval(16, len(seeds))
    mean, dof = _map_nees({}, seeds)
    assert dof == 16
    assert lo < mean < hi, f"mean map NEES {mean:.1f} outside [{lo:.1f}, {hi:.1f}]"
    sampled, _ = _map_nees({"pose": "sampled"}, range(4))
    assert sampled > 5 * hi, f"sampled paths unexpectedly consistent: {sampled:.1f}"


def test_mixture_through_a_ring_inside_its_bounds():
    """The flip scenario's blind node is a ring of modes drawn by the particles until the
    turn; the final mixture's map NEES over 16 seeds lies inside the 95 % interval of the
    mean for its 2 dof (measured 2.53 in 1.1-3.1; node 0, dropped at the exactly known
    start, has no variance and adds no dof)."""
    seeds = range(16)
    mean, dof = _map_nees({}, seeds, "flip")
    lo, hi = chi2_mean_interval(2, len(seeds))
    assert dof == 2
    assert lo < mean < hi, f"mean map NEES {mean:.2f} outside [{lo:.2f}, {hi:.2f}]"


@pytest.mark.heavy
def test_sampled_mixture_map_nees_inside_its_bounds_with_many_particles():
    """With 10,000 sampled paths the weighted mixture's final map NEES lies inside the 95 %
    chi-square interval of the mean over 8 seeded baseline runs (measured 19.8 in
    12.3-20.2); the same check fails at 1000 particles (30.1), so a mixture covariance
    that much too small fails it."""
    seeds = range(8)
    mean, dof = _map_nees({"pose": "sampled", "particles": 10_000}, seeds)
    lo, hi = chi2_mean_interval(dof, len(seeds))
    assert dof == 16
    assert lo < mean < hi, f"mean map NEES {mean:.1f} outside [{lo:.1f}, {hi:.1f}]"
