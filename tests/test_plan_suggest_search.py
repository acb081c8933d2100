"""The drive search's restarts, its drive-anchor rounds and the moved launch targets: each
keeps what the simpler search found and can only add to it, and moving the targets finds
the cut that the drive alone cannot."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.plan.suggest import (
    Objective,
    drive_polyline,
    optimize_drive,
    plan_problems,
    strategy_drives,
    suggest,
    with_anchors,
    with_world_targets,
    within_budget,
)
from phalanx.scenario import load_scenario


@pytest.fixture(scope="module")
def baseline():
    return load_scenario("baseline")


def test_restarts_keep_the_first_run_and_search_from_more_starts(baseline):
    """With ``restarts`` the first CMA-ES run is the one-start search itself (same start,
    same seed), so the result can only be better; the other starts are searched too."""
    plan = with_anchors(with_world_targets(baseline), {0, 5})
    budget = drive_polyline(plan).length_m
    coverage = not plan_problems(plan, None, True)
    assert strategy_drives(plan)  # there are starts besides the current drive
    one, many = Objective(), Objective()
    a, _ = optimize_drive(plan, one, budget, coverage, seed=2, max_evals=8)
    b, name = optimize_drive(plan, many, budget, coverage, seed=2, max_evals=8, restarts=3)
    assert many(b) <= one(a) + 1e-12
    assert many.evaluations > one.evaluations + 8  # a second CMA-ES run happened
    assert not plan_problems(b, budget, coverage)
    assert name.split(" + ")[0] in {"current", *strategy_drives(plan)}


def test_a_drive_over_budget_is_shrunk_onto_it_keeping_its_shape():
    start = (1.0, 2.0)
    wps = np.array([[31.0, 2.0], [31.0, 42.0]])  # 30 m + 40 m
    same = within_budget(start, wps, 80.0)
    assert same is wps
    fit = within_budget(start, wps, 35.0)
    legs = np.diff(np.vstack([start, fit]), axis=0)
    assert np.linalg.norm(legs, axis=1) == pytest.approx([15.0 - 0.01 * 3 / 7,
                                                          20.0 - 0.01 * 4 / 7])
    assert legs[0, 1] == pytest.approx(0.0) and legs[1, 0] == pytest.approx(0.0)


def test_moving_the_launch_targets_cuts_the_node_error(baseline):
    """On the built-in baseline, 2 anchors + drive at the same length: the drive alone gives
    objective 0.0704 m (measured), with the targets moved 0.0604 m (-14 %; 0.0597 m
    with 2 restarts and 2 rounds); rounds and
    restarts never lose that. Bound near the measured value."""
    fixed = suggest(baseline, anchors=2, drive=True, max_evals=24)
    moved = suggest(baseline, anchors=2, drive=True, max_evals=24, move_targets=True)
    more = suggest(baseline, anchors=2, drive=True, max_evals=24, move_targets=True,
                   restarts=2, rounds=2)
    assert moved.objective_after <= 0.9 * fixed.objective_after
    assert more.objective_after <= moved.objective_after + 1e-12
    assert more.evaluations > moved.evaluations
    for s in (moved, more):
        assert not plan_problems(s.scenario, s.budget_m, "coverage kept" in s.log[0])
        assert sum(n.anchor for n in s.scenario.nodes) == 2


def test_restarts_and_rounds_below_one_are_refused(baseline, tmp_path, capsys):
    from phalanx.cli import main
    from phalanx.errors import ConfigError

    with pytest.raises(ConfigError, match="restarts = 0, rounds = 1: each needs to be >= 1"):
        suggest(baseline, anchors=1, drive=True, restarts=0)
    with pytest.raises(SystemExit) as exit_code:
        main(["plan", "suggest", "baseline", "--drive", "--rounds", "0",
              "--out", str(tmp_path / "o")])
    assert exit_code.value.code == 2
    err = capsys.readouterr().err
    assert "--rounds" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
