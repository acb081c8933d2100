"""Posterior Cramer-Rao bound on the final node positions of one run.

The Fisher information of everything the run measured, evaluated at its true trajectory and
map: the information matrix ``J^T W J`` of the whole-history least-squares problem with
every prior (the Bayesian information of the random quantities: odometry scale, gyro bias,
launch landings) and every measurement (odometry, each range that exists in the stream,
launch targets, anchor fixes). Its inverse bounds the error covariance of any estimator that
is unbiased in the Bayesian sense; the node block gives the bound on the final map.

Variables: rover poses ``x_k, y_k, theta_k`` for ``k = 1..K`` (pose 0 is the known start
unless ``initial_cov`` is non-zero), the odometry scale ``s``, the gyro bias ``b_k``
(``gyro_model = "true"``), and the node positions.

Residuals and their standard deviations (``gyro_model = "true"``: the simulator's own model,
:mod:`phalanx.models.noise`):

* motion ``k -> k+1`` along the heading ``u_k``: ``(p_{k+1} - p_k) . u_k - dt v s``,
  ``dt sigma_v``; across it: ``(p_{k+1} - p_k) . u_k^perp`` = 0 exactly, represented with
  ``lateral_sigma_m`` (1e-4 m, far below every other uncertainty);
* heading: ``theta_{k+1} - theta_k - dt (w + b_k)``, ``white sqrt(dt)``; gyro bias random walk
  ``b_{k+1} - b_k``, ``drift sqrt(dt / 3600 s)``, prior ``b_0 ~ N(0, drift^2)``;
* odometry scale prior ``N(1, sigma_s^2)``;
* launch from pose ``k``: range ``||p_j - p_k||`` with ``sigma_rho`` and bearing
  ``atan2(p_j - p_k) - theta_k`` with ``sigma_beta`` (a drop: ``p_j - p_k`` with
  ``lateral_sigma_m``);
* every range in the stream: ``||p_a - p_b||`` with ``sigma_r``; anchor fixes: ``p_j`` with
  ``sigma_a`` (fused as a prior).

``gyro_model = "filter"`` replaces the gyro terms by the white turn-rate noise the filters
assume (``sigma_turn_rate_radps``; no bias states) and the speed noise by
``sigma_speed_mps``: the bound of the model the estimators use rather than of the world.

On terrain (``truth.terrain`` set; docs/terrain.md "The bound on terrain") the same
variables and the one model's residuals with the map's heights:

* motion: the ground step (:func:`~phalanx.models.motion.ground_track_residual_jacobians`):
  along the heading ``(p_{k+1} - p_k) . u_k - dt v s cos(pitch_k)`` with ``dt sigma_v
  cos(pitch_k)``, the pitch's dependence on ``p_k`` and ``theta_k`` in the Jacobian;
* launch: the landing over the map ``L = f(p_k, theta_k + beta, rho)``
  (:func:`~phalanx.models.deployment.terrain_landing_jacobians`, the scenario's launch mode)
  read backwards through its Jacobian, ``J_l^-1 (L_j - f(...))`` with ``(sigma_rho,
  sigma_beta)``, at the drawn ``rho``, ``beta`` (:func:`~phalanx.models.deployment.
  terrain_launch_range`); on level ground the flat rows;
* ranges: 3-D between antennas at ``z = h(x, y) + a`` (one antenna height ``a`` for every
  member cancels), :func:`~phalanx.models.ranging.member_range_jacobian` with the map's
  gradients;
* ``node_height = "state"``: one more variable per node, its ground height ``z_j``, with the
  prior ``z_j - h(x_j, y_j)`` of ``sigma_node_height_m`` (the estimators' option of that
  name), and ranges through ``dz / d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from phalanx.core.truth import GroundTruth
from phalanx.errors import ConfigError
from phalanx.events import EventStream, NodeLaunched
from phalanx.models.deployment import (
    range_bearing_jacobians,
    terrain_landing_jacobians,
    terrain_launch_range,
)
from phalanx.models.motion import ground_track_residual_jacobians, track_residual_jacobians
from phalanx.models.noise import (
    SECONDS_PER_HOUR,
    NoiseConfig,
    gyro_drift_radps,
    gyro_white_rad_per_sqrt_s,
)
from phalanx.models.ranging import member_range_jacobian, range_between, range_jacobian
from phalanx.models.terrain import Terrain
from phalanx.types import FloatArray

TeamTruth = Any
"""A :class:`phalanx.simulation.team.TeamTruth`, read duck-typed (metrics sit beside the
simulator in the layers and do not import it)."""


@dataclass(frozen=True)
class CrbResult:
    """The bound of one run.

    Attributes
    ----------
    node_cov : (N, 2, 2) bound on each node's horizontal position error covariance
        (scenario order).
    scored : (N,) True for nodes in the node-RMSE metric (not anchorized).
    node_cov_3d : (N, 3, 3) on terrain, the bound on ``(x, y, z)``: with the map's heights
        ``z = h(x, y)``, so ``[I; grad h^T] node_cov [I, grad h]``; with height states their
        own block. ``None`` on flat ground.
    """

    node_cov: FloatArray
    scored: np.ndarray
    node_cov_3d: FloatArray | None = None

    @property
    def node_rmse_bound_m(self) -> float:
        """``sqrt(mean over scored nodes of trace(node_cov))``: the bound on node RMSE^2."""
        return _rms_trace(self.node_cov, self.scored)

    @property
    def node_rmse_3d_bound_m(self) -> float | None:
        """The same with the heights' error (``RunMetrics.node_rmse_3d_m``); ``None`` flat."""
        return None if self.node_cov_3d is None else _rms_trace(self.node_cov_3d, self.scored)


