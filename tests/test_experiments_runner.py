"""Monte Carlo study infrastructure: seeds, runner, storage, resume, Dask, report."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from phalanx.cli import main
from phalanx.errors import ConfigError, DataError
from phalanx.estimators import _REGISTRY
from phalanx.estimators import register as register_estimator
from phalanx.experiments.report import column, percentiles_by
from phalanx.experiments.runner import run_study
from phalanx.experiments.storage import (
    NONDETERMINISTIC_COLUMNS,
    read_results,
    read_timeseries,
)
from phalanx.experiments.study import (
    Finding,
    Study,
    load_study,
    register_findings,
    register_generator,
    validate_study,
)
from phalanx.scenario import Scenario, validate_mapping


@pytest.fixture
def ekf_copy():
    """A second name for the EKF (two "estimators" that must see identical truth and
    measurements), registered only for the test that uses it."""
    register_estimator("ekf_copy", "phalanx.estimators.ekf:ExtendedKalmanFilter")
    yield "ekf_copy"
    _REGISTRY.pop("ekf_copy", None)


@register_generator("test_tiny")
def tiny_generator(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """2-4 nodes off a short straight drive; node ranges and sides from ``rng``."""
    n = int(params["n_nodes"])
    nodes = [
        {
            "launch_at_distance_m": 2.0 + 4.0 * i,
            "range_m": float(rng.uniform(5.0, 10.0)),
            "azimuth_deg": float(rng.choice([-80.0, 80.0])),
            "anchor": i < int(params.get("n_anchors", 0)),
        }
        for i in range(n)
    ]
    data = {"name": "tiny", "rover": {"waypoints_m": [[float(params["length_m"]), 0.0]]},
            "nodes": nodes}
    return validate_mapping(Scenario, data, "test_tiny")


def tiny_study(**changes: Any) -> Study:
    data: dict[str, Any] = {
        "name": "tiny",
        "description": "test study",
        "runs": 6,
        "seed": 11,
        "generator": {"name": "test_tiny", "args": {"length_m": 12.0}},
        "sweep": {"n_nodes": [2, 3], "n_anchors": [0, 1]},
        "timeseries": True,
    }
    data.update(changes)
    return validate_study(data, "test")


def table_without_runtime(folder: Path) -> pa.Table:
    return read_results(folder, drop=NONDETERMINISTIC_COLUMNS)


def test_configurations_product_zip_and_keys(ekf_copy):
    """The sweep is a product with zip groups as one axis; keys ignore unrelated configs."""
    s = tiny_study(sweep={"n_nodes": [2, 3, 4], "n_anchors": [0, 1, 2], "length_m2": [1, 2]},
                   zip=[["n_nodes", "n_anchors"]])
    configs = s.configurations()
    assert [(c.swept["n_nodes"], c.swept["n_anchors"]) for c in configs][::2] == [
        (2, 0), (3, 1), (4, 2)]
    assert len(configs) == 6
    small = tiny_study(sweep={"n_nodes": [2], "n_anchors": [0]})
    big = tiny_study(sweep={"n_nodes": [3, 2], "n_anchors": [1, 0]})
    key = small.configurations()[0].config_key
    assert key in {c.config_key for c in big.configurations()}
    two = tiny_study(estimators=["ekf", "ekf_copy"]).configurations()
    assert two[0].scenario_key == two[1].scenario_key
    assert two[0].config_key != two[1].config_key
    assert two[0].run_seed(s, 3).spawn_key == two[1].run_seed(s, 3).spawn_key


def test_adding_configurations_and_estimators_keeps_runs(tmp_path, ekf_copy):
    """Existing runs keep their numbers when configurations or estimators are added; every
    estimator of a configuration sees the same truth and measurements."""
    small = tiny_study(sweep={"n_nodes": [2], "n_anchors": [1]}, runs=3, timeseries=False)
    big = tiny_study(sweep={"n_nodes": [3, 2], "n_anchors": [0, 1]}, runs=3,
                     estimators=["ekf", "ekf_copy"], timeseries=False)
    run_study(small, tmp_path / "a", workers=1)
    run_study(big, tmp_path / "b", workers=1)
    a = table_without_runtime(tmp_path / "a")
    b = table_without_runtime(tmp_path / "b")
    assert a.num_rows == 3 and b.num_rows == 24
    mask = (column(b, "n_nodes") == 2) & (column(b, "n_anchors") == 1)
    ekf = b.filter(pa.array(mask & (column(b, "estimator") == "ekf")))
    assert ekf.equals(a)
    copy = b.filter(pa.array(mask & (column(b, "estimator") == "ekf_copy")))
    ident = {"config_key", "config_label", "estimator"}
    keep = [n for n in a.column_names if n not in ident]
    assert copy.select(keep).equals(a.select(keep))
    assert len(set(column(a, "rover_rmse_m"))) == 3  # different runs, different numbers


def test_identical_for_1_and_2_workers_and_resumed(tmp_path):
    """1 worker, 2 workers and an interrupted-then-resumed run store identical content."""
    study = tiny_study()
    run_study(study, tmp_path / "one", workers=1)
    run_study(study, tmp_path / "two", workers=2, chunk_runs=2)

    calls = []

    def stop_after_two(result, path):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path / "resumed", workers=2, chunk_runs=4, on_chunk=stop_after_two)
    partial = read_results(tmp_path / "resumed")
    assert 0 < partial.num_rows < 24
    summary = run_study(study, tmp_path / "resumed", workers=1, chunk_runs=3)
    assert summary.n_runs_skipped == partial.num_rows
    ref = table_without_runtime(tmp_path / "one")
    assert ref.num_rows == 24
    assert table_without_runtime(tmp_path / "two").equals(ref)
    assert table_without_runtime(tmp_path / "resumed").equals(ref)
    assert read_timeseries(tmp_path / "resumed").equals(read_timeseries(tmp_path / "one"))


def test_resume_after_kill_mid_chunk_loses_and_duplicates_nothing(tmp_path):
    """A kill after k stored chunks (plus a torn temp file) keeps exactly those chunks' runs;
    the rerun runs only the others."""
    study = tiny_study(runs=10)
    folder = tmp_path / "study"
    stored: list[int] = []

    def kill_after_three(result, path):
        stored.append(result.chunk.n_runs)
        if len(stored) == 3:
            raise RuntimeError("simulated kill")

    with pytest.raises(RuntimeError, match="simulated kill"):
        run_study(study, folder, workers=1, chunk_runs=4, on_chunk=kill_after_three)
    (folder / "results" / ".tmp-part-torn.parquet-x").write_bytes(b"PAR1 half a file")
    partial = read_results(folder)
    assert partial.num_rows == sum(stored) == 10  # chunks of 4, 4, 2 runs of the first config
    summary = run_study(study, folder, workers=2, chunk_runs=4)
    assert summary.n_runs_skipped == sum(stored)
    assert summary.n_runs_done == 40 - sum(stored)
    assert not list((folder / "results").glob(".tmp-*"))
    table = read_results(folder)
    pairs = set(zip(column(table, "config_key"), column(table, "run_index"), strict=True))
    assert table.num_rows == len(pairs) == 40
    again = run_study(study, folder, workers=1)
    assert again.n_runs_done == 0 and again.n_runs_skipped == 40


def test_dask_local_cluster_gives_the_same_rows(tmp_path):
    """The Dask backend (LocalCluster on loopback) stores the same rows as the local one."""
    distributed = pytest.importorskip("distributed")
    study = tiny_study(runs=4)
    run_study(study, tmp_path / "local", workers=1)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        run_study(study, tmp_path / "dask", scheduler=client, chunk_runs=3)
    local = table_without_runtime(tmp_path / "local")
    assert table_without_runtime(tmp_path / "dask").equals(local)


def test_refuses_a_folder_of_another_definition(tmp_path):
    """A folder holding another definition (different seed) is refused, naming the folder."""
    run_study(tiny_study(runs=1), tmp_path / "s", workers=1)
    with pytest.raises(ConfigError, match="different definition"):
        run_study(tiny_study(runs=1, seed=12), tmp_path / "s", workers=1)
    run_study(tiny_study(runs=2), tmp_path / "s", workers=1)  # more runs: a resume
    assert read_results(tmp_path / "s").num_rows == 8


def test_config_filter_runs_only_selected(tmp_path):
    """--configs KEY=V selects configurations; an unknown key is a clear error."""
    summary = run_study(tiny_study(runs=2), tmp_path / "s", workers=1, configs=["n_anchors=1"])
    table = read_results(tmp_path / "s")
    assert summary.n_configurations == 2 and set(column(table, "n_anchors")) == {1.0}
    with pytest.raises(ConfigError, match="not a swept parameter"):
        run_study(tiny_study(runs=2), tmp_path / "s", workers=1, configs=["speed=1"])


GOOD = """
name = "bad"
runs = 3
seed = 1
[generator]
name = "test_tiny"
args = { length_m = 12.0 }
[sweep]
n_nodes = [2, 3]
"""


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("runs = 3", "runs = 3\nrnus = 4"), "rnus: unknown key"),
        (("runs = 3\n", ""), "runs: required field is missing"),
        (("runs = 3", "runs = -1"), "runs: Input should be greater than or equal to 1"),
        (('name = "test_tiny"', 'name = "nope"'), "generator.name: unknown generator 'nope'"),
        (("seed = 1", 'seed = 1\nestimators = ["kalman"]'), "estimators.0: unknown estimator"),
        (("n_nodes = [2, 3]", 'n_nodes = [2, "x"]'), "sweep.n_nodes: values must all be"),
        (("n_nodes = [2, 3]", "n_nodes = [2, 3]\nb = [1]\n[zip]"), "zip"),
        (("n_nodes = [2, 3]", "n_nodes = [2, 3]\n[[figures]]\nkind = 'box'\nx = 'n_anchors'"),
         "figures.0.x: 'n_anchors' is not a swept parameter"),
        (("n_nodes = [2, 3]", "n_nodes = [2, 3]\n[[figures]]\nkind = 'box'\nx = 'n_nodes'\n"
          "metrics = ['node_rmse']"), "unknown metric"),
        (("seed = 1", "seed = 1\nzip = [['n_nodes', 'q']]"), "'q' is not in [sweep]"),
        (("n_nodes = [2, 3]", "n_nodes = [2, 3]\ns = ['a', 'b']\n[[figures]]\nkind = 'lines'\n"
          "x = 's'"), "figures.0.x: 'lines' figures need a numeric parameter"),
    ],
)
def test_bad_study_files_name_file_and_field(tmp_path, edit, expected):
    """Bad study files raise ConfigError naming the file and the field."""
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(*edit))
    with pytest.raises(ConfigError) as info:
        load_study(path)
    assert str(path) in str(info.value)
    assert expected in str(info.value)
    assert "Value error" not in str(info.value)


def test_good_study_file_loads_and_missing_file_is_clear(tmp_path):
    """The unedited file loads; a missing file or unknown built-in name is a clear error."""
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    assert len(load_study(path).configurations()) == 2
    with pytest.raises(ConfigError, match="no such file"):
        load_study(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="neither a study file nor a built-in study"):
        load_study("no_such_study_name")


def test_percentiles_by_groups_and_orders():
    """percentiles_by groups by parameter values and returns numpy percentiles per group."""
    t = pa.table({"param_k": [2, 1, 2, 1, 2], "node_rmse_m": [1.0, 5.0, 3.0, 7.0, float("nan")]})
    out = percentiles_by(t, "k", "node_rmse_m", q=[0, 50, 100])
    assert list(out) == [(1,), (2,)]
    np.testing.assert_allclose(out[(1,)], [5.0, 6.0, 7.0])
    np.testing.assert_allclose(out[(2,)], [1.0, 2.0, 3.0])


@register_findings("tiny_e2e")
def tiny_findings(table: pa.Table) -> list[Finding]:
    med = percentiles_by(table, "n_anchors", "rover_rmse_m", q=[50])
    return [
        Finding("an anchor cuts the median rover error", bool(med[(1,)][0] < med[(0,)][0]),
                f"median rover RMSE {med[(0,)][0]:.4f} m without, {med[(1,)][0]:.4f} m with"),
        Finding("an undecidable claim", None, "not enough runs"),
    ]


def test_end_to_end_cli_study_figures_and_report(tmp_path, capsys):
    """A small study through the CLI writes every figure (PNG+SVG), tables and a report that
    names each finding with its numbers."""
    study_toml = tmp_path / "e2e.toml"
    study_toml.write_text("""
