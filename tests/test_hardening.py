"""Bad input gives a clean error: exit 2, one line per problem, no traceback, nothing
written. Each case here is one of the examples of issue 7 ("Every bad input a clear error")."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np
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
    (["plan", "suggest", "baseline", "--anchors", "-1"], "--anchors"),
    (["plan", "suggest", "baseline", "--add-nodes", "-2"], "--add-nodes"),
    (["plan", "suggest", "baseline", "--budget-m", "nan"], "--budget-m"),
    (["plan", "suggest", "baseline", "--max-evals", "0"], "--max-evals"),
    (["plan", "suggest", "baseline", "--verify-runs", "-5"], "--verify-runs"),
    (["plan", "predict", "baseline", "--seed", "-1"], "--seed"),
    (["plan", "predict", "baseline", "--draws", "0"], "--draws"),
    (["plan", "serve", "--port", "0"], "--port"),
    (["simulate", "--no-such-option"], "unrecognized"),
    (["simulate", "--option", "node_height"], "expected KEY=VALUE"),
    (["simulate", "--option", "=3"], "expected KEY=VALUE"),
    (["evaluate", "x.mat", "--option", "huber_k"], "expected KEY=VALUE"),
    (["simulate", "--option", "no_such_option=1", "--no-plots"], "no_such_option"),
    (["simulate", "--option", "node_height=state", "--no-plots"], "node_height"),
    (["no-such-command"], "invalid choice"),
    (["simulate", "baseline", "--bogus", "\r"], "--bogus \\r"),  # a control character stays escaped
    (["simulate", "a\rb\x1b[2K"], "a\\rb\\x1b[2K"),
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
    # a missing value carries no unit ("n/a m" was printed for an unplaced landmark)
    assert num(float("nan"), ".3f", unit="m") == "n/a"
    assert num(0.5, ".2f", unit="m") == "0.50 m"


def test_simulate_without_nodes_prints_no_unit_on_a_missing_node_rmse(tmp_path, capsys):
    """A scenario without nodes (and without a description) has no node RMSE: the summary
    says ``n/a``, not ``n/a m``, and no empty parentheses."""
    scenario = tmp_path / "bare.toml"
    scenario.write_text("[rover]\nwaypoints_m = [[0, 0], [10, 0]]\n")
    rc, out, err = run_cli(["simulate", scenario, "--out", tmp_path / "out", "--no-plots"],
                           capsys)
    assert rc == 0, err
    node_line = next(line for line in out.splitlines() if line.startswith("node RMSE"))
    assert "n/a   (non-anchor" in node_line and "n/a m" not in node_line
    assert "()" not in out.splitlines()[0]


STUDY = """name = "tiny"
runs = 2
seed = 7
[generator]
name = "baseline"
args = {ARGS}
[sweep]
{SWEEP}
"""


def study_file(tmp_path: Path, args: str = "{}", sweep: str = "n_nodes = [2, 3]",
               extra: str = "") -> Path:
    path = tmp_path / "study.toml"
    path.write_text(extra + STUDY.replace("{ARGS}", args).replace("{SWEEP}", sweep))
    return path


@pytest.mark.parametrize(("args", "sweep", "extra", "expected"), [
    ('{ n_anchors = "many" }', "n_nodes = [2, 3]", "", "cannot use its arguments"),
    ("{}", "n_nodes = [2, nan]", "", "finite number"),
    ("{ n_nodes = nan }", "n_anchors = [0]", "", "cannot use its arguments"),
    ("{ wibble = 3 }", "n_nodes = [2]", "", "generator.args.wibble: unknown argument"),
    ("{}", "n_nodes = [2]\nwibble = [1, 2]", "", "sweep.wibble: unknown argument"),
    ("{}", '"noise.wibble" = [1]', "", "does not name a scenario field"),
    ("{}", '"noise.sigma_range_m" = [1e9]', "", "less than or equal to 10"),
    ("{}", "n_nodes = [2]", 'imports = ["phalanx_broken_module_i7"]\n', "SyntaxError"),
    ("{}", "n_nodes = [2]", "wibble = 1\n", "wibble: unknown key"),
])
def test_bad_studies_fail_before_anything_is_written(tmp_path, capsys, monkeypatch, args,
                                                     sweep, extra, expected):
    (tmp_path / "phalanx_broken_module_i7.py").write_text("def f(:\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    path = study_file(tmp_path, args, sweep, extra)
    out = tmp_path / "folder"
    rc, _, err = run_cli(["experiment", "run", path, "--out", out, "--workers", "2",
                          "--no-progress"], capsys)
    assert_clean_error(rc, err)
    assert expected in err
    assert not out.exists()


def test_a_run_failing_in_a_worker_is_one_line_and_the_folder_resumes(tmp_path, capsys,
                                                                      monkeypatch):
    from phalanx.experiments import runner

    path = study_file(tmp_path)
    out = tmp_path / "folder"

    def broken(*args, **kwargs):
        raise ValueError("boom")

    monkeypatch.setattr(runner, "simulate_row", broken)
    rc, _, err = run_cli(["experiment", "run", path, "--out", out, "--workers", "1",
                          "--no-progress"], capsys)
    assert_clean_error(rc, err)
    assert "run 0" in err and "ValueError: boom" in err
    monkeypatch.undo()
    rc, stdout, err = run_cli(["experiment", "run", path, "--out", out, "--workers", "1",
                               "--no-progress"], capsys)
    assert rc == 0, err
    assert "done: 4 runs" in stdout


def test_coincident_nodes_run_and_report_collinearity_as_n_a(tmp_path, capsys):
    drops = "\n[[nodes]]\nlaunch_at_s = 0\ndrop = true\n" * 5
    path = tmp_path / "drops.toml"
    path.write_text('name = "drops"\n[rover]\ncommands = [{ speed_mps = 0.1, duration_s = 60 }]\n'
                    + drops)
    out = tmp_path / "out"
    rc, stdout, err = run_cli(["simulate", path, "--no-plots", "--out", out], capsys)
    assert rc == 0, err
    assert "collinearity    n/a" in stdout and "nan" not in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["collinearity"] is None


# --- recordings ----------------------------------------------------------------------------
def cmu_tables(n: int = 40) -> dict[str, np.ndarray]:
    """A small valid CMU recording: a straight drive past three surveyed beacons."""

    t = np.arange(1.0, n + 1.0)
    x = 0.5 * (t - 1.0)
    gt = np.column_stack([t, x, np.zeros(n), np.zeros(n)])
    dr = np.column_stack([t[1:], np.full(n - 1, 0.5), np.zeros(n - 1)])
    tl = np.array([[0, 5.0, 8.0], [1, 15.0, -6.0], [2, 10.0, 12.0]])
    rows = []
    for k in range(1, n - 1, 2):
        for b, bx, by in tl:
            rows.append([t[k] + 0.01, 100, b, float(np.hypot(x[k] - bx, by))])
    return {"GT": gt, "DR": dr, "TL": tl, "TD": np.array(rows)}


def write_mat(path: Path, tables) -> Path:
    import scipy.io

    scipy.io.savemat(path, tables)
    return path


def test_a_valid_small_recording_loads(tmp_path):
    from phalanx.datasets import load_cmu

    rec = load_cmu(write_mat(tmp_path / "ok.mat", cmu_tables()))
    assert rec.n_ranges == 57 and len(rec.beacon_ids) == 3


@pytest.mark.parametrize(("change", "expected"), [
    (lambda t: t.update(TD=np.array([["a", "b"], ["c", "d"]], dtype=object)), "numeric matrix"),
    (lambda t: t.update(TD=np.array(["1 2 3 4", "5 6 7 8"])), "numeric matrix"),
    (lambda t: t.update(GT=t["GT"][:1]), "GT has 1 row"),
    (lambda t: t.update(TD=t["TD"][:1]), "TD has 1 row"),
    (lambda t: t.update(TL=t["TL"][:1]), "TL has 1 row"),
    (lambda t: t.update(TD=t["TD"].T.copy()), "looks transposed"),
    (lambda t: t["TD"].__setitem__((3, 3), np.nan), "TD row 4 holds a non-finite value"),
    (lambda t: t["DR"].__setitem__((5, 0), np.inf), "DR row 6 holds a non-finite value"),
    (lambda t: t.update(DR=t["DR"][::-1].copy()), "DR times must increase"),
    (lambda t: t["TD"].__setitem__((0, 2), 1e300), "non-negative integers"),
])
def test_corrupt_mat_recordings_are_clean_errors(tmp_path, capsys, change, expected):
    tables = cmu_tables()
    change(tables)
    path = write_mat(tmp_path / "bad.mat", tables)
    out = tmp_path / "out"
    rc, _, err = run_cli(["evaluate", path, "--out", out, "--no-plots"], capsys)
    assert_clean_error(rc, err)
    assert expected in err and "bad.mat" in err
    assert not out.exists()


def test_shuffled_range_log_is_sorted_with_a_note(tmp_path):
    from phalanx.datasets import load_cmu

    tables = cmu_tables()
    reference = load_cmu(write_mat(tmp_path / "a.mat", tables))
    tables["TD"] = tables["TD"][np.random.default_rng(1).permutation(len(tables["TD"]))]
    shuffled = load_cmu(write_mat(tmp_path / "b.mat", tables))
    assert any("sorted" in n for n in shuffled.notes)
    assert np.array_equal(shuffled.range_t_s, reference.range_t_s)


PYFG = """VERTEX_SE2 0.0 A0 0 0 0
VERTEX_SE2 1.0 A1 0.5 0 0
VERTEX_SE2 2.0 A2 1.0 0 0
VERTEX_XY L0 3 4
EDGE_SE2 1.0 A0 A1 0.5 0 0 0.0001 0 0 0.0001 0 0.0001
EDGE_SE2 2.0 A1 A2 0.5 0 0 0.0001 0 0 0.0001 0 0.0001
EDGE_RANGE 1.0 A1 L0 4.7 0.04
EDGE_RANGE 2.0 A2 L0 4.5 0.04
"""


@pytest.mark.parametrize(("old", "new", "expected"), [
    ("VERTEX_XY L0 3 4", "VERTEX_XY L0 nan 4", "not a finite number"),
    ("EDGE_SE2 2.0 A1", "EDGE_SE2 nan A1", "not a finite number"),
    ("EDGE_SE2 2.0 A1", "EDGE_SE2 soon A1", "expected numbers"),
    ("VERTEX_SE2 1.0 A1", "VERTEX_SE2 1.0 A" + "9" * 5000, "not a pyfg name"),
    ("0.0001 0 0.0001\nEDGE_RANGE", "-0.0001 0 0.0001\nEDGE_RANGE", "must not be negative"),
    ("4.5 0.04", "4.5 inf", "not a finite number"),
])
def test_corrupt_pyfg_lines_are_clean_errors(tmp_path, capsys, old, new, expected):
    path = tmp_path / "bad.pyfg"
    assert old in PYFG
    path.write_text(PYFG.replace(old, new, 1))
    rc, _, err = run_cli(["evaluate", path, "--mode", "unknown", "--no-plots",
                          "--out", tmp_path / "o"], capsys)
    assert_clean_error(rc, err)
    assert expected in err and "bad.pyfg" in err


TEAM_PYFG = PYFG + """VERTEX_SE2 0.0 B0 0 1 0
VERTEX_SE2 1.0 B1 0.5 1 0
VERTEX_SE2 2.0 B2 1.0 1 0
EDGE_SE2 1.0 B0 B1 0.5 0 0 0.0001 0 0 0.0001 0 0.0001
EDGE_SE2 2.0 B1 B2 0.5 0 0 0.0001 0 0 0.0001 0 0.0001
EDGE_RANGE 1.0 B1 L0 3.5 0.04
"""


@pytest.mark.parametrize(("text", "args", "expected"), [
    (PYFG, ["--mode", "deployed"], "surveyed positions"),
    (PYFG, ["--mode", "unknown", "--estimator", "mhekf"], "'mhekf' places beacons itself"),
    (TEAM_PYFG, ["--mode", "deployed", "--no-alone"], "surveyed positions"),
])
def test_init_options_that_nothing_reads_are_refused(tmp_path, capsys, text, args, expected):
    # they were silently ignored: a user tuning min_spread_m in deployed mode saw no effect
    path = tmp_path / "rec.pyfg"
    path.write_text(text)
    out = tmp_path / "o"
    rc, _, err = run_cli(["evaluate", path, *args, "--init-option", "min_spread_m=1.5",
                          "--no-plots", "--out", out], capsys)
    assert_clean_error(rc, err)
    assert "init options ['min_spread_m']: unused" in err and expected in err
    assert not out.exists()


def test_a_one_pose_pyfg_is_refused(tmp_path):
    from phalanx.errors import DataError
    from phalanx.io.pyfg import read_pyfg

    path = tmp_path / "one.pyfg"
    path.write_text("VERTEX_SE2 0.0 A0 0 0 0\nVERTEX_XY L0 3 4\n")
    with pytest.raises(DataError, match="at least two poses"):
        read_pyfg(path)
    path.write_bytes(b"\x00\x01binary")
    with pytest.raises(DataError, match="binary"):
        read_pyfg(path)


# --- solver failures -----------------------------------------------------------------------
def test_solver_exceptions_become_clear_errors():
    from phalanx.errors import SolverError, solver_errors

    with pytest.raises(SolverError, match="indeterminate linear system.*variable x7"):
        with solver_errors("estimator 'isam2'"):
            raise RuntimeError("Indeterminant linear system detected while working near "
                               "variable x7 (Key 7).")
    with pytest.raises(SolverError, match="singular"):
        with solver_errors("estimator 'batch'"):
            raise np.linalg.LinAlgError("Singular matrix")
    with pytest.raises(KeyError):  # not a solver failure: a bug stays visible
        with solver_errors("estimator 'ekf'"):
            raise KeyError("x")


def test_a_solver_failure_in_simulate_exits_2_in_one_line(tmp_path, capsys, monkeypatch):
    from phalanx.estimators.ekf import ExtendedKalmanFilter

    def degenerate(self, stream):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.setattr(ExtendedKalmanFilter, "run", degenerate)
    rc, _, err = run_cli(["simulate", "baseline", "--no-plots", "--out", tmp_path / "o"], capsys)
    assert_clean_error(rc, err)
    assert "estimator 'ekf' on scenario 'baseline'" in err and "singular" in err
    assert not (tmp_path / "o").exists()


# --- report findings -------------------------------------------------------------------------
def _anchor_table(anchors, runs):
    import pyarrow as pa

    rows = [(n, a, 1.0 / (1 + a), 2.0 / (1 + a)) for n in (5, 10) for a in anchors
            for _ in range(runs)]
    n, a, rover, node = zip(*rows, strict=True)
    return pa.table({"estimator": ["ekf"] * len(rows), "param_n_nodes": list(n),
                     "param_n_anchors": list(a), "rover_rmse_m": list(rover),
                     "node_rmse_m": list(node)})


def test_findings_say_too_few_runs_rather_than_missing():
    from phalanx.experiments.findings import anchorization_findings

    few = anchorization_findings(_anchor_table((0, 2, 4), runs=5))
    assert few[0].reproduced is None and few[1].reproduced is None
    assert "too few runs" in few[1].evidence and "missing" not in few[1].evidence
    assert "n_anchors = 4: 5" in few[1].evidence
    no_four = anchorization_findings(_anchor_table((0, 2), runs=25))
    assert no_four[0].reproduced is True
    assert no_four[1].evidence == "configurations missing (n_anchors = 4)"


# --- start-up: the fast commands load no heavy dependency (times: docs/benchmarks.md) --------
@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["scenarios"], ["estimators"]])
def test_fast_commands_import_no_heavy_dependency(argv):
    import subprocess
    import sys

    heavy = ["numpy", "scipy", "numba", "gtsam", "matplotlib", "dask", "pyarrow", "pydantic",
             "networkx"]
    code = ("import sys, contextlib, io\nfrom phalanx.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(sys.argv[1:])\n    except SystemExit:\n        pass\n"
            f"print([m for m in {heavy!r} if m in sys.modules])")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                         env=env, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]", out


def test_environment_errors_while_writing_are_one_line(tmp_path, capsys, monkeypatch):
    from phalanx.commands import simulate as simulate_command

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "out" / "summary.json"))

    monkeypatch.setattr(simulate_command, "run_simulate", full_disk)
    rc, _, err = run_cli(["simulate", "baseline", "--no-plots", "--out", tmp_path / "out"],
                         capsys)
    assert_clean_error(rc, err)
    assert "No space left on device" in err and "summary.json" in err


def test_a_team_is_held_to_the_node_bound_in_total(tmp_path, capsys):
    rover = ('\n[[rovers]]\ncommands = [{ speed_mps = 0.1, duration_s = 30 }]\n'
             + "\n[[rovers.nodes]]\nlaunch_at_s = 0\ndrop = true\n" * 60)
    path = tmp_path / "team.toml"
    path.write_text('name = "team"\n' + rover * 2)
    rc, _, err = run_cli(["simulate", path, "--no-plots", "--out", tmp_path / "o"], capsys)
    assert_clean_error(rc, err)
    assert "120 nodes, beyond the bound of 100" in err


def test_an_offline_smoother_with_blind_drops_is_a_clear_error(tmp_path, capsys):
    # batch has no rover estimate before the end: placing a blind drop from it crashed
    rc, _, err = run_cli(["simulate", "flip", "--estimator", "batch", "--no-plots",
                          "--out", str(tmp_path / "out")], capsys)
    assert_clean_error(rc, err)
    assert "blind drops" in err and "isam2" in err
    assert not (tmp_path / "out").exists()


def test_simulate_option_reaches_the_estimator(capsys, tmp_path):
    """``phalanx simulate --option KEY=VALUE`` adds an estimator option to the scenario's:
    the run differs from the plain one and its summary records the option."""
    runs = {}
    for name, extra in (("plain", []), ("gated", ["--option", "gate_sigma=0.5"])):
        out = tmp_path / name
        rc, _, err = run_cli(["simulate", "--no-plots", "--out", out, *extra], capsys)
        assert rc == 0, err
        runs[name] = json.loads((out / "summary.json").read_text())
    assert runs["gated"]["scenario_config"]["estimator"]["options"] == {"gate_sigma": 0.5}
    assert runs["gated"]["n_ranges_rejected"] > runs["plain"]["n_ranges_rejected"]


@pytest.mark.parametrize(("value", "expected"), [
    ("fast", "fixed_lag_s: Input should be a valid number, unable to parse string as a number "
             "or 'auto' (got 'fast')"),
    ("-1", "fixed_lag_s: Input should be greater than 0 (got -1)"),
])
def test_a_value_failing_every_member_of_a_union_is_one_line(capsys, tmp_path, value, expected):
    """An option typed ``number > 0 | "auto"`` refused in one line naming both choices (before:
    one line per union member), or the broken constraint where the type matched."""
    rc, _, err = run_cli(["simulate", "--no-plots", "--estimator", "isam2", "--out",
                          tmp_path / "out", "--option", f"fixed_lag_s={value}"], capsys)
    assert_clean_error(rc, err)
    assert expected in err
    assert not (tmp_path / "out").exists()


def test_missing_start_heading_in_gt_comes_from_the_rows_that_have_one(capsys, tmp_path):
    """A CMU file whose first GT heading is NaN (allowed: travel gives the convention) starts
    from the heading of the rows that have one, not from NaN: before, the whole estimate was
    NaN and the printout said "path RMSE 0.000 m"."""
    import math

    import scipy.io
    from test_property_inputs import cmu_tables

    from phalanx.datasets.cmu import load_cmu

    tables = cmu_tables()
    tables["GT"] = tables["GT"].copy()
    tables["GT"][:, 3] = math.atan2(0.0, 1.0) + 0.3  # a constant heading the data move along
    tables["GT"][:, 2] = tables["GT"][:, 1] * math.tan(0.3)
    tables["GT"][0, 3] = np.nan
    path = tmp_path / "rec.mat"
    scipy.io.savemat(path, tables)
    rec = load_cmu(path)
    assert rec.start_pose[2] == pytest.approx(0.3, abs=1e-9)
    rc, out, err = run_cli(["evaluate", path, "--no-plots", "--out", tmp_path / "o"], capsys)
    assert rc == 0, err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["path_rmse_m"] is not None and summary["path_rmse_m"] > 0.0


def test_a_non_finite_start_pose_is_refused(tmp_path):
    from dataclasses import replace

    import scipy.io
    from test_property_inputs import cmu_tables

    from phalanx.datasets.cmu import load_cmu
    from phalanx.datasets.evaluate import evaluate_recording
    from phalanx.errors import DataError

    path = tmp_path / "rec.mat"
    scipy.io.savemat(path, cmu_tables())
    rec = load_cmu(path)
    bad = replace(rec, start_pose=np.array([0.0, 0.0, np.nan]))
    with pytest.raises(DataError, match="start pose is not finite"):
        evaluate_recording(bad, "ekf")


def test_negative_zero_sigma_is_zero(capsys, tmp_path):
    """``sigma_range_m = -0.0`` passes ``ge = 0``; NumPy refuses ``-0.0`` as a scale, so the
    configuration reads it as ``0.0`` (found by the heavy property test)."""
    import math

    from phalanx.scenario.model import NoiseConfig

    assert math.copysign(1.0, NoiseConfig(sigma_range_m=-0.0).sigma_range_m) == 1.0
    path = edited(tmp_path, "[rover]", "[noise]\nsigma_range_m = -0.0\n\n[rover]", "z.toml")
    rc, _, err = run_cli(["simulate", path, "--no-plots", "--out", tmp_path / "o"], capsys)
    assert rc == 0, err


def test_consistency_leaves_out_steps_with_a_singular_covariance():
    """A wild odometry record (a 6.6e9 rad/s turn, found by the heavy property test) can
    leave a rank-one position covariance; the 3-sigma share is taken over the other steps
    instead of ending in numpy's LinAlgError."""
    from phalanx.datasets.evaluate import consistency
    from phalanx.estimators.base import Estimate, EstimatorOutput

    cov = np.repeat(np.eye(3)[None], 3, axis=0)
    cov[1, :2, :2] = 1e20  # rank one
    cov[2, :2, :2] = np.nan
    pose = np.zeros((3, 3))
    true_xy = np.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    out = EstimatorOutput(times_s=np.zeros(3), rover_pose=pose, rover_cov=cov,
                          final=Estimate(pose[-1], cov[0], (), np.zeros((0, 2)),
                                         np.zeros((0, 0))),
                          nis=np.zeros(0), nis_dof=np.zeros(0), n_ranges_used=0,
                          n_ranges_rejected=0, extras={})
    inside, _ = consistency(out, true_xy)
    assert inside == 1.0
    true_xy[0] = [5.0, 0.0]  # outside 3 sigma at the one regular step
    assert consistency(out, true_xy)[0] == 0.0
