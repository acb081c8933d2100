"""Plans the planner cannot take are one-line errors naming the field, wherever they enter
(the library, ``phalanx plan predict|suggest`` and the web page), never a traceback, and
are refused before any work is done; what it can take, it takes."""

from __future__ import annotations

from pathlib import Path

import pytest

from phalanx.cli import main
from phalanx.errors import ConfigError
from phalanx.plan import predict, suggest
from phalanx.scenario import NodePlan, RoverConfig, Scenario, load_scenario

TEAM_FLIP = Path(__file__).resolve().parents[1] / "docs/examples/team_flip.toml"


def test_library_refuses_a_team_with_the_field():
    team = load_scenario("team")
    for call in (lambda: predict(team, draws=1), lambda: suggest(team, anchors=1)):
        with pytest.raises(ConfigError, match=r"^rovers: the planner plans one rover; this "
                                              r"scenario has 2"):
            call()
    predict(team.solo(0), draws=0)  # one rover of the team plans


@pytest.mark.parametrize("argv", [["plan", "predict", "team"],
                                  ["plan", "suggest", str(TEAM_FLIP), "--anchors", "1"]])
def test_cli_refuses_a_team_with_exit_2(argv, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "rovers: the planner plans one rover" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_web_page_refuses_a_team_file_with_400(tmp_path):
    pytest.importorskip("fastapi", reason="the web page needs the 'plan' extra")
    from fastapi.testclient import TestClient

    from phalanx.plan.web.app import create_app

    client = TestClient(create_app(tmp_path / "out"))
    res = client.post("/api/open", json={"toml": TEAM_FLIP.read_text()})
    assert res.status_code == 400
    assert res.json()["error"].startswith("rovers: the planner plans one rover")


def test_blind_drops_are_refused_with_the_node_and_field():
    sc = load_scenario("baseline").with_blind({2})
    with pytest.raises(ConfigError, match=r"^nodes\[2\]\.blind: the planner models nodes"):
        predict(sc, draws=0)


def test_anchors_may_come_from_the_added_nodes():
    """A plan without nodes may ask for an anchor among the nodes it adds; more anchors
    than free and added nodes together is refused up front (no objective evaluated)."""
    bare = Scenario(rover=RoverConfig(waypoints_m=[(40.0, 0.0)]), nodes=[])
    out = suggest(bare, anchors=1, add_nodes=1, max_evals=4)
    assert len(out.scenario.nodes) == 1 and out.scenario.nodes[0].anchor
    one = bare.model_copy(update={"nodes": [NodePlan(launch_at_distance_m=5.0, range_m=10.0,
                                                     azimuth_deg=90.0)]})
    with pytest.raises(ConfigError, match=r"^--anchors 3 --add-nodes 1: need 0 <= anchors "
                                          r"<= 1 "):
        suggest(one, anchors=3, add_nodes=1)
