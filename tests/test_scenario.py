"""Scenario files: the built-ins load, bad files give clear errors, the CLI exits 2 cleanly."""

import subprocess
import sys
from pathlib import Path

import pytest

from phalanx.errors import ConfigError
from phalanx.scenario import builtin_scenario_names, load_scenario
from phalanx.scenario.plan import plan_drive

GOOD = """
name = "t"
[rover]
waypoints_m = [[20.0, 0.0]]
[[nodes]]
launch_at_s = 0
range_m = 10
azimuth_deg = 90
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_builtins_load_and_include_the_required_kinds():
    """All built-ins validate; the required kinds exist."""
    names = builtin_scenario_names()
    assert {"default", "baseline", "anchored", "collinear", "articulation"} <= set(names)
    default = load_scenario("default")
    assert default.n_nodes == 15
    assert 150.0 <= float((plan_drive(default.rover).speed_mps).sum()) <= 220.0
    assert load_scenario("anchored").anchor_nodes


@pytest.mark.parametrize(
    ("text", "field", "expect"),
    [
        (GOOD.replace("waypoints_m = [[20.0, 0.0]]", ""), "rover", "exactly one of"),
        (GOOD.replace("[rover]\nwaypoints_m = [[20.0, 0.0]]\n", ""), "rover",
         "exactly one of 'rover' (one rover) or '[[rovers]]'"),
        (GOOD + "[noise]\nsigma_range_m = -0.2\n", "noise.sigma_range_m",
         "greater than or equal to 0"),
        (GOOD.replace("range_m = 10", "range_m = 45"), "nodes.0", "exceeds the launcher's 40"),
        (GOOD + "[ranging]\ncomm_rang_m = 30\n", "ranging.comm_rang_m", "unknown key"),
        (GOOD.replace("[[nodes]]\nlaunch_at_s = 0\nrange_m = 10\nazimuth_deg = 90",
                      "[[nodes]]\nlaunch_at_s = 0\ntarget_xy_m = [100.0, 0.0]"),
         "nodes.0.target_xy_m", "at most 40"),
        ("name = [", "", "not valid TOML"),
    ],
)
def test_bad_files_name_file_field_and_expectation(tmp_path, text, field, expect):
    """Each error names the file, the field and what was expected."""
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg and field in msg and expect in msg


def test_missing_file_and_unknown_builtin():
    """A missing path or an unknown built-in name is a ConfigError, not a traceback."""
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario("/nonexistent/x.toml")
    with pytest.raises(ConfigError, match="built-ins: .*default"):
        load_scenario("nonexistent_builtin")


def test_cli_bad_scenario_exits_2_without_traceback(tmp_path):
    """``phalanx simulate bad.toml`` prints one clean error, exits 2, writes nothing."""
    path = _write(tmp_path, GOOD + "[noise]\nsigma_range_m = -1\n")
    out = tmp_path / "results"
    proc = subprocess.run(
        [sys.executable, "-m", "phalanx.cli", "simulate", str(path), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "noise.sigma_range_m" in proc.stderr and str(path) in proc.stderr
    assert not out.exists()


def test_cli_simulate_writes_summary_and_figures(tmp_path):
    """``phalanx simulate FILE --seed 7 --out DIR`` prints the summary and writes its files."""
    path = _write(tmp_path, GOOD)
    proc = subprocess.run(
        [sys.executable, "-m", "phalanx.cli", "simulate", str(path), "--seed", "7",
         "--out", str(tmp_path / "o")],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "rover RMSE" in proc.stdout and "node RMSE" in proc.stdout
    for name in ("summary.json", "map.png", "error.png"):
        assert (tmp_path / "o" / name).stat().st_size > 100
    import json

    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["seed"] == 7 and summary["n_nodes"] == 1
    assert summary["scenario_config"]["rover"]["waypoints_m"] == [[20.0, 0.0]]


@pytest.mark.parametrize("name, blind", [("baseline", {0, 4}), ("team", {1, 3})])
def test_with_blind_marks_exactly_the_named_nodes(name, blind):
    """Node ids count across rovers; only the named nodes change, and only their
    ``blind`` field."""
    sc = load_scenario(name)
    out = sc.with_blind(blind, "unknown")
    assert [i for i, n in enumerate(out.all_nodes) if n.blind == "unknown"] == sorted(blind)
    for i, (a, b) in enumerate(zip(sc.all_nodes, out.all_nodes, strict=True)):
        assert a.model_copy(update={"blind": b.blind}) == b, i
    assert out.n_rovers == sc.n_rovers
