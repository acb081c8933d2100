"""Seeded scenario generators for the thesis experiments of §5 (SPEC.md).

Each generator is registered by name (:func:`~phalanx.experiments.study.register_generator`)
and has the signature ``(params, rng) -> Scenario`` of the study contract: ``params`` are the
configuration's parameters, ``rng`` the placement generator. All coordinates are in the
world frame of the scenario, which starts at the rover start pose ``(0, 0)``, heading 0.
Lengths are in metres, angles in degrees in parameters.

What the contracts promise is about the **planned (target) placement**: the node positions
the rover aims at. The simulation adds launch noise (SPEC.md "Deployment") and dead-reckoning
error at the launch pose, so the true landings differ by a metre or two; where that matters
(the collinearity groups, the articulation-point groups) it is said below. The run metrics
record the *true* collinearity and articulation-point count of every run, so a report can
bin by either.

Generators
----------
``baseline``
    ``n_nodes`` (0..15) nodes off a random polyline drive, ``n_anchors`` or
    ``anchor_ratio`` of them anchors. Contract (targets): the rover is within
    ``comm_range_m - range_margin_m`` of at least one launched node over the whole planned
    drive once the first node is launched (the first is launched at the start); the node
    graph is connected and has no articulation point even with edges shortened to
    ``comm_range_m - range_margin_m`` (so at the full communication range too); every
    launch is at most 40 m from the planned launch pose; all of it fits a square of
    ``area_m``. The drive grows with the node count (thesis §5.1: "the paths are adjusted
    to the length that the rover will always be in communication range"):
    ``(n_nodes - 1) * spacing + 2 * end_m`` with a drawn along-track spacing; dead
    reckoning (0 nodes) drives ``dead_reckoning_length_m``.
    Anchors are spread along the drive: the ``j``-th of ``A`` anchors is the node at launch
    order ``floor((j + 0.5) N / A)`` (one anchor: the middle node; two: at 1/4 and 3/4).
``collinear``
    ``n_nodes`` nodes whose target collinearity ``C`` (:func:`phalanx.metrics.geometry.
    collinearity`) is drawn uniformly in ``[c_min, c_max]`` and met exactly by scaling the
    minor principal axis of a random point set; ``n_anchors`` (2) spread along the major
    axis. The rover drives along the major axis: ``path = "side"`` (one pass 5-12 m beside
    the principal line), ``"through"`` (2.5-4 m from it, the rover itself nearly collinear
    with the nodes) or ``"zigzag"`` (crossing the line with 15-25 m amplitude), which
    spreads the mean momentary collinearity for the §5.4 study. Every node comes within
    27 m (``comm_range_m`` less a 3 m margin) of the rover after its launch (thesis §5.1:
    nodes "communicate with the rover for at least a small portion of the drive"), the
    rover is always within 27 m of a launched node, and the node graph is connected.
    The fully collinear group (``c_min = c_max = 1``) switches launch noise off
    (``launch_noise = "auto"``), as the built-in
    ``collinear.toml`` does, because any landing noise breaks exact collinearity; its true
    landings still carry the dead-reckoning error of the launch pose (centimetres to
    decimetres), so its true ``C`` is just below 1. For ``C < 1`` the landings scatter by
    the launch noise and the true ``C`` is typically a few hundredths below the target
    (more when the minor axis is only a few metres wide).
``articulation``
    A baseline-like ladder of ``n_nodes`` (3..12) nodes with no articulation point, then
    ``n_articulation`` (0, 1 or 2) articulation points made by moving one node (two for
    the second point when one move cannot make both) by at most ``move_max_m``. Contract:
    the target graph has exactly ``n_articulation`` cut vertices, and no node pair is
    within ``gap_m`` of the communication range, so a landing error below ``gap_m / 2`` per
    node cannot change the graph. With default launch noise larger errors happen; the
    built-in study reduces launch noise as ``articulation.toml`` does, and the true count
    is recorded per run. Two points need at least 4 nodes.
``trajectory``
    One of ``n_placements`` fixed node placements (``placement`` index; the placement does
    not use ``rng`` but ``placement_seed``, so that all strategies and copies of a
    configuration set share it), and a rover drive planned by one of the strategies of
    thesis §5.5: ``greedy`` (shortest path to range each node), ``collinearity``
    (decrease the local collinearity of rover and ranging nodes), ``tangential`` (avoid
    driving tangentially to a ranging node's measurement circle), ``dop`` (minimize the
    local dilution of precision). ``copy`` > 0 offsets every interior waypoint sideways by
    ``copy * offset_m``. Contract: the drive passes within ``visit_radius_m`` of every
    node; launches are at most 40 m (in fact ``launch_within_m``) from the launch pose.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from phalanx.errors import ConfigError
from phalanx.experiments.study import register_generator
from phalanx.metrics.geometry import collinearity
from phalanx.scenario.model import (
    MAX_LAUNCH_RANGE_M,
    NodePlan,
    NoiseConfig,
    RoverConfig,
    Scenario,
    TerrainConfig,
)
from phalanx.types import FloatArray

COMM_RANGE_M = 30.0
"""Communication range the generators design for (thesis; ``RangingConfig`` default)."""

MAX_TRIES = 400
"""Rejection-sampling attempts before a generator gives up with a ConfigError."""

STRATEGIES = ("greedy", "collinearity", "tangential", "dop")
"""Trajectory strategies of thesis §5.5 (its numbers 0-1, 2-3, 4-9, 10-11)."""


# --------------------------------------------------------------------------------------
# Small geometry helpers
# --------------------------------------------------------------------------------------


class Polyline:
    """A planned drive from ``(0, 0)`` through waypoints, sampled by arc length.

    ``vertices``: (W+1, 2) including the start; lengths in metres.
    """

    def __init__(self, vertices: FloatArray) -> None:
        self.vertices = np.asarray(vertices, dtype=float)
        seg = np.diff(self.vertices, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.headings = np.arctan2(seg[:, 1], seg[:, 0])

    @property
    def length_m(self) -> float:
        return float(self.cum[-1])

    def at(self, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Positions (M, 2) and headings (M,) [rad] at arc lengths ``s`` (M,)."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length_m)
        idx = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, self.seg_len.size - 1)
        frac = (s - self.cum[idx]) / np.maximum(self.seg_len[idx], 1e-12)
        a, b = self.vertices[idx], self.vertices[idx + 1]
        return a + frac[:, None] * (b - a), self.headings[idx]

    def samples(self, step_m: float = 1.0) -> tuple[FloatArray, FloatArray]:
        """Arc lengths (M,) every ``step_m`` (and the end) and positions (M, 2)."""
        s = np.append(np.arange(0.0, self.length_m, step_m), self.length_m)
        return s, self.at(s)[0]

    def first_within(self, point: FloatArray, radius_m: float, step_m: float = 0.25) -> float:
        """First arc length at which the drive comes within ``radius_m`` of ``point`` (inf
        if never)."""
        s, xy = self.samples(step_m)
        near = np.flatnonzero(np.linalg.norm(xy - point, axis=1) <= radius_m)
        return float(s[near[0]]) if near.size else math.inf


def _distances(xy: FloatArray) -> FloatArray:
    """Pairwise distances (N, N) of points (N, 2)."""
    return np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)


def _components(adj: np.ndarray, removed: int = -1) -> int:
    """Number of connected components of the graph ``adj`` (N, N) bool without ``removed``."""
    n = adj.shape[0]
    seen = np.zeros(n, dtype=bool)
    if removed >= 0:
        seen[removed] = True
    count = 0
    for start in range(n):
        if seen[start]:
            continue
        count += 1
        stack = [start]
        seen[start] = True
        while stack:
            v = stack.pop()
            for w in np.flatnonzero(adj[v] & ~seen):
                seen[w] = True
                stack.append(int(w))
    return count


def cut_vertices(xy: FloatArray, comm_range_m: float = COMM_RANGE_M) -> list[int]:
    """Articulation points of the communication graph of ``xy`` (N, 2), by brute force.

    Fast for the small graphs here (N <= ~20); equals
    :func:`phalanx.metrics.geometry.articulation_points` (tested).
    """
    n = xy.shape[0]
    if n < 3:
        return []
    adj = _distances(xy) <= comm_range_m
    np.fill_diagonal(adj, False)
    base = _components(adj)
    return [v for v in range(n) if _components(adj, v) > base]


def is_connected(xy: FloatArray, comm_range_m: float = COMM_RANGE_M) -> bool:
    """Whether the communication graph of ``xy`` (N, 2) is connected (True for N <= 1)."""
    if xy.shape[0] <= 1:
        return True
    adj = _distances(xy) <= comm_range_m
    np.fill_diagonal(adj, False)
    return _components(adj) == 1


def _in_gap(xy: FloatArray, comm_range_m: float, gap_m: float) -> bool:
    """Whether any pair distance lies within ``gap_m`` of the communication range."""
    d = _distances(xy)[np.triu_indices(xy.shape[0], k=1)]
    return bool(np.any(np.abs(d - comm_range_m) < gap_m))


def rover_coverage_m(
    path: Polyline, node_xy: FloatArray, launch_s: FloatArray, step_m: float = 1.0
) -> float:
    """Worst distance [m] from the planned rover to its nearest *launched* node, over the
    drive from the first launch on (inf when no node is ever launched)."""
    if node_xy.shape[0] == 0:
        return math.inf
    s, xy = path.samples(step_m)
    keep = s >= launch_s.min() - 1e-9
    s, xy = s[keep], xy[keep]
    d = np.linalg.norm(xy[:, None, :] - node_xy[None, :, :], axis=-1)
    d = np.where(launch_s[None, :] <= s[:, None] + 1e-9, d, np.inf)
    return float(d.min(axis=1).max())


def launch_ranges_m(path: Polyline, node_xy: FloatArray, launch_s: FloatArray) -> FloatArray:
    """Distance (N,) from the planned launch position to each target."""
    if node_xy.shape[0] == 0:
        return np.zeros(0)
    pos, _ = path.at(launch_s)
    return np.linalg.norm(node_xy - pos, axis=1)


def anchor_indices(n_nodes: int, n_anchors: int) -> list[int]:
    """Anchors spread along the drive: the ``j``-th of ``A`` is node ``floor((j+0.5)N/A)``
    in launch order."""
    if n_anchors < 0 or n_anchors > n_nodes:
        raise ConfigError(f"n_anchors = {n_anchors} needs 0 <= n_anchors <= n_nodes = {n_nodes}")
    return [int(math.floor((j + 0.5) * n_nodes / n_anchors)) for j in range(n_anchors)]


def _resolve_anchors(params: Mapping[str, Any], n_nodes: int, default: int = 0) -> int:
    """Anchor count from ``n_anchors`` or ``anchor_ratio`` (rounded half up)."""
    if "anchor_ratio" in params and params.get("n_anchors") is not None:
        raise ConfigError("give 'n_anchors' or 'anchor_ratio', not both")
    if "anchor_ratio" in params:
        ratio = float(params["anchor_ratio"])
        if not 0.0 <= ratio <= 1.0:
            raise ConfigError(f"anchor_ratio = {ratio} must lie in [0, 1]")
        return int(math.floor(ratio * n_nodes + 0.5))
    return int(params.get("n_anchors", default))


def _pair(value: Any, name: str) -> tuple[float, float]:
    """A ``[lo, hi]`` parameter (a scalar means ``[v, v]``)."""
    if isinstance(value, int | float):
        return float(value), float(value)
    lo, hi = (float(v) for v in value)
    if lo > hi:
        raise ConfigError(f"{name} = [{lo}, {hi}]: lower bound above upper bound")
    return lo, hi


def _build(
    name: str,
    description: str,
    path: Polyline,
    node_xy: FloatArray,
    launch_s: FloatArray,
    anchors: Sequence[int],
    noise: NoiseConfig | None = None,
    terrain: TerrainConfig | str | None = None,
) -> Scenario:
    """The validated scenario: nodes sorted by launch distance (anchors given in that
    order), targets and waypoints rounded to the millimetre."""
    order = np.argsort(launch_s, kind="stable")
    anchor_set = set(anchors)
    nodes = [
        NodePlan(
            launch_at_distance_m=round(float(launch_s[i]), 3),
            target_xy_m=(round(float(node_xy[i, 0]), 3), round(float(node_xy[i, 1]), 3)),
            anchor=rank in anchor_set,
        )
        for rank, i in enumerate(order)
    ]
    waypoints = [(round(float(x), 3), round(float(y), 3)) for x, y in path.vertices[1:]]
    return Scenario(
        name=name,
        description=description,
        rover=RoverConfig(waypoints_m=waypoints),
        nodes=nodes,
        noise=noise or NoiseConfig(),
        terrain=terrain,
    )


def _extent_ok(points: FloatArray, area_m: float) -> bool:
    return bool(np.all(points.max(axis=0) - points.min(axis=0) <= area_m))


# --------------------------------------------------------------------------------------
# Baseline placements (thesis §5.1, §5.2) and the ladder the articulation groups start from
# --------------------------------------------------------------------------------------


def _random_polyline(
    rng: np.random.Generator, length_m: float, max_segments: int, turn_deg: tuple[float, float]
) -> Polyline:
    """A drive of ``length_m`` from (0, 0): 1..max_segments straight legs (each >= 15 m),
    first heading within +-30 deg of the start heading, turns drawn in ``turn_deg`` with a
    random sign."""
    k_max = max(1, min(max_segments, int(length_m // 15.0)))
    k = int(rng.integers(1, k_max + 1))
    lengths = 15.0 + (length_m - 15.0 * k) * rng.dirichlet(np.ones(k))
    heading = math.radians(rng.uniform(-30.0, 30.0))
    pts = [np.zeros(2)]
    for i, seg in enumerate(lengths):
        if i > 0:
            heading += math.radians(rng.uniform(*turn_deg)) * rng.choice([-1.0, 1.0])
        pts.append(pts[-1] + seg * np.array([math.cos(heading), math.sin(heading)]))
    return Polyline(np.array(pts))


def _ladder(
    rng: np.random.Generator,
    n_nodes: int,
    spacing_m: tuple[float, float],
    offset_m: tuple[float, float],
    end_m: float,
    lead_m: tuple[float, float],
    dead_reckoning_length_m: float,
    max_segments: int = 4,
    turn_deg: tuple[float, float] = (20.0, 90.0),
    jitter: float = 0.25,
) -> tuple[Polyline, FloatArray, FloatArray]:
    """One draw (unchecked): a drive and nodes alternating sides along it.

    Node ``i`` sits at arc length ``end_m + i * spacing`` (jittered by ``jitter`` spacings),
    ``offset`` to the left or right of the drive, and is launched ``lead`` metres of drive
    before it (the first at the start). Returns path, targets (N, 2), launch arc lengths (N,).
    """
    if n_nodes == 0:
        path = _random_polyline(rng, dead_reckoning_length_m, max_segments, turn_deg)
        return path, np.zeros((0, 2)), np.zeros(0)
    spacing = rng.uniform(*spacing_m)
    length = (n_nodes - 1) * spacing + 2.0 * end_m
    path = _random_polyline(rng, length, max_segments, turn_deg)
    s = end_m + spacing * (np.arange(n_nodes) + rng.uniform(-jitter, jitter, n_nodes))
    s = np.clip(s, 1.0, path.length_m - 1.0)
    side = rng.choice([-1.0, 1.0]) * (-1.0) ** np.arange(n_nodes)
    pos, head = path.at(s)
    normal = np.stack([-np.sin(head), np.cos(head)], axis=1)
    xy = pos + (side * rng.uniform(*offset_m, n_nodes))[:, None] * normal
    launch = np.clip(s - rng.uniform(*lead_m, n_nodes), 0.0, None)
    launch[np.argmin(launch)] = 0.0
    return path, xy, launch


def _placement_ok(
    path: Polyline,
    xy: FloatArray,
    launch: FloatArray,
    area_m: float,
    cover_m: float,
    min_separation_m: float,
    min_path_clearance_m: float,
    reach_m: float = math.inf,
) -> bool:
    """Checks shared by the placements: extent, separations, launch range, coverage, and
    (if ``reach_m`` is finite) every node within ``reach_m`` of the rover after its launch."""
    s, samples = path.samples(1.0)
    if not _extent_ok(np.vstack([samples, xy]), area_m):
        return False
    if xy.shape[0] == 0:
        return True
    d = _distances(xy)
    np.fill_diagonal(d, np.inf)
    if d.min() < min_separation_m:
        return False
    clearance = np.linalg.norm(samples[:, None, :] - xy[None, :, :], axis=-1).min(axis=0)
    if clearance.min() < min_path_clearance_m:
        return False
    if launch_ranges_m(path, xy, launch).max() > MAX_LAUNCH_RANGE_M - 1.0:
        return False
    if math.isfinite(reach_m):
        dist = np.linalg.norm(samples[:, None, :] - xy[None, :, :], axis=-1)
        after = np.where(s[:, None] >= launch[None, :] - 1e-9, dist, np.inf)
        if after.min(axis=0).max() > reach_m:
            return False
    return rover_coverage_m(path, xy, launch) <= cover_m


def baseline_placement(
    rng: np.random.Generator,
    n_nodes: int,
    *,
    spacing_m: tuple[float, float] = (8.0, 10.0),
    offset_m: tuple[float, float] = (4.0, 14.0),
    end_m: float = 20.0,
    lead_m: tuple[float, float] = (5.0, 20.0),
    area_m: float = 100.0,
    range_margin_m: float = 3.0,
    dead_reckoning_length_m: float = 100.0,
    comm_range_m: float = COMM_RANGE_M,
    require_no_cut_vertex: bool = True,
) -> tuple[Polyline, FloatArray, FloatArray]:
    """A drive and node targets meeting the baseline contract (module docstring).

    Returns the drive, targets (N, 2) and launch arc lengths (N,) [m]; raises ConfigError
    when no draw within :data:`MAX_TRIES` meets it.
    """
    if not 0 <= n_nodes <= 40:
        raise ConfigError(f"n_nodes = {n_nodes} must lie in 0..40")
    robust_range = comm_range_m - range_margin_m
    for _ in range(MAX_TRIES):
        path, xy, launch = _ladder(
            rng, n_nodes, spacing_m, offset_m, end_m, lead_m, dead_reckoning_length_m
        )
        if not _placement_ok(path, xy, launch, area_m, robust_range, 3.0, 3.0):
            continue
        if not is_connected(xy, robust_range):
            continue
        if require_no_cut_vertex and cut_vertices(xy, robust_range):
            continue
        return path, xy, launch
    raise ConfigError(
        f"no baseline placement of {n_nodes} nodes met the contract in {MAX_TRIES} draws "
        f"(area {area_m} m, spacing {spacing_m} m)"
    )


def _noise(params: Mapping[str, Any], launch_noise: bool = True) -> NoiseConfig:
    if launch_noise:
        return NoiseConfig()
    return NoiseConfig(sigma_launch_range_fraction=0.0, sigma_launch_azimuth_deg=0.0)


@register_generator("baseline")
def baseline(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """Thesis §5.1/§5.2 placement: ``n_nodes`` off a drive, ``n_anchors``/``anchor_ratio``
    anchors. Optional: ``spacing_m`` [lo, hi], ``offset_m`` [lo, hi], ``area_m``,
    ``range_margin_m``, ``dead_reckoning_length_m``, ``terrain`` (``"flat"`` default, or a
    synthetic kind with its defaults, e.g. ``"rough"``: docs/terrain.md). See the module
    docstring."""
    n = int(params.get("n_nodes", 10))
    n_anchors = _resolve_anchors(params, n)
    path, xy, launch = baseline_placement(
        rng,
        n,
        spacing_m=_pair(params.get("spacing_m", (8.0, 10.0)), "spacing_m"),
        offset_m=_pair(params.get("offset_m", (4.0, 14.0)), "offset_m"),
        area_m=float(params.get("area_m", 100.0)),
        range_margin_m=float(params.get("range_margin_m", 3.0)),
        dead_reckoning_length_m=float(params.get("dead_reckoning_length_m", 100.0)),
    )
    return _build(
        f"baseline-n{n}-a{n_anchors}",
        f"{n} nodes off a {path.length_m:.0f} m drive, {n_anchors} anchors",
        path,
        xy,
        launch,
        anchor_indices(n, n_anchors),
        terrain=params.get("terrain", "flat"),
    )


# --------------------------------------------------------------------------------------
# Collinear placements (thesis §5.3, §5.4)
# --------------------------------------------------------------------------------------


def with_collinearity(points: FloatArray, target: float) -> FloatArray:
    """``points`` (N, 2) in their principal frame (major axis = x, centred) with the minor
    axis scaled so that :func:`collinearity` is exactly ``target`` (0 <= target <= 1)."""
    centred = points - points.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(centred.T))
    major, minor = vecs[:, 1], vecs[:, 0]
    u, v = centred @ major, centred @ minor
    var_u, var_v = float(np.var(u)), float(np.var(v))
    if target >= 1.0 or var_v <= 0.0:
        v = np.zeros_like(v)
    else:
        ratio = (1.0 - target) / (1.0 + target)  # lambda_minus / lambda_plus
        v = v * math.sqrt(ratio * var_u / var_v)
    return np.stack([u, v], axis=1)


def _collinear_path(
    rng: np.random.Generator, xy: FloatArray, style: str, lead_m: tuple[float, float]
) -> tuple[Polyline, FloatArray, FloatArray]:
    """Drive along the major (x) axis past nodes ``xy`` (principal frame), then shift the
    world so that the drive starts at (0, 0) heading +x. Returns path, nodes, launches."""
    x0, x1 = xy[:, 0].min() - 10.0, xy[:, 0].max() + 10.0
    if style == "side":
        y = rng.choice([-1.0, 1.0]) * rng.uniform(5.0, 12.0)
        verts = np.array([[x0, y], [x1, y]])
    elif style == "through":
        y = rng.choice([-1.0, 1.0]) * rng.uniform(2.5, 4.0)  # nodes stay >= 2 m off the drive
        verts = np.array([[x0, y], [x1, y]])
    elif style == "zigzag":
        amp = rng.uniform(15.0, 25.0)
        n_legs = max(2, int(round((x1 - x0) / 25.0)))
        xs = np.linspace(x0, x1, n_legs + 1)
        ys = amp * rng.choice([-1.0, 1.0]) * (-1.0) ** np.arange(n_legs + 1)
        ys[0] = 0.0
        verts = np.stack([xs, ys], axis=1)
        verts[0, 0] = x0 - 10.0  # a straight start along +x
        verts = np.vstack([verts[:1], [x0, 0.0], verts[1:]])
    else:
        raise ConfigError(f"path = '{style}': expected 'side', 'through' or 'zigzag'")
    shift = verts[0].copy()
    path = Polyline(verts - shift)
    nodes = xy - shift
    # launch each node a drawn lead before the drive passes it (the first at the start)
    s, pts = path.samples(0.5)
    nearest = s[np.argmin(np.linalg.norm(pts[:, None, :] - nodes[None], axis=-1), axis=0)]
    launch = np.clip(nearest - rng.uniform(*lead_m, nodes.shape[0]), 0.0, None)
    launch[np.argmin(launch)] = 0.0
    return path, nodes, launch


def collinear_placement(
    rng: np.random.Generator,
    n_nodes: int,
    c_band: tuple[float, float],
    *,
    path_style: str = "side",
    length_m: tuple[float, float] = (50.0, 70.0),
    area_m: float = 100.0,
    range_margin_m: float = 3.0,
    lead_m: tuple[float, float] = (0.0, 15.0),
) -> tuple[Polyline, FloatArray, FloatArray, float]:
    """Drive and targets with target collinearity drawn in ``c_band``; see module doc.

    Returns path, targets (N, 2), launch arc lengths (N,) and the target ``C``.
    """
    if n_nodes < 3:
        raise ConfigError(f"n_nodes = {n_nodes}: collinear placements need at least 3 nodes")
    lo, hi = c_band
    if not 0.0 <= lo <= hi <= 1.0:
        raise ConfigError(f"collinearity band [{lo}, {hi}] must lie within [0, 1]")
    robust_range = COMM_RANGE_M - range_margin_m
    for _ in range(MAX_TRIES):
        target = float(rng.uniform(lo, hi)) if hi > lo else lo
        length = rng.uniform(*length_m)
        # stratified along the major axis, so that the nodes spread over the whole length
        along = (np.arange(n_nodes) + rng.uniform(0.1, 0.9, n_nodes)) * length / n_nodes
        raw = np.stack([along, rng.uniform(-1.0, 1.0, n_nodes)], axis=1)
        xy = with_collinearity(raw, target)
        path, nodes, launch = _collinear_path(rng, xy, path_style, lead_m)
        if not _placement_ok(path, nodes, launch, area_m, robust_range, 3.0, 2.0, robust_range):
            continue
        if not is_connected(nodes, robust_range):
            continue
        return path, nodes, launch, target
    raise ConfigError(
        f"no collinear placement of {n_nodes} nodes with C in [{lo}, {hi}] "
        f"(path '{path_style}') met the contract in {MAX_TRIES} draws"
    )


def _c_group(params: Mapping[str, Any]) -> tuple[float, float, str]:
    """``(c_min, c_max, launch_noise)`` from ``c_group`` ("0.2-0.4", "1.0", "1.0/noisy":
    the band, exact value, and "/noisy" for launch noise "on") or ``c_min``/``c_max``/
    ``launch_noise``."""
    mode = str(params.get("launch_noise", "auto"))
    if "c_group" in params:
        label = str(params["c_group"])
        band, _, flag = label.partition("/")
        if flag not in ("", "noisy"):
            raise ConfigError(f"c_group = '{label}': the only suffix is '/noisy'")
        if flag:
            mode = "on"
        try:
            lo, _, hi = band.partition("-")
            c_min = float(lo)
            c_max = float(hi) if hi else c_min
        except ValueError:
            raise ConfigError(
                f"c_group = '{label}': expected 'LO-HI' or 'C' (e.g. '0.2-0.4', '1.0')"
            ) from None
    else:
        c_min = float(params.get("c_min", 0.0))
        c_max = float(params.get("c_max", 1.0))
    if mode not in ("auto", "on", "off"):
        raise ConfigError(f"launch_noise = '{mode}': expected 'auto', 'on' or 'off'")
    return c_min, c_max, mode


@register_generator("collinear")
def collinear(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """Thesis §5.3/§5.4: ``n_nodes`` (8) nodes with collinearity in ``[c_min, c_max]``,
    ``n_anchors`` (2) anchors, drive ``path`` ("side", "through", "zigzag");
    ``launch_noise`` "auto" (off only for C = 1), "on" or "off"; or ``c_group`` instead
    of the band and noise (see :func:`_c_group`)."""
    n = int(params.get("n_nodes", 8))
    c_min, c_max, mode = _c_group(params)
    style = str(params.get("path", "side"))
    noisy = mode == "on" or (mode == "auto" and c_min < 1.0)
    n_anchors = _resolve_anchors(params, n, default=2)
    path, xy, launch, target = collinear_placement(
        rng,
        n,
        (c_min, c_max),
        path_style=style,
        length_m=_pair(params.get("length_m", (50.0, 70.0)), "length_m"),
        area_m=float(params.get("area_m", 100.0)),
    )
    # anchors spread along the major axis (= launch order along the drive)
    return _build(
        f"collinear-c{target:.3f}-{style}",
        f"{n} nodes with target collinearity {target:.3f}, drive '{style}', "
        f"{n_anchors} anchors, launch noise {'on' if noisy else 'off'}",
        path,
        xy,
        launch,
        anchor_indices(n, n_anchors),
        _noise(params, noisy),
    )


# --------------------------------------------------------------------------------------
# Articulation-point groups (thesis §5.6)
# --------------------------------------------------------------------------------------


def _moves(
    xy: FloatArray, move_max_m: float, gap_m: float, comm_range_m: float
) -> list[tuple[int, FloatArray]]:
    """Candidate single-node moves that push one edge just past the range (+ gap): node
    ``v`` moves straight away from neighbour ``u``. Returns (node, new position)."""
    d = _distances(xy)
    out = []
    for v in range(xy.shape[0]):
        for u in range(xy.shape[0]):
            if u == v or d[u, v] > comm_range_m:
                continue
            need = comm_range_m + gap_m + 0.25 - d[u, v]
            if need > move_max_m:
                continue
            direction = (xy[v] - xy[u]) / d[u, v]
            out.append((v, xy[v] + need * direction))
    return out


def _articulated(
    rng: np.random.Generator,
    xy: FloatArray,
    wanted: int,
    accept: Any,
    move_max_m: float,
    gap_m: float,
) -> FloatArray | None:
    """Move one node (then, if needed for two points, a second) so that the target graph
    has exactly ``wanted`` cut vertices; ``accept(xy)`` checks the other contracts."""
    current = xy
    for _ in range(2):
        have = len(cut_vertices(current))
        if have == wanted:
            return current
        good = []
        for v, new in _moves(current, move_max_m, gap_m, COMM_RANGE_M):
            trial = current.copy()
            trial[v] = new
            if _in_gap(trial, COMM_RANGE_M, gap_m) or not is_connected(trial):
                continue
            cuts = len(cut_vertices(trial))
            if have < cuts <= wanted and accept(trial):
                good.append((cuts == wanted, trial))
        if not good:
            return None
        exact = [t for ok, t in good if ok]
        pool = exact or [t for _, t in good]
        current = pool[int(rng.integers(len(pool)))]
    return current if len(cut_vertices(current)) == wanted else None


def articulation_placement(
    rng: np.random.Generator,
    n_nodes: int,
    n_articulation: int,
    *,
    move_max_m: float = 5.0,
    gap_m: float = 1.0,
    spacing_m: tuple[float, float] = (12.0, 13.5),
    offset_m: tuple[float, float] = (4.0, 12.0),
    area_m: float = 140.0,
    range_margin_m: float = 3.0,
) -> tuple[Polyline, FloatArray, FloatArray]:
    """Drive and targets with exactly ``n_articulation`` cut vertices; see module doc."""
    if not 3 <= n_nodes <= 20:
        raise ConfigError(f"n_nodes = {n_nodes}: articulation groups need 3..20 nodes")
    if n_articulation not in (0, 1, 2):
        raise ConfigError(f"n_articulation = {n_articulation}: expected 0, 1 or 2")
    if n_articulation > n_nodes - 2:
        raise ConfigError(
            f"{n_nodes} nodes cannot have {n_articulation} articulation points "
            f"(at most {n_nodes - 2})"
        )
    cover = COMM_RANGE_M - range_margin_m
    # Ladders and node moves from separate streams: the groups of one placement seed (a
    # paired study, placement_keys = ["n_nodes"]) draw the same ladders, and the 1- and
    # 2-point groups differ from the 0-point one by the move alone unless the first
    # accepted ladder admits no move.
    ladder_rng, move_rng = rng.spawn(2)
    for _ in range(5 * MAX_TRIES):
        path, xy, launch = _ladder(
            ladder_rng, n_nodes, spacing_m, offset_m, 20.0, (5.0, 20.0), 0.0, 3, (15.0, 60.0),
            0.1,
        )
        if _in_gap(xy, COMM_RANGE_M, gap_m) or not is_connected(xy) or cut_vertices(xy):
            continue
        if not _placement_ok(path, xy, launch, area_m, cover, 4.0, 3.0):
            continue

        def accept(trial: FloatArray, path: Polyline = path, launch: FloatArray = launch) -> bool:
            return _placement_ok(path, trial, launch, area_m, cover, 4.0, 3.0)

        moved = _articulated(move_rng, xy, n_articulation, accept, move_max_m, gap_m)
        if moved is not None:
            return path, moved, launch
    raise ConfigError(
        f"no placement of {n_nodes} nodes with {n_articulation} articulation points met the "
        f"contract in {5 * MAX_TRIES} draws"
    )


@register_generator("articulation")
def articulation(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """Thesis §5.6: ``n_nodes`` (3..12) nodes, exactly ``n_articulation`` (0/1/2) cut
    vertices in the target graph; optional ``move_max_m`` (5), ``gap_m`` (1.0),
    ``n_anchors`` (0)."""
    n = int(params.get("n_nodes", 8))
    k = int(params.get("n_articulation", 0))
    n_anchors = _resolve_anchors(params, n)
    path, xy, launch = articulation_placement(
        rng,
        n,
        k,
        move_max_m=float(params.get("move_max_m", 5.0)),
        gap_m=float(params.get("gap_m", 1.0)),
    )
    return _build(
        f"articulation-n{n}-k{k}",
        f"{n} nodes, {k} articulation points in the target graph",
        path,
        xy,
        launch,
        anchor_indices(n, n_anchors),
    )


# --------------------------------------------------------------------------------------
# Trajectory strategies (thesis §5.5)
# --------------------------------------------------------------------------------------


def trajectory_nodes(
    placement_seed: int, placement: int, n_nodes: int, box_m: float = 70.0
) -> FloatArray:
    """Node targets (N, 2) of fixed placement ``placement``: uniform in a ``box_m`` square
    ahead of the start (x in [10, 10 + box_m], |y| <= box_m / 2), nodes at least 8 m apart,
    connected with no articulation point at 27 m (robust to landing noise)."""
    rng = np.random.default_rng(np.random.SeedSequence([placement_seed, placement, n_nodes]))
    robust = COMM_RANGE_M - 3.0
    for _ in range(20 * MAX_TRIES):
        xy = np.stack(
            [rng.uniform(10.0, 10.0 + box_m, n_nodes), rng.uniform(-box_m / 2, box_m / 2, n_nodes)],
            axis=1,
        )
        d = _distances(xy)
        np.fill_diagonal(d, np.inf)
        if d.min() < 8.0 or not is_connected(xy, robust) or cut_vertices(xy, robust):
            continue
        return xy
    raise ConfigError(f"no trajectory placement of {n_nodes} nodes found (seed {placement_seed})")


def _in_range(p: FloatArray, nodes: FloatArray, comm_range_m: float) -> FloatArray:
    """Nodes (M, 2) within range of point ``p`` (2,)."""
    return nodes[np.linalg.norm(nodes - p, axis=1) <= comm_range_m]


def _segment_cost(
    strategy: str, a: FloatArray, b: FloatArray, known: FloatArray, step_m: float = 2.0
) -> float:
    """Mean geometric cost along segment ``a`` -> ``b`` w.r.t. the nodes ``known`` (M, 2)
    the rover can range to (launched ones): 0 is best. ``greedy`` has none."""
    length = float(np.linalg.norm(b - a))
    if strategy == "greedy" or length < 1e-9:
        return 0.0
    heading = (b - a) / length
    n = max(2, int(math.ceil(length / step_m)) + 1)
    costs = []
    for t in np.linspace(0.0, 1.0, n)[1:]:
        p = a + t * (b - a)
        near = _in_range(p, known, COMM_RANGE_M)
        if strategy == "collinearity":
            costs.append(1.0 if near.shape[0] < 2 else collinearity(np.vstack([near, p])))
        elif strategy == "tangential":
            if near.shape[0] == 0:
                costs.append(1.0)
                continue
            los = near - p
            los /= np.maximum(np.linalg.norm(los, axis=1, keepdims=True), 1e-9)
            costs.append(float(np.mean(1.0 - (los @ heading) ** 2)))  # sin^2: 1 tangential
        elif strategy == "dop":
            if near.shape[0] < 2:
                costs.append(1.0)
                continue
            los = near - p
            los /= np.maximum(np.linalg.norm(los, axis=1, keepdims=True), 1e-9)
            info = los.T @ los
            det = float(np.linalg.det(info))
            dop = math.sqrt(np.trace(info) / det) if det > 1e-9 else 10.0
            costs.append(min(dop, 10.0) / 10.0)  # GDOP (>= sqrt 2 for 2-D) scaled to [0, 1]
        else:
            raise ConfigError(f"strategy = '{strategy}': expected one of {', '.join(STRATEGIES)}")
    return float(np.mean(costs))


def plan_strategy(
    nodes: FloatArray,
    strategy: str,
    *,
    visit_radius_m: float = 10.0,
    launch_within_m: float = 25.0,
    length_weight_per_m: float = 0.01,
    n_angles: int = 16,
) -> FloatArray:
    """Waypoints (W, 2) of a drive from (0, 0) that passes within ``visit_radius_m`` of
    every node, visiting the nearest unvisited node next.

    Each leg goes to a point on the next node's visit circle, optionally through a detour
    point beside the leg's midpoint (0 or +-15 m); the leg minimizing the strategy's mean
    cost (:func:`_segment_cost`, w.r.t. nodes launched so far, i.e. passed within
    ``launch_within_m``) plus ``length_weight_per_m`` times its length is taken. ``greedy``
    minimizes length only: a straight line to the nearest point of the circle.
    """
    if strategy not in STRATEGIES:
        raise ConfigError(f"strategy = '{strategy}': expected one of {', '.join(STRATEGIES)}")
    pos = np.zeros(2)
    visited = np.zeros(nodes.shape[0], dtype=bool)
    launched = np.zeros(nodes.shape[0], dtype=bool)
    waypoints: list[FloatArray] = []
    angles = np.linspace(0.0, 2.0 * math.pi, n_angles, endpoint=False)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    detours = (0.0,) if strategy == "greedy" else (0.0, -15.0, 15.0)

    def mark(a: FloatArray, b: FloatArray) -> None:
        for t in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / 0.5) + 1)):
            d = np.linalg.norm(nodes - (a + t * (b - a)), axis=1)
            launched[d <= launch_within_m] = True
            visited[d <= visit_radius_m + 1e-6] = True

    mark(pos, pos)
    while not visited.all():
        left = np.flatnonzero(~visited)
        j = int(left[np.argmin(np.linalg.norm(nodes[left] - pos, axis=1))])
        known = nodes[launched | (np.arange(nodes.shape[0]) == j)]
        best: tuple[float, list[FloatArray]] | None = None
        if strategy == "greedy":
            to = nodes[j] - pos
            ends = [nodes[j] - visit_radius_m * to / np.linalg.norm(to)]
        else:
            ends = list(nodes[j] + visit_radius_m * circle)
        for end in ends:
            mid = 0.5 * (pos + end)
            leg = end - pos
            normal = np.array([-leg[1], leg[0]]) / max(float(np.linalg.norm(leg)), 1e-9)
            for off in detours:
                legs = [end] if off == 0.0 else [mid + off * normal, end]
                pts = [pos, *legs]
                length = sum(float(np.linalg.norm(q - p)) for p, q in itertools.pairwise(pts))
                cost = sum(
                    _segment_cost(strategy, p, q, known) * float(np.linalg.norm(q - p))
                    for p, q in itertools.pairwise(pts)
                ) / max(length, 1e-9)
                total = cost + length_weight_per_m * length
                if best is None or total < best[0] - 1e-12:
                    best = (total, legs)
        assert best is not None
        for q in best[1]:
            mark(pos, q)
            waypoints.append(q)
            pos = q
    return np.array(waypoints).reshape(-1, 2)


def offset_copy(waypoints: FloatArray, shift_m: float) -> FloatArray:
    """Waypoints (W, 2) with every one moved ``shift_m`` to the left of the drive (the
    bisector of its incoming and outgoing legs; the last along its incoming leg's normal)."""
    if shift_m == 0.0 or waypoints.shape[0] == 0:
        return waypoints.copy()
    pts = np.vstack([np.zeros(2), waypoints])
    out = waypoints.copy()
    for i in range(1, pts.shape[0]):
        legs = [pts[i] - pts[i - 1]]
        if i + 1 < pts.shape[0]:
            legs.append(pts[i + 1] - pts[i])
        normal = np.zeros(2)
        for leg in legs:
            norm = float(np.linalg.norm(leg))
            if norm > 1e-9:
                normal += np.array([-leg[1], leg[0]]) / norm
        norm = float(np.linalg.norm(normal))
        if norm > 1e-9:
            out[i - 1] = pts[i] + shift_m * normal / norm
    return out


@lru_cache(maxsize=256)
def _trajectory_cached(
    placement_seed: int,
    placement: int,
    n_nodes: int,
    strategy: str,
    copy: int,
    offset_m: float,
    n_anchors: int,
    visit_radius_m: float,
) -> Scenario:
    nodes = trajectory_nodes(placement_seed, placement, n_nodes)
    waypoints = offset_copy(
        plan_strategy(nodes, strategy, visit_radius_m=visit_radius_m), copy * offset_m
    )
    path = Polyline(np.vstack([np.zeros(2), waypoints]))
    launch = np.array([path.first_within(p, 25.0) for p in nodes])
    if not np.all(np.isfinite(launch)):
        raise ConfigError(f"strategy '{strategy}' copy {copy}: a node is never within launch")
    # anchors fixed by the placement (nodes sorted by x), not by this drive's launch order
    by_x = np.argsort(nodes[:, 0], kind="stable")
    anchor_nodes = {int(by_x[i]) for i in anchor_indices(n_nodes, n_anchors)}
    rank = np.argsort(np.argsort(launch, kind="stable"), kind="stable")
    return _build(
        f"trajectory-p{placement}-{strategy}-c{copy}",
        f"placement {placement} ({n_nodes} nodes), strategy '{strategy}', copy {copy} "
        f"(offset {copy * offset_m:.1f} m), {n_anchors} anchors, drive {path.length_m:.0f} m",
        path,
        nodes,
        launch,
        [int(rank[i]) for i in anchor_nodes],
    )


@register_generator("trajectory")
def trajectory(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """Thesis §5.5: fixed ``placement`` (index, from ``placement_seed``) of ``n_nodes`` (8),
    drive by ``strategy`` (greedy, collinearity, tangential, dop), ``copy`` offset by
    ``offset_m`` (2 m) per copy, ``n_anchors`` (2). ``rng`` is not used: the configuration
    fixes the scenario (runs differ only in noise)."""
    del rng
    return _trajectory_cached(
        int(params.get("placement_seed", 2020)),
        int(params.get("placement", 0)),
        int(params.get("n_nodes", 8)),
        str(params.get("strategy", "greedy")),
        int(params.get("copy", 0)),
        float(params.get("offset_m", 2.0)),
        int(params.get("n_anchors", 2)),
        float(params.get("visit_radius_m", 10.0)),
    )


# --------------------------------------------------------------------------------------
# Ambiguous nodes (multi-modal estimators: rbpf, mhekf)
# --------------------------------------------------------------------------------------

AMBIGUITY_CASES: dict[str, dict[str, Any]] = {
    "clean": {},
    "blind_range": {"blind": "range_only"},
    "blind_unknown": {"blind": "unknown"},
    "launch_45deg": {"noise": {"sigma_launch_azimuth_deg": 45.0,
                               "sigma_launch_range_fraction": 0.2}},
    "collinear": {"placement": "collinear"},
    "outliers_10pct": {"noise": {"range_outlier_probability": 0.1,
                                 "range_outlier_mean_m": 3.0}},
    "range_0.5m": {"noise": {"sigma_range_m": 0.5}},
    "range_1m": {"noise": {"sigma_range_m": 1.0}},
}
"""What makes a node ambiguous, one case each (``ambiguity`` generator)."""


@register_generator("ambiguity")
def ambiguity(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """A baseline placement of ``n_nodes`` (6) nodes, no anchors, with one cause of
    ambiguity per ``case`` (:data:`AMBIGUITY_CASES`): ``blind_range``/``blind_unknown``
    make ``n_blind`` (2) nodes, spread along the drive, blind drops (launch range only /
    nothing); ``launch_45deg`` launches with 45 deg azimuth and 20 % range std;
    ``collinear`` uses the ``collinear`` placement with C in [0.97, 1] beside the drive;
    ``outliers_10pct`` 10 % NLOS ranges (mean excess 3 m); ``range_0.5m``/``range_1m``
    raise the range noise."""
    case = str(params.get("case", "clean"))
    if case not in AMBIGUITY_CASES:
        raise ConfigError(f"case = '{case}': expected one of {', '.join(AMBIGUITY_CASES)}")
    spec = AMBIGUITY_CASES[case]
    n = int(params.get("n_nodes", 6))
    if spec.get("placement") == "collinear":
        path, xy, launch, _ = collinear_placement(rng, n, (0.97, 1.0), path_style="side")
    else:
        path, xy, launch = baseline_placement(rng, n)
    scenario = _build(f"ambiguity-{case}", f"{n} nodes, case {case}", path, xy, launch, [])
    blind = spec.get("blind")
    n_blind = int(params.get("n_blind", 2))
    chosen = set(anchor_indices(n, n_blind)) if blind and n_blind else set()
    nodes = [node.model_copy(update={"blind": blind}) if i in chosen else node
             for i, node in enumerate(scenario.nodes)]
    noise = scenario.noise.model_copy(update=spec.get("noise", {}))
    return scenario.model_copy(update={"nodes": nodes, "noise": noise})


# --------------------------------------------------------------------------------------
# team: 1-4 rovers sharing one node budget
# --------------------------------------------------------------------------------------
TEAM_AREA_M = (60.0, 40.0)
"""The team study's region: rovers drive east across 60 m, spread over 40 m north-south."""


@register_generator("team")
def team(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """``n_rovers`` rovers (``1..4``, default 2) cross the same 60 m x 40 m region on
    parallel east-bound legs, evenly spaced north-south, and share a budget of ``n_nodes``
    (default 12) nodes split among their launches (as evenly as possible, the first rovers
    take the remainder); each node is launched at a uniform random distance along its
    rover's leg, 8-12 m to a random side. Node 0 is an anchor. ``rover_to_rover`` (default
    true) lets the rovers range each other (``sigma_rover_range_m``, default 0.2 m, within
    30 m); ``start`` (``known`` or ``prior``) as :class:`~phalanx.scenario.model.TeamConfig`.
    ``n_blind`` (default 0): the last ``n_blind`` nodes of each rover's share (never the
    anchor) are blind drops told only their launch range (``blind = "range_only"``: the
    same placements and draws, their direction ambiguous). A one-rover team is written in
    the single-rover form (``rover`` and ``nodes``)."""
    n_rovers = int(params.get("n_rovers", 2))
    n_nodes = int(params.get("n_nodes", 12))
    n_blind = int(params.get("n_blind", 0))
    if not 1 <= n_rovers <= 4 or n_nodes < 1 or n_blind < 0:
        raise ConfigError(f"team: n_rovers must be 1..4, n_nodes >= 1 and n_blind >= 0, got "
                          f"{n_rovers}, {n_nodes}, {n_blind}")
    length, width = TEAM_AREA_M
    share = [n_nodes // n_rovers + (r < n_nodes % n_rovers) for r in range(n_rovers)]
    rovers = []
    node = 0
    for r in range(n_rovers):
        y = width * (r + 0.5) / n_rovers
        nodes = []
        for i in range(share[r]):
            blind = i >= share[r] - n_blind and node != 0
            nodes.append(NodePlan(
                launch_at_distance_m=float(rng.uniform(0.0, length)),
                range_m=float(rng.uniform(8.0, 12.0)),
                azimuth_deg=float(rng.choice([-90.0, 90.0])), anchor=node == 0,
                blind="range_only" if blind else "none"))
            node += 1
        rovers.append({"start_xy_m": (0.0, y), "waypoints_m": [(length, y)],
                       "speed_mps": 0.2, "dt_s": 1.0, "nodes": nodes})
    team_cfg = {"rover_to_rover": bool(params.get("rover_to_rover", True)),
                "sigma_rover_range_m": float(params.get("sigma_rover_range_m", 0.2)),
                "start": str(params.get("start", "known"))}
    if n_rovers == 1:
        drive = {k: v for k, v in rovers[0].items() if k != "nodes"}
        return Scenario(name="team", rover=RoverConfig(**drive), nodes=rovers[0]["nodes"])
    return Scenario.model_validate({"name": "team", "rovers": rovers, "team": team_cfg})


# --------------------------------------------------------------------------------------
# Terrain: deployment on a crater floor vs its rim
# --------------------------------------------------------------------------------------

CRATER_CENTRE_XY_M = (60.0, 0.0)
CRATER_RADIUS_M = 28.0
"""Rim crest radius of the study crater: every rim target lies within the 30 m communication
range of the straight drive through its centre."""


def crater_placement(
    rng: np.random.Generator, n_nodes: int, placement: str, radius_m: float = CRATER_RADIUS_M
) -> tuple[Polyline, FloatArray, FloatArray]:
    """A straight 120 m drive across a crater centred 60 m ahead, ``n_nodes`` launch targets
    spread evenly in angle around the centre (a random rotation, +-10 % angle jitter):
    ``"floor"`` at 5-18 m from the centre, ``"rim"`` within 2 m inside the rim crest. Each
    node is launched where the drive passes nearest its target."""
    path = Polyline(np.array([[0.0, 0.0], [2.0 * CRATER_CENTRE_XY_M[0], 0.0]]))
    if placement not in ("floor", "rim"):
        raise ConfigError(f"placement = '{placement}': expected 'floor' or 'rim'")
    spacing = 2.0 * math.pi / max(n_nodes, 1)
    angle = rng.uniform(0.0, 2.0 * math.pi) + spacing * (
        np.arange(n_nodes) + rng.uniform(-0.1, 0.1, n_nodes))
    lo, hi = (5.0, 18.0) if placement == "floor" else (radius_m - 2.0, radius_m)
    r = rng.uniform(lo, hi, n_nodes)
    xy = np.array(CRATER_CENTRE_XY_M) + r[:, None] * np.column_stack(
        [np.cos(angle), np.sin(angle)])
    launch = np.clip(xy[:, 0], 0.0, path.length_m)
    return path, xy, launch


@register_generator("crater")
def crater(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """Nodes on a crater's floor or rim (``placement``), ``n_nodes`` (default 8), ``n_anchors``
    (default 0), on the synthetic crater (rim radius 28 m, 8 m deep, 3 m rim, centred on the
    drive's midpoint; its roughness drawn per run) with line-of-sight blocking
    (``blocked``: ``"drop"`` default or ``"nlos"``); ``antenna_height_m`` (default 0.5).
    ``ground = "flat"`` puts the same placement on flat ground (the reference)."""
    n = int(params.get("n_nodes", 8))
    n_anchors = _resolve_anchors(params, n)
    placement = str(params.get("placement", "floor"))
    path, xy, launch = crater_placement(rng, n, placement)
    ground = str(params.get("ground", "crater"))
    if ground not in ("crater", "flat"):
        raise ConfigError(f"ground = '{ground}': expected 'crater' or 'flat'")
    terrain = None if ground == "flat" else TerrainConfig(
        kind="crater", crater={"centre_xy_m": CRATER_CENTRE_XY_M, "radius_m": CRATER_RADIUS_M},
        blocked=params.get("blocked", "drop"),
        antenna_height_m=float(params.get("antenna_height_m", 0.5)))
    return _build(
        f"crater-{placement}-{ground}-n{n}-a{n_anchors}",
        f"{n} nodes on the crater {placement}, {n_anchors} anchors, a 120 m drive across it",
        path, xy, launch, anchor_indices(n, n_anchors), terrain=terrain)
