"""The Rao-Blackwellized particle filter (``rbpf``): agreement with the EKF where the problem
is near-linear, the right mirror mode on the flip case, resampling, reproducibility across
workers and resume, the per-particle node update held to the range model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from phalanx.estimators import make_estimator, make_estimator_for
from phalanx.estimators.rbpf import (
    _loglik,
    _mode_update,
    _noise_size,
    _predict_step,
    _systematic_counts,
    low_variance_resample,
)
from phalanx.experiments.runner import run_study
from phalanx.experiments.storage import NONDETERMINISTIC_COLUMNS, read_results
from phalanx.experiments.study import validate_study
from phalanx.models.angles import wrap_angle
from phalanx.models.motion import motion_step
from phalanx.models.ranging import calibrated_range_jacobian, range_between
from phalanx.scenario import NodePlan, RoverConfig, Scenario, load_scenario
from phalanx.simulation.run import estimator_seed, estimator_setup
from phalanx.simulation.truth import simulate_truth


def near_linear_scenario() -> Scenario:
    """A 36 m drive with a bend; three nodes launched 8 m off the path, one dropped at the
    start (200 steps at 0.2 m/s): every node is ranged from many directions."""
    nodes = [NodePlan(launch_at_s=0, drop=True)] + [
        NodePlan(launch_at_distance_m=2.0 + 8.0 * i, range_m=8.0,
                 azimuth_deg=90.0 if i % 2 == 0 else -90.0)
        for i in range(3)
    ]
    return Scenario(name="near_linear",
                    rover=RoverConfig(speed_mps=0.2, waypoints_m=[(20.0, 0.0), (20.0, 16.0)]),
                    nodes=nodes)


def seeded(scenario, seed):
    rng = np.random.default_rng(seed)
    truth, stream = simulate_truth(scenario, rng)
    return truth, stream, estimator_setup(scenario, truth, estimator_seed(rng))


SAMPLED = {"pose": "sampled"}


def test_gaussian_particles_without_ambiguity_are_the_ekf():
    """Default ``rbpf`` (a Kalman filter per particle) on a scenario without ambiguity:
    every particle the same Gaussian, so the output is the EKF's to 1e-9."""
    _, stream, setup = seeded(near_linear_scenario(), 0)
    ekf = make_estimator("ekf", setup).run(stream)
    pf = make_estimator("rbpf", setup).run(stream)
    np.testing.assert_allclose(pf.rover_pose, ekf.rover_pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pf.rover_cov, ekf.rover_cov, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pf.final.map_cov, ekf.final.map_cov, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pf.final.node_xy, ekf.final.node_xy, rtol=0, atol=1e-9)
    assert np.all(pf.extras["hypotheses"] == 1) and np.all(pf.extras["ess"] == 100)


ROBUST = {"huber_k": 2.0, "gate_sigma": 3.0}


