"""First-estimate Jacobians in mhekf's bank (and rbpf's Gaussian particles, which run on it):
the EKF's ``x_first`` per hypothesis, so that a range between two static nodes keeps its
row at the nodes' first estimates (docs/terrain.md "EKF divergence"; docs/estimators.md)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from phalanx.errors import ConfigError
from phalanx.estimators import estimator_class
from phalanx.estimators.base import Estimator
from phalanx.estimators.ekf import ExtendedKalmanFilter
from phalanx.estimators.mhekf import MultiHypothesisEkf, split_stream
from phalanx.events import Ranges
from phalanx.metrics.consistency import nees, pose_error
from phalanx.metrics.errors import sample_steps
from phalanx.scenario import load_scenario
from phalanx.simulation.run import estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

FEJ = {"first_estimate_jacobians": True}


def _crater(estimator: str = "ekf_fej", dt_s: float = 5.0, blind: int | None = None,
            options: dict | None = None, flat: bool = False):
    """The built-in crater, coarsened to ``dt_s`` (as the golden runs), node ``blind`` a
    ``range_only`` blind drop (a ring of modes at its launch)."""
    sc = load_scenario("crater")
    nodes = list(sc.nodes)
    if blind is not None:
        nodes[blind] = nodes[blind].model_copy(update={"blind": "range_only"})
    est = sc.estimator.model_copy(update={"name": estimator, "options": options or {}})
    return sc.model_copy(update={
        "nodes": nodes, "estimator": est, "terrain": None if flat else sc.terrain,
        "rover": sc.rover.model_copy(update={"dt_s": dt_s})})


def _assert_same(a, b):
    for got, want in ((a.rover_pose, b.rover_pose), (a.rover_cov, b.rover_cov),
                      (a.final.node_xy, b.final.node_xy), (a.final.map_cov, b.final.map_cov),
                      (a.nis, b.nis)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_bank_with_fej_is_ekf_fej_event_by_event():
    """One hypothesis on the crater, every event through the bank's handlers (its default on
    terrain: first-estimate Jacobians): ``ekf_fej``'s event-by-event numbers to 1e-9, while
    the plain EKF's rover path is more than 0.1 m away (0.28 m measured at this seed)."""
    sc = _crater()
    truth, stream = simulate_truth(sc, np.random.default_rng(0))
    setup = estimator_setup(sc, truth)
    bank = Estimator.run(MultiHypothesisEkf(replace(setup, options={})), stream)
    fej = Estimator.run(ExtendedKalmanFilter(replace(setup, options=FEJ)), stream)
    plain = Estimator.run(ExtendedKalmanFilter(replace(setup, options={})), stream)
    _assert_same(bank, fej)
    assert np.abs(plain.rover_pose[:, :2] - fej.rover_pose[:, :2]).max() > 0.1
    assert bank.n_ranges_used > 1000


@pytest.mark.parametrize("name", ["mhekf", "rbpf"])
def test_crater_runs_are_ekf_fej(name):
    """``phalanx simulate crater --estimator mhekf`` (or rbpf) is ``ekf_fej``'s run (no
    ambiguity: one hypothesis), and with the option off the plain EKF's."""
    for options, twin in (({}, "ekf_fej"), ({"first_estimate_jacobians": False}, "ekf")):
        got = simulate(_crater(name, options=options), seed=0).output
        want = simulate(_crater(twin), seed=0).output
        _assert_same(got, want)


def test_fej_default_follows_the_terrain():
    """Unset: on with a terrain map, off flat (the flat runs stay the plain EKF's, bit for
    bit); either way when given. The sampled rbpf refuses it in one line."""
    for flat, on in ((False, True), (True, False)):
        sc = _crater("mhekf", flat=flat)
        truth, _ = simulate_truth(sc, np.random.default_rng(0))
        setup = estimator_setup(sc, truth)
        for name in ("mhekf", "rbpf"):
            for options, want in (({}, on), (FEJ, True),
                                  ({"first_estimate_jacobians": False}, False)):
                est = estimator_class(name)(replace(setup, options=options))
                assert (est.XF is not None) == want, (name, flat, options)
                assert est.ekf.options.first_estimate_jacobians == want
        with pytest.raises(ConfigError, match="pose = 'gaussian'"):
            estimator_class("rbpf")(replace(setup, options={"pose": "sampled", **FEJ}))


