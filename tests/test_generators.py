"""Contracts of the thesis scenario generators, checked over many seeds with the core's own
planning and geometry code (not the generators' helpers)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pyarrow as pa
import pytest

from phalanx.errors import ConfigError
from phalanx.experiments import generators as gen
from phalanx.experiments.study import get_generator
from phalanx.metrics.geometry import articulation_points, collinearity, communication_graph
from phalanx.scenario.model import MAX_LAUNCH_RANGE_M, Scenario
from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive

SEEDS = range(25)


def targets(scenario: Scenario) -> np.ndarray:
    return np.array([n.target_xy_m for n in scenario.nodes], dtype=float).reshape(-1, 2)


def planned(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planned poses (K+1, 3), launch steps (N,) and launch ranges (N,) from the core."""
    plan = plan_drive(scenario.rover)
    steps = launch_steps(scenario, plan)
    ranges = launch_targets(scenario, plan, steps)[:, 0]
    return plan.poses, steps, ranges


def worst_gap_to_launched_node(scenario: Scenario) -> float:
    poses, steps, _ = planned(scenario)
    xy = targets(scenario)
    k = np.arange(poses.shape[0])
    keep = k >= steps.min()
    d = np.linalg.norm(poses[keep, None, :2] - xy[None, :, :], axis=-1)
    d = np.where(steps[None, :] <= k[keep, None], d, np.inf)
    return float(d.min(axis=1).max())


def make(name: str, params: dict, seed: int) -> Scenario:
    return get_generator(name)(params, np.random.default_rng(seed))


@pytest.mark.parametrize("n_nodes", [1, 2, 3, 6, 10, 15])
def test_baseline_contract(n_nodes: int) -> None:
    for seed in SEEDS:
        sc = make("baseline", {"n_nodes": n_nodes}, seed)
        xy = targets(sc)
        assert sc.n_nodes == n_nodes and sc.anchor_nodes == ()
        _, steps, ranges = planned(sc)
        assert ranges.max() <= MAX_LAUNCH_RANGE_M
        assert steps.min() == 0  # the first node goes out at the start
        assert worst_gap_to_launched_node(sc) <= 30.0
        graph = communication_graph(xy, 30.0)
        assert nx.is_connected(graph)
        assert articulation_points(xy, 30.0) == []
        poses = plan_drive(sc.rover).poses[:, :2]
        every = np.vstack([poses, xy])
        assert np.all(every.max(axis=0) - every.min(axis=0) <= 100.0)
        length = float(np.linalg.norm(np.diff(poses, axis=0), axis=1).sum())
        assert 39.9 <= length <= 200.0


def test_baseline_dead_reckoning_and_anchor_choice() -> None:
    sc = make("baseline", {"n_nodes": 0}, 3)
    assert sc.n_nodes == 0
    poses = plan_drive(sc.rover).poses[:, :2]
    assert np.linalg.norm(np.diff(poses, axis=0), axis=1).sum() == pytest.approx(100.0, abs=0.5)
    assert make("baseline", {"n_nodes": 12, "n_anchors": 3}, 1).anchor_nodes == (2, 6, 10)
    assert make("baseline", {"n_nodes": 9, "anchor_ratio": 1 / 3}, 1).anchor_nodes == (1, 4, 7)
    assert make("baseline", {"n_nodes": 10, "n_anchors": 1}, 1).anchor_nodes == (5,)
    with pytest.raises(ConfigError, match="n_anchors"):
        make("baseline", {"n_nodes": 3, "n_anchors": 4}, 0)
    with pytest.raises(ConfigError, match="not both"):
        make("baseline", {"n_nodes": 3, "n_anchors": 1, "anchor_ratio": 0.5}, 0)


@pytest.mark.parametrize(
    "name, params",
    [
        ("baseline", {"n_nodes": 8, "n_anchors": 2}),
        ("collinear", {"c_group": "0.4-0.6"}),
        ("articulation", {"n_nodes": 6, "n_articulation": 1}),
    ],
)
def test_same_seed_same_scenario_other_seed_other(name: str, params: dict) -> None:
    a, b, c = make(name, params, 7), make(name, params, 7), make(name, params, 8)
    assert a == b
    assert a.model_dump() != c.model_dump()
    assert not np.allclose(targets(a), targets(c))


