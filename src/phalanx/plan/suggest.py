"""Suggest a better plan: which nodes to anchorize, where to add nodes, how to drive.

Every choice is scored by the same deterministic objective: the predicted (nominal-geometry
covariance analysis, as :func:`phalanx.plan.prediction.nominal_analysis`) root of the node
mean-square error, optionally mixed with the rover's,
``J = sqrt(node_ms + rover_weight * rover_ms)``. The search methods:

* anchors: greedy with lazy evaluation (a node's gain in an earlier round bounds its gain
  now when the objective behaves submodularly; the bound is only used to order the
  re-evaluations, so the pick is always the best re-evaluated one), exhaustive when the
  number of subsets is small;
* extra nodes: candidate launch points along the drive x launch targets within the
  launcher's reach, chosen greedily (lazily) one node at a time;
* the drive: the waypoints (optionally the launch targets too) by CMA-ES (``cma``), started
  from the best of the current drive and the thesis §5.5 strategies
  (:func:`phalanx.experiments.generators.plan_strategy`) that meet the constraints.

Constraints every suggestion keeps (:func:`plan_problems`): every launch target within
40 m (:data:`~phalanx.scenario.model.MAX_LAUNCH_RANGE_M`) of its planned launch pose, the
drive no longer than the budget, and (``coverage``) the rover always within communication
range of a launched node once the first is launched. Nodes are expressed as world targets
with launch distances, so a changed drive keeps the nodes where they were planned.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from phalanx.errors import ConfigError
from phalanx.experiments.generators import STRATEGIES, Polyline, plan_strategy, rover_coverage_m
from phalanx.plan.prediction import (
    ONE_BLAS_THREAD,
    Prediction,
    analyse_draw,
    check_one_rover,
    nominal_geometry,
    planned_landings,
    predict,
    with_anchor_subset,
)
from phalanx.scenario.model import MAX_LAUNCH_RANGE_M, NodePlan, Scenario
from phalanx.scenario.plan import launch_steps, plan_drive
from phalanx.types import FloatArray

Progress = Callable[[str, float], None]
"""``progress(stage, fraction_done)``."""

LAUNCH_MARGIN_M = 2.0
"""Targets the optimizer places stay this far inside the launcher's reach (landing noise
must not make the planned geometry infeasible on the next edit)."""
EXHAUSTIVE_LIMIT = 40
"""Anchor subsets evaluated exhaustively up to this count (about 2 s on the default)."""


GEOMETRY_CACHE = 4
"""Planned geometries an :class:`Objective` keeps (each is one simulated truth; a 50-node
plan's ranges take about 20 MB)."""


@dataclass(frozen=True)
class Objective:
    """The planner's objective; ``evaluations`` counts the analyses it ran (for the
    benchmarks).

    Two caches, neither of which changes a value: the value of every plan already scored
    (the searches revisit plans: the anchors of the current drive are searched before and
    after the drive stage, the swaps revisit subsets), and the last few planned geometries
    with every node anchorized, from which a plan that differs only in its anchors takes
    its truth and stream (:func:`~phalanx.plan.prediction.with_anchor_subset`): an anchor
    search simulates its geometry once."""

    rover_weight: float = 0.0
    estimator: str | None = None
    counter: list[int] = field(default_factory=lambda: [0])
    values: dict[str, float] = field(default_factory=dict, repr=False)
    geometries: OrderedDict[str, tuple] = field(default_factory=OrderedDict, repr=False)

    def __call__(self, scenario: Scenario) -> float:
        key = scenario.model_dump_json()
        if key not in self.values:
            self.counter[0] += 1
            truth, stream = self._geometry(scenario)
            node_ms, rover_ms = analyse_draw(
                scenario, truth, stream, self.estimator or scenario.estimator.name,
                clones=False).mean_squares()
            node_ms = 0.0 if math.isnan(node_ms) else node_ms
            self.values[key] = math.sqrt(node_ms + self.rover_weight * rover_ms) if (
                node_ms > 0 or self.rover_weight > 0) else math.sqrt(rover_ms)
        return self.values[key]

    def _geometry(self, scenario: Scenario) -> tuple:
        every = scenario.model_copy(update={"nodes": [
            n.model_copy(update={"anchor": True}) for n in scenario.nodes]})
        key = every.model_dump_json()
        if key not in self.geometries:
            self.geometries[key] = nominal_geometry(every)
            if len(self.geometries) > GEOMETRY_CACHE:
                self.geometries.popitem(last=False)
        self.geometries.move_to_end(key)
        anchors = {i for i, n in enumerate(scenario.nodes) if n.anchor}
        return with_anchor_subset(*self.geometries[key], anchors)

    @property
    def evaluations(self) -> int:
        return self.counter[0]


# --- plan geometry ---------------------------------------------------------------------

def drive_polyline(scenario: Scenario) -> Polyline:
    """The planned drive as a polyline from the start through the waypoints."""
    rover = scenario.rover
    if rover.waypoints_m is None:
        return Polyline(np.vstack([plan_drive(rover).poses[:, :2]]))
    return Polyline(np.vstack([rover.start_xy_m, rover.waypoints_m]))


def with_world_targets(scenario: Scenario) -> Scenario:
    """The same plan with every node as ``target_xy_m`` + ``launch_at_distance_m`` (the
    planned landing and the path length at its launch), so that it survives a drive change.
    """
    check_one_rover(scenario)
    if scenario.rover.waypoints_m is None:
        raise ConfigError("rover.waypoints_m: the planner edits waypoint drives only "
                          "(this scenario gives commands)")
    plan = plan_drive(scenario.rover)
    covered = np.concatenate([[0.0], np.cumsum(plan.speed_mps * plan.dt_s)])
    steps = launch_steps(scenario, plan)
    xy = planned_landings(scenario)
    nodes = [
        NodePlan(launch_at_distance_m=round(float(covered[steps[i]]), 3),
                 target_xy_m=(round(float(xy[i, 0]), 3), round(float(xy[i, 1]), 3)),
                 drop=False, anchor=n.anchor, anchor_at_s=n.anchor_at_s)
        if not n.drop else n.model_copy(update={
            "launch_at_waypoint": None, "launch_at_s": None,
            "launch_at_distance_m": round(float(covered[steps[i]]), 3)})
        for i, n in enumerate(scenario.nodes)
    ]
    return scenario.model_copy(update={"nodes": nodes})


def node_targets(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """World targets (N, 2) and launch path lengths (N,) of a world-target scenario."""
    xy = planned_landings(scenario)
    launch = np.array([n.launch_at_distance_m for n in scenario.nodes], dtype=float)
    return xy, launch


def plan_problems(
    scenario: Scenario, budget_m: float | None, coverage: bool, tol_m: float = 1e-6
) -> list[str]:
    """Constraint violations of a world-target plan (empty: feasible)."""
    path = drive_polyline(scenario)
    problems = []
    if budget_m is not None and path.length_m > budget_m + tol_m:
        problems.append(f"drive {path.length_m:.1f} m exceeds the budget {budget_m:.1f} m")
    xy, launch = node_targets(scenario)
    if xy.shape[0]:
        pos, _ = path.at(launch)
        reach = np.linalg.norm(xy - pos, axis=1)
        for i in np.flatnonzero(reach > MAX_LAUNCH_RANGE_M + tol_m):
            problems.append(f"node {i}: target {reach[i]:.1f} m from its launch pose "
                            f"(limit {MAX_LAUNCH_RANGE_M:g} m)")
        if coverage:
            worst = rover_coverage_m(path, xy, launch, step_m=0.5)
            if worst > scenario.ranging.comm_range_m + tol_m:
                problems.append(f"the rover gets {worst:.1f} m from the nearest launched node "
                                f"(comm range {scenario.ranging.comm_range_m:g} m)")
    return problems


def _relaunched(path: Polyline, xy: FloatArray, launch: FloatArray) -> FloatArray | None:
    """Launch path lengths on a new drive: the old one where the target is still in reach
    there, else the first point within reach (None: some target is never in reach)."""
    reach = MAX_LAUNCH_RANGE_M - LAUNCH_MARGIN_M
    out = np.minimum(launch, path.length_m)
    pos, _ = path.at(out)
    far = np.linalg.norm(xy - pos, axis=1) > reach
    for i in np.flatnonzero(far):
        out[i] = path.first_within(xy[i], reach, step_m=0.5)
    return None if not np.all(np.isfinite(out)) else out


def with_drive(scenario: Scenario, waypoints: FloatArray,
               targets: FloatArray | None = None) -> Scenario | None:
    """A world-target plan with new waypoints (and optionally new targets); None when a
    target cannot be reached from the new drive."""
    rover = scenario.rover.model_copy(update={
        "waypoints_m": [(round(float(x), 3), round(float(y), 3)) for x, y in waypoints]})
    new = scenario.model_copy(update={"rover": rover})
    xy, launch = node_targets(scenario)
    if targets is not None:
        xy = targets
    launch2 = _relaunched(drive_polyline(new), xy, launch)
    if launch2 is None:
        return None
    nodes = [n.model_copy(update={
        "launch_at_distance_m": round(float(launch2[i]), 3),
        "target_xy_m": None if n.drop else (round(float(xy[i, 0]), 3),
                                             round(float(xy[i, 1]), 3))})
        for i, n in enumerate(scenario.nodes)]
    return new.model_copy(update={"nodes": nodes})


def with_anchors(scenario: Scenario, anchors: set[int]) -> Scenario:
    """The plan with exactly these nodes anchorized (original anchors included)."""
    return scenario.model_copy(update={"nodes": [
        n.model_copy(update={"anchor": i in anchors or n.anchor}) for i, n in
        enumerate(scenario.nodes)]})


# --- anchors ---------------------------------------------------------------------------

def greedy_anchors(
    scenario: Scenario, k: int, objective: Objective, exhaustive_limit: int = EXHAUSTIVE_LIMIT,
    progress: Progress | None = None, swaps: bool = True,
) -> tuple[list[int], float]:
    """``k`` more anchors minimizing ``objective``: exhaustive over all subsets when there
    are at most ``exhaustive_limit`` of them, else lazy greedy followed (``swaps``) by
    one-for-one exchanges while one improves (greedy alone can miss a pair that works only
    together: on the built-in baseline it picks the far node first and then its neighbour,
    the optimum is the far node and one on the other side). The exchanges start from the
    best of the greedy pick and the farthest-point and every-k-th heuristics, so the result
    is never worse than those on the objective. Returns the new anchors and the objective
    with them."""
    free = [i for i, n in enumerate(scenario.nodes) if not n.anchor]
    if k < 0 or k > len(free):
        raise ConfigError(f"--anchors {k}: the plan has {len(free)} nodes that are not anchors")
    if k == 0:
        return [], objective(scenario)
    if math.comb(len(free), k) <= exhaustive_limit:
        return exhaustive_anchors(scenario, k, objective, progress)
    chosen: list[int] = []
    current = objective(scenario)
    bound = {i: math.inf for i in free}  # an upper bound on each candidate's gain
    for r in range(k):
        best_i, best_val = -1, math.inf
        fresh: set[int] = set()
        while True:
            i = max((j for j in bound if j not in chosen), key=lambda j: bound[j])
            if i in fresh:  # its bound is exact and no other bound beats it
                break
            val = objective(with_anchors(scenario, {*chosen, i}))
            bound[i] = current - val
            fresh.add(i)
            if val < best_val:
                best_i, best_val = i, val
            rest = [bound[j] for j in bound if j not in chosen and j not in fresh]
            if not rest or bound[best_i] >= max(rest):
                break
        chosen.append(best_i)
        current = best_val
        del bound[best_i]
        if progress:
            progress("anchors", (r + 1) / k)
    if not swaps:
        return chosen, current
    for heuristic in (farthest_point_anchors(scenario, k), every_kth_anchors(scenario, k)):
        if set(heuristic) <= set(free) and len(set(heuristic)) == k:
            val = objective(with_anchors(scenario, set(heuristic)))
            if val < current:
                chosen, current = list(heuristic), val
    return _swapped(scenario, chosen, current, free, objective)


def _swapped(
    scenario: Scenario, chosen: list[int], value: float, free: list[int], objective: Objective
) -> tuple[list[int], float]:
    """Exchange one chosen anchor for one other node while that lowers the objective."""
    improved = True
    while improved:
        improved = False
        for i, j in itertools.product(list(chosen), [f for f in free if f not in chosen]):
            trial = [c for c in chosen if c != i] + [j]
            val = objective(with_anchors(scenario, set(trial)))
            if val < value - 1e-12:
                chosen, value, improved = trial, val, True
                break
    return chosen, value


def exhaustive_anchors(
    scenario: Scenario, k: int, objective: Objective, progress: Progress | None = None
) -> tuple[list[int], float]:
    """The best ``k`` additional anchors by trying every subset."""
    free = [i for i, n in enumerate(scenario.nodes) if not n.anchor]
    subsets = list(itertools.combinations(free, k))
    best: tuple[float, tuple[int, ...]] = (math.inf, ())
    for s, subset in enumerate(subsets):
        val = objective(with_anchors(scenario, set(subset)))
        best = min(best, (val, subset))
        if progress:
            progress("anchors", (s + 1) / len(subsets))
    return list(best[1]), best[0]


def every_kth_anchors(scenario: Scenario, k: int) -> list[int]:
    """The thesis' spread: the ``j``-th of ``k`` anchors is node ``floor((j + 0.5) N / k)``
    in launch order (:func:`phalanx.experiments.generators.anchor_indices`)."""
    from phalanx.experiments.generators import anchor_indices

    order = np.argsort([n.launch_at_distance_m or 0.0 for n in scenario.nodes], kind="stable")
    return [int(order[i]) for i in anchor_indices(len(scenario.nodes), k)]


def random_anchors(scenario: Scenario, k: int, rng: np.random.Generator) -> list[int]:
    """``k`` anchors drawn uniformly."""
    return [int(i) for i in rng.choice(len(scenario.nodes), size=k, replace=False)]


def farthest_point_anchors(scenario: Scenario, k: int) -> list[int]:
    """``k`` anchors by farthest-point sampling of the targets, starting from the node
    farthest from the start."""
    xy = planned_landings(scenario)
    start = np.asarray(scenario.rover.start_xy_m)
    chosen = [int(np.argmax(np.linalg.norm(xy - start, axis=1)))]
    while len(chosen) < k:
        d = np.min(np.linalg.norm(xy[:, None] - xy[chosen][None], axis=-1), axis=1)
        chosen.append(int(np.argmax(d)))
    return chosen


# --- extra nodes -----------------------------------------------------------------------

def candidate_nodes(
    scenario: Scenario, points: int = 10, ranges_m: tuple[float, ...] = (12.0, 25.0, 37.0),
    azimuths_deg: tuple[float, ...] = (60.0, 120.0, -60.0, -120.0),
) -> list[NodePlan]:
    """Launch points evenly along the drive x targets (range, azimuth from the drive's
    heading) within the launcher's reach."""
    path = drive_polyline(scenario)
    s = (np.arange(points) + 0.5) * path.length_m / points
    pos, heading = path.at(s)
    out = []
    for si, p, h in zip(s, pos, heading, strict=True):
        for r, a in itertools.product(ranges_m, azimuths_deg):
            b = h + math.radians(a)
            xy = (round(float(p[0] + r * math.cos(b)), 3), round(float(p[1] + r * math.sin(b)), 3))
            out.append(NodePlan(launch_at_distance_m=round(float(si), 3), target_xy_m=xy))
    return out


def greedy_nodes(
    scenario: Scenario, m: int, objective: Objective, coverage: bool,
    budget_m: float | None, progress: Progress | None = None,
) -> tuple[Scenario, list[int]]:
    """Add ``m`` nodes greedily (lazy) from :func:`candidate_nodes`; returns the plan and the
    indices of the new nodes. Candidates that break a constraint are skipped."""
    cands = candidate_nodes(scenario)
    bound = {c: math.inf for c in range(len(cands))}
    current = objective(scenario)
    added: list[int] = []
    for r in range(m):
        best_c, best_val, fresh = -1, math.inf, set()
        while bound:
            c = max(bound, key=lambda j: bound[j])
            if c in fresh:
                break
            trial = scenario.model_copy(update={"nodes": [*scenario.nodes, cands[c]]})
            if plan_problems(trial, budget_m, coverage):
                del bound[c]
                continue
            val = objective(trial)
            bound[c] = current - val
            fresh.add(c)
            if val < best_val:
                best_c, best_val = c, val
            rest = [bound[j] for j in bound if j not in fresh]
            if not rest or bound[best_c] >= max(rest):
                break
        if best_c < 0:
            break
        scenario = scenario.model_copy(update={"nodes": [*scenario.nodes, cands[best_c]]})
        added.append(len(scenario.nodes) - 1)
        current = best_val
        del bound[best_c]
        if progress:
            progress("nodes", (r + 1) / m)
    return scenario, added


# --- the drive -------------------------------------------------------------------------

def strategy_drives(scenario: Scenario) -> dict[str, FloatArray]:
    """Waypoints of the thesis §5.5 strategies for this plan's node targets."""
    xy, _ = node_targets(scenario)
    if xy.shape[0] == 0:
        return {}
    start = np.asarray(scenario.rover.start_xy_m, dtype=float)
    drives = {s: plan_strategy(xy - start, s) + start for s in STRATEGIES}
    return {s: w for s, w in drives.items() if w.shape[0]}  # empty: every node seen at start


def optimize_drive(
    scenario: Scenario, objective: Objective, budget_m: float, coverage: bool, seed: int,
    max_evals: int = 120, move_targets: bool = False, progress: Progress | None = None,
    restarts: int = 1,
) -> tuple[Scenario, str]:
    """CMA-ES over the waypoints (and targets) from each of the ``restarts`` best feasible
    starts (the current drive and the §5.5 strategies), ``max_evals`` evaluations each;
    returns the best plan and the name of the start it came from."""
    scored = []
    starts = {"current": np.asarray(scenario.rover.waypoints_m, dtype=float),
              **strategy_drives(scenario)}
    for name, wps in starts.items():
        trial = with_drive(scenario, wps)
        if trial is None or plan_problems(trial, budget_m, coverage):
            continue
        scored.append((objective(trial), name, trial))
    if not scored:
        scored = [(math.inf, "current", scenario)]
    scored.sort(key=lambda t: t[0])  # stable: ties keep the order of ``starts``
    best: tuple[float, str, Scenario] = scored[0]
    chosen = scored[:max(1, restarts)]
    for r, (value0, name, base) in enumerate(chosen):
        def part(stage: str, done: float, r: int = r) -> None:
            progress(stage, (r + done) / len(chosen))

        found = _cma_search(base, value0, objective, budget_m, coverage, seed + r, max_evals,
                            move_targets, part if progress else None)
        if found is not None and objective(found) < best[0]:
            best = (objective(found), f"{name} + CMA-ES", found)
    return best[2], best[1]


def within_budget(start_xy: tuple[float, float], waypoints: FloatArray,
                  budget_m: float) -> FloatArray:
    """The waypoints shrunk about the start until the drive fits the budget (a drive scaled
    by ``f`` is ``f`` times as long; 1 cm to spare for the rounding of the plan). Near a
    drive that uses its whole budget most of CMA-ES's candidates are a little too long,
    and a flat penalty for all of them leaves the search blind: on a held-out trajectory
    plan 80 % of the candidates were, and the search stopped after 59 evaluations."""
    start = np.asarray(start_xy, dtype=float)
    length = Polyline(np.vstack([start, waypoints])).length_m
    if length <= budget_m:
        return waypoints
    return start + (waypoints - start) * (max(budget_m - 0.01, 0.0) / length)


def _cma_search(
    base: Scenario, value0: float, objective: Objective, budget_m: float, coverage: bool,
    seed: int, max_evals: int, move_targets: bool, progress: Progress | None,
) -> Scenario | None:
    """One CMA-ES run (population 8, initial step 3 m) from ``base``: its best feasible plan
    if that is better than ``value0``, else None. Candidate drives longer than the budget
    are shrunk to it (:func:`within_budget`); other infeasible candidates cost twice
    ``value0``."""
    try:
        import cma
    except ImportError:
        raise ConfigError("the drive search needs 'cma': pip install 'phalanx[plan]'") from None

    w0 = np.asarray(base.rover.waypoints_m, dtype=float)
    xy0, _ = node_targets(base)
    x0 = np.concatenate([w0.ravel(), xy0.ravel() if move_targets else []])
    penalty = 2.0 * value0 if math.isfinite(value0) else 1e3

    def decode(x: np.ndarray) -> Scenario | None:
        wps = within_budget(base.rover.start_xy_m, x[: w0.size].reshape(-1, 2), budget_m)
        targets = x[w0.size:].reshape(-1, 2) if move_targets else None
        trial = with_drive(base, wps, targets)
        if trial is None or plan_problems(trial, budget_m, coverage):
            return None
        return trial

    def cost(x: np.ndarray) -> float:
        trial = decode(x)
        return penalty if trial is None else objective(trial)

    es = cma.CMAEvolutionStrategy(x0, 3.0, {"seed": seed + 1, "maxfevals": max_evals,
                                            "verbose": -9, "popsize": 8})
    done = 0
    while not es.stop():
        xs = es.ask()
        es.tell(xs, [cost(np.asarray(x)) for x in xs])
        done += len(xs)
        if progress:
            progress("drive", min(1.0, done / max_evals))
    x_best = es.result.xbest
    trial = decode(np.asarray(x_best)) if x_best is not None else None
    return trial if trial is not None and objective(trial) < value0 else None


# --- all together ------------------------------------------------------------------------

@dataclass(frozen=True)
class Suggestion:
    """An improved plan and how it was found.

    ``scenario``: the suggested plan (world targets); ``before``, ``after``: full
    predictions; ``objective_before``, ``objective_after``: the optimized objective (m);
    ``anchors``: the nodes chosen as new anchors; ``added_nodes``: indices of new nodes;
    ``drive_start``: which drive the optimizer started from; ``evaluations``: objective
    calls; ``elapsed_s``: wall time.
    """

    scenario: Scenario
    before: Prediction
    after: Prediction
    objective_before: float
    objective_after: float
    anchors: list[int]
    added_nodes: list[int]
    drive_start: str | None
    budget_m: float | None
    evaluations: int
    elapsed_s: float
    log: list[str]


@ONE_BLAS_THREAD
def suggest(
    scenario: Scenario,
    anchors: int = 0,
    add_nodes: int = 0,
    drive: bool = False,
    budget_m: float | None = None,
    rover_weight: float = 0.0,
    coverage: bool | None = None,
    move_targets: bool = False,
    seed: int = 0,
    max_evals: int = 120,
    progress: Progress | None = None,
    restarts: int = 1,
    rounds: int = 1,
) -> Suggestion:
    """Improve a plan for one budget: drive (CMA-ES), then extra nodes, then anchors.

    Parameters
    ----------
    anchors : how many more nodes to anchorize.
    add_nodes : how many nodes to add.
    drive : optimize the waypoints (and with ``move_targets`` the launch targets).
    budget_m : longest allowed drive (default: the current drive's length).
    rover_weight : weight of the rover mean-square error in the objective.
    coverage : keep the rover always within comm range of a launched node (default: when
        the current plan does).
    seed : seeds CMA-ES (everything else is deterministic).
    max_evals : objective evaluations of each CMA-ES run of the drive search.
    restarts : CMA-ES runs per drive search, one from each of the best feasible starts
        (the current drive, the §5.5 strategies).
    rounds : drive-then-anchors rounds (each after the first searches the drive again with
        the anchors just chosen, and is kept only if the plan improves).
    """
    start = time.perf_counter()
    objective = Objective(rover_weight, None)
    plan = with_world_targets(scenario)
    free = sum(not n.anchor for n in plan.nodes)
    if add_nodes < 0 or not 0 <= anchors <= free + add_nodes:  # before any work is done
        raise ConfigError(f"--anchors {anchors} --add-nodes {add_nodes}: need 0 <= anchors <= "
                          f"{free} (the plan's nodes that are not anchors) + added nodes, and "
                          "added nodes >= 0")
    if restarts < 1 or rounds < 1:
        raise ConfigError(f"restarts = {restarts}, rounds = {rounds}: each needs to be >= 1")
    budget = drive_polyline(plan).length_m if budget_m is None else float(budget_m)
    if coverage is None:
        coverage = not plan_problems(plan, None, True)
    problems = plan_problems(plan, budget, coverage)
    if problems:
        raise ConfigError("the current plan breaks its own constraints: " + "; ".join(problems))
    log = [f"budget {budget:.1f} m, coverage {'kept' if coverage else 'not required'}"]
    value_before = objective(plan)
    base = plan

    def searched_drive(plan_in: Scenario, with_these: list[int], r: int) -> tuple[Scenario, str]:
        """The drive searched with these anchors in place (so that it is searched for the
        plan it will serve), returned with the anchors of ``base`` only (chosen afresh
        after)."""
        moved, name = optimize_drive(with_anchors(plan_in, set(with_these)), objective, budget,
                                     coverage, seed + 1000 * r, max_evals, move_targets,
                                     progress, restarts)
        return moved.model_copy(update={"nodes": [
            n.model_copy(update={"anchor": i < len(base.nodes) and base.nodes[i].anchor})
            for i, n in enumerate(moved.nodes)]}), name

    def stages(use_drive: bool) -> tuple[Scenario, list[int], list[int], str | None, list[str]]:
        """Drive, then nodes, then anchors chosen afresh; with ``rounds`` > 1 the drive is
        searched again with those anchors in place and the anchors chosen afresh again,
        while that improves the plan."""
        out, notes, start_name = base, [], None
        if use_drive:
            pre = greedy_anchors(out, min(anchors, free), objective)[0] if anchors else []
            out, start_name = searched_drive(out, pre, 0)
            notes.append(f"drive: from '{start_name}', objective {objective(out):.4f} m "
                         f"without anchors, length {drive_polyline(out).length_m:.1f} m")
        new_nodes: list[int] = []
        if add_nodes:
            out, new_nodes = greedy_nodes(out, add_nodes, objective, coverage, budget, progress)
            notes.append(f"nodes: added {new_nodes}, objective {objective(out):.4f} m")
        picked: list[int] = []
        if anchors:
            picked, val = greedy_anchors(out, anchors, objective, progress=progress)
            notes.append(f"anchors: {sorted(picked)}, objective {val:.4f} m")
        for r in range(1, rounds if use_drive else 1):
            again, name = searched_drive(out, picked, r)
            again_picked = greedy_anchors(again, anchors, objective)[0] if anchors else []
            val = objective(with_anchors(again, set(again_picked)))
            if val >= objective(with_anchors(out, set(picked))):
                break
            out, picked, start_name = again, again_picked, f"{start_name}; round {r + 1}: {name}"
            notes.append(f"round {r + 1}: drive from '{name}', anchors {sorted(picked)}, "
                         f"objective {val:.4f} m, length {drive_polyline(out).length_m:.1f} m")
        return with_anchors(out, set(picked)), picked, new_nodes, start_name, notes

    plan, chosen, added, drive_start, notes = stages(False)
    if drive:  # keep the drive change only if the whole plan is better for it
        moved = stages(True)
        if objective(moved[0]) < objective(plan):
            plan, chosen, added, drive_start, notes = moved
        else:
            notes = [*moved[4], "drive change rejected: the current drive with its own "
                     "nodes and anchors is better", *notes]
    log += notes
    plan = plan.model_copy(update={"name": f"{scenario.name}-suggested",
                                   "description": f"suggested by phalanx plan suggest from "
                                                  f"'{scenario.name}'"})
    return Suggestion(
        scenario=plan,
        before=predict(scenario, seed=seed),
        after=predict(plan, seed=seed),
        objective_before=value_before,
        objective_after=objective(plan),
        anchors=sorted(chosen),
        added_nodes=added,
        drive_start=drive_start,
        budget_m=budget,
        evaluations=objective.evaluations,
        elapsed_s=time.perf_counter() - start,
        log=log,
    )