def test_each_hypothesis_keeps_its_own_first_estimates():
    """After a ring split on the crater (node 2 a blind drop), hypothesis ``h`` of the bank
    updates a node-node range exactly as ``ekf_fej`` holding that hypothesis' state and
    first estimates (its own mode's placement for the ring node, the launch estimates of
    the older nodes, not their current means: those would give another update)."""
    sc = _crater("mhekf", blind=2)
    truth, stream = simulate_truth(sc, np.random.default_rng(1))
    setup = estimator_setup(sc, truth)
    head, _ = split_stream(stream, int(truth.launch_steps[2]) + 3)
    bank = MultiHypothesisEkf(replace(setup, options={"merge_chi2": 0.0, "prune_ratio": 1e-300}))
    bank.run(head)
    assert bank.size >= 3
    ring, old = bank.column(2), bank.column(0)
    assert np.ptp(bank.XF[:, ring]) > 1.0  # every mode its own first estimate
    assert np.abs(bank.XF[:, old:old + 2] - bank.X[:, old:old + 2]).min() > 1e-3
    z = np.hypot(*(truth.node_xy[2] - truth.node_xy[0]))
    event = Ranges(float(head.times_s[-1]), 2, np.array([0]), np.array([z]), 0.1)
    before = [(bank.X[h].copy(), bank.P[h].copy(), bank.XF[h].copy()) for h in range(bank.size)]
    bank.update_ranges(event)
    for h, (x, p, first) in enumerate(before):
        for firsts, same in ((first, True), (x, False)):
            ekf = ExtendedKalmanFilter(replace(setup, options=FEJ))
            ekf.state.x, ekf.state.P, ekf.state.n = x.copy(), p.copy(), bank.n
            ekf.state.slots, ekf._first = dict(bank.slots), firsts.copy()
            ekf.steps_seen = bank.steps_seen
            ekf.update_ranges(event)
            gap = np.abs(ekf.state.x[:bank.n] - bank.X[h, :bank.n]).max()
            assert (gap < 1e-9) == same, (h, same, gap)


def _diverged(scenario, seeds: range) -> int:
    """Runs whose time-averaged rover NEES (3 dof) exceeds 20 (tests/test_terrain_ekf.py's
    rule)."""
    count = 0
    for seed in seeds:
        res = simulate(scenario, seed=seed)
        truth, out = res.truth, res.output
        idx = sample_steps(truth.times_s.shape[0] - 1, scenario.metrics.rover_samples)[1:]
        step = nees(pose_error(truth.rover_poses[idx], out.rover_pose[idx]), out.rover_cov[idx])
        count += int(np.mean(step) > 20.0)
    return count


@pytest.mark.heavy
@pytest.mark.parametrize("name", ["mhekf", "rbpf"])
def test_crater_divergence_count(name):
    """30 seeds of the built-in crater (1 s steps): with their default first-estimate
    Jacobians mhekf and rbpf diverge on none (``ekf_fej`` 0/300), the option off on at
    least 3 (6/30 measured, the plain EKF's; 20 % over 300). A blind drop on the floor
    (node 2, a ring of modes carried by the bank) keeps it at none."""
    seeds = range(30)
    assert _diverged(_crater(name, dt_s=1.0), seeds) == 0
    assert _diverged(_crater(name, dt_s=1.0, blind=2), seeds) == 0
    assert _diverged(_crater(name, dt_s=1.0, options={"first_estimate_jacobians": False}),
                     seeds) >= 3
