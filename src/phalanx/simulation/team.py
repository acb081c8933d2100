"""A team of rovers sharing one node network (``[[rovers]]`` scenarios): truth, the team's
event stream, the joint estimate and per-rover metrics.

Each rover drives its own plan (:func:`~phalanx.scenario.plan.plan_drive`) with its own
truth noise, from the same motion model as a single rover
(:func:`~phalanx.simulation.truth._true_poses`), and launches its own nodes (the launch
model of :mod:`phalanx.models.deployment`). Time runs in ticks of the common ``dt_s``; at
tick ``k`` every rover still driving moves once, rover by rover (one step each in the
stream), then everybody ranges: rovers to nodes and nodes to nodes within
``ranging.comm_range_m`` (std ``noise.sigma_range_m``), rovers to rovers within
``team.rover_comm_range_m`` (std ``team.sigma_rover_range_m``) when
``team.rover_to_rover``. A node becomes an anchor when any rover first comes within
``anchoring.within_m``. Node ids run rover by rover in scenario order.

Start poses: ``team.start = "known"`` tells the estimator every true start pose;
``"prior"`` draws rovers 1.. true starts around their planned ones (std
``team.sigma_start_xy_m``, ``team.sigma_start_heading_deg``) and tells the estimator the
planned ones with that covariance (rover 0 fixes the frame).

Every random draw comes from the one generator, in a fixed order: start offsets, each
rover's motion (as a single rover's), launches, anchor fixes, range noise, dropouts,
outliers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from phalanx.errors import solver_errors
from phalanx.estimators import EstimatorOutput, EstimatorSetup, make_estimator_for
from phalanx.events import ROVER, EventStream, NodeAnchorized, rover_member
from phalanx.metrics.consistency import nees, pose_error
from phalanx.models.deployment import launch_sigmas
from phalanx.models.noise import filter_sigmas, gyro_state_sigmas
from phalanx.models.terrain import Terrain
from phalanx.scenario.model import Scenario
from phalanx.scenario.plan import DrivePlan, launch_steps, launch_targets, plan_drive
from phalanx.simulation.run import (
    RunMetrics,
    SeedLike,
    config_hash,
    estimator_seed,
    make_rng,
    map_setup,
    package_version,
)
from phalanx.simulation.terrain import check_on_map, land, scenario_terrain
from phalanx.simulation.truth import (
    _antennas,
    _deployment,
    _true_poses,
    ground_speed,
    sparse_ranges,
)
from phalanx.types import BoolArray, FloatArray, IntArray


@dataclass(frozen=True)
class TeamTruth:
    """What really happened to a team (world frame, metres, radians, seconds).

    ``team_poses`` (S+1, R, 3): every rover's true pose after each team step (held between
    its own steps); ``planned`` (S+1, R, 3) the same for the commanded drives (dead
    reckoning); ``rover_steps[r]`` the team steps of rover ``r``'s own poses; ``node_xy``
    (N, 2) landing points; ``node_rover`` (N,) the rover that launched each;
    ``anchor_steps`` (N,) team step of anchorization (-1: never); ``start_poses`` (R, 3)
    true starts. On terrain: the map, every rover's ground height ``rover_z_m`` (S+1, R)
    under ``team_poses`` and each node's ``node_z_m`` (N,) (``None``: flat).
    """

    times_s: FloatArray
    team_poses: FloatArray
    planned: FloatArray
    rover_steps: tuple[IntArray, ...]
    node_xy: FloatArray
    node_rover: IntArray
    anchor_steps: IntArray
    start_poses: FloatArray
    terrain: Terrain | None = None
    rover_z_m: FloatArray | None = None
    node_z_m: FloatArray | None = None

    @property
    def n_rovers(self) -> int:
        return int(self.team_poses.shape[1])

    @property
    def anchorized(self) -> BoolArray:
        return self.anchor_steps >= 0

    def rover_poses(self, rover: int) -> FloatArray:
        """(K_r+1, 3) rover ``rover``'s true poses at its own steps."""
        return self.team_poses[self.rover_steps[rover], rover]


