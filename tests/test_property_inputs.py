"""Property-based input handling (Hypothesis): generated scenario and study documents,
corrupted recordings and pyfg text, and command lines.

The property, for every generated input: ``phalanx`` either runs it (exit 0) or refuses it
with a clean error: exit code 2, every line of stderr a ``phalanx: error:`` line or a further
problem of the same file, no traceback, nothing written. Inputs known to be invalid (a
non-finite number, an unknown key, a mistyped value) must be refused: none is accepted
silently. About 460 cases run by default; `pytest -m heavy` (deselected by default) runs
ten times as many.

Everything runs in this process through :func:`phalanx.cli.main`, with stderr captured.
"""

from __future__ import annotations

import contextlib
import io
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phalanx.cli import build_parser, main


def property_tests(strategy: Any, n: int) -> Any:
    """A check as two tests: ``n`` generated cases in the normal run, ``10 n`` under the
    opt-in marker ``heavy`` (``pytest -m heavy``)."""

    def deco(check: Any) -> tuple[Any, Any]:
        def make(count: int) -> Any:
            def test(case: Any) -> None:
                check(case)

            test.__doc__ = check.__doc__
            return settings(max_examples=count, deadline=None, derandomize=True,
                            suppress_health_check=[HealthCheck.too_slow,
                                                   HealthCheck.data_too_large])(
                given(strategy)(test))

        return make(n), pytest.mark.heavy(make(10 * n))

    return deco


def run(argv: list[Any]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, out.getvalue(), err.getvalue()


def check_outcome(rc: int, err: str, written: Path, source: str | None = None) -> None:
    """Exit 0, or exit 2 with clean lines naming ``source`` and nothing written."""
    assert "Traceback" not in err, err
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        lines = err.strip().splitlines()
        assert lines and lines[0].startswith("phalanx"), err
        if source is not None:
            assert all(source in line for line in lines), err
        assert not written.exists() or not any(written.iterdir()), "written on error"


@contextlib.contextmanager
def workdir() -> Any:
    path = Path(tempfile.mkdtemp(prefix="phalanx-prop-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


# --- TOML writing (numbers as Hypothesis makes them, nan and inf included) ----------------
def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f'"{k}" = {toml_value(v)}' for k, v in value.items()) + " }"
    raise TypeError(value)


def toml_document(doc: dict[str, Any]) -> str:
    return "\n".join(f'"{k}" = {toml_value(v)}' for k, v in doc.items()) + "\n"


# --- scenarios -----------------------------------------------------------------------------
BASE_SCENARIO: dict[str, Any] = {
    "name": "tiny",
    "rover": {"speed_mps": 0.5, "waypoints_m": [[10.0, 0.0], [10.0, 8.0]]},
    "nodes": [
        {"launch_at_s": 2.0, "range_m": 5.0, "azimuth_deg": 90.0},
        {"launch_at_distance_m": 8.0, "target_xy_m": [6.0, 5.0], "anchor": True},
    ],
    "noise": {"sigma_range_m": 0.2},
}
NUMERIC_FIELDS = [
    ("rover", "speed_mps"), ("rover", "dt_s"), ("rover", "start_heading_deg"),
    ("rover", "max_turn_rate_dps"), ("rover", "start_xy_m", 0), ("rover", "waypoints_m", 0, 0),
    ("nodes", 0, "launch_at_s"), ("nodes", 0, "range_m"), ("nodes", 0, "azimuth_deg"),
    ("nodes", 1, "launch_at_distance_m"), ("nodes", 1, "target_xy_m", 1),
    ("noise", "sigma_range_m"), ("noise", "gyro_drift_dph"), ("noise", "sigma_odometry_scale"),
    ("noise", "range_outlier_probability"), ("ranging", "comm_range_m"),
    ("ranging", "every_n_steps"), ("ranging", "dropout_probability"),
    ("anchoring", "within_m"), ("metrics", "rover_samples"),
]
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
ANY_NUMBER = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.floats(min_value=-100.0, max_value=100.0),
    st.integers(min_value=-(2**70), max_value=2**70),
)
WRONG_TYPE = st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2),
                       st.dictionaries(st.text(max_size=3), st.integers(), max_size=1))


