"""mhekf and rbpf on a team of rovers: one joint bank over every rover's motion block.

With one hypothesis the team bank is the team EKF (flat and on terrain); a team whose second
rover never moves is the single-rover bank; a blind node seen from one rover's straight
drive keeps its mirror hypothesis until the other rover ranges it from off that line, which
picks the right one, while the team EKF told the mirror stays there; rbpf's resampling is
seeded and keeps the particle count; the sampled-path rbpf refuses a team in one line."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from team_checks import assert_team_nees_in_bounds

from phalanx.errors import ConfigError
from phalanx.estimators import make_estimator, make_estimator_for
from phalanx.estimators.base import Estimator
from phalanx.events import NodePrior
from phalanx.scenario import load_scenario
from phalanx.scenario.model import EstimatorConfig
from phalanx.simulation.run import estimator_seed, make_rng
from phalanx.simulation.team import simulate_team, simulate_team_truth, team_setup

ROOT = Path(__file__).resolve().parents[1]
TRUE_XY, MIRROR_XY = np.array([20.0, 10.0]), np.array([20.0, -10.0])


@pytest.fixture(scope="module")
def team_flip():
    return load_scenario(ROOT / "docs/examples/team_flip.toml")


def team_run(scenario, seed, options=None):
    """One seeded team run: truth, stream and the team setup (its own generator seeded)."""
    truth, stream, told = simulate_team_truth(scenario, make_rng(seed))
    setup = replace(team_setup(scenario, truth, told), options=options or {},
                    rng=np.random.default_rng(seed))
    return truth, stream, setup


def assert_same_run(a, b, atol=1e-9):
    for x, y in ((a.team_pose, b.team_pose), (a.team_cov, b.team_cov),
                 (a.rover_pose, b.rover_pose), (a.final.node_xy, b.final.node_xy),
                 (a.final.map_cov, b.final.map_cov), (a.nis, b.nis)):
        np.testing.assert_allclose(x, y, rtol=0, atol=atol)
    assert (a.n_ranges_used, a.n_ranges_rejected) == (b.n_ranges_used, b.n_ranges_rejected)


@pytest.mark.parametrize("source, fej", [
    ("team", False), (str(ROOT / "docs/examples/team_crater.toml"), True)])
def test_team_bank_with_one_hypothesis_is_the_team_ekf(source, fej):
    """No ambiguous node: the team bank's own event loop (every rover's prediction from its
    odometry, rover-node, node-node and rover-rover ranges, launches by both rovers, the
    anchor fix) equals the team EKF's compiled run to 1e-9, flat and on terrain (where the
    bank's default is the EKF with first-estimate Jacobians)."""
    sc = load_scenario(source)
    for name in ("mhekf", "rbpf") if not fej else ("mhekf",):  # one bank class: on terrain once
        _, stream, setup = team_run(sc, 1)
        bank = Estimator.run(make_estimator_for(name, setup, stream), stream)
        ekf = make_estimator("ekf", replace(setup, options={
            "first_estimate_jacobians": fej})).run(stream)
        assert bank.extras["hypotheses"].max() == 1
        assert bank.team_pose.shape == ekf.team_pose.shape == (stream.n_steps + 1, 2, 3)
        assert_same_run(bank, ekf)
        assert (stream.range_member < -1).any() and ((stream.range_member < 0)
                                                     & (stream.range_other < 0)).any()


