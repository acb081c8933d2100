"""The EKF on the built-in crater: why it diverged and the first-estimate Jacobians that stop
it (EKF option ``first_estimate_jacobians``, filter model ``ekf_fej``; docs/terrain.md "EKF
divergence").

Cause, measured on 300 seeds of the crater scenario (``tests`` below, heavy marker): two
static nodes observe only their separation, yet the EKF relinearizes their ranges at
estimates that the rover's ranges keep moving, so repeated ranges of the pair add
information across the separation; the map and then the rover grow overconfident. It is
not the terrain: the same scenario without its terrain diverges as often.
"""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.estimators import _ekf_kernels as kern
from phalanx.estimators.base import Estimator
from phalanx.estimators.ekf import kernel_terrain
from phalanx.metrics.consistency import chi2_mean_interval, nees, pose_error
from phalanx.metrics.errors import sample_steps
from phalanx.models.ranging import lifted_range_jacobian
from phalanx.scenario import load_scenario
from phalanx.simulation.run import simulate

DIVERGING_SEEDS = (0, 2, 3, 14)
"""Crater seeds where the plain EKF diverged (rover RMSE 2.3-3.3 m, time-averaged rover
NEES 136-408, measured on main e76a78c)."""


def _crater(estimator: str = "ekf_fej", flat: bool = False):
    sc = load_scenario("crater")
    sc = sc.model_copy(update={"estimator": sc.estimator.model_copy(update={"name": estimator})})
    return sc.model_copy(update={"terrain": None}) if flat else sc


def _rough(extent_m: float = 40.0):
    from phalanx.models.terrain import rough

    e = extent_m
    return rough(np.random.default_rng(3), (-e, e, -e, e), 1.0, 2.0, 6.0)


@pytest.mark.parametrize("on_terrain", [True, False])
def test_pair_row_kernel_is_the_lifted_range_jacobian(on_terrain):
    """``_pair_row`` (the first-estimate row) = ``lifted_range_jacobian`` at the given
    positions, with the terrain-gradient terms and the antennas' known offset, times the
    range scale."""
    terrain = _rough() if on_terrain else None
    extra = kernel_terrain(terrain) or (None, None)
    rng = np.random.default_rng(4)
    for _ in range(40):
        a, b = rng.uniform(-30, 30, 2), rng.uniform(-30, 30, 2)
        dz, gain = (rng.normal(0, 2.0) if on_terrain else 0.0), 1.0 + rng.normal(0, 0.01)
        _, ja, jb = lifted_range_jacobian(a, b, dz, terrain)
        got = kern._pair_row(a[0], a[1], b[0], b[1], dz, *extra, gain)
        np.testing.assert_allclose(got, gain * np.r_[ja[0], ja[1], jb[0], jb[1]], rtol=1e-12,
                                   atol=1e-12)


@pytest.mark.parametrize("mode", ["along_ground", "ballistic"])
@pytest.mark.parametrize("terrain_kind", ["rough", "level"])
def test_landing_jacobians_are_the_central_differences(terrain_kind, mode):
    """``terrain_landing_jacobians`` (along the ground, and ballistic at random elevations)
    = central differences of ``terrain_landing_point`` w.r.t. the launch position, the
    bearing and the range on a rough terrain (along the ground ranges 26-45 m, where the
    profile's sample count stays fixed under the difference step; ballistic 1-45 m, whose
    landing does not depend on the samples: step 1e-5, measured worst 3.8e-7 over 200
    launches; the bilinear surface's gradient jumps at cell edges), and
    ``landing_jacobians`` on level ground."""
    from phalanx.models.deployment import (
        landing_jacobians,
        terrain_landing_jacobians,
        terrain_landing_point,
    )
    from phalanx.models.terrain import Terrain

    terrain = _rough(extent_m=120.0) if terrain_kind == "rough" else Terrain(
        np.full((241, 241), 3.0), (-120.0, -120.0), (1.0, 1.0))
    rng = np.random.default_rng(12)
    # along the ground small: a larger step moves some of the 100-450 samples across a cell
    # edge; ballistic, whose root is solved to rounding (1e-13 m), larger
    eps = 1e-7 if mode == "along_ground" else 1e-5
    for _ in range(25):
        p, bearing = rng.uniform(-10.0, 10.0, 2), rng.uniform(-np.pi, np.pi)
        shortest = 26.0 if terrain_kind == "rough" and mode == "along_ground" else 1.0
        rho = rng.uniform(shortest, 45.0 if terrain_kind == "rough" else 30.0)
        elevation = np.radians(rng.uniform(20.0, 60.0))
        land, j_pos, j_bearing, j_range = terrain_landing_jacobians(
            p, bearing, rho, terrain, mode, elevation)

        def at(dp=(0.0, 0.0), db=0.0, dr=0.0, p=p, bearing=bearing, rho=rho, el=elevation):
            return terrain_landing_point(p + np.asarray(dp), bearing + db, rho + dr, terrain,
                                         mode, el)

        np.testing.assert_allclose(land, at(), rtol=0, atol=1e-9)
        num_pos = np.column_stack([(at(dp=eps * e) - at(dp=-eps * e)) / (2 * eps)
                                   for e in np.eye(2)])
        np.testing.assert_allclose(j_pos, num_pos, rtol=0, atol=1e-6)
        np.testing.assert_allclose(j_bearing, (at(db=eps) - at(db=-eps)) / (2 * eps),
                                   rtol=0, atol=1e-5)
        if terrain_kind == "rough" or mode == "ballistic":
            # level, along the ground: the sample count jitters with rho below 25 m
            np.testing.assert_allclose(j_range, (at(dr=eps) - at(dr=-eps)) / (2 * eps),
                                       rtol=0, atol=1e-6)
        else:
            jac_pose, jac_launch = landing_jacobians(np.array([*p, bearing]), rho, 0.0)
            np.testing.assert_allclose(j_pos, jac_pose[:, :2], atol=1e-9)
            np.testing.assert_allclose(j_bearing, jac_pose[:, 2], atol=1e-9)
            np.testing.assert_allclose(j_range, jac_launch[:, 0], atol=1e-9)


