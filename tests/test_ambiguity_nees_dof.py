"""The map NEES counts only the degrees of freedom its covariance has: a node known exactly
(a drop at the known start; a blind node's ring is the opposite case) adds none."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from phalanx import simulate
from phalanx.metrics.run import compute_metrics
from phalanx.scenario import load_scenario


def test_map_nees_dof_leave_out_a_node_without_variance():
    """Known answers on one baseline run: the full covariance gives 16 dof and
    ``e^T P^-1 e``; with node 3's rows and columns zeroed, 14 dof and the same form over
    the other seven nodes; with every node exact, no dof and NaN (nothing to score)."""
    sc = load_scenario("baseline")
    res = simulate(sc, seed=1)
    truth, out = res.truth, res.output
    order = np.array(out.final.node_ids)
    err = (out.final.node_xy - truth.node_xy[order]).ravel()
    cov = out.final.map_cov
    full = compute_metrics(sc, truth, out)
    assert full.map_nees_dof == 16
    assert math.isclose(full.map_nees, err @ np.linalg.solve(cov, err), rel_tol=1e-9)

    keep = np.r_[0:6, 8:16]  # node 3 (columns 6, 7) exact
    exact = cov.copy()
    exact[6:8, :] = 0.0
    exact[:, 6:8] = 0.0
    m = compute_metrics(sc, truth, replace(out, final=replace(out.final, map_cov=exact)))
    want = err[keep] @ np.linalg.solve(cov[np.ix_(keep, keep)], err[keep])
    assert m.map_nees_dof == 14
    assert math.isclose(m.map_nees, want, rel_tol=1e-9)

    none = replace(out, final=replace(out.final, map_cov=np.zeros_like(cov)))
    m0 = compute_metrics(sc, truth, none)
    assert m0.map_nees_dof == 0 and math.isnan(m0.map_nees)