@pytest.mark.parametrize(
    "group, lo, hi",
    [("0.0-0.2", 0.0, 0.2), ("0.4-0.6", 0.4, 0.6), ("0.9-0.97", 0.9, 0.97), ("1.0", 1.0, 1.0)],
)
@pytest.mark.parametrize("path", ["side", "through", "zigzag"])
def test_collinear_band_and_connectivity(group: str, lo: float, hi: float, path: str) -> None:
    for seed in range(12):
        sc = make("collinear", {"c_group": group, "path": path}, seed)
        xy = targets(sc)
        c = collinearity(xy)
        assert lo - 1e-9 <= c <= hi + 1e-9
        assert len(sc.anchor_nodes) == 2
        _, _, ranges = planned(sc)
        assert ranges.max() <= MAX_LAUNCH_RANGE_M
        assert worst_gap_to_launched_node(sc) <= 30.0
        poses, steps, _ = planned(sc)
        for i, p in enumerate(xy):  # every node is ranged by the rover after its launch
            assert np.linalg.norm(poses[steps[i] :, :2] - p, axis=1).min() <= 30.0
        assert nx.is_connected(communication_graph(xy, 30.0))
        every = np.vstack([plan_drive(sc.rover).poses[:, :2], xy])
        assert np.all(every.max(axis=0) - every.min(axis=0) <= 100.0)
        noisy = sc.noise.sigma_launch_range_fraction > 0 and sc.noise.sigma_launch_azimuth_deg > 0
        assert noisy == (group != "1.0")


def test_collinear_noisy_control_and_bad_groups() -> None:
    sc = make("collinear", {"c_group": "1.0/noisy"}, 0)
    assert collinearity(targets(sc)) == pytest.approx(1.0)
    assert sc.noise.sigma_launch_range_fraction > 0
    for bad in ("high", "0.2-0.1", "1.0/quiet"):
        with pytest.raises(ConfigError):
            make("collinear", {"c_group": bad}, 0)


def test_collinear_drives_spread_momentary_collinearity() -> None:
    """The rover's drive style moves C of nodes + rover (what §5.4 bins by)."""

    def momentary(path: str, seed: int) -> float:
        sc = make("collinear", {"c_group": "0.8-0.9", "path": path}, seed)
        poses, steps, _ = planned(sc)
        xy = targets(sc)
        vals = [
            collinearity(np.vstack([xy[steps <= k], poses[k, :2]]))
            for k in range(0, poses.shape[0], 25)
            if (steps <= k).sum() >= 2
        ]
        return float(np.mean(vals))

    through = np.mean([momentary("through", s) for s in range(6)])
    side = np.mean([momentary("side", s) for s in range(6)])
    assert through > side + 0.04  # driving along the node line adds a collinear point


@pytest.mark.parametrize("n_nodes", [3, 4, 6, 9, 12])
@pytest.mark.parametrize("k", [0, 1, 2])
def test_articulation_count_exact(n_nodes: int, k: int) -> None:
    if k > n_nodes - 2:
        with pytest.raises(ConfigError, match="cannot have"):
            make("articulation", {"n_nodes": n_nodes, "n_articulation": k}, 0)
        return
    for seed in range(8):
        sc = make("articulation", {"n_nodes": n_nodes, "n_articulation": k}, seed)
        xy = targets(sc)
        assert len(articulation_points(xy, 30.0)) == k
        assert nx.is_connected(communication_graph(xy, 30.0))
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(n_nodes, 1)]
        assert np.all(np.abs(d - 30.0) >= 1.0)  # landing errors < 0.5 m keep the graph
        _, _, ranges = planned(sc)
        assert ranges.max() <= MAX_LAUNCH_RANGE_M
        assert worst_gap_to_launched_node(sc) <= 30.0


def test_cut_vertices_match_networkx() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        xy = rng.uniform(0.0, 80.0, (int(rng.integers(3, 13)), 2))
        assert gen.cut_vertices(xy) == articulation_points(xy, 30.0)
        assert gen.is_connected(xy) == nx.is_connected(communication_graph(xy, 30.0))


def test_with_collinearity_is_exact() -> None:
    rng = np.random.default_rng(2)
    for target in (0.0, 0.3, 0.77, 0.999, 1.0):
        pts = gen.with_collinearity(rng.normal(size=(9, 2)) * [20.0, 7.0], target)
        assert collinearity(pts) == pytest.approx(target, abs=1e-9)


@pytest.mark.parametrize("strategy", gen.STRATEGIES)
def test_trajectory_contract(strategy: str) -> None:
    for placement in (0, 3):
        base = {"placement": placement, "strategy": strategy, "n_nodes": 6}
        sc = make("trajectory", {**base, "copy": 0}, 0)
        again = make("trajectory", {**base, "copy": 0}, 99)  # rng unused: fixed scenario
        assert sc == again
        poses, _, ranges = planned(sc)
        assert ranges.max() <= 25.0 + 0.5 <= MAX_LAUNCH_RANGE_M
        xy = targets(sc)
        closest = np.linalg.norm(poses[:, None, :2] - xy[None], axis=-1).min(axis=0)
        assert closest.max() <= 10.0 + 0.2
        copy = make("trajectory", {**base, "copy": 2, "offset_m": 1.5}, 0)
        assert np.allclose(
            targets(copy)[np.argsort(targets(copy)[:, 0])], xy[np.argsort(xy[:, 0])]
        )  # same placement
        shift = np.linalg.norm(
            np.array(copy.rover.waypoints_m) - np.array(sc.rover.waypoints_m), axis=1
        )
        assert np.allclose(shift, 3.0, atol=1e-2)
        anchors = {tuple(xy[i]) for i in sc.anchor_nodes}
        assert anchors == {tuple(targets(copy)[i]) for i in copy.anchor_nodes}