@pytest.mark.parametrize("robust", [ROBUST, {"tukey_c": 3.0}])
@pytest.mark.parametrize("name", ["rbpf", "mhekf"])
def test_robust_ranging_without_ambiguity_is_the_ekfs(name, robust):
    """The EKF's gate and Huber weights (the options ``evaluate`` sets on real data), or
    its Tukey biweight, reach the Gaussian particles and the bank: on a stream with gross
    ranges (5 % NLOS, mean excess 5 m) one hypothesis is the robust EKF to 1e-9, through
    the compiled run and the bank's own event loop, and the options change the result."""
    from phalanx.estimators.base import Estimator
    from phalanx.scenario import NoiseConfig

    sc = near_linear_scenario().model_copy(update={"noise": NoiseConfig(
        range_outlier_probability=0.05, range_outlier_mean_m=5.0)})
    _, stream, setup = seeded(sc, 1)
    setup = replace(setup, options=robust)
    ekf = make_estimator("ekf", setup).run(stream)
    assert ekf.n_ranges_rejected > 0  # the gate or the biweight refused gross ranges
    plain = make_estimator(name, replace(setup, options={})).run(stream)
    assert np.abs(plain.rover_pose - ekf.rover_pose).max() > 1e-3
    for out in (make_estimator(name, setup).run(stream),
                Estimator.run(make_estimator(name, setup), stream)):
        assert np.all(out.extras["hypotheses"] == 1)
        for a, b in ((out.rover_pose, ekf.rover_pose), (out.rover_cov, ekf.rover_cov),
                     (out.final.node_xy, ekf.final.node_xy),
                     (out.final.map_cov, ekf.final.map_cov), (out.nis, ekf.nis)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        assert (out.n_ranges_used, out.n_ranges_rejected) == (ekf.n_ranges_used,
                                                              ekf.n_ranges_rejected)


def test_robust_ranging_on_sampled_paths_is_refused():
    """The sampled paths have no EKF update to gate: a clear error, not a silent no-op."""
    from phalanx.errors import ConfigError

    _, _, setup = seeded(near_linear_scenario(), 0)
    with pytest.raises(ConfigError, match="gate_sigma, huber_k.*pose = 'gaussian'"):
        make_estimator("rbpf", replace(setup, options=SAMPLED | ROBUST))
    with pytest.raises(ConfigError, match="tukey_c.*pose = 'gaussian'"):
        make_estimator("rbpf", replace(setup, options=SAMPLED | {"tukey_c": 3.0}))


def test_many_particles_agree_with_the_ekf():
    """Sampled paths (FastSLAM): with 2000 particles the final node estimates are within 3
    EKF standard deviations of the EKF's on each coordinate, and the mean squared
    normalized difference over seeds and coordinates is at most 1 (the particle filter's
    Monte Carlo error is small)."""
    sc = near_linear_scenario()
    z2 = []
    for seed in range(3):
        _, stream, setup = seeded(sc, seed)
        ekf = make_estimator("ekf", setup).run(stream).final
        pf = make_estimator("rbpf", replace(setup, options={**SAMPLED, "particles": 2000})
                            ).run(stream)
        # node 0 is dropped at the exactly known start: zero variance in both filters
        np.testing.assert_allclose(pf.final.node_xy[0], ekf.node_xy[0], atol=1e-9)
        std = np.sqrt(np.diag(ekf.map_cov)).reshape(-1, 2)[1:]
        z = (pf.final.node_xy[1:] - ekf.node_xy[1:]) / std
        assert np.all(np.abs(z) < 3.0), z
        z2.extend((z**2).ravel().tolist())
    assert np.mean(z2) <= 1.0, np.mean(z2)


@pytest.mark.parametrize("pose", ["gaussian", "sampled"])
def test_flip_case_right_mode_wins_after_the_turn(pose):
    """The blind node of the flip scenario keeps both mirror modes along the straight leg
    (Gaussian particles: at least two distinct Gaussians; sampled: at least two modes per
    particle); after the turn the true one wins in every seed (share of seeds checked)."""
    sc = load_scenario("flip")
    seeds = range(5)
    right = 0
    for seed in seeds:
        truth, stream, setup = seeded(sc, seed)
        out = make_estimator_for("rbpf", replace(setup, options={"pose": pose}), stream
                                 ).run(stream)
        node = list(out.final.node_ids).index(1)
        right += np.linalg.norm(out.final.node_xy[node] - truth.node_xy[1]) < 0.5
        if pose == "sampled":
            modes = out.extras["node_modes"]
            assert modes[395] >= 3.0, "node 0 plus at least two modes of the blind node"
            assert modes[-1] == pytest.approx(2.0), "one Gaussian per node at the end"
        else:
            assert out.extras["hypotheses"][395] >= 2, "both mirror images kept"
            assert out.extras["best_weight"][-1] > 0.999, "one has won at the end"
    assert right == len(seeds), f"right mode in {right}/{len(seeds)} seeds"


def test_low_variance_resampling():
    """Count fixed; each particle kept floor(N w) or ceil(N w) times; sorted indices."""
    rng = np.random.default_rng(0)
    for n in (1, 7, 100):
        w = rng.dirichlet(np.full(n, 0.3))
        idx = low_variance_resample(w, rng)
        assert idx.shape == (n,) and np.all(np.diff(idx) >= 0)
        counts = np.bincount(idx, minlength=n)
        assert np.all(counts >= np.floor(n * w) - 1e-9) and np.all(counts <= np.ceil(n * w))
        assert counts.sum() == n


def test_systematic_counts():
    """Drawing c particles over M weights: each weight drawn floor(c w) or ceil(c w)
    times, c in all."""
    rng = np.random.default_rng(1)
    for m, c in ((1, 5), (7, 3), (48, 100), (5, 1000)):
        w = rng.dirichlet(np.full(m, 0.5))
        counts = _systematic_counts(w, c, rng.random())
        assert counts.sum() == c and counts.shape == (m,)
        assert np.all(counts >= np.floor(c * w) - 1e-9) and np.all(counts <= np.ceil(c * w))


def test_gaussian_particles_count_and_weights_through_a_run():
    """Gaussian particles on the flip case: the ring's modes drawn by the 64 particles,
    the count fixed (the hypotheses' counts sum to it at the end), weights normalized, the
    ESS within [1, N] per step, and a resampling once the mirror image lost."""
    _, stream, setup = seeded(load_scenario("flip"), 1)
    est = make_estimator_for("rbpf", replace(setup, options={"particles": 64}), stream)
    out = est.run(stream)
    assert est.counts.sum() == 64 and est.counts.shape == (est.size,)
    assert math.isclose(est.weights().sum(), 1.0, rel_tol=1e-12)
    assert np.all(out.extras["particles"] == 64)
    assert np.all((out.extras["ess"] >= 1.0 - 1e-9) & (out.extras["ess"] <= 64 + 1e-9))
    assert out.extras["max_hypotheses_seen"] > 2 and out.extras["resamples"] > 0
    assert out.extras["ess"].shape == out.times_s.shape


@pytest.mark.parametrize("on_terrain", [False, True])
def test_wide_launches_split_the_gaussian_particles(on_terrain):
    """Launches with a 45 deg azimuth std (each an arc of modes; on rough ground each mode
    landing on the map): the Gaussian particles split at all three (this raised a
    TypeError before), keep their count, and end near mhekf (within 1 cm) and below 5 cm
    node RMSE on 2 seeds (measured 0.012-0.036 m; the EKF from the launch mean: 0.01-6.8 m
    on the same runs)."""
    from phalanx.scenario.model import TerrainConfig
    from phalanx.simulation.run import simulate

    sc = near_linear_scenario()
    sc = sc.model_copy(update={
        "noise": sc.noise.model_copy(update={"sigma_launch_azimuth_deg": 45.0}),
        "terrain": TerrainConfig(kind="rough", seed=2, antenna_height_m=0.5)
        if on_terrain else None})
    for seed in (0, 1):
        res = simulate(sc, seed=seed, estimator="rbpf")
        bank = simulate(sc, seed=seed, estimator="mhekf").metrics
        assert res.output.extras["splits"] == 3
        assert np.all(res.output.extras["particles"] == 100)
        assert res.metrics.node_rmse_m < min(bank.node_rmse_m + 0.01, 0.05), seed


def test_weights_normalized_and_count_fixed_through_a_run():
    sc = load_scenario("flip")
    _, stream, setup = seeded(sc, 1)
    est = make_estimator_for("rbpf", replace(setup, options={**SAMPLED, "particles": 64}),
                             stream)
    out = est.run(stream)
    assert est.n_particles == 64 and est.pose.shape == (64, 7) and est.mu.shape[0] == 64
    assert math.isclose(est.weights().sum(), 1.0, rel_tol=1e-12)
    assert np.all(out.extras["particles"] == 64)
    assert np.all((out.extras["ess"] >= 1.0 - 1e-9) & (out.extras["ess"] <= 64 + 1e-9))
    assert out.extras["resamples"] > 0
    assert out.extras["ess"].shape == out.times_s.shape


@pytest.mark.parametrize("scale_error, bias_m", [(0.0, 0.0), (0.07, -0.4)])
def test_mode_update_is_the_range_model(scale_error, bias_m):
    """One mode's update: innovation and Jacobian from phalanx.models.ranging (the
    calibrated model with a particle's range scale error and bias), the Kalman update of
    the 2-D Gaussian, and the Gaussian log-likelihood of the innovation."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        node = rng.normal(0.0, 10.0, 2)
        c = np.array([[2.0, 0.3], [0.3, 1.0]]) * rng.uniform(0.1, 2.0)
        rover = rng.normal(0.0, 10.0, 2)
        z, var, extra = float(range_between(node, rover) + 0.3), 0.04, 0.5
        mu = node.reshape(1, 1, 1, 2).copy()
        cov = np.array([c[0, 0], c[0, 1], c[1, 1]]).reshape(1, 1, 1, 3)
        nu2, s_out = _mode_update(mu, cov, 0, 0, 0, rover[0], rover[1], extra, z, var, 1e9,
                                  1.0 + scale_error, bias_m)
        ll = _loglik(nu2, s_out, 1e9)
        h, jac = calibrated_range_jacobian(node, rover, bias_m, scale_error)
        u = jac[:2]  # d range / d node, (1 + e) times the unit vector
        s = u @ c @ u + (1.0 + scale_error) ** 2 * extra + var
        nu = z - h
        k = c @ u / s
        np.testing.assert_allclose(mu[0, 0, 0], node + k * nu, atol=1e-12)
        post = c - np.outer(k, k) * s
        np.testing.assert_allclose(cov[0, 0, 0], [post[0, 0], post[0, 1], post[1, 1]],
                                   atol=1e-12)
        assert math.isclose(nu2, nu**2 / s, rel_tol=1e-12) and math.isclose(s_out, s)
        assert math.isclose(ll, -0.5 * (nu**2 / s + math.log(2 * math.pi * s)), rel_tol=1e-12)


def test_identical_across_workers_and_resume(tmp_path):
    """A tiny study with rbpf and mhekf on blind drops: 1 worker, 2 workers and a resumed
    run store the same rows (each run's estimator generator comes from the run's seed)."""
    study = validate_study({
        "name": "tiny_ambiguity", "runs": 2, "seed": 5,
        "estimators": ["rbpf", "mhekf"],
        "generator": {"name": "ambiguity", "args": {"n_nodes": 3, "n_blind": 1}},
        "sweep": {"case": ["blind_unknown"]},
    }, "test")
    run_study(study, tmp_path / "one", workers=1)
    run_study(study, tmp_path / "two", workers=2, chunk_runs=1)
    calls = []

    def stop_after_one(result, path):
        calls.append(path)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path / "resumed", workers=1, chunk_runs=1, on_chunk=stop_after_one)
    run_study(study, tmp_path / "resumed", workers=1, chunk_runs=1)
    ref = read_results(tmp_path / "one", drop=NONDETERMINISTIC_COLUMNS)
    assert ref.num_rows == 4
    assert read_results(tmp_path / "two", drop=NONDETERMINISTIC_COLUMNS).equals(ref)
    assert read_results(tmp_path / "resumed", drop=NONDETERMINISTIC_COLUMNS).equals(ref)


def test_particle_move_is_the_motion_model():
    """The compiled particle step moves each particle by ``motion_step`` with its sampled
    inputs (speed + sd_v z_v, turn scale x turn + bias + sd_w z_w) and walks the bias by
    sd_b z_b; no resampling while the ESS is high, so the static parameters stay."""
    rng = np.random.default_rng(8)
    n = 5
    pose = np.column_stack([rng.normal(0, 10, (n, 2)), rng.uniform(-np.pi, np.pi, n),
                            rng.normal(1.0, 0.05, n), rng.normal(1.0, 0.03, n),
                            rng.normal(0.0, 0.5, n), rng.normal(0.0, 0.05, n)])
    bias = rng.normal(0.0, 1e-3, n)
    noise = rng.standard_normal(_noise_size(n, True, True))
    v, w, dt, sd = 0.3, -0.05, 0.5, (0.02, 0.01, 1e-4)
    start, start_bias = pose.copy(), bias.copy()
    mu, cov, mlogw = np.zeros((n, 1, 1, 2)), np.zeros((n, 1, 1, 3)), np.zeros((n, 1, 1))
    logw = np.full(n, -math.log(n))
    _, _, resampled = _predict_step(pose, bias, mu, cov, mlogw, logw, 1, noise, v, w, dt,
                                    *sd, 0.5, 0.0, True, np.full(3, 0.01))
    assert not resampled
    for i in range(n):
        turn = start[i, 4] * w + start_bias[i] + sd[1] * noise[n + i]
        want = motion_step(start[i, :4], v + sd[0] * noise[i], turn, dt)  # with its scale
        np.testing.assert_allclose(pose[i, :2], want[:2], rtol=0, atol=1e-12)
        assert abs(wrap_angle(pose[i, 2] - want[2])) < 1e-12
        np.testing.assert_array_equal(pose[i, 3:], start[i, 3:])
        assert bias[i] == pytest.approx(start_bias[i] + sd[2] * noise[3 * n + i], abs=1e-15)


def test_resampling_jitters_the_static_parameters():
    """At a resampling each particle's turn scale, range bias and range scale error move by
    their jitter std times their own rows of the step's noise (after the bias walk's)."""
    rng = np.random.default_rng(9)
    n = 4
    pose = np.column_stack([np.zeros((n, 3)), np.ones(n), np.ones(n), np.zeros((n, 2))])
    bias = np.zeros(n)
    noise = rng.standard_normal(_noise_size(n, False, True))
    mu, cov, mlogw = np.zeros((n, 1, 1, 2)), np.zeros((n, 1, 1, 3)), np.zeros((n, 1, 1))
    logw = np.array([0.0, -50.0, -50.0, -50.0])  # ESS 1: resamples, every copy of particle 0
    jitter = np.array([0.01, 0.2, 0.003])
    _, _, resampled = _predict_step(pose, bias, mu, cov, mlogw, logw, 1, noise, 0.0, 0.0,
                                    0.1, 0.0, 0.0, 0.0, 0.5, 0.0, False, jitter)
    assert resampled
    for c, col in enumerate((4, 5, 6)):
        base = 1.0 if col == 4 else 0.0
        np.testing.assert_allclose(pose[:, col], base + jitter[c] * noise[(3 + c) * n:(4 + c) * n],
                                   rtol=0, atol=1e-15)


@pytest.mark.parametrize("case, calibrated", [("flip", False), ("blind_unknown", False),
                                              ("blind_unknown", True)])
def test_compiled_run_is_the_event_loop(case, calibrated):
    """The compiled whole-stream run gives the event-by-event loop's numbers (the same
    kernels, the same noise draws): rings from a launch range (flip) and from the first
    rover range of unknown nodes (ranges to them refused until then); calibrated: each
    particle's range bias, scale error and turn scale (their jitter rows in the noise
    block, the rings read through each particle's calibration)."""
    from phalanx.estimators.base import Estimator
    from phalanx.experiments.generators import ambiguity

    sc = (load_scenario("flip") if case == "flip"
          else ambiguity({"case": case, "n_nodes": 3, "n_blind": 2}, np.random.default_rng(4)))
    _, stream, setup = seeded(sc, 2)
    options = {**SAMPLED, "particles": 32, **({"calibrate_range": True} if calibrated else {})}

    def fresh():  # the same seed for both: a setup's generator is consumed by its estimator
        return replace(setup, options=options, rng=np.random.default_rng(7),
                       sigma_turn_scale=0.03 if calibrated else setup.sigma_turn_scale)

    fast = make_estimator_for("rbpf", fresh(), stream).run(stream)
    slow = Estimator.run(make_estimator_for("rbpf", fresh(), stream), stream)
    # to rounding: the compiled loop inlines the kernels, so its floating-point contractions
    # may differ by an ulp from the kernels called one by one
    def same(x, y):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)

    same(fast.rover_pose, slow.rover_pose)
    same(fast.rover_cov, slow.rover_cov)
    same(fast.final.node_xy, slow.final.node_xy)
    same(fast.final.map_cov, slow.final.map_cov)
    same(fast.nis, slow.nis)
    np.testing.assert_array_equal(fast.nis_dof, slow.nis_dof)
    assert (fast.n_ranges_used, fast.n_ranges_rejected) == (slow.n_ranges_used,
                                                            slow.n_ranges_rejected)
    for key in ("ess", "node_modes"):
        same(fast.extras[key], slow.extras[key])
    assert fast.extras["resamples"] == slow.extras["resamples"] > 0
    if calibrated:
        for key in ("range_bias_m", "range_scale_error", "turn_scale"):
            assert fast.extras[key] == pytest.approx(slow.extras[key], rel=1e-9)
        assert fast.extras["range_scale_error_std"] > 0.0


