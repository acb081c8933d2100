"""Geometry of a placement: collinearity (thesis §3.2.2) and articulation points."""

from __future__ import annotations

import networkx as nx
import numpy as np

from phalanx.metrics.errors import sample_steps
from phalanx.types import FloatArray, IntArray


def collinearity(points: FloatArray) -> float:
    """``C = 2 l+ / (l+ + l-) - 1`` from the eigenvalues of the sample covariance of
    ``points`` (n, 2): 0 for points evenly on a circle, 1 on a line. Needs n >= 2; NaN
    (undefined, not an error) when all points coincide: a degenerate but valid placement,
    e.g. several nodes dropped at one spot, is reported, not refused."""
    pts = np.asarray(points, dtype=float)
    if pts.shape[0] < 2:
        raise ValueError("collinearity needs at least two points")
    return float(_collinearity_of_covariances(np.cov(pts.T)[None])[0])


def _collinearity_of_covariances(cov: FloatArray) -> FloatArray:
    """``C`` for a stack of 2x2 sample covariances (S, 2, 2) -> (S,); NaN where the points
    coincide (zero spread: no direction, so no collinearity)."""
    eig = np.linalg.eigvalsh(cov)
    total = eig[:, 1] + np.maximum(eig[:, 0], 0.0)
    spread = total > 0.0
    out = np.full(total.shape, np.nan)
    out[spread] = 2.0 * eig[spread, 1] / total[spread] - 1.0
    return out


def mean_momentary_collinearity(
    rover_xy: FloatArray,
    node_xy: FloatArray,
    launch_steps: IntArray,
    n_samples: int = 100,
) -> float:
    """Mean over the drive of ``C`` of all placed nodes plus the rover (thesis §5.4).

    Sampled at ``n_samples`` evenly spaced steps; steps with fewer than two placed nodes
    (three points with the rover) are skipped, since two points are always collinear, and
    so are steps where every point coincides (collinearity undefined). NaN when no step
    qualifies.
    """
    steps = sample_steps(rover_xy.shape[0] - 1, n_samples)
    placed = np.asarray(launch_steps)[None, :] <= steps[:, None]  # (S, N), vectorized
    keep = placed.sum(axis=1) >= 2
    if not keep.any():
        return float("nan")
    weight = placed[keep].astype(float)
    rover = np.asarray(rover_xy, dtype=float)[steps[keep], :2]
    nodes = np.asarray(node_xy, dtype=float)
    count = weight.sum(axis=1) + 1.0
    mean = (weight @ nodes + rover) / count[:, None]
    dn = nodes[None, :, :] - mean[:, None, :]
    dr = rover - mean
    cov = np.einsum("sn,sni,snj->sij", weight, dn, dn) + dr[:, :, None] * dr[:, None, :]
    values = _collinearity_of_covariances(cov / (count - 1.0)[:, None, None])
    defined = values[np.isfinite(values)]
    return float(np.mean(defined)) if defined.size else float("nan")


def communication_graph(node_xy: FloatArray, comm_range_m: float) -> nx.Graph:
    """Nodes 0..N-1, an edge where two nodes are within communication range."""
    graph = nx.Graph()
    graph.add_nodes_from(range(node_xy.shape[0]))
    dist = np.linalg.norm(node_xy[:, None, :] - node_xy[None, :, :], axis=-1)
    i, j = np.nonzero(np.triu(dist <= comm_range_m, k=1))
    graph.add_edges_from(zip(i.tolist(), j.tolist(), strict=True))
    return graph


def articulation_points(node_xy: FloatArray, comm_range_m: float) -> list[int]:
    """Cut vertices of the node communication graph, sorted."""
    return sorted(nx.articulation_points(communication_graph(node_xy, comm_range_m)))