def _rms_trace(cov: FloatArray, scored: np.ndarray) -> float:
    """``sqrt(mean over scored nodes of trace(cov))``, NaN without a scored node."""
    if not scored.any():
        return float("nan")
    return float(math.sqrt(np.mean(np.trace(cov[scored], axis1=1, axis2=2))))


class _Rows:
    """COO builder of the weighted Jacobian: each row is ``sum_c J[c] dx[c]`` / sigma."""

    def __init__(self) -> None:
        self.r: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.n = 0

    def add(self, cols: list[np.ndarray], vals: list[np.ndarray], sigma: np.ndarray) -> None:
        """Rows (m,) with entries ``vals[i]`` (m,) at columns ``cols[i]`` (m,), / sigma."""
        m = np.broadcast_to(np.asarray(sigma, dtype=float), np.shape(vals[0])).shape[0]
        rows = self.n + np.arange(m)
        w = 1.0 / np.broadcast_to(np.asarray(sigma, dtype=float), (m,))
        for col, val in zip(cols, vals, strict=True):
            col = np.broadcast_to(col, (m,))
            val = np.broadcast_to(val, (m,))
            keep = col >= 0
            self.r.append(rows[keep])
            self.c.append(col[keep])
            self.v.append((val * w)[keep])
        self.n += m

    def matrix(self, n_cols: int) -> sp.csr_matrix:
        return sp.csr_matrix(
            (np.concatenate(self.v), (np.concatenate(self.r), np.concatenate(self.c))),
            shape=(self.n, n_cols),
        )


@dataclass(frozen=True)
class _Track:
    """One rover's share of the problem: its poses (K_r+1, 3) at its own steps, its odometry
    rows (K_r, 4), the team step of each own pose (K_r+1,), and where its variables sit."""

    poses: FloatArray
    odometry: FloatArray
    steps: np.ndarray
    first_pose: int
    col0: int
    with_scale: bool
    with_bias: bool

    @property
    def n_steps(self) -> int:
        return int(self.poses.shape[0]) - 1

    @property
    def n_pose_vars(self) -> int:
        return self.n_steps + 1 - self.first_pose

    @property
    def col_s(self) -> int:
        return self.col0 + 3 * self.n_pose_vars if self.with_scale else -1

    @property
    def col_b0(self) -> int:
        return self.col0 + 3 * self.n_pose_vars + (1 if self.with_scale else 0)

    @property
    def n_cols(self) -> int:
        return self.col_b0 - self.col0 + (self.n_steps if self.with_bias else 0)

    def pcol(self, k: np.ndarray, i: int) -> np.ndarray:
        k = np.asarray(k)
        return np.where(k >= self.first_pose, self.col0 + 3 * (k - self.first_pose) + i, -1)

    def own_step(self, team_step: np.ndarray) -> np.ndarray:
        """Own pose index current at each team step."""
        return np.searchsorted(self.steps, team_step, side="right") - 1