def test_bad_particle_count_is_a_clear_error():
    from phalanx.errors import ConfigError

    sc = load_scenario("flip")
    _, _, setup = seeded(sc, 0)
    with pytest.raises(ConfigError, match="particles"):
        make_estimator("rbpf", replace(setup, options={"particles": 0}))


def test_evaluate_gives_rbpf_the_real_data_defaults_it_takes():
    """``evaluate``'s construction on Plaza 2: the Gaussian particles get the EKF's robust
    ranging and the range calibration; the sampled paths, which refuse the former, keep
    the latter."""
    from test_datasets import PLAZA

    from phalanx.datasets import load_cmu
    from phalanx.datasets.evaluate import REAL_DATA_OPTIONS, _construct
    from phalanx.estimators import estimator_class

    if not PLAZA.exists():
        pytest.skip(f"Plaza 2 data not found at {PLAZA}")
    plaza = load_cmu(PLAZA)
    cls = estimator_class("rbpf")
    _, gaussian = _construct(cls, "rbpf", plaza, None, {}, robust=True)
    assert gaussian == REAL_DATA_OPTIONS
    _, sampled = _construct(cls, "rbpf", plaza, None, SAMPLED, robust=True)
    robust = ("huber_k", "gate_sigma")
    assert sampled == {k: v for k, v in REAL_DATA_OPTIONS.items() if k not in robust} | SAMPLED