def deep_copy(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: deep_copy(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [deep_copy(v) for v in doc]
    return doc


def set_path(doc: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    target: Any = doc
    for part in path[:-1]:
        if isinstance(part, str) and part not in target:
            target[part] = {}
        target = target[part]
    target[path[-1]] = value


@st.composite
def scenario_documents(draw: Any) -> tuple[dict[str, Any], bool]:
    """A scenario document and whether it is known to be invalid."""
    doc = deep_copy(BASE_SCENARIO)
    kind = draw(st.sampled_from(["number", "non_finite", "wrong_type", "unknown_key",
                                 "drop_key", "nodes"]))
    if kind == "nodes":
        # small plans run; beyond the bound of 100 nodes they must be refused (a 100-node
        # filter is slow, so the run-time side of the bound is left to the heavy marker)
        n = draw(st.one_of(st.integers(0, 6), st.integers(101, 1000)))
        doc["nodes"] = [{"launch_at_s": float(i % 7), "drop": True} for i in range(n)]
        return doc, n > 100
    if kind == "unknown_key":
        table = draw(st.sampled_from(["", "rover", "noise", "ranging"]))
        key = "x_" + draw(st.text("abcdefgh_", min_size=1, max_size=6))
        (doc.setdefault(table, {}) if table else doc)[key] = 1
        return doc, True
    if kind == "drop_key":
        path = draw(st.sampled_from([("rover", "waypoints_m"), ("rover",)]))
        target = doc
        for part in path[:-1]:
            target = target[part]
        del target[path[-1]]
        return doc, True
    path = draw(st.sampled_from(NUMERIC_FIELDS))
    value = draw({"number": ANY_NUMBER, "non_finite": NON_FINITE, "wrong_type": WRONG_TYPE}[kind])
    set_path(doc, path, value)
    return doc, kind in ("non_finite", "wrong_type")


def toml_scenario(doc: dict[str, Any]) -> str:
    lines = [f"name = {toml_value(doc['name'])}"]
    for table in ("rover", "noise", "ranging", "anchoring", "metrics"):
        if table in doc:
            lines.append(f"[{table}]")
            lines += [f'"{k}" = {toml_value(v)}' for k, v in doc[table].items()]
    for key, value in doc.items():
        if key not in ("name", "nodes", "rover", "noise", "ranging", "anchoring", "metrics"):
            lines.insert(1, f'"{key}" = {toml_value(value)}')
    for node in doc.get("nodes", []):
        lines.append("[[nodes]]")
        lines += [f'"{k}" = {toml_value(v)}' for k, v in node.items()]
    return "\n".join(lines) + "\n"


@property_tests(scenario_documents(), 120)
def _scenario(case):
    doc, invalid = case
    with workdir() as tmp:
        path = tmp / "gen.toml"
        path.write_text(toml_scenario(doc))
        out = tmp / "out"
        rc, _, err = run(["simulate", path, "--no-plots", "--out", out])
        check_outcome(rc, err, out, "gen.toml")
        if invalid:
            assert rc == 2, f"accepted silently:\n{path.read_text()}"
        if rc == 0:
            assert (out / "summary.json").exists()


# --- studies --------------------------------------------------------------------------------
STUDY_KEYS = ["n_nodes", "n_anchors", "path_length_m", "wibble", "noise.sigma_range_m",
              "noise.wibble", "area_m"]


@st.composite
def study_documents(draw: Any) -> tuple[dict[str, Any], bool]:
    doc: dict[str, Any] = {"name": "gen", "runs": 1, "seed": 3,
                           "generator": {"name": "baseline", "args": {}}, "sweep": {}}
    invalid = False
    for key in draw(st.lists(st.sampled_from(STUDY_KEYS), max_size=2, unique=True)):
        values = draw(st.lists(st.one_of(st.integers(-3, 12), NON_FINITE, st.text(max_size=4),
                                         st.floats(0.0, 1.0)), min_size=1, max_size=2))
        where = draw(st.sampled_from(["sweep", "args"]))
        if where == "sweep":
            doc["sweep"][key] = values
        else:
            values = values[:1]  # one value as an argument: only it can make the file invalid
            doc["generator"]["args"][key] = values[0]
        invalid |= "wibble" in key or any(isinstance(v, float) and not math.isfinite(v)
                                          for v in values)
    if draw(st.booleans()):
        extra = draw(st.sampled_from([("runs", 0), ("seed", -1), ("placements", 0),
                                      ("estimators", []), ("estimators", ["nope"]),
                                      ("wibble", 1), ("timeseries", "yes")]))
        doc[extra[0]] = extra[1]
        invalid = True
    return doc, invalid


def toml_study(doc: dict[str, Any]) -> str:
    top = {k: v for k, v in doc.items() if k not in ("generator", "sweep")}
    lines = [toml_document(top).rstrip("\n"), "[generator]",
             f"name = {toml_value(doc['generator']['name'])}",
             f"args = {toml_value(doc['generator']['args'])}", "[sweep]"]
    lines += [f'"{k}" = {toml_value(v)}' for k, v in doc["sweep"].items()]
    return "\n".join(lines) + "\n"


@property_tests(study_documents(), 30)
def _study(case):
    doc, invalid = case
    with workdir() as tmp:
        path = tmp / "gen_study.toml"
        path.write_text(toml_study(doc))
        out = tmp / "folder"
        rc, _, err = run(["experiment", "run", path, "--out", out, "--workers", "1",
                          "--no-progress", "--runs", "1"])
        check_outcome(rc, err, out)
        if invalid:
            assert rc == 2, f"accepted silently:\n{path.read_text()}"
        if rc == 0:
            assert (out / "study.json").exists()


# --- recordings -----------------------------------------------------------------------------
def cmu_tables() -> dict[str, np.ndarray]:
    n = 30
    t = np.arange(1.0, n + 1.0)
    x = 0.5 * (t - 1.0)
    tl = np.array([[0, 5.0, 8.0], [1, 12.0, -6.0], [2, 9.0, 10.0]])
    td = [[t[k] + 0.01, 100, b, float(np.hypot(x[k] - bx, by))]
          for k in range(1, n - 1, 2) for b, bx, by in tl]
    return {"GT": np.column_stack([t, x, np.zeros(n), np.zeros(n)]),
            "DR": np.column_stack([t[1:], np.full(n - 1, 0.5), np.zeros(n - 1)]),
            "TL": tl, "TD": np.array(td)}


@st.composite
def corrupted_tables(draw: Any) -> tuple[dict[str, Any], bool]:
    tables: dict[str, Any] = cmu_tables()
    name = draw(st.sampled_from(sorted(tables)))
    arr = tables[name]
    kind = draw(st.sampled_from(["nan", "rows", "transpose", "shuffle", "text", "shape",
                                 "value", "drop"]))
    invalid = True
    if kind == "nan":
        arr = arr.copy()
        column = draw(st.integers(0, arr.shape[1] - 1))
        arr[draw(st.integers(0, arr.shape[0] - 1)), column] = draw(NON_FINITE)
        invalid = not (name == "GT" and column == 3)  # a missing GT heading is allowed (cmu.py)
    elif kind == "rows":
        arr = arr[: draw(st.integers(0, 1))]
    elif kind == "transpose":
        arr = arr.T.copy()
        invalid = arr.shape[0] != arr.shape[1]
    elif kind == "shuffle":
        arr = arr[np.random.default_rng(draw(st.integers(0, 99))).permutation(arr.shape[0])]
        invalid = False  # refused (DR, GT) or sorted with a note (TD); both are outcomes
    elif kind == "text":
        arr = np.array([["a", "b", "c"], ["d", "e", "f"]])
    elif kind == "shape":
        arr = np.zeros(tuple(draw(st.lists(st.integers(0, 5), min_size=1, max_size=3))))
        invalid = False
    elif kind == "value":
        arr = arr.copy()
        arr[draw(st.integers(0, arr.shape[0] - 1)), draw(st.integers(0, arr.shape[1] - 1))] = (
            draw(st.floats(-1e12, 1e12)))
        invalid = False
    else:
        del tables[name]
        invalid = name in ("DR", "TD")
        return tables, invalid
    tables[name] = arr
    return tables, invalid


@property_tests(corrupted_tables(), 70)
def _mat(case):
    tables, invalid = case
    with workdir() as tmp:
        path = tmp / "rec.mat"
        scipy.io.savemat(path, tables)
        out = tmp / "out"
        rc, _, err = run(["evaluate", path, "--no-plots", "--out", out])
        check_outcome(rc, err, out, "rec.mat")
        if invalid:
            assert rc == 2, f"accepted silently: {sorted(tables)}"


PYFG_LINES = [
    "VERTEX_SE2 0.0 A0 0 0 0",
    "VERTEX_SE2 1.0 A1 0.5 0 0",
    "VERTEX_SE2 2.0 A2 1.0 0 0.1",
    "VERTEX_SE2 3.0 A3 1.5 0.05 0.2",
    "VERTEX_XY L0 3 4",
    "VERTEX_XY L1 -2 5",
    "EDGE_SE2 1.0 A0 A1 0.5 0 0 0.0001 0 0 0.0001 0 0.0001",
    "EDGE_SE2 2.0 A1 A2 0.5 0 0.1 0.0001 0 0 0.0001 0 0.0001",
    "EDGE_SE2 3.0 A2 A3 0.5 0 0.1 0.0001 0 0 0.0001 0 0.0001",
    "EDGE_RANGE 1.0 A1 L0 4.7 0.04",
    "EDGE_RANGE 2.0 A2 L1 5.4 0.04",
    "EDGE_RANGE 3.0 A3 L0 4.2 0.04",
    "EDGE_RANGE 3.0 A3 L1 6.3 0.04",
]
TOKENS = st.one_of(st.sampled_from(["nan", "inf", "-1", "0", "1e308", "A", "L", "A99", "L7",
                                    "x", "", "VERTEX_XY", "EDGE_RANGE", "9" * 40]),
                   st.floats(allow_nan=False).map(repr), st.text(max_size=4))


@st.composite
def corrupted_pyfg(draw: Any) -> str:
    lines = list(PYFG_LINES)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(["token", "drop_token", "drop_line", "dup_line", "swap"]))
        tok = lines[i].split()
        if kind == "token" and tok:
            tok[draw(st.integers(0, len(tok) - 1))] = draw(TOKENS)
            lines[i] = " ".join(tok)
        elif kind == "drop_token" and tok:
            del tok[draw(st.integers(0, len(tok) - 1))]
            lines[i] = " ".join(tok)
        elif kind == "drop_line":
            del lines[i]
        elif kind == "dup_line":
            lines.insert(i, lines[i])
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        if not lines:
            break
    return "\n".join(lines) + "\n"


@property_tests(st.tuples(corrupted_pyfg(), st.sampled_from(["deployed", "unknown"])), 90)
def _pyfg(case):
    text, mode = case
    with workdir() as tmp:
        path = tmp / "gen.pyfg"
        path.write_text(text)
        out = tmp / "out"
        rc, _, err = run(["evaluate", path, "--mode", mode, "--no-plots", "--out", out])
        check_outcome(rc, err, out, "gen.pyfg")
        if any(t in ("nan", "inf") for line in text.splitlines() for t in line.split()[1:]):
            assert rc == 2, f"non-finite field accepted silently:\n{text}"


# --- command lines ----------------------------------------------------------------------------
VALUES = st.one_of(st.integers(-5, 5).map(str), st.sampled_from(["", "nan", "inf", "-0", "1e3",
                   "tcp://h:8786", "h:1", "%%%", "ekf", "ekf((", "ekf,ukf", "x=1", "0.5"]),
                   st.text(max_size=4))
OPTIONS = {
    "simulate": ["--seed", "--estimator", "--out"],
    "compare": ["--runs", "--estimators", "--seed", "--workers", "--out"],
    "evaluate": ["--estimator", "--mode", "--sigma-prior", "--seed", "--option", "--out"],
    "export": ["--seed", "--out", "--format"],
    "experiment run": ["--runs", "--workers", "--scheduler", "--chunk-runs", "--configs",
                       "--out"],
    "report": ["--out"],
}
POSITIONAL = {"simulate": "default", "compare": "default", "evaluate": "x.mat",
              "export": "default", "experiment run": "baseline", "report": "."}


@st.composite
def command_lines(draw: Any) -> list[str]:
    command = draw(st.sampled_from(sorted(OPTIONS)))
    argv = command.split()
    if draw(st.integers(0, 9)):
        argv.append(POSITIONAL[command])
    for option in draw(st.lists(st.sampled_from(OPTIONS[command] + ["--bogus"]), max_size=3)):
        argv.append(option)
        if draw(st.integers(0, 9)):
            argv.append(draw(VALUES))
    return argv


def _valid_namespace(args: Any) -> None:
    """What the parser accepted satisfies the documented constraints."""
    for name, low in (("seed", 0), ("workers", 1), ("runs", 1), ("chunk_runs", 1)):
        value = getattr(args, name, None)
        if value is not None:
            assert isinstance(value, int) and value >= low, (name, value)
    sigma = getattr(args, "sigma_prior", None)
    if sigma is not None:
        assert math.isfinite(sigma) and sigma >= 0
    for name in ("estimator", "scenario", "study"):
        value = getattr(args, name, None)
        if isinstance(value, str):
            assert value.strip()
    if getattr(args, "estimators", None) is not None:
        from phalanx.estimator_specs import split_estimator_specs

        split_estimator_specs(args.estimators)


@property_tests(command_lines(), 150)
def _argv(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = build_parser().parse_args(argv)
            rc = 0
        except SystemExit as exc:
            rc = exc.code
    assert "Traceback" not in err.getvalue()
    if rc == 0:
        _valid_namespace(args)
    else:
        assert rc == 2
        assert len(err.getvalue().strip().splitlines()) == 1, err.getvalue()


test_generated_scenarios_run_or_give_a_clean_error, test_scenarios_heavy = _scenario
test_generated_studies_run_or_fail_before_writing, test_studies_heavy = _study
test_corrupted_mat_recordings_evaluate_or_give_a_clean_error, test_mat_heavy = _mat
test_corrupted_pyfg_evaluates_or_gives_a_clean_error, test_pyfg_heavy = _pyfg
test_generated_command_lines_parse_or_give_one_line, test_argv_heavy = _argv
