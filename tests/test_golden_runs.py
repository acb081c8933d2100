"""Every built-in scenario and estimator gives the numbers it gave before the composition
refactoring (tests/golden_runs.py, values written by the code of main at 066c284; the
batch smoother's and ekf_batch's rewritten on purpose when their odometry parameters went
back to one variable per run), to 1e-9.

The costly estimators run on two scenarios in the suite and on all of them under
``pytest -m heavy``."""

from __future__ import annotations

import json

import golden_runs as g
import pytest

WANT = json.loads(g.GOLDEN.read_text())
SLOW = {"ukf", "ukf_linear", "ekf_batch", "isam2", "batch"}
SUITE_SCENARIOS_FOR_SLOW = {"baseline", "team"}


def _marks(case: str) -> list[pytest.MarkDecorator]:
    _, scenario, what = case.split("/")
    heavy = what in SLOW and scenario not in SUITE_SCENARIOS_FOR_SLOW
    return [pytest.mark.heavy] if heavy else []


@pytest.mark.parametrize(
    "case", [pytest.param(c, marks=_marks(c), id=c) for c in sorted(WANT)])
def test_same_numbers_as_before(case):
    diffs = g.compare(g.run_case(case), WANT[case])
    assert not diffs, "\n".join(diffs[:10])