def test_ballistic_landing_does_not_step_with_the_sample_count(monkeypatch):
    """The ballistic landing is the crossing on the bilinear surface, not between samples:
    across a step of the profile's sample count (every 0.1 m of launch range here) it moves
    as its range derivative says, and twice the samples per cell give the same point
    (measured 7e-14 m at most over 100 launches; the linear crossing between samples it
    replaced jumped by 57 micrometres median, 3.8 mm at most, at the steps, and moved as
    much with the sampling)."""
    from phalanx.models import deployment
    from phalanx.models.deployment import terrain_landing_jacobians, terrain_landing_point

    terrain = _rough(extent_m=120.0)
    rng = np.random.default_rng(1)
    for _ in range(40):
        p, bearing = rng.uniform(-10.0, 10.0, 2), rng.uniform(-np.pi, np.pi)
        rho, elevation = rng.integers(260, 450) / 10.0, np.radians(rng.uniform(20.0, 60.0))
        step = 1e-9

        def at(r, p=p, bearing=bearing, elevation=elevation):
            return terrain_landing_point(p, bearing, r, terrain, "ballistic", elevation)

        j_range = terrain_landing_jacobians(p, bearing, rho, terrain, "ballistic",
                                            elevation)[3]
        np.testing.assert_allclose(at(rho + step) - at(rho - step), 2 * step * j_range,
                                   rtol=0, atol=1e-12)
        coarse = at(rho + 0.05)
        monkeypatch.setattr(deployment, "LAUNCH_SAMPLES_PER_CELL", 8)
        np.testing.assert_allclose(at(rho + 0.05), coarse, rtol=0, atol=1e-12)
        monkeypatch.setattr(deployment, "LAUNCH_SAMPLES_PER_CELL", 4)


def _static_pair_tangential_variance(first: bool) -> tuple[float, float]:
    """Two nodes (columns 3 and 5, after a 3-column rover) with an isotropic prior take 40
    ranges of their separation; before each, node b's mean is moved 0.3 m across the
    separation (as the rover's ranges move it through the correlations). Returns the
    variance of the separation across its first direction before and after."""
    x = np.zeros(9)
    x[3:5], x[5:7] = (0.0, 0.0), (20.0, 0.0)
    P = np.zeros((9, 9))  # noqa: N806
    P[:7, :7] = np.diag([0.1, 0.1, 0.01, 4.0, 4.0, 4.0, 4.0])
    g = np.zeros(7)
    g[[4, 6]] = (1.0, -1.0)  # y_a - y_b: across the first separation (along x)
    before = float(g @ P[:7, :7] @ g)
    x_first = x.copy()
    args = (None, None, None, x_first, 3) if first else ()
    rng = np.random.default_rng(5)
    for _ in range(40):
        x[6] += 0.3
        z = np.array([20.0 + rng.normal(0.0, 0.2)])
        kern.ekf_update_group(x, P, 7, np.array([3]), np.array([5]), z, 0.04, np.inf, 0.0, 0.0,
                              -1, np.empty(9), np.empty(9), *args)
    return before, float(g @ P[:7, :7] @ g)


