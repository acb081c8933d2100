"""The planned drive: commands from waypoints or explicit commands, and launch steps."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phalanx.errors import ConfigError
from phalanx.models.angles import wrap_angle
from phalanx.models.motion import integrate_poses
from phalanx.scenario.model import MAX_LAUNCH_RANGE_M, RoverConfig, Scenario
from phalanx.types import FloatArray, IntArray


@dataclass(frozen=True)
class DrivePlan:
    """Commanded inputs per step and the poses they give without noise.

    ``speed_mps``, ``turn_rate_radps``: (K,); ``poses``: (K+1, 3) planned poses in the world
    frame (also the dead-reckoned path: the filter integrates exactly these inputs);
    ``waypoint_steps``: (W,) step at which each waypoint is reached.
    """

    dt_s: float
    speed_mps: FloatArray
    turn_rate_radps: FloatArray
    poses: FloatArray
    waypoint_steps: IntArray

    @property
    def n_steps(self) -> int:
        return int(self.speed_mps.shape[0])


def _waypoint_commands(rover: RoverConfig) -> tuple[list[float], list[float], list[int]]:
    assert rover.waypoints_m is not None
    dt = rover.dt_s
    max_turn = math.radians(rover.max_turn_rate_dps)
    speeds: list[float] = []
    turns: list[float] = []
    reached: list[int] = []
    x, y = rover.start_xy_m
    heading = math.radians(rover.start_heading_deg)
    for wx, wy in rover.waypoints_m:
        dist = math.hypot(wx - x, wy - y)
        if dist > 1e-9:
            delta = float(wrap_angle(math.atan2(wy - y, wx - x) - heading))
            n_turn = math.ceil(abs(delta) / (max_turn * dt) - 1e-9)
            for _ in range(n_turn):
                speeds.append(0.0)
                turns.append(delta / (n_turn * dt))
            heading += delta
            n_drive = max(1, math.ceil(dist / (rover.speed_mps * dt) - 1e-9))
            speeds.extend([dist / (n_drive * dt)] * n_drive)
            turns.extend([0.0] * n_drive)
            x, y = wx, wy
        reached.append(len(speeds))
    return speeds, turns, reached


def plan_drive(rover: RoverConfig) -> DrivePlan:
    """Turn in place toward each waypoint at ``max_turn_rate_dps``, then drive straight at
    (at most) ``speed_mps`` so that the waypoint is reached exactly at a step boundary."""
    if rover.commands is not None:
        speeds, turns = [], []
        for cmd in rover.commands:
            n = max(1, round(cmd.duration_s / rover.dt_s))
            speeds.extend([cmd.speed_mps] * n)
            turns.extend([math.radians(cmd.turn_rate_dps)] * n)
        reached: list[int] = []
    else:
        speeds, turns, reached = _waypoint_commands(rover)
    speed = np.asarray(speeds, dtype=float)
    turn = np.asarray(turns, dtype=float)
    start = np.array([*rover.start_xy_m, math.radians(rover.start_heading_deg)])
    poses = integrate_poses(start, speed, turn, np.full(speed.shape, rover.dt_s))
    return DrivePlan(rover.dt_s, speed, turn, poses, np.asarray(reached, dtype=np.int64))


def launch_steps(scenario: Scenario, plan: DrivePlan) -> IntArray:
    """Step (0..K) at which each node of the plan is launched."""
    steps = []
    covered = np.concatenate([[0.0], np.cumsum(plan.speed_mps * plan.dt_s)])
    for node in scenario.nodes:
        if node.launch_at_waypoint is not None:
            steps.append(int(plan.waypoint_steps[node.launch_at_waypoint]))
        elif node.launch_at_distance_m is not None:
            step = int(np.searchsorted(covered, node.launch_at_distance_m - 1e-9))
            steps.append(min(plan.n_steps, step))
        else:
            assert node.launch_at_s is not None
            steps.append(min(plan.n_steps, round(node.launch_at_s / plan.dt_s)))
    return np.asarray(steps, dtype=np.int64)


def launch_targets(
    scenario: Scenario, plan: DrivePlan, steps: IntArray, source: str = "scenario"
) -> FloatArray:
    """Target ``(range_m, azimuth_rad)`` per node, shape (N, 2); world targets are converted
    with the planned pose at the launch step."""
    out = np.zeros((scenario.n_nodes, 2))
    for i, node in enumerate(scenario.nodes):
        if node.range_m is not None and node.azimuth_deg is not None:
            out[i] = node.range_m, math.radians(node.azimuth_deg)
        elif node.target_xy_m is not None:
            pose = plan.poses[steps[i]]
            dx, dy = node.target_xy_m[0] - pose[0], node.target_xy_m[1] - pose[1]
            out[i] = math.hypot(dx, dy), float(wrap_angle(math.atan2(dy, dx) - pose[2]))
            if out[i, 0] > MAX_LAUNCH_RANGE_M:
                raise ConfigError(
                    f"{source}: nodes.{i}.target_xy_m: target is {out[i, 0]:.1f} m from the "
                    f"planned launch pose; the launcher reaches at most {MAX_LAUNCH_RANGE_M} m"
                )
    return out