def test_team_flip_the_other_rover_picks_the_right_mode(team_flip):
    """The blind node seen only from south's straight drive has two mirror solutions; the
    bank keeps both until north first ranges it (from 20 m off the line), then gives the true
    one the weight, on every seed, with the compiled head then the bank; the team EKF told
    the mirror (3 m std) stays more than 2 m off on every seed (measured: 40 of 40 seeds
    right for mhekf and rbpf, 40 of 40 kept both until north, the EKF 19-24 m off)."""
    sc = team_flip
    seeds = range(5)
    right, held, ekf_wrong = {"mhekf": 0, "rbpf": 0}, 0, 0
    for seed in seeds:
        truth, stream, setup = team_run(sc, seed)
        assert np.allclose(truth.node_xy[1], TRUE_XY, atol=2.0)
        north = (((stream.range_member == -2) & (stream.range_other == 1))
                 | ((stream.range_member == 1) & (stream.range_other == -2)))
        first_north = int(stream.range_step[north][0])
        for name in right:
            out = make_estimator_for(name, setup, stream).run(stream)
            node = list(out.final.node_ids).index(1)
            right[name] += np.linalg.norm(out.final.node_xy[node] - truth.node_xy[1]) < 0.5
            assert out.extras["best_weight"][-1] > 0.99
            if name == "mhekf":
                held += out.extras["hypotheses"][first_north - 1] >= 2
        wrong = tuple(NodePrior(d.t_s, d.node, MIRROR_XY.copy(), 9.0 * np.eye(2), rover=d.rover)
                      if d.node == 1 else d for d in stream.deployments)
        ekf = make_estimator("ekf", setup).run(replace(stream, deployments=wrong))
        err = np.linalg.norm(ekf.final.node_xy[list(ekf.final.node_ids).index(1)]
                             - truth.node_xy[1])
        ekf_wrong += err > 2.0
    assert right == {"mhekf": len(seeds), "rbpf": len(seeds)}, right
    assert held == len(seeds), "the mirror hypothesis should survive south's straight leg"
    assert ekf_wrong == len(seeds)