def _tracks(truth: GroundTruth | TeamTruth, stream: EventStream, initial_cov: FloatArray | None,
            with_scale: bool, with_bias: bool) -> list[_Track]:
    """Every rover's track (one for a single rover), columns laid out rover by rover."""
    if hasattr(truth, "rover_steps"):  # a team (phalanx.simulation.team.TeamTruth)
        team: Any = truth  # duck-typed: metrics sits below the simulation layer
        parts = [(team.rover_poses(r), stream.odometry[stream.odometry_rover == r],
                  np.asarray(team.rover_steps[r])) for r in range(team.n_rovers)]
    else:
        poses = truth.rover_poses
        parts = [(poses, stream.odometry, np.arange(poses.shape[0]))]
    tracks, col0 = [], 0
    for r, (poses, odometry, steps) in enumerate(parts):
        block = None if initial_cov is None else initial_cov[3 * r:3 * r + 3, 3 * r:3 * r + 3]
        first = 1 if block is None or not np.any(block) else 0
        track = _Track(poses, odometry, steps, first, col0, with_scale, with_bias)
        tracks.append(track)
        col0 += track.n_cols
    return tracks


def _track_jacobians(t: _Track, terrain: Terrain | None, dt: FloatArray, v: FloatArray
                     ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The step's along / across-track constraints at the truth (the model's Jacobians):
    w.r.t. the pose it starts from (K, 2, 3) and the position it ends at (K, 2, 2), the
    along-track row's derivative w.r.t. the odometry scale (K,) and the horizontal share
    of the distance driven (K,), by which the speed noise enters (``cos(pitch)``; 1 flat)."""
    poses = t.poses
    if terrain is None:
        _, jac_from, jac_to = track_residual_jacobians(poses[:-1], poses[1:])
        return jac_from, jac_to, -dt * v, np.ones(dt.shape)
    # the along-ground distance the rover drove (the truth's, noise included) sets the
    # pitch terms of the Jacobian: its horizontal advance over cos(pitch)
    along, _, _, jac_dist = ground_track_residual_jacobians(poses[:-1], poses[1:],
                                                            np.zeros(dt.shape), terrain)
    driven = along[:, 0] / -jac_dist[:, 0]
    _, jac_from, jac_to, jac_dist = ground_track_residual_jacobians(poses[:-1], poses[1:],
                                                                    driven, terrain)
    return jac_from, jac_to, jac_dist[:, 0] * dt * v, -jac_dist[:, 0]


def _motion_rows(rows: _Rows, t: _Track, noise: NoiseConfig, gyro_model: str,
                 sigma_speed_mps: float | None, sigma_turn_rate_radps: float | None,
                 lateral_sigma_m: float, drift: float, terrain: Terrain | None) -> None:
    """Odometry, heading, gyro-bias and scale rows of one rover (on ``terrain``: the
    ground step)."""
    k_steps = t.n_steps
    k = np.arange(k_steps)
    dt = t.odometry[:, 1]
    v = t.odometry[:, 2]
    jac_from, jac_to, d_scale, horizontal = _track_jacobians(t, terrain, dt, v)
    if gyro_model == "true":
        sig_v = np.full(k_steps, noise.sigma_speed_mps) * dt
        sig_w = gyro_white_rad_per_sqrt_s(noise) * np.sqrt(dt)
    else:
        if sigma_speed_mps is None or sigma_turn_rate_radps is None:
            raise ValueError("gyro_model='filter' needs the filter's sigmas")
        sig_v = sigma_speed_mps * dt
        sig_w = sigma_turn_rate_radps * dt
    sig_v = np.maximum(sig_v * horizontal, 1e-9)
    sig_w = np.maximum(sig_w, 1e-12)
    pcol = t.pcol
    # along-track
    pose_cols = [pcol(k + 1, 0), pcol(k + 1, 1), pcol(k, 0), pcol(k, 1), pcol(k, 2)]
    rows.add(
        pose_cols + [np.full(k_steps, t.col_s)],
        [*jac_to[:, 0].T, *jac_from[:, 0].T, d_scale if t.with_scale else np.zeros(k_steps)],
        sig_v,
    )
    # across-track (exactly zero motion)
    rows.add(pose_cols, [*jac_to[:, 1].T, *jac_from[:, 1].T], np.full(k_steps, lateral_sigma_m))
    # heading
    heading_cols = [pcol(k + 1, 2), pcol(k, 2)]
    heading_vals = [np.ones(k_steps), -np.ones(k_steps)]
    if t.with_bias:
        heading_cols.append(t.col_b0 + k)
        heading_vals.append(-dt)
    rows.add(heading_cols, heading_vals, sig_w)
    if t.with_bias and k_steps > 0:  # a rover that never moves has no bias variable
        rows.add([np.array([t.col_b0])], [np.ones(1)], np.array([drift]))
        if k_steps > 1:
            kb = np.arange(k_steps - 1)
            rows.add([t.col_b0 + kb + 1, t.col_b0 + kb],
                     [np.ones(k_steps - 1), -np.ones(k_steps - 1)],
                     drift * np.sqrt(dt[:-1] / SECONDS_PER_HOUR))
    if t.with_scale:
        rows.add([np.array([t.col_s])], [np.ones(1)], np.array([noise.sigma_odometry_scale]))


def launch_options(terrain_config: Any) -> dict[str, Any]:
    """:func:`posterior_crb`'s launch keywords from a scenario's ``terrain`` section (a
    :class:`~phalanx.scenario.model.TerrainConfig`, read duck-typed; ``None``: flat)."""
    if terrain_config is None:
        return {}
    return {"launch_mode": terrain_config.launch,
            "launch_elevation_rad": math.radians(terrain_config.launch_elevation_deg)}


def posterior_crb(
    noise: NoiseConfig,
    truth: GroundTruth | TeamTruth,
    stream: EventStream,
    initial_cov: FloatArray | None = None,
    gyro_model: Literal["true", "filter"] = "true",
    sigma_speed_mps: float | None = None,
    sigma_turn_rate_radps: float | None = None,
    lateral_sigma_m: float = 1e-4,
    launch_mode: str = "along_ground",
    launch_elevation_rad: float = math.pi / 4,
    node_height: Literal["map", "state"] = "map",
    sigma_node_height_m: float = 0.2,
) -> CrbResult:
    """Posterior CRB of the final node positions for one simulated run (one rover, or a
    team: every rover with its own poses, odometry scale and gyro bias, the ranges between
    rovers as between two poses), on flat ground or on the run's terrain.

    Parameters
    ----------
    noise : the scenario's noise model (truth side).
    truth : the run's ground truth (poses (K+1, 3), node positions (N, 2), launch steps,
        on terrain the map), or a team's (:class:`~phalanx.simulation.team.TeamTruth`).
    stream : the run's event stream (which ranges exist, launch targets, anchor fixes).
    initial_cov : (3, 3) start-pose covariance (a team: (3R, 3R), block diagonal); ``None``
        or zeros: the start is known (per rover, by its block).
    gyro_model : ``"true"`` (bias states, the simulator's model) or ``"filter"``.
    sigma_speed_mps, sigma_turn_rate_radps : the filter's white sigmas (``"filter"`` only).
    lateral_sigma_m : std standing in for the exact zero lateral motion.
    launch_mode, launch_elevation_rad : on terrain, how the run's nodes reached the ground
        (the scenario's ``terrain.launch`` and ``launch_elevation_deg`` in radians).
    node_height : on terrain, ``"map"`` (a node's height is the map's at its position) or
        ``"state"`` (estimated, with the prior ``sigma_node_height_m`` (m) about the map).
    """
    terrain: Terrain | None = getattr(truth, "terrain", None)
    if node_height not in ("map", "state"):
        raise ConfigError(f"node_height '{node_height}': expected 'map' or 'state'")
    if node_height == "state" and terrain is None:
        raise ConfigError("node_height = 'state' needs a run on terrain (flat ground has no "
                          "heights to estimate)")
    width = 3 if node_height == "state" else 2
    n_nodes = truth.node_xy.shape[0]
    drift = gyro_drift_radps(noise)
    with_bias = gyro_model == "true" and drift > 0.0
    with_scale = noise.sigma_odometry_scale > 0.0
    tracks = _tracks(truth, stream, initial_cov, with_scale, with_bias)
    col_nodes = sum(t.n_cols for t in tracks)
    n_cols = col_nodes + width * n_nodes

    def ncol(j: np.ndarray, i: int) -> np.ndarray:
        return col_nodes + width * np.asarray(j) + i

    rows = _Rows()
    for r, t in enumerate(tracks):
        _motion_rows(rows, t, noise, gyro_model, sigma_speed_mps, sigma_turn_rate_radps,
                     lateral_sigma_m, drift, terrain)
        if t.first_pose == 0:
            assert initial_cov is not None
            vals, vecs = np.linalg.eigh(initial_cov[3 * r:3 * r + 3, 3 * r:3 * r + 3])
            for lam, vec in zip(vals, vecs.T, strict=True):
                rows.add([t.pcol(np.array([0]), i) for i in range(3)],
                         [np.array([vec[i]]) for i in range(3)],
                         np.array([math.sqrt(max(lam, 1e-18))]))

    # launches
    for dep, step in zip(stream.deployments, stream.deployment_steps, strict=True):
        j = dep.node
        if not isinstance(dep, NodeLaunched):
            continue
        t = tracks[dep.rover]
        own = t.own_step(np.array([step]))
        pose = t.poses[own[0]]
        d = float(range_between(truth.node_xy[j], pose[:2]))
        pk = [t.pcol(own, i) for i in range(3)]
        nj = [ncol(np.array([j]), i) for i in range(2)]
        if dep.range_m == 0.0 or d < 1e-9:
            for i in range(2):
                rows.add([nj[i], pk[i]], [np.ones(1), -np.ones(1)], np.array([lateral_sigma_m]))
            continue
        if terrain is None:
            # the launch model read backwards: range and bearing of the landing from the pose
            jac_pose, jac_point = range_bearing_jacobians(pose, truth.node_xy[j])
        else:
            jac_pose, jac_point = _terrain_launch_rows(pose, truth.node_xy[j], terrain,
                                                       launch_mode, launch_elevation_rad)
        for row, sigma in ((0, dep.sigma_range_m), (1, dep.sigma_azimuth_rad)):
            rows.add(nj + pk, [jac_point[row, :1], jac_point[row, 1:],
                               *(jac_pose[row, i : i + 1] for i in range(3))],
                     np.array([max(sigma, 1e-9)]))
    if width == 3:  # each node's height about the map's at its position
        assert terrain is not None
        every = np.arange(n_nodes)
        grad = terrain.gradient(truth.node_xy)
        rows.add([ncol(every, 2), ncol(every, 0), ncol(every, 1)],
                 [np.ones(n_nodes), -grad[:, 0], -grad[:, 1]],
                 np.full(n_nodes, sigma_node_height_m))

    # ranges: a rover member is its pose current at the range's step
    step_r = stream.range_step

    def member(m: np.ndarray) -> tuple[FloatArray, np.ndarray, np.ndarray]:
        pos = truth.node_xy[np.maximum(m, 0)].copy()
        cx, cy = ncol(np.maximum(m, 0), 0), ncol(np.maximum(m, 0), 1)
        for r, t in enumerate(tracks):
            mine = m == -1 - r
            own = t.own_step(step_r[mine])
            pos[mine] = t.poses[own, :2]
            cx[mine], cy[mine] = t.pcol(own, 0), t.pcol(own, 1)
        return pos, cx, cy

    if step_r.size:
        pos_a, ax, ay = member(stream.range_member)
        pos_b, bx, by = member(stream.range_other)
        if terrain is None:
            u, _ = range_jacobian(pos_a, pos_b)
            rows.add([ax, ay, bx, by], [u[:, 0], u[:, 1], -u[:, 0], -u[:, 1]],
                     stream.range_sigmas())
        else:
            vals = _terrain_range_rows(terrain, pos_a, stream.range_member, pos_b,
                                       stream.range_other, width == 3)
            z_cols = [np.where(m >= 0, ncol(np.maximum(m, 0), 2), -1) if width == 3
                      else np.full(m.shape, -1) for m in (stream.range_member,
                                                          stream.range_other)]
            rows.add([ax, ay, z_cols[0], bx, by, z_cols[1]], vals, stream.range_sigmas())
    # anchor fixes
    for anc in stream.anchorizations:
        for i in range(2):
            rows.add([ncol(np.array([anc.node]), i)], [np.ones(1)], np.array([anc.sigma_m]))

    cov = _map_covariance(rows.matrix(n_cols), tracks, n_cols, width * n_nodes)
    blocks = np.stack([cov[width * i:width * i + width, width * i:width * i + width]
                       for i in range(n_nodes)]) if n_nodes else np.zeros((0, width, width))
    if terrain is None:
        return CrbResult(node_cov=blocks, scored=~truth.anchorized)
    if width == 2:  # the height is the map's: it moves with the position
        lift = np.concatenate([np.broadcast_to(np.eye(2), (n_nodes, 2, 2)),
                               terrain.gradient(truth.node_xy)[:, None, :]], axis=1)
        cov_3d = lift @ blocks @ lift.transpose(0, 2, 1)
    else:
        cov_3d = blocks
    return CrbResult(node_cov=np.ascontiguousarray(blocks[:, :2, :2]),
                     scored=~truth.anchorized, node_cov_3d=cov_3d)


def _terrain_launch_rows(pose: FloatArray, landing_xy: FloatArray, terrain: Terrain,
                         mode: str, elevation_rad: float) -> tuple[FloatArray, FloatArray]:
    """The landing over the map read backwards: the Jacobians (2, 3) w.r.t. the pose and
    (2, 2) w.r.t. the landing point of the launch noise ``(rho, beta)`` that the landing
    ``landing_xy`` implies, ``J_l^-1 (L - f(pose, rho, beta))`` with ``J_l = dL/d(rho,
    beta)``, at the drawn ``rho`` and ``beta`` (on level ground
    :func:`~phalanx.models.deployment.range_bearing_jacobians`)."""
    bearing, rho = terrain_launch_range(pose[:2], landing_xy, terrain, mode, elevation_rad)
    _, d_position, d_bearing, d_rho = terrain_landing_jacobians(
        pose[:2], bearing, rho, terrain, mode, elevation_rad)
    jac_launch = np.column_stack([d_rho, d_bearing])
    jac_point = np.linalg.solve(jac_launch, np.eye(2))
    return -jac_point @ np.column_stack([d_position, d_bearing]), jac_point


def _terrain_range_rows(terrain: Terrain, pos_a: FloatArray, member_a: np.ndarray,
                        pos_b: FloatArray, member_b: np.ndarray, height_states: bool
                        ) -> list[FloatArray]:
    """Jacobian entries of the 3-D ranges between antennas on the map (one antenna height
    for every member: it cancels) w.r.t. ``[x_a, y_a, z_a, x_b, y_b, z_b]`` (each (R,)): a
    member's height the map's (gradient terms, ``z`` entry 0) or, for a node with
    ``height_states``, its own (``dz / d``)."""
    z_a, z_b = terrain.height(pos_a), terrain.height(pos_b)
    grad_a, grad_b = terrain.gradient(pos_a), terrain.gradient(pos_b)
    _, jxa, jza, jxb, jzb = member_range_jacobian(pos_a, z_a, pos_b, z_b, 0.0, grad_a, grad_b)
    if height_states:
        _, sxa, sza, sxb, szb = member_range_jacobian(pos_a, z_a, pos_b, z_b)
        node_a, node_b = (member_a >= 0)[:, None], (member_b >= 0)[:, None]
        jxa, jxb = np.where(node_a, sxa, jxa), np.where(node_b, sxb, jxb)
        jza, jzb = np.where(node_a[:, 0], sza, jza), np.where(node_b[:, 0], szb, jzb)
    return [jxa[:, 0], jxa[:, 1], jza, jxb[:, 0], jxb[:, 1], jzb]


def _map_covariance(jw: sp.csr_matrix, tracks: list[_Track], n_cols: int, n_map: int
                    ) -> FloatArray:
    """The last ``n_map`` columns' block (n_map, n_map) of the inverse of ``jw^T jw``."""
    info = (jw.T @ jw).tocsc()
    # Eliminate along the drive (pose k, then bias k: a band), the scale and the nodes last,
    # which touch every pose: their fill stays in the last columns. The information is
    # symmetric positive definite, so no pivoting is needed. 15 x faster than the default
    # column ordering on a 15-node run (the same bound to 1e-8 relative).
    order_key = np.full(n_cols, np.inf)
    last = max(int(t.steps[-1]) for t in tracks)
    for t in tracks:
        own = t.steps[t.first_pose:].astype(float)
        order_key[t.col0 : t.col0 + 3 * t.n_pose_vars] = np.repeat(own, 3)
        if t.with_bias:
            order_key[t.col_b0 : t.col_b0 + t.n_steps] = t.steps[:-1] + 0.5
        if t.with_scale:
            order_key[t.col_s] = last + 1.0
    perm = np.argsort(order_key, kind="stable")
    rhs = np.zeros((n_cols, n_map))
    rhs[n_cols - n_map :, :] = np.eye(n_map)
    lu = spla.splu(info[perm][:, perm].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    return lu.solve(rhs)[n_cols - n_map :, :]
