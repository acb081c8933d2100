"""Shared fixtures: small scenarios built in code so tests do not depend on file edits."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from phalanx.scenario import NodePlan, RoverConfig, Scenario

sys.path.insert(0, str(Path(__file__).parent))

SHARED_DATA = Path(os.environ["PHALANX_DATA"]) if os.environ.get("PHALANX_DATA") else next(
    (d / "shared" / "data" for d in Path(__file__).resolve().parents[1:4]
     if (d / "shared" / "data").is_dir()), Path("shared") / "data")
"""The shared data folder beside the checkout (a git worktree may sit one level deeper), or
wherever ``PHALANX_DATA`` points; tests needing a file in it skip with the path they tried."""


def small_scenario(**overrides) -> Scenario:
    """A 60 m drive with one bend and five nodes 8 m off the path (about 650 steps)."""
    nodes = [
        NodePlan(launch_at_distance_m=3.0 + 12.0 * i, range_m=8.0,
                 azimuth_deg=90.0 if i % 2 == 0 else -90.0)
        for i in range(5)
    ]
    base = dict(
        name="small",
        rover=RoverConfig(waypoints_m=[(35.0, 0.0), (35.0, 25.0)]),
        nodes=nodes,
    )
    base.update(overrides)
    return Scenario(**base)


@pytest.fixture
def small() -> Scenario:
    return small_scenario()