@dataclass(frozen=True)
class TeamMetrics:
    """Per rover and pooled errors of a team run (metres); NEES of each rover's pose
    (3 dof, mean over its poses) and of the final map of non-anchor nodes. The position
    errors are horizontal; on terrain ``rover_rmse_3d_m``, ``pooled_rover_rmse_3d_m`` and
    ``node_rmse_3d_m`` add the error of the estimated heights (the map's under the
    estimated positions, or a node's height state), as for one rover
    (:class:`~phalanx.metrics.run.RunMetrics`); ``None`` when flat."""

    rover_rmse_m: tuple[float, ...]
    dead_reckoning_rmse_m: tuple[float, ...]
    rover_nees_mean: tuple[float, ...]
    pooled_rover_rmse_m: float
    node_rmse_m: float
    map_nees: float
    map_nees_dof: int
    n_ranges_used: int
    n_ranges_rejected: int
    n_rover_ranges: int
    rover_rmse_3d_m: tuple[float, ...] | None = None
    pooled_rover_rmse_3d_m: float | None = None
    node_rmse_3d_m: float | None = None

    def as_dict(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {
            "pooled_rover_rmse_m": self.pooled_rover_rmse_m, "node_rmse_m": self.node_rmse_m,
            "map_nees": self.map_nees, "map_nees_dof": self.map_nees_dof,
            "n_ranges_used": self.n_ranges_used, "n_ranges_rejected": self.n_ranges_rejected,
            "n_rover_ranges": self.n_rover_ranges}
        for r, (e, d, n) in enumerate(zip(self.rover_rmse_m, self.dead_reckoning_rmse_m,
                                          self.rover_nees_mean, strict=True)):
            out |= {f"rover{r}_rmse_m": e, f"rover{r}_dead_reckoning_rmse_m": d,
                    f"rover{r}_nees_mean": n}
        if self.rover_rmse_3d_m is not None:
            out |= {f"rover{r}_rmse_3d_m": e for r, e in enumerate(self.rover_rmse_3d_m)}
            out["pooled_rover_rmse_3d_m"] = _or_nan(self.pooled_rover_rmse_3d_m)
            out["node_rmse_3d_m"] = _or_nan(self.node_rmse_3d_m)
        return out


@dataclass(frozen=True)
class TeamSimulationResult:
    """One team simulation: truth, stream, joint estimate, metrics."""

    scenario: Scenario
    seed: int | None
    truth: TeamTruth
    stream: EventStream
    output: EstimatorOutput
    metrics: TeamMetrics
    estimator: str
    wall_time_s: float
    config_hash: str
    version: str

    def run_metrics(self) -> RunMetrics:
        """The team's metrics in the single-rover table form of the studies: rover RMSE,
        dead reckoning and NEES pooled over the rovers' poses (NEES: mean of the rovers'
        means); the geometry metrics of one drive do not apply (NaN, 0)."""
        m, truth = self.metrics, self.truth
        nis_dof = float(self.output.nis_dof.sum())
        return RunMetrics(
            rover_rmse_m=m.pooled_rover_rmse_m, node_rmse_m=m.node_rmse_m,
            rover_max_error_m=math.nan, node_max_error_m=math.nan,
            dead_reckoning_rmse_m=float(np.sqrt(np.mean(np.square(m.dead_reckoning_rmse_m)))),
            rover_nees_mean=float(np.mean(m.rover_nees_mean)), map_nees=m.map_nees,
            map_nees_dof=m.map_nees_dof,
            nis_per_dof=float(self.output.nis.sum()) / nis_dof if nis_dof else math.nan,
            n_nodes=int(truth.node_xy.shape[0]), n_anchors=int(truth.anchorized.sum()),
            n_ranges_used=m.n_ranges_used, n_ranges_rejected=m.n_ranges_rejected,
            collinearity=math.nan, mean_momentary_collinearity=math.nan,
            n_articulation_points=0,
        )

    def summary(self) -> dict[str, object]:
        return {"scenario": self.scenario.name, "estimator": self.estimator,
                "seed": self.seed, "n_rovers": self.truth.n_rovers, **self.metrics.as_dict(),
                "wall_time_s": self.wall_time_s, "config_hash": self.config_hash,
                "version": self.version}


def _tick_schedule(plans: list[DrivePlan]) -> tuple[IntArray, IntArray, list[IntArray]]:
    """Team steps: at tick ``k`` (1..) every rover with ``k <= K_r`` moves, in rover order.
    Returns the rover of each step (S,), its tick (S,) and, per rover, the team step of
    each of its own steps (K_r+1,; own step 0 is team step 0)."""
    rover_of, tick_of = [], []
    own = [[0] for _ in plans]
    for k in range(1, max(p.n_steps for p in plans) + 1):
        for r, p in enumerate(plans):
            if k <= p.n_steps:
                rover_of.append(r)
                tick_of.append(k)
                own[r].append(len(rover_of))
    return (np.array(rover_of, dtype=np.int64), np.array(tick_of, dtype=np.int64),
            [np.array(o, dtype=np.int64) for o in own])


def _held(per_rover: list[FloatArray], own_steps: list[IntArray], n_steps: int) -> FloatArray:
    """(S+1, R, 3): each rover's pose at every team step, held between its own steps."""
    idx = [np.searchsorted(s, np.arange(n_steps + 1), side="right") - 1 for s in own_steps]
    return np.stack([p[i] for p, i in zip(per_rover, idx, strict=True)], axis=1)


def _team_ranges(
    scenario: Scenario, held: FloatArray, tick_end: IntArray, node_xy: FloatArray,
    node_step: IntArray, rng: np.random.Generator, terrain: Terrain | None = None,
    heights: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[IntArray, IntArray, IntArray, FloatArray, FloatArray]:
    """Every range of the run (step, member, other, value, sigma), in stream order: the
    single rover's sparse builder (:func:`phalanx.simulation.truth.sparse_ranges`) with
    every rover at each tick's end, the nodes in launch order, and the rover-to-rover
    links (``team.rover_comm_range_m``, ``team.sigma_rover_range_m``) when
    ``team.rover_to_rover``.

    On ``terrain`` (with the ground ``heights`` under every rover per team step (S+1, R)
    and under each node (N,)) the ranges are 3-D between antennas ``antenna_height_m``
    above the ground, and a link whose line of sight the ground blocks (rover-node,
    node-node and rover-rover alike) is dropped or NLOS (``terrain.blocked``), as for one
    rover: the NLOS excess is drawn last. The per-radio bias and scale errors are drawn
    only when set (the team's draws before they existed stay as they were)."""
    noise, ranging, team, config = scenario.noise, scenario.ranging, scenario.team, \
        scenario.terrain
    n_rov = held.shape[1]
    node_order = np.argsort(node_step, kind="stable")
    members = np.concatenate([[rover_member(r) for r in range(n_rov)], node_order])
    steps = tick_end[ranging.every_n_steps - 1 :: ranging.every_n_steps]
    lift = config.antenna_height_m if config is not None else 0.0
    rover_z, node_z = heights if heights is not None else (None, None)
    rovers = _antennas(held[steps, :, :2], None if rover_z is None else rover_z[steps], lift)
    nodes = _antennas(node_xy[node_order], None if node_z is None else node_z[node_order],
                      lift)
    first = np.searchsorted(steps, node_step[node_order])  # first ranging step with the node
    rover_link = (team.rover_comm_range_m, team.sigma_rover_range_m) if team.rover_to_rover \
        else None
    radios = noise.sigma_radio_bias_m > 0.0 or noise.sigma_radio_scale > 0.0
    s_idx, a_idx, b_idx, value, sigma = sparse_ranges(
        scenario, rovers, nodes, first, rng, terrain, rover_link, radios)
    return steps[s_idx], members[a_idx], members[b_idx], value, sigma


def simulate_team_truth(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[TeamTruth, EventStream, FloatArray]:
    """Draw a team's truth and its event stream; also returns the start poses the
    estimator is told (R, 3)."""
    team = scenario.team_rovers
    singles = [scenario.solo(r) for r in range(len(team))]
    plans = [plan_drive(s.rover) for s in singles]  # type: ignore[arg-type]
    dt = plans[0].dt_s
    planned_start = np.array([p.poses[0] for p in plans])
    terrain = scenario_terrain(scenario, rng)  # a spawned child: no draw of the run's own
    start = planned_start.copy()
    if scenario.team.start == "prior":
        sig = np.array([scenario.team.sigma_start_xy_m] * 2
                       + [math.radians(scenario.team.sigma_start_heading_deg)])
        start[1:] += rng.normal(0.0, 1.0, (len(team) - 1, 3)) * sig
    true_poses, planned, speeds = [], [], []
    for r, (s, p, x0) in enumerate(zip(singles, plans, start, strict=True)):
        shifted = replace(p, poses=p.poses - p.poses[0] + x0) if scenario.team.start == \
            "prior" else p
        speed = p.speed_mps
        if terrain is not None:  # along-ground odometry that drives the planned path
            check_on_map(terrain, p.poses[:, :2], f"planned drive of rovers[{r}]", scenario)
            speed = ground_speed(p, terrain)
        poses, _, _ = _true_poses(s, shifted, rng, terrain, speed)
        true_poses.append(poses)
        planned.append(p.poses)
        speeds.append(speed)
    rover_of, tick_of, own_steps = _tick_schedule(plans)
    n_steps = rover_of.shape[0]
    held = _held(true_poses, own_steps, n_steps)
    # launches: rover r's node at its own step -> the team step of that own step
    node_xy, node_step, node_rover, launches = [], [], [], []
    node = 0
    for r, (s, p) in enumerate(zip(singles, plans, strict=True)):
        own = launch_steps(s, p)
        targets = launch_targets(s, p, own)
        noise = s.noise
        std = rng.standard_normal((own.shape[0], 2))
        for i in range(own.shape[0]):
            rho_t, beta_t = targets[i]
            s_rho, s_beta = launch_sigmas(rho_t, noise.sigma_launch_range_fraction,
                                          math.radians(noise.sigma_launch_azimuth_deg))
            rho = max(0.0, rho_t + s_rho * std[i, 0])
            node_xy.append(land(true_poses[r][own[i]], rho, beta_t + s_beta * std[i, 1],
                                terrain, scenario.terrain))
            step = int(own_steps[r][own[i]])
            node_step.append(step)
            node_rover.append(r)
            launches.append(replace(_deployment(s.nodes[i].blind, float(own[i] * dt), node,
                                                rho_t, beta_t, s_rho, s_beta), rover=r))
            node += 1
    xy = np.array(node_xy).reshape(-1, 2)
    n_step = np.array(node_step, dtype=np.int64)
    times = np.concatenate([[0.0], tick_of * dt])
    # the last team step of each tick: where the tick's ranges and anchorizations happen
    tick_end = (np.flatnonzero(np.diff(np.concatenate([tick_of, [tick_of[-1] + 1]])) != 0)
                + 1).astype(np.int64)
    # anchors: when any rover first comes within reach after the launch (tick ends)
    plans_nodes = scenario.all_nodes
    anchor_steps = np.full(len(plans_nodes), -1, dtype=np.int64)
    anchor_rover = np.zeros(len(plans_nodes), dtype=np.int64)
    for i, plan in enumerate(plans_nodes):
        if not plan.anchor:
            continue
        ends = tick_end[tick_end >= n_step[i]]
        if plan.anchor_at_s is not None:
            k = min(len(tick_end), max(1, round(plan.anchor_at_s / dt)))
            anchor_steps[i] = max(int(n_step[i]), int(tick_end[k - 1]))
            continue
        d = np.linalg.norm(held[ends, :, :2] - xy[i], axis=-1)
        near = np.argwhere(d <= scenario.anchoring.within_m)
        if near.size:
            anchor_steps[i] = int(ends[near[0, 0]])
            anchor_rover[i] = int(near[0, 1])
    anchor_noise = rng.normal(0.0, scenario.noise.sigma_anchor_m, (len(plans_nodes), 2))
    order = [i for i in np.argsort(anchor_steps, kind="stable") if anchor_steps[i] >= 0]
    anchors = tuple(NodeAnchorized(float(times[anchor_steps[i]]), int(i),
                                   xy[i] + anchor_noise[i], scenario.noise.sigma_anchor_m,
                                   int(anchor_rover[i])) for i in order)
    heights = None
    if terrain is not None:
        heights = (terrain.height(held[:, :, :2]), terrain.height(xy))
    r_step, r_member, r_other, r_value, r_sigma = _team_ranges(
        scenario, held, tick_end, xy, n_step, rng, terrain, heights)
    cmd = [np.column_stack([v, p.turn_rate_radps]) for v, p in zip(speeds, plans, strict=True)]
    own_index = np.zeros(n_steps, dtype=np.int64)
    for r in range(len(team)):
        own_index[own_steps[r][1:] - 1] = np.arange(own_steps[r].shape[0] - 1)
    commands = np.array([cmd[r][k] for r, k in zip(rover_of, own_index, strict=True)])
    odometry = np.column_stack([times[1:], np.full(n_steps, dt), commands.reshape(-1, 2)])
    dep_order = np.argsort(n_step, kind="stable")
    stream = EventStream(
        odometry=odometry, t0_s=0.0, range_step=r_step, range_member=r_member,
        range_other=r_other, range_t_s=times[r_step], range_m=r_value,
        sigma_range_m=scenario.noise.sigma_range_m,
        deployments=tuple(launches[i] for i in dep_order),
        deployment_steps=tuple(int(n_step[i]) for i in dep_order),
        anchorizations=anchors, anchorization_steps=tuple(int(anchor_steps[i]) for i in order),
        odometry_rover=rover_of, n_rovers=len(team),
        range_sigma_m=None if np.all(r_sigma == scenario.noise.sigma_range_m) else r_sigma,
    )
    truth = TeamTruth(
        times_s=times, team_poses=held, planned=_held(planned, own_steps, n_steps),
        rover_steps=tuple(own_steps), node_xy=xy, node_rover=np.array(node_rover, np.int64),
        anchor_steps=anchor_steps, start_poses=start, terrain=terrain,
        rover_z_m=None if heights is None else heights[0],
        node_z_m=None if heights is None else heights[1],
    )
    return truth, stream, planned_start


def team_setup(scenario: Scenario, truth: TeamTruth, told_start: FloatArray,
               seed: int | None = None) -> EstimatorSetup:
    """What a team estimator is told: the start poses (true or planned with the prior
    covariance), each rover's matched noise sigmas (:func:`filter_sigmas`) and, on
    terrain, the map the run happened on (:func:`~phalanx.simulation.run.map_setup`);
    ``seed`` (:func:`~phalanx.simulation.run.estimator_seed`) seeds its generator, as
    :func:`~phalanx.simulation.run.estimator_setup` does for one rover (``None``: a fixed
    one)."""
    est = scenario.estimator
    sigmas = []
    for r, rover in enumerate(scenario.team_rovers):
        k = truth.rover_steps[r].shape[0] - 1
        sigmas.append(filter_sigmas(rover.noise or scenario.noise, est, k, rover.dt_s,
                                    rover.speed_mps))
    n = len(sigmas)
    cov = np.zeros((3 * n, 3 * n))
    if scenario.team.start == "prior":
        block = np.diag([scenario.team.sigma_start_xy_m**2] * 2
                        + [math.radians(scenario.team.sigma_start_heading_deg) ** 2])
        cov[3:, 3:] = np.kron(np.eye(n - 1), block)
        start = told_start
    else:
        start = truth.start_poses
    dt = scenario.team_rovers[0].dt_s
    white, bias, walk = gyro_state_sigmas(scenario.noise, dt)
    return EstimatorSetup(
        initial_pose=start.copy(), initial_cov=cov, sigma_speed_mps=sigmas[0][0],
        sigma_turn_rate_radps=sigmas[0][1], sigma_odometry_scale=scenario.noise.
        sigma_odometry_scale, odometry_scale=est.odometry_scale, augmentation=est.augmentation,
        options=dict(est.options), sigma_gyro_white_radps=white, sigma_gyro_bias_radps=bias,
        sigma_gyro_bias_walk_radps=walk, rover_sigmas=tuple(sigmas),
        rng=None if seed is None else np.random.default_rng(seed),
        **map_setup(scenario, truth.terrain),
    )


def rover_alone(stream: EventStream, setup: EstimatorSetup, rover: int
                ) -> tuple[EventStream, EstimatorSetup]:
    """Rover ``rover`` of a team on its own data only, as a one-rover run: its odometry, the
    nodes it launched, its ranges to them and theirs among each other, the anchor fixes it
    made of them; its own start and covariance block, its own odometry sigmas. Steps are
    its own (step ``j`` is its ``j``-th pose, ``TeamTruth.rover_steps[rover][j]`` in the
    team); a range at a team step between two of its own steps belongs to the earlier."""
    steps = stream.rover_steps(rover)
    member = rover_member(rover)
    mine = {d.node for d in stream.deployments if d.rover == rover}

    def own_step(team_step: Any) -> Any:
        return np.searchsorted(steps, team_step, side="right") - 1

    def kept(members: IntArray) -> BoolArray:
        return (members == member) | np.isin(members, list(mine))

    keep = kept(stream.range_member) & kept(stream.range_other)
    deps = [(d, k) for d, k in zip(stream.deployments, stream.deployment_steps, strict=True)
            if d.node in mine]
    anchors = [(a, k) for a, k in zip(stream.anchorizations, stream.anchorization_steps,
                                      strict=True) if a.node in mine and a.rover == rover]
    alone = EventStream(
        odometry=stream.odometry[stream.odometry_rover == rover], t0_s=stream.t0_s,
        range_step=own_step(stream.range_step[keep]).astype(np.int64),
        range_member=np.where(stream.range_member[keep] == member, ROVER,
                              stream.range_member[keep]),
        range_other=np.where(stream.range_other[keep] == member, ROVER,
                             stream.range_other[keep]),
        range_t_s=stream.range_t_s[keep], range_m=stream.range_m[keep],
        sigma_range_m=stream.sigma_range_m,
        deployments=tuple(replace(d, rover=0) for d, _ in deps),
        deployment_steps=tuple(int(own_step(k)) for _, k in deps),
        anchorizations=tuple(replace(a, rover=0) for a, _ in anchors),
        anchorization_steps=tuple(int(own_step(k)) for _, k in anchors),
        range_sigma_m=None if stream.range_sigma_m is None else stream.range_sigma_m[keep],
    )
    cols = slice(3 * rover, 3 * rover + 3)
    sigma_v, sigma_w = setup.odometry_sigmas(rover)
    one = replace(setup, initial_pose=setup.start_poses()[rover].copy(),
                  initial_cov=np.asarray(setup.initial_cov, dtype=float)[cols, cols].copy(),
                  sigma_speed_mps=sigma_v, sigma_turn_rate_radps=sigma_w, rover_sigmas=())
    return alone, one


def alone_rover_rmse(truth: TeamTruth, stream: EventStream, setup: EstimatorSetup,
                     estimator: str) -> tuple[float, ...]:
    """Each rover's path RMSE (m) over its own poses when it runs alone
    (:func:`rover_alone`), for comparison with the joint estimate."""
    out = []
    for r in range(truth.n_rovers):
        alone, one = rover_alone(stream, setup, r)
        with solver_errors(f"estimator '{estimator}' on rover {r} alone"):
            pose = make_estimator_for(estimator, one, alone).run(alone).rover_pose
        true = truth.team_poses[truth.rover_steps[r], r]
        out.append(_rmse(np.linalg.norm(pose[:, :2] - true[:, :2], axis=1)))
    return tuple(out)


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else value


def _rmse(err: FloatArray) -> float:
    return float(np.sqrt(np.mean(err**2))) if err.size else math.nan


def team_metrics(truth: TeamTruth, output: EstimatorOutput) -> TeamMetrics:
    """Per rover and pooled errors and NEES of a team run."""
    errs, drs, nees_r, errs_3d = [], [], [], []
    for r in range(truth.n_rovers):
        steps = truth.rover_steps[r]
        pose, cov = output.rover_track(r)
        true = truth.team_poses[steps, r]
        errs.append(np.linalg.norm(pose[steps, :2] - true[:, :2], axis=1))
        if truth.terrain is not None and truth.rover_z_m is not None:
            dz = truth.terrain.height(pose[steps, :2]) - truth.rover_z_m[steps, r]
            errs_3d.append(np.hypot(errs[-1], dz))
        drs.append(np.linalg.norm(truth.planned[steps, r, :2] - true[:, :2], axis=1))
        n = nees(pose_error(true[1:], pose[steps[1:]]), cov[steps[1:]])
        nees_r.append(float(np.mean(n)) if np.size(n) else math.nan)
    est = np.full_like(truth.node_xy, np.nan)
    order = np.array(output.final.node_ids, dtype=np.int64)
    if order.size:
        est[order] = output.final.node_xy
    scored = ~truth.anchorized
    node_err = np.linalg.norm(est - truth.node_xy, axis=1)[scored]
    map_nees, dof = math.nan, 0
    pick = np.flatnonzero(scored[order]) if order.size else np.zeros(0, np.int64)
    if pick.size:
        cols = np.stack([2 * pick, 2 * pick + 1], axis=1).ravel()
        err = (output.final.node_xy[pick] - truth.node_xy[order[pick]]).ravel()
        map_nees = float(nees(err, output.final.map_cov[np.ix_(cols, cols)]))
        dof = int(cols.size)
    node_3d = None
    if errs_3d and truth.node_z_m is not None and output.final.node_z_m is not None:
        est_z = np.full(truth.node_z_m.shape, np.nan)
        if order.size:
            est_z[order] = output.final.node_z_m
        node_3d = _rmse(np.hypot(np.linalg.norm(est - truth.node_xy, axis=1),
                                 est_z - truth.node_z_m)[scored])
    return TeamMetrics(
        rover_rmse_3d_m=tuple(_rmse(e) for e in errs_3d) if errs_3d else None,
        pooled_rover_rmse_3d_m=_rmse(np.concatenate(errs_3d)) if errs_3d else None,
        node_rmse_3d_m=node_3d,
        rover_rmse_m=tuple(_rmse(e) for e in errs),
        dead_reckoning_rmse_m=tuple(_rmse(d) for d in drs),
        rover_nees_mean=tuple(nees_r), pooled_rover_rmse_m=_rmse(np.concatenate(errs)),
        node_rmse_m=_rmse(node_err), map_nees=map_nees, map_nees_dof=dof,
        n_ranges_used=output.n_ranges_used, n_ranges_rejected=output.n_ranges_rejected,
        n_rover_ranges=0,
    )


def lane_team(n_rovers: int, poses: int, n_nodes: int = 12) -> Scenario:
    """A long team run (the smoothers' benchmark): ``n_rovers`` rovers, each ``poses``
    steps (1 s, 0.2 m/s) back and forth along its own east-west lane of a 60 m x 40 m area,
    sharing ``n_nodes`` nodes launched along the first leg (node 0 an anchor), ranging each
    other within the default 30 m.

    Each node is launched half a lane spacing to the side, so it lands between two lanes.
    (Launched 10 m aside, as the benchmark first did, a node of a 4-rover team landed on
    the neighbouring lane just where that rover was passing: a rover within its launch
    error (1 m) of an uncertain node, where a linearized range fails, and the joint EKF
    and iSAM2 diverged on that run.)"""
    length, width, speed = 60.0, 40.0, 0.2
    legs = max(1, round(poses * speed / length))
    aside = 0.5 * width / n_rovers
    share = [n_nodes // n_rovers + (r < n_nodes % n_rovers) for r in range(n_rovers)]
    rovers, node = [], 0
    for r in range(n_rovers):
        y = width * (r + 0.5) / n_rovers
        nodes = []
        for j in range(share[r]):
            nodes.append({"launch_at_distance_m": length * (j + 0.5) / share[r],
                          "range_m": aside, "azimuth_deg": 90.0 if j % 2 else -90.0,
                          "anchor": node == 0})
            node += 1
        rovers.append({"start_xy_m": (0.0, y), "speed_mps": speed, "dt_s": 1.0,
                       "waypoints_m": [(length if i % 2 == 0 else 0.0, y) for i in range(legs)],
                       "nodes": nodes})
    return Scenario.model_validate({"name": f"lane_team_{n_rovers}x{poses}", "rovers": rovers})


def simulate_team(
    scenario: Scenario, seed: SeedLike = 0, estimator: str | None = None,
) -> TeamSimulationResult:
    """Simulate one run of a team scenario and estimate it jointly (see the module doc)."""
    name = estimator or scenario.estimator.name
    start = time.perf_counter()
    rng = make_rng(seed)
    truth, stream, told = simulate_team_truth(scenario, rng)
    setup = team_setup(scenario, truth, told, estimator_seed(rng))
    with solver_errors(f"estimator '{name}' on scenario '{scenario.name}'"):
        output = make_estimator_for(name, setup, stream).run(stream)
    metrics = replace(team_metrics(truth, output), n_rover_ranges=int(np.sum(
        (stream.range_member < 0) & (stream.range_other < 0))))
    return TeamSimulationResult(
        scenario=scenario, seed=seed if isinstance(seed, int) else None, truth=truth,
        stream=stream, output=output, metrics=metrics, estimator=name,
        wall_time_s=time.perf_counter() - start, config_hash=config_hash(scenario),
        version=package_version(),
    )
