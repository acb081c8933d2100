"""Ground truth of one run and the measurements it produces (SPEC.md, thesis §3.1).

Every random draw comes from the one ``numpy.random.Generator`` passed in, in a fixed order:
odometry scale, speed noise, gyro bias and white noise, launch landings, anchor fixes, radio
bias/scale, range noise, dropouts, outliers (and on terrain, last, the NLOS excess; a
synthetic terrain comes from a spawned child generator, not from this stream).
Vectorized over the whole drive.

On terrain (``[terrain]``, docs/terrain.md) the rover follows its planned horizontal path
with along-ground odometry, nodes land on the surface, ranges are 3-D between antennas and
the ground blocks links; without it every draw and number is the flat code path's.
"""

from __future__ import annotations

import math

import numpy as np

from phalanx.core.truth import GroundTruth
from phalanx.events import ROVER, Deployment, EventStream, NodeAnchorized, NodeLaunched, NodePrior
from phalanx.models.deployment import launch_sigmas
from phalanx.models.motion import ground_cos_pitch, integrate_ground_poses, integrate_poses
from phalanx.models.noise import SECONDS_PER_HOUR, gyro_drift_radps, gyro_white_rad_per_sqrt_s
from phalanx.models.ranging import range_between
from phalanx.models.terrain import Terrain
from phalanx.scenario.model import Scenario
from phalanx.scenario.plan import DrivePlan, launch_steps, launch_targets, plan_drive
from phalanx.simulation.terrain import check_on_map, land, scenario_terrain
from phalanx.types import BoolArray, FloatArray, IntArray

__all__ = ["GroundTruth", "simulate_truth", "sparse_ranges"]


def _true_poses(
    scenario: Scenario, plan: DrivePlan, rng: np.random.Generator,
    terrain: Terrain | None = None, odometry_speed_mps: FloatArray | None = None,
) -> tuple[FloatArray, float, FloatArray]:
    """True poses, odometry scale and gyro bias. On ``terrain`` the wheels turn at the
    along-ground ``odometry_speed_mps`` and the rover moves by the terrain-aware step."""
    noise = scenario.noise
    k = plan.n_steps
    dt = plan.dt_s
    commanded = plan.speed_mps if odometry_speed_mps is None else odometry_speed_mps
    scale = float(rng.normal(1.0, noise.sigma_odometry_scale))
    speed = scale * commanded + rng.normal(0.0, noise.sigma_speed_mps, k)
    # Both gyro readings draw the same numbers (the bias terms scaled by 0 under
    # heading_walk), so a seed gives the same launches and range noise under either.
    drift = gyro_drift_radps(noise)
    initial_bias = rng.normal(0.0, drift)
    walk = rng.normal(0.0, drift * math.sqrt(dt / SECONDS_PER_HOUR), k)
    bias = initial_bias + np.cumsum(walk) - walk
    white = rng.normal(0.0, gyro_white_rad_per_sqrt_s(noise) / math.sqrt(dt), k)
    turn = plan.turn_rate_radps + bias + white
    if terrain is not None:
        return integrate_ground_poses(plan.poses[0], speed, turn, np.full(k, dt), terrain), \
            scale, bias
    poses = integrate_poses(plan.poses[0], speed, turn, np.full(k, dt))
    return poses, scale, bias


def _landings(
    scenario: Scenario,
    plan: DrivePlan,
    rover_poses: FloatArray,
    steps: IntArray,
    targets: FloatArray,
    rng: np.random.Generator,
    terrain: Terrain | None = None,
) -> tuple[FloatArray, list[Deployment]]:
    noise = scenario.noise
    n = scenario.n_nodes
    std_normal = rng.standard_normal((n, 2))
    node_xy = np.zeros((n, 2))
    events = []
    for i in range(n):
        rho_t, beta_t = targets[i]
        sigma_rho, sigma_beta = launch_sigmas(
            rho_t, noise.sigma_launch_range_fraction, math.radians(noise.sigma_launch_azimuth_deg)
        )
        rho = max(0.0, rho_t + sigma_rho * std_normal[i, 0])
        beta = beta_t + sigma_beta * std_normal[i, 1]
        node_xy[i] = land(rover_poses[steps[i]], rho, beta, terrain, scenario.terrain)
        t = float(steps[i] * plan.dt_s)
        events.append(_deployment(scenario.nodes[i].blind, t, i, rho_t, beta_t, sigma_rho,
                                  sigma_beta))
    return node_xy, events