def test_strategies_drive_differently() -> None:
    drives = {
        s: np.array(make("trajectory", {"placement": 1, "strategy": s}, 0).rover.waypoints_m)
        for s in gen.STRATEGIES
    }
    lengths = {
        s: float(np.linalg.norm(np.diff(np.vstack([[0, 0], w]), axis=0), axis=1).sum())
        for s, w in drives.items()
    }
    assert min(lengths, key=lengths.get) == "greedy"  # the shortest way round
    keys = list(drives)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            same_shape = drives[a].shape == drives[b].shape
            assert not (same_shape and np.allclose(drives[a], drives[b]))
    with pytest.raises(ConfigError, match="strategy"):
        make("trajectory", {"strategy": "random"}, 0)


def test_builtin_studies_generate_every_configuration() -> None:
    from phalanx.experiments.study import builtin_study_names, load_study

    thesis = {
        "baseline",
        "anchorization",
        "anchor_ratio",
        "collinear",
        "rover_collinearity",
        "trajectory",
        "articulation",
    }
    assert thesis <= set(builtin_study_names())
    names = sorted(thesis)
    total = 0
    for name in names:
        study = load_study(name)
        configs = study.configurations()
        total += len(configs) * study.runs
        if name == "trajectory":  # planning is the slow part; one drive per strategy
            configs = [c for c in configs if c.swept["placement"] == 0 and c.swept["copy"] == 0]
        for config in configs:
            first = config.scenario(study, 0)
            assert first == config.scenario(study, 0)  # same placement index, same scenario
            assert isinstance(first, Scenario)
        if name == "articulation":
            sc = configs[0].scenario(study, 0)
            assert sc.noise.sigma_launch_range_fraction == pytest.approx(0.03)
    assert 1.0e5 <= total <= 1.5e5  # the suite's size at 1000 runs per configuration


def _table(columns: dict) -> pa.Table:

    n = len(next(iter(columns.values())))
    return pa.table({"estimator": ["ekf"] * n, **columns})


def test_findings_articulation_spread_and_median() -> None:
    from phalanx.experiments.findings import articulation_findings

    rng = np.random.default_rng(0)
    k = np.repeat([0, 1, 2], 400)
    n = np.tile([4, 8], 600)
    wide = np.exp(rng.normal(np.log(0.1), np.where(k == 0, 0.3, 0.6)))  # same median, wider
    for values, expect in ((wide, (True, True)), (wide * np.where(k == 0, 1.0, 2.0), (False,))):
        table = _table(
            {
                "param_n_nodes": n,
                "param_n_articulation": k,
                "node_rmse_m": values,
                "n_articulation_points": k,
            }
        )
        verdicts = tuple(f.reproduced for f in articulation_findings(table))
        assert verdicts[: len(expect)] == expect


def test_findings_anchorization_sharp_cut() -> None:
    from phalanx.experiments.findings import anchorization_findings

    rows = [(nn, a) for nn in (5, 10, 15) for a in (0, 1, 2, 3, 4) for _ in range(30)]
    nn, a = (np.array(x) for x in zip(*rows, strict=True))
    sharp = 1.0 / (1.0 + 3.0 * a) * (1 + 0.01 * nn)  # big first drop, then flat
    table = _table(
        {"param_n_nodes": nn, "param_n_anchors": a, "rover_rmse_m": sharp, "node_rmse_m": sharp}
    )
    first, second, third = anchorization_findings(table)
    assert first.reproduced and second.reproduced and third.reproduced
    flat = _table(
        {
            "param_n_nodes": nn,
            "param_n_anchors": a,
            "rover_rmse_m": 1.0 - 0.01 * a,
            "node_rmse_m": 1.0 - 0.01 * a,
        }
    )
    assert anchorization_findings(flat)[0].reproduced is False
    few = _table(
        {
            "param_n_nodes": nn[:5],
            "param_n_anchors": a[:5],
            "rover_rmse_m": sharp[:5],
            "node_rmse_m": sharp[:5],
        }
    )
    assert anchorization_findings(few)[0].reproduced is None
