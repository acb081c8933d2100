"""The planner with node heights as states (EKF ``node_height = "state"``) on terrain."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

from phalanx.estimators import make_estimator_for, resolve_filter_model
from phalanx.models.deployment import launch_sigmas
from phalanx.plan import predict, prediction
from phalanx.plan.prediction import nominal_analysis, nominal_geometry
from phalanx.plan.verify import monte_carlo
from phalanx.scenario import Scenario, load_scenario
from phalanx.scenario.model import TerrainConfig
from phalanx.simulation.run import estimator_setup


def _rough(anchor: int | None = None, blocked: str = "drop", **options) -> Scenario:
    """The built-in baseline on one seeded rough map (1.5 m RMS over 8 m), node heights as
    states with ``options``; ``anchor``: that node anchorized."""
    base = load_scenario("baseline")
    nodes = [n.model_copy(update={"anchor": i == anchor}) for i, n in enumerate(base.nodes)]
    config = base.estimator.model_copy(update={"options": {"node_height": "state", **options}})
    return base.model_copy(update={"nodes": nodes, "estimator": config,
                                   "terrain": TerrainConfig(kind="rough", seed=3,
                                                            blocked=blocked)})


def _unmerged(monkeypatch: pytest.MonkeyPatch) -> None:
    """Node-pair ranges applied step by step, as the EKF does (no window merging)."""
    monkeypatch.setattr(prediction, "_merged_ranges",
                        functools.partial(prediction._merged_ranges, window_steps=1))


def test_filter_covariance_is_the_ekfs_own_with_height_states(monkeypatch):
    """On the planned geometry (no noise: the EKF's estimate stays on the truth, where the
    analysis linearizes) the analysis' filter covariance is the EKF's own final one, launch
    heights, 3-D range rows with height columns and an anchor's height included."""
    plan = _rough(anchor=3)
    _unmerged(monkeypatch)
    analysis = nominal_analysis(plan, second_order=False)
    truth, stream = nominal_geometry(plan)
    noise = plan.noise
    launches = tuple(replace(d, **dict(zip(("sigma_range_m", "sigma_azimuth_rad"), launch_sigmas(
        d.range_m, noise.sigma_launch_range_fraction,
        math.radians(noise.sigma_launch_azimuth_deg)), strict=True)))
        for d in stream.deployments)
    stream = replace(stream, sigma_range_m=noise.sigma_range_m, deployments=launches,
                     anchorizations=tuple(replace(a, sigma_m=noise.sigma_anchor_m)
                                          for a in stream.anchorizations))
    base, config = resolve_filter_model(plan.estimator.name, plan.estimator)
    setup = estimator_setup(plan.model_copy(update={"estimator": config}), truth)
    final = make_estimator_for(base, setup, stream).run(stream).final
    assert final.node_cov_3d is not None  # the EKF ran with height states
    order = list(final.node_ids)
    for j in range(plan.n_nodes):
        own = final.node_cov(order.index(j))
        np.testing.assert_allclose(analysis.filter_node_cov[j], own, rtol=1e-9,
                                   atol=1e-12 * np.abs(own).max())


def test_true_error_equals_the_filters_own_when_its_height_model_is_the_truths(monkeypatch):
    """The simulator's nodes sit on the map: with ``sigma_node_height_m`` near 0 (and no
    anchor, whose fix the filter gives a height error of its own) the filter's model is the
    truth's and the analysis' true error covariance equals the filter's; at the default
    0.2 m the filter claims more than the true error."""
    _unmerged(monkeypatch)
    matched = nominal_analysis(_rough(sigma_node_height_m=1e-7), second_order=False)
    n = matched.filter_node_cov.shape[0]
    true = np.array([matched.node_err_cov[2 * j:2 * j + 2, 2 * j:2 * j + 2] for j in range(n)])
    np.testing.assert_allclose(matched.filter_node_cov, true, rtol=1e-5, atol=1e-10)
    loose = nominal_analysis(_rough(), second_order=False)
    own = np.trace(loose.filter_node_cov, axis1=1, axis2=2).sum()
    assert own > 1.05 * np.trace(loose.node_err_cov)
    # with height states the 3-D error has three rows per node, the heights' own
    assert loose.node_err_cov_3d.shape == (3 * n, 3 * n)
    assert np.diag(loose.node_err_cov_3d)[2::3].min() > 0.0