def _deployment(
    blind: str, t: float, node: int, rho_t: float, beta_t: float, sigma_rho: float,
    sigma_beta: float,
) -> Deployment:
    """What the estimator is told of a launch: the targets, or for a blind drop only the
    launch range ('range_only') or nothing ('unknown'). The landing is drawn the same way
    either way, so blind drops do not change any other draw of the run."""
    if blind == "none":
        return NodeLaunched(t, node, float(rho_t), float(beta_t), sigma_rho, sigma_beta)
    if blind == "range_only":
        return NodePrior(t, node, None, None, float(rho_t), sigma_rho)
    return NodePrior(t, node, None, None)


def _anchor_steps(
    scenario: Scenario, rover_poses: FloatArray, node_xy: FloatArray, steps: IntArray, dt: float
) -> IntArray:
    k_max = rover_poses.shape[0] - 1
    out = np.full(scenario.n_nodes, -1, dtype=np.int64)
    for i, node in enumerate(scenario.nodes):
        if not node.anchor:
            continue
        if node.anchor_at_s is not None:
            out[i] = max(int(steps[i]), min(k_max, round(node.anchor_at_s / dt)))
            continue
        dist = np.linalg.norm(rover_poses[steps[i] :, :2] - node_xy[i], axis=1)
        near = np.flatnonzero(dist <= scenario.anchoring.within_m)
        if near.size:
            out[i] = int(steps[i] + near[0])
    return out


def _member_order(steps: IntArray) -> IntArray:
    """Member ids in ranging order: rover, then nodes by launch step (stable)."""
    return np.concatenate([[ROVER], np.argsort(steps, kind="stable")]).astype(np.int64)


def ranging_pairs(policy: str, n_members: int, n_rovers: int) -> np.ndarray:
    """(m, m) bool: which ordered member pairs ``(a, b)`` range under the pairs ``policy``.

    Members are ordered rovers first, then nodes. ``"all"``: every ordered pair of distinct
    members; ``"once"``: each unordered pair once (``a < b``); ``"rover"``: rover to node, and
    rover to rover once.
    """
    idx = np.arange(n_members)
    if policy == "all":
        return idx[:, None] != idx[None, :]
    if policy == "once":
        return idx[:, None] < idx[None, :]
    is_rover = idx < n_rovers
    both = is_rover[:, None] & is_rover[None, :]
    return (is_rover[:, None] & ~is_rover[None, :]) | (both & (idx[:, None] < idx[None, :]))


def _antennas(
    truth_xy: FloatArray, ground_z: FloatArray | None, lift_m: float
) -> FloatArray:
    """Antenna positions: the horizontal points (..., 2) on flat ground, or (..., 3) with
    ``z`` = ground height + ``lift_m`` on terrain."""
    if ground_z is None:
        return truth_xy
    return np.concatenate([truth_xy, (ground_z + lift_m)[..., None]], axis=-1)


def _node_pairs_seen(
    terrain: Terrain, nodes: FloatArray, wanted: BoolArray, clearance_m: float
) -> BoolArray:
    """(n, n) symmetric line of sight between the nodes (static), tested once for each
    unordered pair that ``wanted`` (n, n) asks in either order; True elsewhere."""
    n = nodes.shape[0]
    ia, ib = np.triu_indices(n, 1)
    ask = wanted[ia, ib] | wanted[ib, ia]
    seen = np.ones((n, n), dtype=bool)
    seen[ia[ask], ib[ask]] = terrain.line_of_sight(nodes[ia[ask]], nodes[ib[ask]], clearance_m)
    return seen & seen.T


def _rover_pairs_seen(
    terrain: Terrain, rovers: FloatArray, wanted: BoolArray, clearance_m: float
) -> BoolArray:
    """(S, R, R) symmetric line of sight between the rovers at each ranging step, tested
    once for each unordered pair that ``wanted`` (S, R, R) asks in either order, from the
    rover listed first; True elsewhere."""
    ia, ib = np.triu_indices(rovers.shape[1], 1)
    step, pair = np.nonzero(wanted[:, ia, ib] | wanted[:, ib, ia])
    seen = np.ones(wanted.shape, dtype=bool)
    seen[step, ia[pair], ib[pair]] = terrain.line_of_sight(
        rovers[step, ia[pair]], rovers[step, ib[pair]], clearance_m)
    return seen & seen.transpose(0, 2, 1)


