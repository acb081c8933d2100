"""Bad input gives a clean error: exit 2, one line per problem, no traceback, nothing
written. Each case here is one of the examples of issue 7 ("Every bad input a clear error")."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from phalanx.cli import main
from phalanx.io import atomic

DEFAULT = Path(__file__).resolve().parents[1] / "src" / "phalanx" / "scenarios" / "default.toml"


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``phalanx ARGV`` in this process: exit code, stdout, stderr."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return rc, out, err


def assert_clean_error(rc: int, err: str, lines: int | None = 1) -> None:
    assert rc == 2, err
    assert "Traceback" not in err
    assert err.startswith("phalanx"), err
    if lines is not None:
        assert len(err.strip().splitlines()) == lines, err


def edited(tmp_path: Path, old: str, new: str, name: str = "bad.toml") -> Path:
    text = DEFAULT.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(("old", "new", "field"), [
    ("dt_s = 1.0", "dt_s = inf", "rover.dt_s"),
    ("dt_s = 1.0", "dt_s = 1e308", "rover.dt_s"),
    ("dt_s = 1.0", "dt_s = 1e-9", "rover.dt_s"),
    ("start_heading_deg = 0.0", "start_heading_deg = nan", "rover.start_heading_deg"),
    ("waypoints_m = [[45.0, 0.0]", "waypoints_m = [[nan, 0.0]", "rover.waypoints_m.0.0"),
    ("waypoints_m = [[45.0, 0.0]", "waypoints_m = [[1e9, 0.0]", "100000 m"),
    ("waypoints_m = [[45.0, 0.0]", "waypoints_m = [[9000.0, 0.0]", "10000 m"),
    ("start_xy_m = [0.0, 0.0]", "start_xy_m = [nan, 0.0]", "rover.start_xy_m.0"),
    ("azimuth_deg = 90", "azimuth_deg = nan", "nodes.0.azimuth_deg"),
    ("launch_at_distance_m = 5\n", "launch_at_s = inf\n", "nodes.0.launch_at_s"),
    ("dt_s = 1.0", 'dt_s = "1.0"', "expected a number"),
    ("[rover]", "[noise]\nsigma_range_m = inf\n\n[rover]", "noise.sigma_range_m"),
    ("[rover]", "[noise]\nsigma_range_m = 1e6\n\n[rover]", "less than or equal to 10"),
    ("[rover]", "[estimator]\noptions = { gyro_bias_state = \"yes\" }\n\n[rover]",
     "gyro_bias_state"),
])
def test_non_finite_huge_and_mistyped_scenario_values(tmp_path, capsys, old, new, field):
    path = edited(tmp_path, old, new)
    out = tmp_path / "out"
    rc, _, err = run_cli(["simulate", path, "--no-plots", "--out", out], capsys)
    assert_clean_error(rc, err)
    assert field in err and "bad.toml" in err
    assert not out.exists()


def test_many_nodes_are_refused_for_the_node_bound(tmp_path, capsys):
    node = "\n[[nodes]]\nlaunch_at_s = 0\ndrop = true\n"
    path = tmp_path / "many.toml"
    path.write_text(DEFAULT.read_text() + node * 1000)
    rc, _, err = run_cli(["simulate", path, "--no-plots", "--out", tmp_path / "o"], capsys)
    assert_clean_error(rc, err)
    assert "nodes" in err and "at most 100" in err


@pytest.mark.parametrize(("make", "expected"), [
    (lambda p: p.write_bytes(b"\xff\xfe\x00r\x00o"), "binary"),
    (lambda p: p.write_bytes("name = 'caf\xe9'".encode("latin-1")), "not UTF-8"),
    (lambda p: p.mkdir(), "is a folder"),
    (lambda p: p.write_text("x = " + "[" * 5000 + "]" * 5000), "nested too deeply"),
    (lambda p: None, "no such file"),
    (lambda p: p.write_text("[rover\n"), "not valid TOML"),
])
def test_unreadable_scenario_files_name_the_file(tmp_path, capsys, make, expected):
    path = tmp_path / "s.toml"
    make(path)
    rc, _, err = run_cli(["simulate", path, "--no-plots", "--out", tmp_path / "o"], capsys)
    assert_clean_error(rc, err)
    assert str(path) in err and expected in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_permissions_name_the_file(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(DEFAULT.read_text())
    path.chmod(0)
    rc, _, err = run_cli(["simulate", path, "--no-plots"], capsys)
    assert_clean_error(rc, err)
    assert "permission denied" in err


@pytest.mark.parametrize(("argv", "expected"), [
    (["simulate", "--seed", "-1"], "--seed"),
    (["compare", "default", "--seed", "-1"], "--seed"),
    (["compare", "default", "--workers", "0"], "--workers"),
    (["compare", "default", "--workers", "-3"], "--workers"),
    (["compare", "default", "--estimators", ""], "empty list"),
    (["compare", "default", "--estimators", "ekf(("], "position 5"),
    (["compare", "default", "--runs", "0"], "--runs"),
    (["simulate", "--estimator", ""], "--estimator"),
    (["evaluate", "x.mat", "--sigma-prior", "-1"], "--sigma-prior"),
    (["evaluate", "x.mat", "--sigma-prior", "nan"], "--sigma-prior"),
    (["experiment", "run", "baseline", "--scheduler", "%%%"], "--scheduler"),
    (["experiment", "run", "baseline", "--workers", "0"], "--workers"),
    (["experiment", "run", "baseline", "--runs", "many"], "--runs"),
    (["simulate", "--no-such-option"], "unrecognized"),
    (["no-such-command"], "invalid choice"),
])
def test_bad_arguments_are_one_line_errors(capsys, argv, expected):
    rc, _, err = run_cli(argv, capsys)
    assert_clean_error(rc, err)
    assert expected in err


@pytest.mark.parametrize("argv", [[], ["experiment"]])
def test_bare_commands_print_help_and_exit_2(capsys, argv):
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2
    assert "usage:" in err and out == ""


def test_out_conflicts_are_clean_errors(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    cases = [
        (["simulate", "--out", a_file], "not a folder"),
        (["compare", "default", "--out", a_file], "not a folder"),
        (["evaluate", "x.mat", "--out", a_file], "not a folder"),
        (["experiment", "run", "baseline", "--out", a_file], "not a folder"),
        (["export", "default", "--out", tmp_path], "is a folder"),
        (["export", "default", "--out", a_file / "run.pyfg"], "is a file, not a folder"),
        (["simulate", "--out", a_file / "sub"], "is a file, not a folder"),
        (["report", a_file], "not a folder"),
        (["report", tmp_path / "absent"], "no such folder"),
    ]
    for argv, expected in cases:
        rc, _, err = run_cli(argv, capsys)
        assert_clean_error(rc, err)
        assert expected in err, (argv, err)
    assert a_file.read_text() == "x"


def test_atomic_writes_get_the_umask_mode(tmp_path, monkeypatch):
    atomic.file_mode.cache_clear()
    previous = os.umask(0o022)
    try:
        atomic.file_mode.cache_clear()
        atomic.write_json(tmp_path / "a.json", {"x": 1})
        assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
        os.umask(0o027)
        atomic.file_mode.cache_clear()
        atomic.atomic_write_bytes(tmp_path / "b.bin", b"1")
        assert stat.S_IMODE((tmp_path / "b.bin").stat().st_mode) == 0o640
    finally:
        os.umask(previous)
        atomic.file_mode.cache_clear()


def test_json_keeps_null_for_missing_values(tmp_path):
    import numpy as np

    atomic.write_json(tmp_path / "s.json", {"a": float("nan"), "b": [np.float64("inf"), 1.5],
                                            "c": np.array([np.nan, 2.0])})
    text = (tmp_path / "s.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": [None, 2.0]}


def test_atomic_write_refuses_a_folder_and_a_file_in_the_way(tmp_path):
    from phalanx.errors import DataError

    (tmp_path / "f").write_text("x")
    with pytest.raises(DataError, match="is a folder"):
        atomic.atomic_write_bytes(tmp_path, b"1")
    with pytest.raises(DataError, match="in the way"):
        atomic.atomic_write_bytes(tmp_path / "f" / "g.json", b"1")


def test_printed_numbers_say_n_a_where_missing():
    from phalanx.commands.text import num

    assert num(float("nan"), "6.3f") == "   n/a"
    assert num(None) == "n/a"
    assert num(1.23456) == "1.235"
