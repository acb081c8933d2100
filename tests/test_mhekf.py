"""The multi-hypothesis EKF (``mhekf``): equal to the EKF without ambiguity, right mode on the
flip case, consistent mixture, seeded and reproducible; blind drops in the pipeline."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import small_scenario

from phalanx.errors import ConfigError
from phalanx.estimators import make_estimator, make_estimator_for
from phalanx.estimators._gaussian_sum import arc_modes, ring_modes
from phalanx.estimators.initialization import DelayedInitialization
from phalanx.events import NodePrior
from phalanx.metrics.consistency import chi2_mean_interval
from phalanx.scenario import load_scenario
from phalanx.scenario.model import EstimatorConfig, NodePlan
from phalanx.simulation.run import estimator_seed, estimator_setup, simulate
from phalanx.simulation.truth import simulate_truth

MIRROR_XY = np.array([20.0, -10.0])  # the flip scenario's mirror image of the blind node


def run_pair(scenario, seed, names, options=None):
    """The same seeded run through several estimators: {name: (truth, output)}."""
    rng = np.random.default_rng(seed)
    truth, stream = simulate_truth(scenario, rng)
    setup = estimator_setup(scenario, truth, estimator_seed(rng))
    setup = replace(setup, options=options or {})
    return truth, stream, {n: make_estimator_for(n, setup, stream).run(stream) for n in names}


def seeded_setup(scenario, seed, options=None):
    rng = np.random.default_rng(seed)
    truth, stream = simulate_truth(scenario, rng)
    setup = estimator_setup(scenario, truth, estimator_seed(rng))
    return truth, stream, replace(setup, options=options or {})


def test_compiled_head_then_bank_is_the_event_loop():
    """The steps before the first ambiguous deployment run through the EKF's compiled loop
    (flip: the blind drop at step 200), the rest through the bank: the same numbers as the
    bank event by event."""
    from phalanx.estimators.base import Estimator

    _, stream, setup = seeded_setup(load_scenario("flip"), 3)
    fast = make_estimator_for("mhekf", setup, stream).run(stream)
    slow = Estimator.run(make_estimator_for("mhekf", setup, stream), stream)
    assert fast.extras["splits"] == slow.extras["splits"] == 1
    for a, b in ((fast.rover_pose, slow.rover_pose), (fast.rover_cov, slow.rover_cov),
                 (fast.final.node_xy, slow.final.node_xy),
                 (fast.final.map_cov, slow.final.map_cov), (fast.nis, slow.nis),
                 (fast.extras["hypotheses"], slow.extras["hypotheses"]),
                 (fast.extras["best_weight"], slow.extras["best_weight"])):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert (fast.n_ranges_used, fast.n_ranges_rejected) == (slow.n_ranges_used,
                                                            slow.n_ranges_rejected)


@pytest.mark.parametrize("options", [{}, {"gyro_bias_state": True, "huber_k": 2.0}])
def test_one_hypothesis_equals_the_ekf(options):
    """No ambiguous node: the bank holds one hypothesis and is the EKF to 1e-9."""
    from phalanx.estimators.base import Estimator

    sc = small_scenario()
    for seed in (0, 1):
        _, stream, out = run_pair(sc, seed, ["ekf", "mhekf"], options)
        ekf = out["ekf"]
        _, _, setup = seeded_setup(sc, seed, options)
        # the bank's own event-by-event loop, not the EKF's compiled run it delegates to
        mh = Estimator.run(make_estimator_for("mhekf", setup, stream), stream)
        assert mh.extras["hypotheses"].max() == 1
        assert out["mhekf"].extras["hypotheses"].max() == 1
        np.testing.assert_allclose(mh.rover_pose, ekf.rover_pose, rtol=0, atol=1e-9)
        np.testing.assert_allclose(mh.rover_cov, ekf.rover_cov, rtol=0, atol=1e-9)
        np.testing.assert_allclose(mh.final.node_xy, ekf.final.node_xy, rtol=0, atol=1e-9)
        np.testing.assert_allclose(mh.final.map_cov, ekf.final.map_cov, rtol=0, atol=1e-9)
        np.testing.assert_allclose(mh.nis, ekf.nis, rtol=0, atol=1e-9)
        assert mh.n_ranges_used == ekf.n_ranges_used


def test_flip_case_right_mode_wins_after_the_turn():
    """A blind node seen only from a straight drive has two mirror solutions: the bank holds
    both until the turn, then gives the true one most of the weight (share of seeds), while
    an EKF started on the wrong side stays there."""
    sc = load_scenario("flip")
    turn_step = 400  # 40 m at 0.1 m/s
    seeds = range(6)
    right, ekf_wrong, two_before_turn = 0, 0, 0
    for seed in seeds:
        truth, stream, out = run_pair(sc, seed, ["mhekf"])
        mh = out["mhekf"]
        node = list(mh.final.node_ids).index(1)
        right += np.linalg.norm(mh.final.node_xy[node] - truth.node_xy[1]) < 0.5
        assert mh.extras["best_weight"][-1] > 0.99
        two_before_turn += mh.extras["hypotheses"][turn_step - 5] >= 2
        # the EKF told the mirror position (with a 3 m std) stays on the wrong side
        wrong = tuple(
            NodePrior(d.t_s, d.node, MIRROR_XY.copy(), 9.0 * np.eye(2))
            if d.node == 1 else d for d in stream.deployments
        )
        ekf = make_estimator("ekf", estimator_setup(sc, truth)).run(
            replace(stream, deployments=wrong))
        err = np.linalg.norm(ekf.final.node_xy[list(ekf.final.node_ids).index(1)]
                             - truth.node_xy[1])
        ekf_wrong += err > 5.0
    assert right == len(seeds), f"right mode in {right}/{len(seeds)} seeds"
    assert two_before_turn == len(seeds), "the mirror hypothesis should survive the straight leg"
    assert ekf_wrong == len(seeds), "EKF recovered from the wrong side in some seeds"


def test_mixture_nees_inside_bounds_with_blind_drops():
    """Two of five nodes are blind drops (launch range only): the moment-matched mixture's
    map NEES over seeded runs lies inside the 95 % chi-square interval of the mean."""
    nodes = [n.model_copy(update={"blind": "range_only"}) if i in (1, 3) else n
             for i, n in enumerate(small_scenario().nodes)]
    sc = small_scenario(nodes=nodes, estimator=EstimatorConfig(name="mhekf"))
    runs = 30
    vals = [simulate(sc, seed=seed).metrics.map_nees for seed in range(runs)]
    lo, hi = chi2_mean_interval(10, runs)
    mean = float(np.mean(vals))
    assert lo <= mean <= hi, f"mixture map NEES {mean:.2f} outside [{lo:.2f}, {hi:.2f}]"


def test_bank_bounded_and_reproducible():
    """Hypotheses never exceed max_hypotheses; the same seed gives the same numbers."""
    sc = load_scenario("flip")
    sc = sc.model_copy(update={"estimator": EstimatorConfig(
        name="mhekf", options={"max_hypotheses": 8, "ring_spacing_m": 1.0})})
    a, b = simulate(sc, seed=3), simulate(sc, seed=3)
    assert a.output.extras["hypotheses"].max() <= 8
    assert a.output.extras["max_hypotheses_seen"] <= 8
    np.testing.assert_array_equal(a.output.rover_pose, b.output.rover_pose)
    assert a.metrics == b.metrics


def test_mode_sets():
    """Ring: about 2 pi R / d modes, equal weights, tangential std dtheta R / 3; arc:
    Gaussian prior weights centred on the target azimuth."""
    ring = ring_modes(10.0, 2.0, 100)
    assert ring.size == 32
    np.testing.assert_allclose(np.exp(ring.log_weight).sum(), 1.0)
    np.testing.assert_allclose(np.sqrt(ring.var_azimuth_rad2) * 10.0,
                               2 * np.pi / 32 * 10.0 / 3.0)
    assert ring_modes(10.0, 2.0, 12).size == 12
    arc = arc_modes(0.3, 0.2, 20.0, 2.0, 64)
    w = np.exp(arc.log_weight)
    np.testing.assert_allclose(w.sum(), 1.0)
    assert abs(arc.azimuth_rad[np.argmax(w)] - 0.3) < 0.1
    assert np.isclose(arc.azimuth_rad.min(), 0.3 - 0.6) and np.isclose(arc.azimuth_rad.max(),
                                                                      0.3 + 0.6)


def test_blind_drops_in_the_pipeline():
    """Blind drops change no draw of the run; the EKF gets the delayed initialisation, the
    bank initialises the node itself; the EKF alone on such a stream is a clear error."""
    sc = load_scenario("flip")
    seen = sc.model_copy(update={"nodes": [n.model_copy(update={"blind": "none"})
                                           for n in sc.nodes]})
    t_blind, s_blind = simulate_truth(sc, np.random.default_rng(0))
    t_seen, s_seen = simulate_truth(seen, np.random.default_rng(0))
    np.testing.assert_array_equal(t_blind.node_xy, t_seen.node_xy)
    np.testing.assert_array_equal(s_blind.range_m, s_seen.range_m)
    assert isinstance(s_blind.deployments[1], NodePrior)
    setup = estimator_setup(sc, t_blind)
    assert isinstance(make_estimator_for("ekf", setup, s_blind), DelayedInitialization)
    assert not isinstance(make_estimator_for("mhekf", setup, s_blind), DelayedInitialization)
    with pytest.raises(ConfigError, match="needs a prior"):
        make_estimator("ekf", setup).run(s_blind)
    with pytest.raises(ValueError, match="range_only"):
        NodePlan(launch_at_s=0, drop=True, blind="range_only")


def test_bad_options_are_clear_errors():
    sc = small_scenario(estimator=EstimatorConfig(name="mhekf", options={"max_hypothesis": 3}))
    with pytest.raises(ConfigError, match="max_hypothesis"):
        simulate(sc, seed=0)
    # an EKF option the bank's update does not implement is refused, not ignored
    sc = small_scenario(estimator=EstimatorConfig(name="mhekf", options={"iterations": 3}))
    with pytest.raises(ConfigError, match="iterations"):
        simulate(sc, seed=0)


def test_mhekf_metrics_on_blind_range_only_drops():
    """With two blind (range-only) drops in the small scenario the bank ends near the EKF
    that was told the launch direction."""
    nodes = [n.model_copy(update={"blind": "range_only"}) if i in (1, 3) else n
             for i, n in enumerate(small_scenario().nodes)]
    blind = small_scenario(nodes=nodes)
    seen = small_scenario()
    errs = []
    for seed in range(4):
        mh = simulate(blind, seed=seed, estimator="mhekf").metrics.node_rmse_m
        ekf = simulate(seen, seed=seed, estimator="ekf").metrics.node_rmse_m
        errs.append((mh, ekf))
    errs = np.array(errs)
    assert np.all(errs[:, 0] < errs[:, 1] + 0.3), errs


def test_rings_from_rover_ranges_wait_instead_of_cutting_the_bank():
    """Two unknown nodes whose first rover ranges come while the first ring is still
    unresolved: the second ring waits (its ranges refused and counted) until the bank holds
    it without a cut, and both still end initialised and near the truth."""
    from phalanx.experiments.generators import ambiguity

    sc = ambiguity({"case": "blind_unknown", "n_nodes": 3, "n_blind": 2},
                   np.random.default_rng(4))
    truth, stream, setup = seeded_setup(sc, 2, {"max_hypotheses": 30})
    est = make_estimator_for("mhekf", setup, stream)
    splits = []
    split = est._split

    def spy(modes, range_m, var_range, *args, **kwargs):
        splits.append((est.size, modes.size))
        split(modes, range_m, var_range, *args, **kwargs)

    est._split = spy
    out = est.run(stream)
    assert len(splits) == 2 and out.extras["never_initialized"] == []
    assert all(h == 1 or h * m <= 30 for h, m in splits)
    waited = out.extras["ranges_before_init"]
    _, _, free = seeded_setup(sc, 2, {"max_hypotheses": 1024})
    assert waited > make_estimator_for("mhekf", free, stream).run(stream).extras[
        "ranges_before_init"]
    err = np.linalg.norm(out.final.node_xy - truth.node_xy[list(out.final.node_ids)], axis=1)
    assert err.max() < 1.0