def _node_pair_rows(
    ok: BoolArray, first: IntArray, n_steps: int
) -> tuple[IntArray, IntArray, IntArray]:
    """Every (ranging step index, node row a, node row b) of the node pairs ``ok`` (n, n):
    a pair ranges at every ranging step from the later of its nodes' first ones (``first``
    (n,), index into the ranging steps) on."""
    pa, pb = np.nonzero(ok)
    start = np.maximum(first[pa], first[pb])
    count = np.maximum(n_steps - start, 0)
    total = int(count.sum())
    offsets = np.repeat(np.cumsum(count) - count, count)
    s_idx = np.arange(total, dtype=np.int64) - offsets + np.repeat(start, count)
    return s_idx, np.repeat(pa, count), np.repeat(pb, count)


def sparse_ranges(
    scenario: Scenario,
    rovers: FloatArray,
    nodes: FloatArray,
    first: IntArray,
    rng: np.random.Generator,
    terrain: Terrain | None = None,
    rover_link: tuple[float, float] | None = None,
    radios: bool = True,
) -> tuple[IntArray, IntArray, IntArray, FloatArray, FloatArray]:
    """Every range of a run of ``R`` rovers (one rover: a team of one) as rows (ranging
    step index, member index a, member index b, value, sigma), in stream order.

    Members are indexed rovers first (``0 .. R-1``), then nodes (``R ..``, the rows of
    ``nodes``). ``rovers`` (S, R, d): every rover's antenna at each ranging step;
    ``nodes`` (n, d): the nodes' antennas (``d = 2`` flat, 3 on terrain: with the ground
    height and ``antenna_height_m``); ``first`` (n,): each node's first ranging step index.
    Rover-node and node-node links range within ``ranging.comm_range_m`` (std
    ``noise.sigma_range_m``), rover-rover links only with ``rover_link = (comm range m,
    sigma m)``; every link obeys ``ranging.pairs``. ``radios``: draw a bias and a scale
    error per radio (the single rover always draws them, a team only when they are set).

    Built sparse: the rover-node distances per ranging step (S, R, n), the node-node ones
    once (nodes are static), the rover-rover ones per step (S, R, R), then only the links
    within range. On ``terrain`` each link's line of sight is tested once (node pairs
    once, links with a rover per step; the segment from the member listed first) and a
    blocked one is dropped or NLOS (``terrain.blocked``). Every draw is made in the order
    (step, a, b); the rows come out in stream order (step, a, then a member's node ranges
    before its rover ranges: a range group never mixes sigmas, then b), which for one rover
    is the same order. The dense (S, m, m) tensor this replaces cost 2-3x as much on a
    50-node plan (docs/benchmarks.md, "Time per predict").
    """
    noise, ranging, config = scenario.noise, scenario.ranging, scenario.terrain
    n_steps, n_rov = rovers.shape[:2]
    m = n_rov + nodes.shape[0]
    allowed = ranging_pairs(ranging.pairs, m, n_rovers=n_rov)
    rover_node = range_between(rovers[:, :, None, :], nodes[None, None, :, :])  # (S, R, n)
    near = (np.arange(n_steps)[:, None, None] >= first[None, None, :]) & \
        (rover_node <= ranging.comm_range_m)
    out_ok = near & allowed[:n_rov, n_rov:]  # rover -> node
    in_ok = near & allowed[n_rov:, :n_rov].T  # node -> rover
    node_node = range_between(nodes[:, None, :], nodes[None, :, :])  # (n, n)
    pair_ok = (node_node <= ranging.comm_range_m) & allowed[n_rov:, n_rov:]
    rover_rover = range_between(rovers[:, :, None, :], rovers[:, None, :, :])  # (S, R, R)
    rr_ok = np.zeros(rover_rover.shape, dtype=bool)
    if rover_link is not None:
        rr_ok = (rover_rover <= rover_link[0]) & allowed[:n_rov, :n_rov]
    radio_bias = radio_scale = None
    if radios:
        radio_bias = rng.normal(0.0, noise.sigma_radio_bias_m, m)
        radio_scale = rng.normal(0.0, noise.sigma_radio_scale, m)
    rover_seen = pair_seen = rr_seen = None
    if terrain is not None:  # each link tested once: node pairs static, rover links per step
        wanted = pair_ok & (np.maximum(first[:, None], first[None, :]) < n_steps)
        pair_seen = _node_pairs_seen(terrain, nodes, wanted, config.clearance_m)
        step, rover, node = np.nonzero(out_ok | in_ok)
        rover_seen = np.ones(out_ok.shape, dtype=bool)
        rover_seen[step, rover, node] = terrain.line_of_sight(rovers[step, rover], nodes[node],
                                                              config.clearance_m)
        rr_seen = _rover_pairs_seen(terrain, rovers, rr_ok, config.clearance_m)
        if config.blocked == "drop":
            out_ok, in_ok = out_ok & rover_seen, in_ok & rover_seen
            pair_ok, rr_ok = pair_ok & pair_seen, rr_ok & rr_seen
    s_out, r_out, j_out = np.nonzero(out_ok)
    s_in, r_in, j_in = np.nonzero(in_ok)
    s_nn, i_nn, j_nn = _node_pair_rows(pair_ok, first, n_steps)
    s_rr, a_rr, b_rr = np.nonzero(rr_ok)
    s_idx = np.concatenate([s_out, s_in, s_nn, s_rr])
    a_idx = np.concatenate([r_out, j_in + n_rov, i_nn + n_rov, a_rr])
    b_idx = np.concatenate([j_out + n_rov, r_in, j_nn + n_rov, b_rr])
    order = np.argsort((s_idx * m + a_idx) * m + b_idx, kind="stable")  # the draw order
    s_idx, a_idx, b_idx = s_idx[order], a_idx[order], b_idx[order]
    true_d = np.concatenate([rover_node[s_out, r_out, j_out], rover_node[s_in, r_in, j_in],
                             node_node[i_nn, j_nn], rover_rover[s_rr, a_rr, b_rr]])[order]
    rover_pair = (a_idx < n_rov) & (b_idx < n_rov)
    sigma = np.full(true_d.shape[0], noise.sigma_range_m)
    if rover_link is not None:
        sigma[rover_pair] = rover_link[1]
    blocked = None
    if terrain is not None and config.blocked != "drop":
        blocked = np.concatenate([~rover_seen[s_out, r_out, j_out],
                                  ~rover_seen[s_in, r_in, j_in], ~pair_seen[i_nn, j_nn],
                                  ~rr_seen[s_rr, a_rr, b_rr]])[order]
    value = true_d
    if radio_bias is not None and radio_scale is not None:
        value = (true_d * (1.0 + radio_scale[a_idx] + radio_scale[b_idx])
                 + radio_bias[a_idx] + radio_bias[b_idx])
    value = value + sigma * rng.standard_normal(true_d.shape[0])
    keep = np.ones(true_d.shape[0], dtype=bool)
    if ranging.dropout_probability > 0.0:
        keep = rng.random(true_d.shape[0]) >= ranging.dropout_probability
    if noise.range_outlier_probability > 0.0:
        hit = rng.random(true_d.shape[0]) < noise.range_outlier_probability
        value = value + hit * rng.exponential(noise.range_outlier_mean_m, true_d.shape[0])
    if blocked is not None:
        excess = config.nlos_bias_m + rng.exponential(config.nlos_tail_mean_m, true_d.shape[0])
        value = value + blocked * excess
    stream = np.lexsort((b_idx, rover_pair, a_idx, s_idx))
    stream = stream[keep[stream]]
    return s_idx[stream], a_idx[stream], b_idx[stream], value[stream], sigma[stream]