name = "tiny_e2e"
description = "end-to-end test"
runs = 5
seed = 5
timeseries = true
[generator]
name = "test_tiny"
args = { length_m = 12.0 }
[sweep]
n_nodes = [2, 3]
n_anchors = [0, 1]
[[figures]]
kind = "box"
x = "n_anchors"
group = "n_nodes"
[[figures]]
kind = "lines"
x = "n_nodes"
group = "n_anchors"
metrics = ["node_rmse_m"]
name = "node_vs_count"
[[figures]]
kind = "binned"
x = "mean_momentary_collinearity"
bins = [0.0, 0.5, 0.8, 1.0]
[[figures]]
kind = "timeseries"
x = "t_s"
group = "n_anchors"
where = { n_nodes = 3 }
""")
    out = tmp_path / "study"
    assert main(["experiment", "run", str(study_toml), "--runs", "8", "--out", str(out),
                 "--workers", "1", "--no-progress"]) == 0
    assert main(["report", str(out)]) == 0
    printed = capsys.readouterr().out
    rep = out / "report"
    stems = ["00_box_n_anchors_by_n_nodes", "node_vs_count",
             "02_binned_mean_momentary_collinearity", "03_timeseries_t_s_by_n_anchors"]
    for stem in stems:
        for ext in ("png", "svg"):
            assert (rep / "figures" / f"{stem}.{ext}").stat().st_size > 1000
    md = (rep / "report.md").read_text()
    html = (rep / "report.html").read_text()
    table = read_results(out)
    assert table.num_rows == 32
    med = percentiles_by(table, "n_anchors", "rover_rmse_m", q=[50])
    evidence = f"{med[(0,)][0]:.4f} m without"
    for text in (md, html, printed):
        assert "an anchor cuts the median rover error" in text
        assert evidence in text
        assert "an undecidable claim" in text
    assert "undecided" in md and html.count("data:image/png;base64,") == 4
    label = column(table, "config_label")
    node = column(table, "node_rmse_m")[label == "n_nodes=2 n_anchors=0 [ekf]"]
    assert f"{np.percentile(node, 50):.3f}" in md
    csv = (rep / "percentiles.csv").read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith("config_key,configuration,runs")


def test_cli_reports_bad_study_cleanly(tmp_path, capsys):
    """The CLI turns a bad study file into 'phalanx: error' and exit code 2."""
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("runs = 3", "runs = 3\nrnus = 4"))
    assert main(["experiment", "run", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "rnus: unknown key" in capsys.readouterr().err


def test_scenario_generator_with_dotted_overrides():
    """The built-in 'scenario' generator loads a scenario; dotted sweep keys override its
    fields (validated), and a key naming no field is a clear error."""
    study = validate_study({
        "name": "fixed", "runs": 2, "seed": 1,
        "generator": {"name": "scenario", "args": {"scenario": "baseline"}},
        "sweep": {"noise.sigma_range_m": [0.05, 0.4], "ranging.comm_range_m": [25.0]},
    }, "test")
    configs = study.configurations()
    got = [c.scenario(study, 0) for c in configs]
    assert [s.noise.sigma_range_m for s in got] == [0.05, 0.4]
    assert all(s.ranging.comm_range_m == 25.0 for s in got) and got[0].name == "baseline"
    bad = validate_study({**study.model_dump(), "sweep": {"noise.sigma_rnage_m": [0.1]}}, "t")
    with pytest.raises(ConfigError, match="noise.sigma_rnage_m' does not name a scenario field"):
        bad.configurations()[0].scenario(bad, 0)
    negative = validate_study({**study.model_dump(), "sweep": {"noise.sigma_range_m": [-1.0]}},
                              "t")
    with pytest.raises(ConfigError, match="noise.sigma_range_m"):
        negative.configurations()[0].scenario(negative, 0)


def test_unreadable_results_file_is_named(tmp_path):
    """A damaged part file (not written by phalanx's atomic writer) gives a DataError
    naming it, and a folder without study.json is refused as a study folder."""
    run_study(tiny_study(runs=1, timeseries=False), tmp_path / "s", workers=1)
    victim = sorted((tmp_path / "s" / "results").iterdir())[0]
    victim.write_bytes(b"junk")
    with pytest.raises(DataError, match=victim.name):
        read_results(tmp_path / "s")
    with pytest.raises(DataError, match="not a study folder"):
        read_results(tmp_path)


def test_study_imports_register_user_generators(tmp_path, monkeypatch):
    """A study's `imports` load the user's module that registers its generator; a module
    that cannot be imported is a clear error naming the file and the field."""
    (tmp_path / "user_gens_for_test.py").write_text(
        "from phalanx.experiments.study import register_generator\n"
        "from phalanx.scenario import load_scenario\n"
        "@register_generator('user_fixed_for_test')\n"
        "def gen(params, rng):\n"
        "    return load_scenario('baseline')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    toml = GOOD.replace('name = "test_tiny"', 'name = "user_fixed_for_test"').replace(
        "seed = 1", 'seed = 1\nimports = ["user_gens_for_test"]').replace(
        "n_nodes = [2, 3]", "\"noise.sigma_range_m\" = [0.2]")
    path = tmp_path / "user.toml"
    path.write_text(toml)
    study = load_study(path)
    assert study.configurations()[0].scenario(study, 0).name == "baseline"
    path.write_text(toml.replace("user_gens_for_test", "no_such_module_xyz"))
    with pytest.raises(ConfigError, match="imports: cannot import 'no_such_module_xyz'"):
        load_study(path)