def test_first_estimate_jacobians_keep_a_static_pair_information_along_its_separation():
    """With first-estimate Jacobians the pair's ranges leave the variance across its
    separation as it was (to rounding); relinearized at the moving means they shrink it by
    more than half though no range measured it: the overconfidence behind the divergence."""
    before, after = _static_pair_tangential_variance(first=True)
    assert after == pytest.approx(before, rel=1e-12)
    before, after = _static_pair_tangential_variance(first=False)
    assert after < 0.5 * before


def test_fej_stops_the_crater_divergence():
    """At the crater seeds where the plain EKF diverged, ``ekf_fej`` (the scenario's
    filter) tracks the rover within its covariance; the plain EKF on the same runs still
    diverges (the cause, reproduced)."""
    fej, plain = _crater("ekf_fej"), _crater("ekf")
    for seed in DIVERGING_SEEDS:
        good = simulate(fej, seed=seed).metrics
        assert good.rover_rmse_m < 0.6, seed
        assert good.rover_nees_mean < 8.0, seed
        bad = simulate(plain, seed=seed).metrics
        assert bad.rover_rmse_m > 2.0, seed
        assert bad.rover_nees_mean > 100.0, seed


@pytest.mark.parametrize("flat", [False, True])
def test_compiled_fej_run_is_the_event_loop(flat):
    """The whole-stream compiled loop with first-estimate Jacobians (first estimates kept at
    launches and anchor fixes inside the kernel) = the event-by-event handlers."""
    from phalanx.estimators import make_estimator_for, resolve_filter_model
    from phalanx.simulation.run import estimator_setup
    from phalanx.simulation.truth import simulate_truth

    sc = _crater(flat=flat)
    truth, stream = simulate_truth(sc, np.random.default_rng(0))
    base, config = resolve_filter_model("ekf_fej", sc.estimator)
    setup = estimator_setup(sc.model_copy(update={"estimator": config}), truth, 1)
    compiled = make_estimator_for(base, setup, stream).run(stream)
    stepped = Estimator.run(make_estimator_for(base, setup, stream), stream)
    np.testing.assert_allclose(compiled.rover_pose, stepped.rover_pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(compiled.final.map_cov, stepped.final.map_cov, rtol=0,
                               atol=1e-9)


def test_fej_is_refused_where_there_are_no_jacobians():
    """The UKF takes the EKF's options but not this one (the multi-hypothesis bank does:
    tests/test_mhekf_fej.py)."""
    from pydantic import ValidationError

    from phalanx.estimators.ukf import UkfOptions

    with pytest.raises(ValidationError, match="first_estimate_jacobians|False"):
        UkfOptions(first_estimate_jacobians=True)


def _rover_nees(scenario, runs: int) -> tuple[float, float, int]:
    """Mean final and time-averaged rover NEES (3 dof) over seeds ``0..runs-1``, and the
    number of runs whose time-averaged NEES exceeds 20 (diverged)."""
    final, averaged = [], []
    for seed in range(runs):
        res = simulate(scenario, seed=seed)
        truth, out = res.truth, res.output
        idx = sample_steps(truth.times_s.shape[0] - 1, scenario.metrics.rover_samples)[1:]
        step_nees = nees(pose_error(truth.rover_poses[idx], out.rover_pose[idx]),
                         out.rover_cov[idx])
        final.append(float(step_nees[-1]))
        averaged.append(float(np.mean(step_nees)))
    return float(np.mean(final)), float(np.mean(averaged)), int(np.sum(np.array(averaged) > 20))


@pytest.mark.heavy
@pytest.mark.parametrize("flat", [False, True])
def test_fej_rover_nees_on_the_crater_inside_chi_square_bounds(flat):
    """300 seeded crater runs (about 25 s each way): ``ekf_fej``'s time-averaged rover NEES
    inside the 95 % chi-square interval of its mean, no run diverged; the plain EKF
    diverged in more than a tenth of the same runs (63/300 on terrain, 47/300 flat)."""
    runs = 300
    lo, hi = chi2_mean_interval(3, runs)
    _, averaged, diverged = _rover_nees(_crater("ekf_fej", flat), runs)
    assert lo <= averaged <= hi
    assert diverged == 0
    _, _, diverged_plain = _rover_nees(_crater("ekf", flat), runs)
    assert diverged_plain > runs // 10


def test_multilateration_on_terrain_fits_the_3d_ranges():
    """``multilaterate`` on terrain recovers a node exactly from noise-free 3-D antenna
    ranges (the node's height the map's at each candidate); the flat fit of the same ranges
    misses it by 0.04-0.40 m (measured; the heights bend every circle)."""
    from phalanx.estimators.initialization import multilaterate
    from phalanx.models.ranging import lifted_range

    terrain = _rough()
    t = np.linspace(0.0, 1.0, 20)
    anchors = np.r_[np.c_[-25.0 + 40.0 * t, np.full(20, -20.0)],
                    np.c_[np.full(20, 15.0), -20.0 + 35.0 * t]]
    rng = np.random.default_rng(0)
    flat_errors = []
    for _ in range(4):
        node = rng.uniform(-15.0, 10.0, 2)
        z = lifted_range(np.broadcast_to(node, anchors.shape), anchors, 0.0, terrain)
        sigma = np.full(z.shape, 0.05)
        fit = multilaterate(anchors, z, sigma, terrain=terrain)
        assert np.linalg.norm(fit.position_m - node) < 1e-6
        flat_errors.append(np.linalg.norm(multilaterate(anchors, z, sigma).position_m - node))
    assert np.mean(flat_errors) > 0.1


def test_blind_drops_on_terrain():
    """Blind drops (``unknown``: nothing told of the launch) on rough ground: the delayed
    initialization places them from the 3-D ranges and the EKF goes on with them (seed 3 of
    the baseline on a rough terrain: both within 0.1 m, measured 0.032 and 0.039 m; over
    seeds 0-3, 5 of the 8 were initialised, the others left pending by blocked links or the
    mirror ambiguity, as on flat ground); a 3-D recording's known heights without a terrain
    are still refused."""
    from phalanx.errors import ConfigError
    from phalanx.estimators.base import EstimatorSetup
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.estimators.initialization import DelayedInitialization
    from phalanx.models.ranging import MemberHeights
    from phalanx.scenario.model import TerrainConfig

    sc = load_scenario("baseline")
    blind = (2, 5)
    nodes = [n.model_copy(update={"blind": "unknown"}) if i in blind else n
             for i, n in enumerate(sc.nodes)]
    sc = sc.model_copy(update={"nodes": nodes,
                               "terrain": TerrainConfig(kind="rough", seed=2)})
    res = simulate(sc, seed=3)
    final = res.output.final
    assert res.output.extras["never_initialized"] == []
    for node in blind:
        err = final.node_xy[final.node_ids.index(node)] - res.truth.node_xy[node]
        assert np.hypot(*err) < 0.1, node
    assert res.metrics.rover_rmse_m < 0.5
    setup = EstimatorSetup(initial_pose=np.zeros(3), initial_cov=np.zeros((3, 3)),
                           sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01,
                           heights=MemberHeights(node_m=1.0))
    with pytest.raises(ConfigError, match="3-D recording"):
        DelayedInitialization(ExtendedKalmanFilter(setup))


@pytest.mark.parametrize("mode", ["along_ground", "ballistic"])
def test_ekf_launch_on_terrain_is_the_landing_linearization(mode):
    """The EKF's launch handler on terrain (either launch mode) appends the node at
    ``terrain_landing_point`` from its pose estimate with ``G_x P G_x^T + J_l P_l J_l^T``
    and the cross-covariance ``G_x P`` from ``terrain_landing_jacobians``."""
    from phalanx.estimators.base import EstimatorSetup
    from phalanx.estimators.ekf import ExtendedKalmanFilter
    from phalanx.events import NodeLaunched
    from phalanx.models.deployment import terrain_landing_jacobians

    terrain = _rough(extent_m=80.0)
    pose_cov = np.diag([0.3, 0.2, 0.01])
    pose_cov[0, 2] = pose_cov[2, 0] = 0.02
    setup = EstimatorSetup(initial_pose=np.array([3.0, -2.0, 0.7]), initial_cov=pose_cov,
                           sigma_speed_mps=0.01, sigma_turn_rate_radps=0.01, terrain=terrain,
                           antenna_height_m=0.5, launch_mode=mode,
                           launch_elevation_rad=np.radians(35.0))
    ekf = ExtendedKalmanFilter(setup)
    n0, x0, p0 = ekf.state.n, ekf.state.mean.copy(), ekf.state.cov.copy()
    event = NodeLaunched(0.0, 4, 30.0, 0.4, 3.0, np.radians(5.0))
    ekf.add_launched_node(event)
    land, j_pos, j_bearing, j_range = terrain_landing_jacobians(
        x0[:2], x0[2] + 0.4, 30.0, terrain, mode, np.radians(35.0))
    g = np.zeros((2, n0))
    g[:, :2], g[:, 2] = j_pos, j_bearing
    jac_l = np.column_stack([j_range, j_bearing])
    st = ekf.state
    np.testing.assert_allclose(st.x[n0:n0 + 2], land, atol=1e-9)
    np.testing.assert_allclose(st.P[n0:n0 + 2, :n0], g @ p0, atol=1e-9)
    np.testing.assert_allclose(
        st.P[n0:n0 + 2, n0:n0 + 2],
        g @ p0 @ g.T + jac_l @ np.diag([3.0**2, np.radians(5.0) ** 2]) @ jac_l.T, atol=1e-9)
