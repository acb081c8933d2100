"""Paired designs (``placement_keys``) and per-run Cramer-Rao bounds (``crb_runs``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.errors import ConfigError
from phalanx.experiments.report import column
from phalanx.experiments.runner import run_study
from phalanx.experiments.storage import read_results
from phalanx.experiments.study import (
    CRB_COLUMN,
    definition_hash,
    load_study,
    validate_study,
)
from phalanx.simulation.truth import simulate_truth


def _study(**changes):
    data = {
        "name": "paired",
        "runs": 4,
        "seed": 5,
        "generator": {"name": "baseline"},
        "sweep": {"n_nodes": [3], "estimator.augmentation": ["full", "thesis"]},
    }
    data.update(changes)
    return validate_study(data, "test")


def _truths(study, run_index):
    """(configuration, truth) of ``run_index`` for every configuration of ``study``."""
    out = []
    for config in study.configurations():
        scenario = config.scenario(study, run_index)
        rng = np.random.default_rng(config.run_seed(study, run_index))
        out.append((config, simulate_truth(scenario, rng)[0]))
    return out


def test_configurations_differing_in_a_non_placement_parameter_share_their_truths():
    paired = _study(placement_keys=["n_nodes"])
    for run in range(3):
        (_, a), (_, b) = _truths(paired, run)
        np.testing.assert_array_equal(a.rover_poses, b.rover_poses)
        np.testing.assert_array_equal(a.node_xy, b.node_xy)
    # without the declaration every parameter enters the seeds: other placements
    (_, a), (_, b) = _truths(_study(), 0)
    assert not np.array_equal(a.node_xy, b.node_xy)


def test_gyro_reading_pairs_share_placements_and_landings():
    """The built-in study's two readings of one run index: same drive and launch plan,
    different gyro error only (the landings follow the true rover, so they move with it)."""
    study = load_study("gyro_reading")
    configs = [c for c in study.configurations()
               if c.swept["n_nodes"] == 5 and c.swept["n_anchors"] == 0 and c.estimator == "ekf"]
    assert len(configs) == 2 and configs[0].scenario_key == configs[1].scenario_key
    (sa, sb) = (c.scenario(study, 0) for c in configs)
    assert sa.rover == sb.rover and sa.nodes == sb.nodes
    ta, _ = simulate_truth(sa, np.random.default_rng(configs[0].run_seed(study, 0)))
    tb, _ = simulate_truth(sb, np.random.default_rng(configs[1].run_seed(study, 0)))
    np.testing.assert_array_equal(ta.planned_poses, tb.planned_poses)
    assert ta.odometry_scale == tb.odometry_scale
    assert not np.array_equal(ta.rover_poses, tb.rover_poses)


def test_articulation_groups_share_the_ladder():
    """Paired articulation groups: the 0-point ladder and the 1-point copy of a run index
    have the same drive and differ in at most two moved node targets (in most runs)."""
    study = load_study("articulation")
    by_group = {c.swept["n_articulation"]: c for c in study.configurations()
                if c.swept["n_nodes"] == 8}
    same = 0
    for run in range(6):
        s0 = by_group[0].scenario(study, run)
        s1 = by_group[1].scenario(study, run)
        if s0.rover != s1.rover:
            continue
        moved = sum(a != b for a, b in zip(s0.nodes, s1.nodes, strict=True))
        assert 1 <= moved <= 2
        same += 1
    assert same >= 4


def test_placement_keys_must_name_parameters_and_enter_the_definition():
    with pytest.raises(ConfigError, match="placement_keys: 'nope'"):
        _study(placement_keys=["nope"])
    plain, paired = _study(), _study(placement_keys=["n_nodes"])
    assert definition_hash(plain) != definition_hash(paired)
    # a study without the new fields keeps the hash it had before they existed
    import hashlib
    import json

    keep = {"seed", "estimators", "generator", "sweep", "zip", "placements", "timeseries"}
    data = plain.model_dump(mode="json", include=keep)
    old = hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":"),
                                    default=str).encode()).hexdigest()[:16]
    assert definition_hash(plain) == old


def test_crb_runs_store_the_bound_for_the_first_runs(tmp_path):
    study = _study(placement_keys=["n_nodes"], crb_runs=2, runs=3,
                   sweep={"n_nodes": [3]})
    run_study(study, tmp_path / "s", workers=1)
    table = read_results(tmp_path / "s")
    crb = column(table, CRB_COLUMN)
    runs = column(table, "run_index")
    assert np.all(np.isfinite(crb[runs < 2])) and np.all(np.isnan(crb[runs >= 2]))
    node = column(table, "node_rmse_m")[runs < 2]
    assert np.all(crb[runs < 2] > 0.0) and np.all(crb[runs < 2] < 10 * node + 1.0)
    assert not math.isnan(float(np.mean(crb[runs < 2])))