def _ranges(
    scenario: Scenario,
    rover_poses: FloatArray,
    node_xy: FloatArray,
    steps: IntArray,
    rng: np.random.Generator,
    terrain: Terrain | None = None,
    heights: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[IntArray, IntArray, IntArray, FloatArray]:
    """All ranges of the single rover's run as columns (step, member, other, value), in
    stream order (:func:`sparse_ranges` for a team of one; member 0 the rover, ``j >= 1``
    node row ``j - 1`` in launch order).

    On ``terrain`` (with the ground heights under the rover per step and under each
    node) the ranges are 3-D between antennas ``antenna_height_m`` above the ground, and a
    link whose line of sight the ground blocks is dropped or NLOS (``terrain.blocked``):
    the NLOS excess ``nlos_bias_m + Exp(nlos_tail_mean_m)`` is drawn after every other draw.
    """
    ranging = scenario.ranging
    members = _member_order(steps)
    k_max = rover_poses.shape[0] - 1
    range_steps = np.arange(ranging.every_n_steps, k_max + 1, ranging.every_n_steps)
    node_of = members[1:]
    config = scenario.terrain
    lift = config.antenna_height_m if config is not None else 0.0
    rover_z, node_z = heights if heights is not None else (None, None)
    nodes = _antennas(node_xy[node_of], None if node_z is None else node_z[node_of], lift)
    rover = _antennas(rover_poses[range_steps, :2],
                      None if rover_z is None else rover_z[range_steps], lift)
    first = np.searchsorted(range_steps, steps[node_of])  # first ranging step with the node
    s_idx, a_idx, b_idx, value, _ = sparse_ranges(scenario, rover[:, None, :], nodes, first,
                                                  rng, terrain)
    return range_steps[s_idx].astype(np.int64), members[a_idx], members[b_idx], value


def simulate_truth(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[GroundTruth, EventStream]:
    """Draw one run's ground truth and the event stream its sensors produce.

    Parameters
    ----------
    scenario : the validated scenario.
    rng : the run's generator; every draw of the run comes from it.

    Returns
    -------
    truth : what happened.
    stream : what the estimator sees: commanded odometry, launches with their targets,
        ranges, anchor fixes.
    """
    plan = plan_drive(scenario.rover)
    dt = plan.dt_s
    steps = launch_steps(scenario, plan)
    targets = launch_targets(scenario, plan, steps)
    terrain = scenario_terrain(scenario, rng)
    odometry_speed = plan.speed_mps
    if terrain is not None:
        check_on_map(terrain, plan.poses[:, :2], "planned drive", scenario)
        odometry_speed = ground_speed(plan, terrain)
    rover_poses, scale, bias = _true_poses(scenario, plan, rng, terrain, odometry_speed)
    node_xy, launches = _landings(scenario, plan, rover_poses, steps, targets, rng, terrain)
    anchor_steps = _anchor_steps(scenario, rover_poses, node_xy, steps, dt)
    anchor_noise = rng.normal(0.0, scenario.noise.sigma_anchor_m, (scenario.n_nodes, 2))
    heights = None
    if terrain is not None:
        heights = (terrain.height(rover_poses[:, :2]), terrain.height(node_xy))
    r_step, r_member, r_other, r_value = _ranges(scenario, rover_poses, node_xy, steps, rng,
                                                 terrain, heights)

    times = np.arange(plan.n_steps + 1) * dt
    launch_order = np.argsort(steps, kind="stable")
    anchor_order = [i for i in np.argsort(anchor_steps, kind="stable") if anchor_steps[i] >= 0]
    anchor_events = tuple(
        NodeAnchorized(
            float(times[anchor_steps[i]]),
            int(i),
            node_xy[i] + anchor_noise[i],
            scenario.noise.sigma_anchor_m,
        )
        for i in anchor_order
    )
    odometry = np.column_stack(
        [times[1:], np.full(plan.n_steps, dt), odometry_speed, plan.turn_rate_radps]
    )
    stream = EventStream(
        odometry=odometry,
        t0_s=0.0,
        range_step=r_step,
        range_member=r_member,
        range_other=r_other,
        range_t_s=times[r_step],
        range_m=r_value,
        sigma_range_m=scenario.noise.sigma_range_m,
        deployments=tuple(launches[i] for i in launch_order),
        deployment_steps=tuple(int(steps[i]) for i in launch_order),
        anchorizations=anchor_events,
        anchorization_steps=tuple(int(anchor_steps[i]) for i in anchor_order),
    )
    truth = GroundTruth(
        times_s=times,
        planned_poses=plan.poses,
        rover_poses=rover_poses,
        node_xy=node_xy,
        launch_steps=steps,
        anchor_steps=anchor_steps,
        odometry_scale=scale,
        gyro_bias_radps=bias,
        comm_range_m=scenario.ranging.comm_range_m,
        node_z_m=None if heights is None else heights[1],
        rover_z_m=None if heights is None else heights[0],
        terrain=terrain,
    )
    return truth, stream


def ground_speed(plan: DrivePlan, terrain: Terrain) -> FloatArray:
    """The along-ground odometry speeds (K,) that drive the planned horizontal path on
    ``terrain``: each step's horizontal speed over ``cos(pitch)`` at its planned pose, so
    that the terrain-aware step (:func:`~phalanx.models.motion.ground_motion_step`) of a
    noise-free rover retraces the plan."""
    cos_pitch, _, _ = ground_cos_pitch(terrain, plan.poses[:-1, :2], plan.poses[:-1, 2])
    return plan.speed_mps / cos_pitch