def test_prediction_with_height_states_matches_a_monte_carlo():
    """Against 200 runs of ``ekf`` with ``node_height = "state"``: horizontal and 3-D node
    RMSE and the rover's, median and 75th percentile. Measured (docs/planner.md, "Node
    heights as states"): on these seeds node +7 % / +0 %, 3-D +6 % / -0 %, rover +2 % /
    +3 %; the MC's own error at 200 runs is about 5 %. The map-height analysis (the filter
    without height states) is 18 % low on the 3-D median, which the last assert catches."""
    plan = _rough()
    pred, mc = predict(plan), monte_carlo(plan, 200, seed=1000)
    for p, m in ((pred.node_rmse, mc.node), (pred.node_rmse_3d, mc.node_3d),
                 (pred.rover_rmse, mc.rover)):
        assert p.median_m == pytest.approx(m.median_m, rel=0.10)
        assert p.p75_m == pytest.approx(m.p75_m, rel=0.10)
    as_map = predict(plan.model_copy(update={"estimator": load_scenario("baseline").estimator}))
    assert as_map.node_rmse_3d.median_m < 0.88 * mc.node_3d.median_m


def test_range_rows_take_node_heights_from_the_state():
    """A node end's height is its state: its horizontal entries lose the slope terms of the
    map-height rows and its height entry is ``dz / d``; the rover's end keeps the map's
    (:func:`phalanx.models.ranging.lifted_range_jacobian`)."""
    from phalanx.models.ranging import lifted_range_jacobian
    from phalanx.plan.prediction import _filter_for, _range_geometry
    from phalanx.simulation.truth import simulate_truth

    plan = _rough()
    truth, stream = simulate_truth(plan, np.random.default_rng(4))
    setup = _filter_for(plan, truth, "ekf").setup
    col_of = {dep.node: 5 + 3 * i for i, dep in enumerate(stream.deployments)}
    *_, sample, ends = prediction._merged_ranges(stream, col_of)
    h, d, _, hz = _range_geometry(plan, truth, stream, setup, sample, ends, True)
    steps = stream.range_step[sample]

    def place(end):
        xy = np.array([truth.rover_poses[k, :2] if m < 0 else truth.node_xy[m]
                       for m, k in zip(end, steps, strict=True)])
        z = np.array([truth.rover_z_m[k] if m < 0 else truth.node_z_m[m]
                      for m, k in zip(end, steps, strict=True)])
        return xy, z

    (xy_a, z_a), (xy_b, z_b) = place(ends[:, 0]), place(ends[:, 1])
    dz = z_a - z_b
    np.testing.assert_allclose(d, np.sqrt(((xy_a - xy_b) ** 2).sum(axis=1) + dz**2), rtol=1e-12)
    np.testing.assert_allclose(h[:, 2:], -(xy_a - xy_b) / d[:, None], atol=1e-12)
    np.testing.assert_allclose(hz[:, 1], -dz / d, atol=1e-12)
    rover = ends[:, 0] < 0
    assert 0 < rover.sum() < rover.size
    np.testing.assert_allclose(h[~rover, :2], -h[~rover, 2:], atol=1e-12)
    np.testing.assert_allclose(hz[~rover, 0], dz[~rover] / d[~rover], atol=1e-12)
    assert not hz[rover, 0].any()
    _, jac_a, _ = lifted_range_jacobian(xy_a[rover], xy_b[rover], 0.0, setup.terrain)
    np.testing.assert_allclose(h[rover, :2], jac_a, atol=1e-12)
    assert np.abs(hz[:, 1]).max() > 0.05  # the heights matter on this map
