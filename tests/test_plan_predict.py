"""The planner's prediction against closed forms and against the real Monte Carlo."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from phalanx.cli import main
from phalanx.errors import ConfigError
from phalanx.plan import predict
from phalanx.plan.prediction import nominal_analysis
from phalanx.plan.verify import first_order_response, monte_carlo
from phalanx.scenario import (
    Command,
    EstimatorConfig,
    NodePlan,
    NoiseConfig,
    RangingConfig,
    RoverConfig,
    Scenario,
    load_scenario,
)
from phalanx.simulation.run import simulate


def _stationary(steps: int, **ranging) -> Scenario:
    """A rover that never moves (no speed noise), one node launched 10 m away at 30 deg."""
    return Scenario(
        name="stationary",
        rover=RoverConfig(commands=[Command(speed_mps=0.0, duration_s=float(steps))]),
        nodes=[NodePlan(launch_at_s=0.0, range_m=10.0, azimuth_deg=30.0)],
        noise=NoiseConfig(sigma_speed_mps=0.0, sigma_launch_range_fraction=0.1,
                          sigma_launch_azimuth_deg=5.0, sigma_range_m=0.2),
        ranging=RangingConfig(pairs="rover", **ranging),
    )


def _generalized_chi_quantiles(lam: np.ndarray, q: list[float]) -> np.ndarray:
    z = np.random.default_rng(123).standard_normal((2_000_000, lam.size))
    return np.percentile(np.sqrt((z * z) @ lam), q)


def test_one_node_stationary_rover_matches_the_information_sum():
    """Launch prior sigma_rho along the line of sight, rho sigma_beta across; K ranges of
    sigma_r add K / sigma_r^2 of information along the line of sight only."""
    steps = 50
    pred = predict(_stationary(steps), draws=0, second_order=False)
    rho, sig_rho, sig_beta, sig_r = 10.0, 1.0, math.radians(5.0), 0.2
    along = 1.0 / (1.0 / sig_rho**2 + steps / sig_r**2)
    across = (rho * sig_beta) ** 2
    u = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    v = np.array([-u[1], u[0]])
    expected = along * np.outer(u, u) + across * np.outer(v, v)
    np.testing.assert_allclose(pred.node_cov[0], expected, rtol=1e-6, atol=1e-12)
    # a consistent case: the filter's own covariance is its error covariance
    np.testing.assert_allclose(pred.filter_node_cov[0], expected, rtol=1e-6, atol=1e-12)
    exact = _generalized_chi_quantiles(np.array([along, across]), [50, 75, 95])
    got = [pred.node_rmse.median_m, pred.node_rmse.p75_m, pred.node_rmse.p95_m]
    np.testing.assert_allclose(got, exact, rtol=0.03)
    assert pred.rover_rmse.p95_m < 1e-9  # the rover never moves and starts known


def test_anchor_without_ranges_keeps_exactly_the_anchor_sigma():
    scenario = Scenario(
        name="anchors",
        rover=RoverConfig(waypoints_m=[(20.0, 0.0)]),
        nodes=[NodePlan(launch_at_distance_m=d, range_m=5.0, azimuth_deg=90.0, anchor=True)
               for d in (2.0, 10.0)],
        ranging=RangingConfig(comm_range_m=0.01),
    )
    pred = predict(scenario, draws=0)
    sigma = scenario.noise.sigma_anchor_m
    np.testing.assert_allclose(pred.node_cov, np.broadcast_to(sigma**2 * np.eye(2), (2, 2, 2)),
                               rtol=1e-12)
    assert pred.node_rmse is None  # anchors are not in the node metric
    assert not pred.scored.any()


def test_prediction_is_reproducible_and_under_a_second_for_the_default():
    scenario = load_scenario("default")
    predict(scenario, draws=1)  # compile / warm the caches
    a = predict(scenario)
    b = predict(scenario)
    assert a.node_rmse == b.node_rmse and a.rover_rmse == b.rover_rmse
    assert a.elapsed_s < 2.0  # the benchmark measures the 1 s goal; this guards regressions


@pytest.mark.parametrize("name", ["baseline", "collinear"])
def test_prediction_matches_a_300_run_monte_carlo(name):
    """Median and 75th percentile of node and rover RMSE within 12 % of 300 EKF runs.

    The MC percentile's own sampling error at 300 runs is about 4 %; the filter's own
    covariance (what a prediction without the mismatched-filter analysis would report)
    misses the rover RMSE by more than the tolerance, which the last assert checks."""
    scenario = load_scenario(name)
    pred = predict(scenario, draws=8)
    mc = monte_carlo(scenario, 300, seed=1000)
    for p, m in ((pred.node_rmse, mc.node), (pred.rover_rmse, mc.rover)):
        assert p.median_m == pytest.approx(m.median_m, rel=0.12)
        assert p.p75_m == pytest.approx(m.p75_m, rel=0.12)
    if name == "baseline":
        # The default filter carries the truth's gyro model: to first order its own
        # covariance is the true one, and the second-order terms make the true error larger.
        # The thesis' white gyro model (gyro_bias_state = false) claims a covariance that
        # misses the true one by more than the tolerance.
        linear = predict(scenario, draws=2, second_order=False)
        assert _own_over_true(linear) == pytest.approx(1.0, abs=0.01)
        assert _own_over_true(pred) < _own_over_true(linear) - 0.01
        white = scenario.model_copy(
            update={"estimator": EstimatorConfig(options={"gyro_bias_state": False})})
        assert _own_over_true(predict(white, draws=2, second_order=False)) > 1.2


def _own_over_true(pred) -> float:
    """RMS node sigma the filter claims over the predicted true one."""
    own = np.trace(pred.filter_node_cov, axis1=1, axis2=2).mean()
    true = np.trace(pred.node_cov, axis1=1, axis2=2).mean()
    return math.sqrt(own / true)


def test_first_order_response_at_full_scale_is_the_run_itself():
    scenario = load_scenario("baseline")
    m = simulate(scenario, seed=3).metrics
    response = first_order_response(scenario, 3, scale=1.0)
    assert (response.node_rmse_m, response.rover_rmse_m) == (m.node_rmse_m, m.rover_rmse_m)


def test_first_order_response_refuses_terrain():
    """Its shrunk geometry is flat: on a map it would range through the ground."""
    with pytest.raises(ConfigError, match="flat ground"):
        first_order_response(load_scenario("crater"), 0)


@pytest.mark.parametrize("estimator", ["ekf", "ekf_thesis"])
def test_linear_analysis_is_the_filters_first_order_response(estimator):
    """The linearized analysis' mean-square node and rover errors within 15 % of the real
    filter's first-order response to 200 seeded runs: on these seeds the ratio is 1.02 /
    1.07 (ekf) and 0.95 / 1.00 (ekf_thesis), over four other blocks of 80 seeds 0.91-1.18
    (``collinear``, whose links do not change from run to run). With the thesis' white gyro
    model the filter's own covariance claims 42 % of that mean square: the mismatched-filter
    analysis is what matches it."""
    scenario = load_scenario("collinear")
    response = np.array([(r.node_rmse_m, r.rover_rmse_m) for r in
                         (first_order_response(scenario, s, estimator) for s in range(200))])
    analysis = nominal_analysis(scenario, estimator, second_order=False)
    node_ms, rover_ms = analysis.mean_squares()
    assert np.mean(response[:, 0] ** 2) == pytest.approx(node_ms, rel=0.15)
    assert np.mean(response[:, 1] ** 2) == pytest.approx(rover_ms, rel=0.15)
    own = np.mean([np.trace(c) for c, s in zip(analysis.filter_node_cov, analysis.scored,
                                                strict=True) if s])
    if estimator == "ekf_thesis":
        assert own < 0.6 * np.mean(response[:, 0] ** 2)


def test_cli_predict_prints_and_writes(tmp_path, capsys):
    assert main(["plan", "predict", "baseline", "--out", str(tmp_path), "--draws", "2"]) == 0
    out = capsys.readouterr().out
    assert "node RMSE" in out and "95 % ellipse" in out and "dominant" in out
    assert "predicted map NEES/dof" in out
    assert (tmp_path / "prediction.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "prediction.json").read_text())
    assert saved["map_nees_per_dof"] == pytest.approx(1.0, abs=0.2)  # baseline: consistent


@pytest.mark.parametrize(("name", "option"), [("baseline", {"calibrate_range": True})])
def test_predict_refuses_filter_options_it_does_not_model(name, option):
    """Rather than report the error of a filter without them for one with range calibration
    states (the analysis does not carry them), the planner says so."""
    scenario = load_scenario(name)
    config = scenario.estimator.model_copy(update={"options": option})
    with pytest.raises(ConfigError, match=next(iter(option))):
        predict(scenario.model_copy(update={"estimator": config}), draws=0)


def test_cli_predict_rejects_an_unmodelled_estimator(tmp_path, capsys):
    assert main(["plan", "predict", "baseline", "--estimator", "batch",
                 "--out", str(tmp_path)]) == 2
    assert "planner predicts" in capsys.readouterr().err


def test_cli_predict_takes_estimator_options_and_refuses_unknown_ones(tmp_path, capsys):
    """``--option`` reaches the analysis as in ``phalanx simulate`` (a 1-sigma gate changes
    the prediction), and a misspelt key is one line with exit 2, nothing written (before,
    the planner dropped keys the EKF does not know)."""
    args = ["plan", "predict", "baseline", "--draws", "1"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    plain = json.loads((tmp_path / "a" / "prediction.json").read_text())
    assert main([*args, "--out", str(tmp_path / "b"), "--option", "gate_sigma=1.0"]) == 0
    gated = json.loads((tmp_path / "b" / "prediction.json").read_text())
    assert gated != plain
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "c"), "--option", "gate_sigmaa=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gate_sigmaa: unknown key" in err[0]
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("sigma_m", [0.3, 2.0, 8.0])
def test_range_second_order_term_matches_sampling(sigma_m):
    """Mean of q = sqrt(d^2 + t^2) - d, t ~ N(0, sigma^2) across the line of sight, against a
    million samples (the bias the analysis adds per range), and the small-error limit
    t^2 / (2 d)."""
    from phalanx.plan._kernels import _range_second_order

    d0 = 6.0
    cov = np.zeros((4, 4))
    cov[1, 1] = 0.7 * sigma_m**2  # node a's y error and node b's: the line of sight is x
    cov[3, 3] = 0.3 * sigma_m**2
    got_mean, share_a = _range_second_order(cov, 0, 2, 1.0, 0.0, d0)
    assert share_a == pytest.approx(0.7)
    t = np.random.default_rng(0).normal(0.0, sigma_m, 1_000_000)
    q = np.hypot(d0, t) - d0
    assert got_mean == pytest.approx(q.mean(), rel=3e-3)
    if sigma_m < 1:
        assert got_mean == pytest.approx(sigma_m**2 / (2 * d0), rel=0.02)
    assert got_mean < sigma_m * math.sqrt(2 / math.pi)  # q <= |t|


def test_second_order_terms_raise_long_launch_predictions_towards_the_monte_carlo():
    """A study-generator plan (15-40 m launches) held out of the development plans: the
    linearized analysis is low by about 40 % on the node median; with the EKF's
    linearization error modelled it is within 20 % of 150 EKF runs."""
    from phalanx.experiments import generators as gen

    plan = gen.baseline({"n_nodes": 8}, np.random.default_rng(900))
    mc = monte_carlo(plan, 150, seed=5000)
    second = predict(plan, draws=8)
    linear = predict(plan, draws=8, second_order=False)
    assert linear.node_rmse.median_m < 0.75 * mc.node.median_m
    assert second.node_rmse.median_m == pytest.approx(mc.node.median_m, rel=0.2)
    assert second.rover_rmse.median_m == pytest.approx(mc.rover.median_m, rel=0.2)


def test_prediction_on_terrain_loses_the_links_the_ground_blocks():
    """The built-in crater: its rim blocks floor-to-plain links (terrain.blocked = "drop"),
    so the analysis, which takes the ranges from the simulator, gets fewer of them and
    predicts a larger node error than on the same plan on flat ground."""
    from phalanx.plan.prediction import _geometries
    from phalanx.simulation.truth import simulate_truth

    crater = load_scenario("crater")
    flat = crater.model_copy(update={"terrain": None})
    counts = []
    for plan in (crater, flat):
        geometry, ss = _geometries(plan, [])[0]
        counts.append(simulate_truth(geometry, np.random.default_rng(ss))[1].range_step.size)
    assert counts[0] < 0.9 * counts[1]
    on_terrain, on_flat = predict(crater, draws=0), predict(flat, draws=0)
    assert on_terrain.node_rmse.median_m > 1.2 * on_flat.node_rmse.median_m


@pytest.mark.parametrize("blocked", ["drop", "nlos"])
def test_prediction_on_rough_terrain_matches_a_monte_carlo(blocked):
    """The built-in baseline on rough ground (one seeded map): the analysis ranges in 3-D
    between antennas and, with ``blocked = "nlos"``, carries the NLOS excess (bias
    ``nlos_bias_m + nlos_tail_mean_m`` and the tail's variance) of the links the ground
    blocks. Against 150 EKF runs: within 15 % (the MC's own standard error is about 5 %);
    an analysis without the excess is 15x low on the NLOS plan."""
    from phalanx.scenario.model import TerrainConfig

    base = load_scenario("baseline")
    plan = base.model_copy(update={"terrain": TerrainConfig(kind="rough", seed=3,
                                                            blocked=blocked)})
    pred, mc = predict(plan), monte_carlo(plan, 150, seed=0)
    for p, m in ((pred.node_rmse, mc.node), (pred.rover_rmse, mc.rover)):
        assert p.median_m == pytest.approx(m.median_m, rel=0.15)
        assert p.p75_m == pytest.approx(m.p75_m, rel=0.15)


def test_range_rows_are_the_range_model_at_the_truth():
    """Flat: every row is ``[u, -u]`` with ``u`` the unit vector from end b to end a, at the
    true distance; on terrain the rows are the 3-D model's Jacobian (ranging.
    lifted_range_jacobian), so they differ from the horizontal ones by the slope terms."""
    from phalanx.models.ranging import lifted_range_jacobian
    from phalanx.plan.prediction import (
        POSE_SCALE_BIAS,
        _filter_for,
        _merged_ranges,
        _range_geometry,
    )
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.truth import simulate_truth

    base = load_scenario("baseline")
    for terrain in (None, TerrainConfig(kind="rough", seed=3, blocked="nlos")):
        plan = base.model_copy(update={"terrain": terrain})
        truth, stream = simulate_truth(plan, np.random.default_rng(4))
        setup = _filter_for(plan, truth, "ekf").setup
        col_of = {dep.node: POSE_SCALE_BIAS + 2 * i for i, dep in enumerate(stream.deployments)}
        _, _, _, _, sample, ends = _merged_ranges(stream, col_of)
        h, d, nlos, hz = _range_geometry(plan, truth, stream, setup, sample, ends)
        assert not hz.any()  # the map's heights: no height columns

        steps = stream.range_step[sample]
        a, b = (np.array([truth.rover_poses[k, :2] if m < 0 else truth.node_xy[m]
                          for m, k in zip(end, steps, strict=True)]) for end in ends.T)
        if terrain is None:
            u = (a - b) / np.linalg.norm(a - b, axis=1)[:, None]
            np.testing.assert_allclose(h, np.hstack([u, -u]), atol=1e-12)
            np.testing.assert_allclose(d, np.linalg.norm(a - b, axis=1), rtol=1e-12)
            assert not nlos.any()
        else:
            d3, ja, jb = lifted_range_jacobian(a, b, 0.0, setup.terrain)
            np.testing.assert_allclose(h, np.hstack([ja, jb]), atol=1e-12)
            np.testing.assert_allclose(d, d3, rtol=1e-12)
            assert np.abs(h[:, :2] + h[:, 2:]).max() > 0.05  # slopes matter
            assert 0 < nlos.sum() < nlos.size


def test_kernel_motion_rows_equal_the_motion_model():
    """The analysis' compiled copy of the flat unicycle Jacobian is the model's."""
    from phalanx.models.motion import motion_jacobians
    from phalanx.plan._kernels import flat_motion_rows

    rng = np.random.default_rng(1)
    for _ in range(20):
        rover = np.array([*rng.normal(0, 30, 2), rng.uniform(-np.pi, np.pi),
                          1 + rng.normal(0, 0.05)])
        speed, dt = rng.uniform(0, 0.5), rng.uniform(0.1, 2.0)
        rows = flat_motion_rows(np.concatenate([rover, [0.0]]), speed, dt)
        jac_f, _ = motion_jacobians(rover, speed, dt)
        np.testing.assert_allclose(rows[:, :4], jac_f[:2], atol=1e-14)
        assert rows[0, 4] == dt  # the heading row's bias entry


def test_prediction_on_the_crater_matches_the_rover_monte_carlo():
    """The built-in crater (terrain, ``ekf_fej``, links over the rim dropped) against 100
    runs of its own estimator: the rover median and 75th percentile within 10 % (150 runs
    gave -0.4 % and +2 %; the MC's own error at 100 runs is about 4 %). The node error is
    not held: there the filter is inconsistent (map NEES/dof 3.2) and a minority of runs
    leave nodes behind the rim metres off (MC node p75 1.50 m against a predicted 0.21 m,
    docs/planner.md), which the analysis does not model."""
    crater = load_scenario("crater")
    assert crater.estimator.name == "ekf_fej"
    pred, mc = predict(crater), monte_carlo(crater, 100, seed=0)
    assert pred.rover_rmse.median_m == pytest.approx(mc.rover.median_m, rel=0.10)
    assert pred.rover_rmse.p75_m == pytest.approx(mc.rover.p75_m, rel=0.10)
