"""Suggestions keep the constraints, load and run, and the anchor search finds the optimum."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phalanx.cli import main
from phalanx.plan.suggest import (
    Objective,
    every_kth_anchors,
    exhaustive_anchors,
    farthest_point_anchors,
    greedy_anchors,
    suggest,
    with_anchors,
    with_world_targets,
)
from phalanx.plan.toml import scenario_toml
from phalanx.scenario import NodePlan, RoverConfig, Scenario, load_scenario
from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive
from phalanx.simulation.run import simulate


def _independent_check(scenario: Scenario, budget_m: float, coverage: bool) -> None:
    """The constraints, computed from the planned drive (not the planner's own checker)."""
    plan = plan_drive(scenario.rover)
    length = float(np.sum(plan.speed_mps * plan.dt_s))
    assert length <= budget_m + 1e-3
    steps = launch_steps(scenario, plan)
    targets = launch_targets(scenario, plan, steps)  # raises beyond the 40 m launcher
    assert np.all(targets[:, 0] <= 40.0 + 1e-9)
    if coverage and scenario.n_nodes:
        xy = np.array([n.target_xy_m for n in scenario.nodes])
        for k in range(int(steps.min()), plan.n_steps + 1, 5):
            up = steps <= k
            d = np.linalg.norm(xy[up] - plan.poses[k, :2], axis=1)
            assert d.min() <= scenario.ranging.comm_range_m + 0.6  # the checker samples 0.5 m


@st.composite
def plans(draw) -> Scenario:
    n_wp = draw(st.integers(1, 3))
    pts, heading = [], 0.0
    x = y = 0.0
    for _ in range(n_wp):
        heading += math.radians(draw(st.floats(-60, 60)))
        leg = draw(st.floats(15, 35))
        x, y = x + leg * math.cos(heading), y + leg * math.sin(heading)
        pts.append((round(x, 2), round(y, 2)))
    scenario = Scenario(name="random", rover=RoverConfig(waypoints_m=pts), nodes=[])
    length = plan_drive(scenario.rover).speed_mps.sum()
    n_nodes = draw(st.integers(2, 4))
    nodes = [
        NodePlan(launch_at_distance_m=round(i * length / n_nodes, 2),
                 range_m=draw(st.floats(5, 15)),
                 azimuth_deg=draw(st.sampled_from([90.0, -90.0, 45.0, -45.0])))
        for i in range(n_nodes)
    ]
    return scenario.model_copy(update={"nodes": nodes})


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plans(), st.floats(0.8, 1.2), st.booleans())
def test_suggestions_keep_launch_budget_and_comm_constraints(scenario, budget_factor, move):
    length = float(plan_drive(scenario.rover).speed_mps.sum())
    budget = budget_factor * length if budget_factor >= 1.0 else None
    result = suggest(scenario, anchors=1, add_nodes=1, drive=True, budget_m=budget,
                     max_evals=8, seed=3, move_targets=move)
    assert result.objective_after <= result.objective_before + 1e-12
    coverage = "coverage kept" in result.log[0]
    _independent_check(result.scenario, budget or length, coverage)


def test_suggested_toml_loads_and_runs(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["plan", "suggest", "baseline", "--anchors", "1", "--drive", "--max-evals",
                 "16", "--out", str(out)]) == 0
    loaded = load_scenario(out / "suggested.toml")
    assert sum(n.anchor for n in loaded.nodes) == 1
    assert simulate(loaded, seed=0).metrics.n_anchors == 1
    assert (out / "before_after.png").stat().st_size > 10_000
    assert "objective" in capsys.readouterr().out


def test_toml_round_trip_is_the_same_scenario(tmp_path):
    s = with_world_targets(load_scenario("default"))
    path = tmp_path / "x.toml"
    path.write_text(scenario_toml(s))
    assert load_scenario(path) == s


@pytest.mark.parametrize(("name", "k"), [("baseline", 1), ("baseline", 2), ("baseline", 3),
                                         ("articulation", 2)])
def test_greedy_anchors_equal_exhaustive_and_beat_the_heuristics(name, k):
    scenario = with_world_targets(load_scenario(name))
    objective = Objective()
    greedy, g_val = greedy_anchors(scenario, k, objective, exhaustive_limit=0)
    best, b_val = exhaustive_anchors(scenario, k, objective)
    assert sorted(greedy) == sorted(best)
    assert g_val == pytest.approx(b_val)
    for heuristic in (every_kth_anchors(scenario, k), farthest_point_anchors(scenario, k)):
        assert g_val <= objective(with_anchors(scenario, set(heuristic))) + 1e-12


def test_lazy_greedy_saves_evaluations():
    scenario = with_world_targets(load_scenario("default"))
    lazy = Objective()
    greedy_anchors(scenario, 3, lazy, exhaustive_limit=0, swaps=False)
    assert lazy.evaluations < 1 + 15 + 14 + 13  # plain greedy's count


def test_objective_caches_change_no_value():
    """The objective's caches (values by plan, the planned geometry shared by plans that
    differ in their anchors only) give what a fresh analysis of each plan gives, and count
    one analysis per distinct plan."""
    from phalanx.plan.prediction import nominal_analysis

    plan = with_world_targets(load_scenario("baseline"))
    objective = Objective()
    subsets = [set(), {0}, {2, 5}, {1, 5}, {0}, {2, 5}]
    for anchors in subsets:
        trial = with_anchors(plan, anchors)
        node_ms, _ = nominal_analysis(trial).mean_squares()
        assert objective(trial) == pytest.approx(math.sqrt(node_ms), rel=1e-12)
    assert objective.evaluations == 4  # two of the six plans were scored before
