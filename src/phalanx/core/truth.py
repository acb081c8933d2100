"""What really happened in one run: the ground truth a simulator draws and metrics score."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from phalanx.types import BoolArray, FloatArray, IntArray

if TYPE_CHECKING:
    from phalanx.models.terrain import Terrain


@dataclass(frozen=True)
class GroundTruth:
    """What really happened in one run (world frame, metres, radians, seconds).

    Attributes
    ----------
    times_s : (K+1,) step times.
    planned_poses : (K+1, 3) the commanded drive, which is also the dead-reckoned path.
    rover_poses : (K+1, 3) true rover poses.
    node_xy : (N, 2) true landing points, in scenario node order.
    launch_steps : (N,) step of each launch.
    anchor_steps : (N,) step of anchorization, -1 for nodes never anchorized.
    odometry_scale : the per-run odometry scale ``s``.
    gyro_bias_radps : (K,) gyro bias per step.
    comm_range_m : communication range used.
    node_z_m : (N,) ground height at each landing point (m), or ``None`` on flat ground.
    rover_z_m : (K+1,) ground height under the rover at each step (m), or ``None`` on flat
        ground. Antennas sit ``antenna_height_m`` (the scenario's terrain section) above
        these; the horizontal state (``node_xy``, ``rover_poses``) is the same either way.
    terrain : the map the run happened on (:class:`~phalanx.models.terrain.Terrain`), or
        ``None`` on flat ground.
    """

    times_s: FloatArray
    planned_poses: FloatArray
    rover_poses: FloatArray
    node_xy: FloatArray
    launch_steps: IntArray
    anchor_steps: IntArray
    odometry_scale: float
    gyro_bias_radps: FloatArray
    comm_range_m: float
    node_z_m: FloatArray | None = None
    rover_z_m: FloatArray | None = None
    terrain: Terrain | None = None

    @property
    def on_terrain(self) -> bool:
        """Whether the run happened on terrain (heights present)."""
        return self.node_z_m is not None

    @property
    def anchorized(self) -> BoolArray:
        """(N,) True for nodes that became anchors."""
        return self.anchor_steps >= 0

    def node_present(self) -> BoolArray:
        """(K+1, N) True once each node has landed."""
        steps = np.arange(self.times_s.shape[0])[:, None]
        return steps >= self.launch_steps[None, :]