def test_team_of_a_moving_and_a_passive_rover_is_the_single_bank():
    """The single rover's flip stream as a team of two whose second rover never moves nor
    ranges: the team bank (split, merges and pruning over both rovers' blocks) gives rover
    0 and the map of the single-rover bank to 1e-9, compiled head or event loop."""
    from phalanx.simulation.run import estimator_seed, estimator_setup
    from phalanx.simulation.truth import simulate_truth

    sc = load_scenario("flip")
    rng = np.random.default_rng(3)
    truth, stream = simulate_truth(sc, rng)
    setup = estimator_setup(sc, truth, estimator_seed(rng))
    team = replace(setup, initial_pose=np.array([setup.initial_pose, [5.0, 5.0, 1.0]]),
                   initial_cov=np.zeros((6, 6)), rng=None)
    pair = replace(stream, n_rovers=2)
    for name in ("mhekf", "rbpf"):
        one = make_estimator_for(name, replace(setup, rng=None), stream).run(stream)
        for run in (lambda e: e.run(pair), lambda e: Estimator.run(e, pair)):
            two = run(make_estimator_for(name, team, pair))
            assert two.extras["splits"] == one.extras["splits"] == 1
            np.testing.assert_allclose(two.team_pose[:, 0], one.rover_pose, rtol=0, atol=1e-9)
            np.testing.assert_allclose(two.team_cov[:, 0], one.rover_cov, rtol=0, atol=1e-9)
            np.testing.assert_allclose(two.final.node_xy, one.final.node_xy, rtol=0, atol=1e-9)
            np.testing.assert_allclose(two.final.map_cov, one.final.map_cov, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(two.extras["hypotheses"], one.extras["hypotheses"])
            assert np.all(two.team_pose[:, 1] == [5.0, 5.0, 1.0])


def test_team_rbpf_seeded_resampling_keeps_the_count(team_flip):
    """rbpf on the team flip: the same seed gives the same numbers, another seed of the
    estimator's generator other draws; the particles always total ``particles``."""
    _, stream, setup = team_run(team_flip, 2, {"particles": 60})
    a = make_estimator_for("rbpf", setup, stream)
    out_a = a.run(stream)
    out_b = make_estimator_for("rbpf", replace(setup, rng=np.random.default_rng(2)),
                               stream).run(stream)
    np.testing.assert_array_equal(out_a.team_pose, out_b.team_pose)
    assert int(a.counts.sum()) == 60 and np.all(out_a.extras["particles"] == 60)
    assert out_a.extras["hypotheses"].max() > 1
    other = make_estimator_for("rbpf", replace(setup, rng=np.random.default_rng(7)), stream)
    other.run(stream)
    assert int(other.counts.sum()) == 60


def test_simulate_team_seeds_the_estimator_from_the_run(team_flip):
    """``simulate_team`` gives the estimator a generator drawn from the run's own after the
    truth (as a single rover's run does): rbpf's draws follow the run's seed (before, every
    team run drew from ``default_rng(0)``), and the run repeats bit for bit."""
    sc = team_flip.model_copy(update={"estimator": EstimatorConfig(
        name="rbpf", options={"particles": 60})})
    got = simulate_team(sc, seed=3)
    rng = make_rng(3)
    truth, stream, told = simulate_team_truth(sc, rng)
    drawn = team_setup(sc, truth, told, estimator_seed(rng))
    want = make_estimator_for("rbpf", drawn, stream).run(stream)
    np.testing.assert_array_equal(got.output.team_pose, want.team_pose)
    fixed = make_estimator_for("rbpf", team_setup(sc, truth, told), stream).run(stream)
    assert not np.array_equal(got.output.team_pose, fixed.team_pose)
    np.testing.assert_array_equal(simulate_team(sc, seed=3).output.team_pose,
                                  got.output.team_pose)


def test_sampled_rbpf_refuses_a_team_in_one_line():
    _, stream, setup = team_run(load_scenario("team"), 0, {"pose": "sampled"})
    with pytest.raises(ConfigError, match="pose = 'sampled' handles one rover.*'gaussian'"):
        make_estimator_for("rbpf", setup, stream)


def test_team_refusal_lists_the_bank():
    """An estimator without a team names the team estimators, the bank among them."""
    from types import SimpleNamespace

    _, stream, setup = team_run(load_scenario("team"), 0)
    single = SimpleNamespace(name="single", supports_team=False, setup=setup)
    with pytest.raises(ConfigError, match=r"handles one rover; .*team of 2 \(team estimators"
                       r": .*mhekf, rbpf\)"):
        Estimator.check_team(single, stream)


@pytest.mark.heavy
def test_team_mhekf_mixture_nees_with_blind_drops():
    """Two of the team's five nodes blind range-only drops (one per rover): over 100 seeded
    runs each rover's final NEES and the map NEES of the mixture inside their 99 %
    chi-square intervals of the mean (about 7 s CPU; measured: rovers 2.61 / 2.57 in
    [2.41, 3.67], map 7.95 in [7.01, 9.07])."""
    sc = load_scenario("team").with_blind({1, 3}).model_copy(
        update={"estimator": EstimatorConfig(name="mhekf")})
    assert_team_nees_in_bounds(sc, 100)


@pytest.mark.heavy
def test_team_rbpf_loses_a_ring_mode_rarely():
    """rbpf (100 particles) on the same 100 runs: at most 2 end with a node on a wrong mode
    (node RMSE above 1 m; measured 0 of 100 with each run's own estimator generator, map
    NEES 7.98 in [7.01, 9.07]; 1 when every team run drew from ``default_rng(0)``: seed 93,
    where the resampling after the first ring's modes thinned to three dropped the true
    one, which mhekf kept), and the others' map NEES inside the 99 % chi-square interval of
    the mean."""
    from scipy.stats import chi2

    sc = load_scenario("team").with_blind({1, 3}).model_copy(
        update={"estimator": EstimatorConfig(name="rbpf")})
    runs = [simulate_team(sc, seed=seed).metrics for seed in range(100)]
    good = [m.map_nees for m in runs if m.node_rmse_m < 1.0]
    assert len(good) >= 98, len(good)
    dof = runs[0].map_nees_dof
    lo, hi = chi2.ppf([0.005, 0.995], dof * len(good)) / len(good)
    assert lo <= np.mean(good) <= hi, (np.mean(good), lo, hi)


def test_team_mixture_with_blind_drops_ends_on_the_truth():
    """The same blind drops over a few seeds: both banks split twice (one ring per rover)
    and every node ends within 0.2 m of the truth (measured: at most 0.08 m, 100 seeds)."""
    sc = load_scenario("team").with_blind({1, 3})
    for seed in range(3):
        for name in ("mhekf", "rbpf"):
            res = simulate_team(sc, seed=seed, estimator=name)
            assert res.output.extras["splits"] == 2
            assert res.metrics.node_rmse_m < 0.2



def test_compare_on_a_team_scenario():
    """`phalanx compare` on a team: every estimator jointly on the same team runs, scored
    with the pooled team metrics; without ambiguity the bank's numbers are the EKF's, and
    with a blind drop per rover the EKF (delayed initialization) and the bank both place
    every node."""
    from phalanx.experiments.compare import compare

    result = compare(load_scenario("team"), ["ekf", "mhekf"], runs=2, seed=5)
    for field in ("rover_rmse_m", "node_rmse_m", "map_nees", "rover_nees_mean"):
        np.testing.assert_allclose(result.values("mhekf", field), result.values("ekf", field),
                                   rtol=0, atol=1e-9)
    assert len(set(result.values("ekf", "node_rmse_m"))) == 2  # two different runs
    blind = compare(load_scenario("team").with_blind({1, 3}), ["ekf", "mhekf"], runs=1)
    for label in ("ekf", "mhekf"):
        assert blind.values(label, "node_rmse_m")[0] < 0.3


def test_stretches_back_to_one_hypothesis_run_compiled():
    """Two blind drops (one per rover): the bank splits twice, each ring resolves, and the
    stretches with one hypothesis between and after run through the team EKF's compiled
    loop (three hand-overs); the numbers, hypothesis counts and range statistics are the
    bank's own event loop's to 1e-9."""
    sc = load_scenario("team").with_blind({1, 3})
    _, stream, setup = team_run(sc, 0)
    for name in ("mhekf", "rbpf"):
        fast = make_estimator_for(name, replace(setup, rng=np.random.default_rng(1)), stream)
        calls = []
        compiled = fast.ekf.run_compiled
        fast.ekf.run_compiled = (lambda head, calls=calls, compiled=compiled:
                                 calls.append(head.n_steps) or compiled(head))
        out = fast.run(stream)
        slow = Estimator.run(make_estimator_for(
            name, replace(setup, rng=np.random.default_rng(1)), stream), stream)
        assert len(calls) == 3 and sum(calls) > 0.9 * stream.n_steps, calls
        assert out.extras["splits"] == slow.extras["splits"] == 2
        assert_same_run(out, slow)
        for key in ("hypotheses", "best_weight"):
            np.testing.assert_allclose(out.extras[key], slow.extras[key], rtol=0, atol=1e-9)


def test_team_generator_blind_drops_keep_the_placements():
    """The team generator's ``n_blind``: the last nodes of each rover's share become blind
    range-only drops (never the anchor); every placement and draw is the one without."""
    from phalanx.experiments.generators import team

    plain = team({"n_rovers": 2, "n_nodes": 6}, np.random.default_rng(3))
    blind = team({"n_rovers": 2, "n_nodes": 6, "n_blind": 2}, np.random.default_rng(3))
    kinds = [[n.blind for n in r.nodes] for r in blind.rovers]
    assert kinds == [["none", "range_only", "range_only"]] * 2
    for a, b in zip(plain.rovers, blind.rovers, strict=True):
        assert [n.model_copy(update={"blind": "none"}) for n in b.nodes] == a.nodes
    assert blind.rovers[0].nodes[0].anchor
    with pytest.raises(ConfigError, match="n_blind"):
        team({"n_blind": -1}, np.random.default_rng(0))
