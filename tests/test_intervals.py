"""Interval helpers of the findings and the gyro-reading / filter-model checks on tables
with known answers."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from phalanx.experiments.findings import (
    bootstrap_interval,
    crb_ratio,
    filter_model_findings,
    gyro_reading_findings,
    median_interval,
    wilson_interval,
)


def test_median_interval_covers_the_median_about_95_percent_of_the_time():
    rng = np.random.default_rng(3)
    covered = 0
    for _ in range(400):
        lo, hi = median_interval(rng.exponential(1.0, 101))
        covered += lo <= np.log(2.0) <= hi
    assert 0.92 <= covered / 400 <= 0.985


def test_bootstrap_wilson_and_crb_ratio_on_known_answers():
    b = np.random.default_rng(0).uniform(1.0, 2.0, 200)
    lo, hi = bootstrap_interval(lambda x, y: float(np.median(x) / np.median(y)), 2 * b, b,
                                paired=True)
    assert lo == pytest.approx(2.0) and hi == pytest.approx(2.0)
    lo, hi = bootstrap_interval(lambda x, y: float(np.median(x) / np.median(y)), 2 * b, b)
    assert lo < 2.0 < hi
    assert wilson_interval(50, 100) == pytest.approx((0.4038, 0.5962), abs=1e-3)
    assert wilson_interval(0, 100)[0] == 0.0 and wilson_interval(0, 100)[1] == pytest.approx(
        0.037, abs=1e-3)
    assert crb_ratio(3 * b, b) == pytest.approx(3.0)


def _table(reading_error_m: dict[str, float], runs: int = 40) -> pa.Table:
    """Synthetic gyro_reading rows: node/rover RMSE around the given level per reading,
    halved by 2 anchors and a little more by 4; the thesis model 2x with one divergence."""
    wobble = np.random.default_rng(1).uniform(0.8, 1.2, runs)  # shared: a paired design
    cols: dict[str, list] = {k: [] for k in (
        "config_key", "estimator", "run_index", "param_n_nodes", "param_n_anchors",
        "param_noise.gyro_drift_model", "node_rmse_m", "rover_rmse_m", "map_nees",
        "map_nees_dof", "crb_node_rmse_m")}
    for reading, level in reading_error_m.items():
        for n in (5, 10):
            for a in (0, 2, 4):
                for est, factor in (("ekf", 1.0), ("ekf_thesis", 2.0)):
                    scale = level * (1.0 if a == 0 else 0.4 if a == 2 else 0.3) * factor
                    for r in range(runs):
                        err = scale * wobble[r] * (1 + 0.01 * n)
                        if est == "ekf_thesis" and r == 0 and a == 0:
                            err = 50.0
                        for k, v in (("config_key", f"{reading}{n}{a}{est}"),
                                     ("estimator", est), ("run_index", r), ("param_n_nodes", n),
                                     ("param_n_anchors", a),
                                     ("param_noise.gyro_drift_model", reading),
                                     ("node_rmse_m", err), ("rover_rmse_m", err),
                                     ("map_nees", 2.0 * n), ("map_nees_dof", 2 * n),
                                     ("crb_node_rmse_m", scale / factor)):
                            cols[k].append(v)
    return pa.table(cols)


def test_gyro_reading_findings_name_the_findings_that_depend_on_the_reading():
    findings = gyro_reading_findings(_table({"bias_walk": 0.1, "heading_walk": 0.6}))
    summary = findings[0]
    assert summary.reproduced is False
    assert "depend on the reading: Without anchors the errors are large" in summary.evidence
    ratio = findings[1]  # thesis model / default, paired: exactly 2 but for the divergence
    assert ratio.reproduced is True and "x2.00" in ratio.evidence
    crb = next(f for f in findings if "Cramer-Rao" in f.statement)
    assert crb.reproduced is True and "default 1.0" in crb.evidence
    diverged = next(f for f in findings if "does not diverge" in f.statement)
    assert diverged.reproduced is False
    assert "thesis model: 2 of 240 runs diverged" in diverged.evidence
    same = gyro_reading_findings(_table({"bias_walk": 0.1, "heading_walk": 0.12}))[0]
    assert same.reproduced is True


def test_filter_model_findings_compare_paired_variants():
    t = _table({"bias_walk": 0.1})
    aug = np.where(np.array(t["estimator"].to_pylist()) == "ekf", "full", "thesis")
    t = t.append_column("param_estimator.augmentation", pa.array(aug))
    t = t.append_column("param_estimator.options.gyro_bias_state", pa.array(aug == "full"))
    t = t.set_column(t.schema.get_field_index("estimator"), "estimator",
                     pa.array(["ekf"] * t.num_rows))
    findings = filter_model_findings(t)
    thesis = next(f for f in findings if "thesis model variant" in f.statement)
    assert thesis.reproduced is True and "x2.00" in thesis.evidence
    assert findings[-1].reproduced is False  # the planted divergence
