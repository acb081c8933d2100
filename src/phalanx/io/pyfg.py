"""The plain-text "pyfg" factor-graph format of PyFactorGraph and the CORA solver.

One record per line, whitespace separated (format of PyFactorGraph's
``py_factor_graph/io/pyfg_text.py``)::

    VERTEX_SE2 t name x y theta
    VERTEX_XY name x y
    EDGE_SE2 t from to dx dy dtheta c11 c12 c13 c22 c23 c33
    EDGE_RANGE t a b range variance

The six covariance entries are the upper triangle row by row (``dx, dy, dtheta`` order).
Names are one letter and an index: ``A12`` is pose 12 of robot ``A``, ``L3`` landmark 3
(``L`` is reserved for landmarks). In recorded files the vertex values are the ground
truth.

Supported here: any number of robots (any letter but ``L``) in 2-D or 3-D, each robot's odometry
between its consecutive poses, ranges pose-landmark, pose-pose of two robots and
landmark-landmark; a range between two poses of the same robot is rejected (it says nothing
about the map). Several robots form a team (:attr:`~phalanx.datasets.Recording.n_rovers`):
robots in letter order are rovers ``0, 1, ...``, their steps interleave by time, and a range
between two robots' poses attaches to the later of the two poses' steps (the first robot
named measures). ``VERTEX_SE2:PRIOR`` on the first pose is
accepted and ignored (the first vertex is the start pose); ``VERTEX_XY:PRIOR`` is accepted
and ignored (deployed mode draws its priors from the landmark truth). A 3-D file
(``VERTEX_SE3:QUAT``, ``VERTEX_XYZ``, ``EDGE_SE3:QUAT``) gives every robot its planar
odometry and the heights it knows from its integrated 3-D odometry (:func:`_planar_edges`;
a team's per robot at every team step), the landmarks their surveyed heights. Everything
else (``EDGE_SE2_XY``, ``EDGE_SE3_XYZ``, loop closures, unknown records) raises
:class:`~phalanx.errors.DataError` naming the line.

Odometry conversion. ``EDGE_SE2`` between poses ``k-1`` and ``k`` gives the motion in the
frame of pose ``k-1``. phalanx's unicycle step moves ``v dt`` along the heading it starts
with, then turns ``w dt`` (:mod:`phalanx.models.motion`), so the edge becomes
``v = sign(dx) hypot(dx, dy) / dt``, ``w = dtheta / dt`` with ``dt`` from the pose times.
This is exact when ``dy = 0`` (what :func:`write_pyfg` writes) and otherwise misplaces the
pose by ``hypot(dx, dy) * |atan2(dy, |dx|)|`` per step at most (for a smooth arc,
``dy ~ dx dtheta / 2``: second order in the step). The stated covariances give the
odometry sigmas ``sqrt(c11) / dt`` and ``sqrt(c33) / dt`` (medians over the edges), and the
median range variance gives the range sigma.

Time base: ``dt`` of each step comes from the pose times. Poses that repeat the time of the
pose before (zero-length steps: a logger that stamps several poses with one clock tick) are
one instant, so their edges are composed into one step ending at the last of them, and a
range at any of them attaches to that step; the ground truth is the last pose's. Pose times
that decrease are refused; a file whose poses all carry one time gets a nominal period of
1 s (noted).

Writing (:func:`write_pyfg`) a phalanx simulation: the true rover poses as robot ``A``, the
true node positions as landmarks ``L<id>``, one ``EDGE_SE2`` per odometry step (``dy = 0``),
one ``EDGE_RANGE`` per range at the pose of its step. The node launch priors, launch times
and anchorizations have no pyfg record and are not written.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from phalanx.datasets.recording import Recording
from phalanx.errors import DataError
from phalanx.events import rover_member
from phalanx.io.text import read_text_file
from phalanx.types import FloatArray, IntArray

if TYPE_CHECKING:
    from phalanx.simulation.run import SimulationResult
    from phalanx.simulation.team import TeamSimulationResult

_NAME = re.compile(r"^([A-Z])(\d{1,9})$")
_UNSUPPORTED = {
    "EDGE_SE3_XYZ": "3-D pose-landmark measurements are not supported",
    "EDGE_SE2_XY": "relative pose-to-landmark measurements are not supported",
}
_FIELDS = {"VERTEX_SE2": 6, "VERTEX_XY": 4, "EDGE_SE2": 13, "EDGE_RANGE": 6,
           "VERTEX_SE2:PRIOR": 12, "VERTEX_XY:PRIOR": 8,
           "VERTEX_SE3:QUAT": 10, "VERTEX_XYZ": 5, "EDGE_SE3:QUAT": 32,
           "VERTEX_SE3:QUAT:PRIOR": 31, "VERTEX_XYZ:PRIOR": 12}
_DIMENSION = {"VERTEX_SE2": 2, "VERTEX_XY": 2, "EDGE_SE2": 2, "VERTEX_SE2:PRIOR": 2,
              "VERTEX_XY:PRIOR": 2, "VERTEX_SE3:QUAT": 3, "VERTEX_XYZ": 3,
              "EDGE_SE3:QUAT": 3, "VERTEX_SE3:QUAT:PRIOR": 3, "VERTEX_XYZ:PRIOR": 3}
"""Records of one dimension; ``EDGE_RANGE`` belongs to both. A file is 2-D or 3-D."""


def _name(path: Path, line_no: int, token: str) -> tuple[str, int]:
    m = _NAME.match(token)
    if m is None:
        raise DataError(f"{path}:{line_no}: '{token}' is not a pyfg name (a letter and an "
                        "index, e.g. A12 or L3)")
    return m.group(1), int(m.group(2))


def _floats(path: Path, line_no: int, tokens: list[str]) -> list[float]:
    try:
        values = [float(x) for x in tokens]
    except ValueError:
        raise DataError(f"{path}:{line_no}: expected numbers, got {' '.join(tokens)}") from None
    if not all(map(math.isfinite, values)):
        raise DataError(f"{path}:{line_no}: a field is not a finite number "
                        f"({' '.join(tokens)})")
    return values


def _rotation(path: Path, line_no: int, quat: list[float]) -> FloatArray:
    """Rotation matrix (3, 3), body to world, of the quaternion ``qx qy qz qw`` (unit within
    1e-3: a file's rounding; normalized)."""
    norm = math.sqrt(sum(q * q for q in quat))
    if abs(norm - 1.0) > 1e-3:
        raise DataError(f"{path}:{line_no}: quaternion qx qy qz qw = {' '.join(map(str, quat))}"
                        f" is not a unit quaternion (norm {norm:.6g})")
    x, y, z, w = (q / norm for q in quat)
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


def _quaternion(rot: FloatArray) -> tuple[float, float, float, float]:
    """``qx qy qz qw`` (``qw >= 0``) of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    qx, qy, qz, qw = Rotation.from_matrix(rot).as_quat()
    sign = 1.0 if qw >= 0.0 else -1.0
    return float(sign * qx), float(sign * qy), float(sign * qz), float(sign * qw)


def _yaw(rot: FloatArray) -> float:
    """Heading (rad) of an attitude (3, 3): the body x axis' azimuth (Z-Y-X yaw)."""
    return math.atan2(rot[1, 0], rot[0, 0])


def _attitude(yaw_rad: float, pitch_rad: float) -> FloatArray:
    """Body-to-world rotation (3, 3) of a vehicle heading ``yaw_rad`` with its nose
    ``pitch_rad`` up (no roll): body x along ``(cos p cos y, cos p sin y, sin p)``."""
    cy, sy, cp, sp = math.cos(yaw_rad), math.sin(yaw_rad), math.cos(pitch_rad), \
        math.sin(pitch_rad)
    return np.array([[cy * cp, -sy, -cy * sp], [sy * cp, cy, -sy * sp], [sp, 0.0, cp]])


def _planar_edges(robot: _Robot) -> dict[int, float]:
    """A 3-D robot's odometry as the planar edges the estimators take, and its heights.

    The chain of ``EDGE_SE3:QUAT`` records is integrated from the first pose (the vehicle's
    own dead reckoning, attitude included: roll and pitch come from its odometry or IMU);
    each step's world displacement, seen from the heading it starts with, is the planar
    edge ``dx, dy`` and the change of heading its ``dtheta``; the integrated height of each
    pose is what the vehicle knows of its height (returned by pose index). Stops at the
    first missing edge (reported by :func:`_robot_track`).
    """
    idx = sorted(robot.poses)
    rot = robot.rotations[idx[0]]
    z = robot.z[idx[0]]
    heights = {idx[0]: z}
    for k in idx[1:]:
        if k not in robot.edges_3d:
            break
        t_rel, r_rel, var_fwd, var_yaw, t = robot.edges_3d[k]
        yaw0 = _yaw(rot)
        dp = rot @ t_rel
        rot = rot @ r_rel
        c, s = math.cos(yaw0), math.sin(yaw0)
        dtheta = (_yaw(rot) - yaw0 + math.pi) % (2.0 * math.pi) - math.pi
        robot.edges[k] = (c * dp[0] + s * dp[1], -s * dp[0] + c * dp[1], dtheta, var_fwd,
                          var_yaw, t)
        z += float(dp[2])
        heights[k] = z
    return heights


@dataclass
class _Robot:
    """What the file says about one robot: poses by index and the odometry edge into each."""

    letter: str
    poses: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)
    edges: dict[int, tuple[float, float, float, float, float, float]] = field(
        default_factory=dict)
    z: dict[int, float] = field(default_factory=dict)
    """3-D: each pose's height (the ``poses`` hold ``t, x, y, yaw``)."""
    rotations: dict[int, FloatArray] = field(default_factory=dict)
    """3-D: each pose's attitude (3, 3), body to world."""
    edges_3d: dict[int, tuple[FloatArray, FloatArray, float, float, float]] = field(
        default_factory=dict)
    """3-D: the edge into each pose: translation (3,) in the frame of the pose before,
    relative rotation (3, 3), variances of the forward translation and of the yaw, time."""


def _odometry_edge(path: Path, line_no: int, tok: list[str], robots: dict[str, _Robot],
                   robot_of: Any) -> tuple[_Robot, int]:
    """The robot and pose index an odometry record (``EDGE_SE2``, ``EDGE_SE3:QUAT``) leads
    into; refuses loop closures and a second edge into one pose."""
    la, ia = _name(path, line_no, tok[2])
    lb, ib = _name(path, line_no, tok[3])
    if la != lb or ib != ia + 1:
        raise DataError(f"{path}:{line_no}: {tok[0]} {tok[2]} -> {tok[3]} is not between "
                        "consecutive poses of one robot (loop closures are not supported)")
    robot = robot_of(la)
    if ib in robot.edges or ib in robot.edges_3d:
        raise DataError(f"{path}:{line_no}: a second odometry edge into {tok[3]}")
    return robot, ib


def _steps_from_times(pose_times: FloatArray) -> tuple[IntArray, IntArray]:
    """Steps of a pose sequence whose times may repeat (zero-length steps).

    Poses that share a time are one instant: they form one step, which ends at the last of
    them. Returns ``step_of_pose`` (P,), the step each pose belongs to (pose 0's group is
    step 0), and ``last_pose`` (K+1,), the pose that ends each step (``last_pose[0] = 0``:
    the start pose is the first one).
    """
    new_time = np.concatenate([[True], np.diff(pose_times) > 0])
    step_of_pose = np.cumsum(new_time) - 1
    n_steps = int(step_of_pose[-1]) + 1
    last_pose = np.zeros(n_steps, dtype=np.int64)
    last_pose[step_of_pose[1:]] = np.arange(1, pose_times.size)
    return step_of_pose.astype(np.int64), last_pose


def _merged_edges(edges: FloatArray, last_pose: IntArray) -> FloatArray:
    """Compose the odometry edges (P-1, 6: ``dx, dy, dtheta, c11, c33, t``; row ``j`` into
    pose ``j+1``) into one edge per step (K, 6): step ``i`` runs from pose
    ``last_pose[i-1]`` to ``last_pose[i]`` (poses of the first time go into step 1).

    The relative poses compose in SE(2); the variances add (the rotation of the position
    covariance between the merged edges is neglected: they are instantaneous, i.e. short).
    """
    if last_pose.size - 1 == edges.shape[0]:
        return edges
    out = np.empty((last_pose.size - 1, 6))
    for i in range(1, last_pose.size):
        x = y = th = c11 = c33 = 0.0
        for dx, dy, dth, v11, v33, _ in edges[int(last_pose[i - 1]):int(last_pose[i])]:
            c, s = math.cos(th), math.sin(th)
            x, y, th = x + c * dx - s * dy, y + s * dx + c * dy, th + dth
            c11, c33 = c11 + v11, c33 + v33
        out[i - 1] = (x, y, th, c11, c33, edges[int(last_pose[i]) - 1, 5])
    return out


def _robot_track(path: Path, robot: _Robot, label: str, notes: list[str]) -> dict[str, Any]:
    """One robot's own steps: the step of each pose (P,), true poses at the steps
    (K_r+1, 3), step times (K_r+1,), odometry (K_r, 4) and per-step variances of distance
    and heading (K_r, 2); poses that repeat a time merge into one step."""
    idx = np.array(sorted(robot.poses))
    if idx.size < 2:
        raise DataError(f"{path}: one pose record of robot {robot.letter}; a recording "
                        "needs at least two poses (and the odometry between them)")
    if np.any(np.diff(idx) != 1):
        raise DataError(f"{path}: poses of robot {robot.letter} must be numbered "
                        "consecutively, found gaps")
    missing = [int(k) for k in idx[1:] if int(k) not in robot.edges]
    if missing:
        raise DataError(f"{path}: no odometry edge into pose {robot.letter}{missing[0]}")
    table = np.array([robot.poses[int(k)] for k in idx])
    pose_times = table[:, 0].copy()
    if idx.size > 1 and np.all(pose_times == pose_times[0]):
        pose_times = np.arange(idx.size, dtype=float)
        notes.append(f"{label}all poses carry the same time; nominal period 1 s used")
    back = np.flatnonzero(np.diff(pose_times) < 0)
    if back.size:
        k = int(idx[back[0] + 1])
        raise DataError(f"{path}: pose {robot.letter}{k} is earlier than pose "
                        f"{robot.letter}{k - 1} (pose times must not decrease)")
    step_of_pose, last_pose = _steps_from_times(pose_times)
    if last_pose.size < idx.size:
        notes.append(f"{label}{idx.size - last_pose.size} poses share their time with the "
                     "pose before; their odometry is merged into one step per time")
    times = pose_times[last_pose]
    table = table[last_pose]
    dt = np.diff(times)
    e = _merged_edges(np.array([robot.edges[int(k)] for k in idx[1:]]).reshape(-1, 6),
                      last_pose)
    dist = np.sign(e[:, 0]) * np.hypot(e[:, 0], e[:, 1])
    odometry = np.column_stack([times[1:], dt, dist / dt, e[:, 2] / dt])
    lateral = float(np.max(np.abs(e[:, 1]))) if e.shape[0] else 0.0
    if lateral > 1e-9:  # below: the rounding of a 3-D file's integrated chain
        notes.append(f"{label}odometry edges have lateral components up to {lateral:.3g} m "
                     "(converted to the unicycle step, see phalanx.io.pyfg)")
    return {"first": int(idx[0]), "step_of_pose": step_of_pose, "times": times,
            "pose_index": idx[last_pose],
            "poses": table[:, 1:4].copy(), "odometry": odometry, "var": e[:, 3:5], "dt": dt}


def read_pyfg(path: str | Path, sigma_range_m: float | None = None) -> Recording:
    """Read a pyfg file, 2-D or 3-D, one robot or several, as a
    :class:`~phalanx.datasets.Recording`.

    Several robots become a team (:attr:`Recording.n_rovers` > 1): robots in letter order
    are rovers ``0, 1, ...``; their steps interleave by time; a range between two robots'
    poses attaches to the later of the two poses' steps.

    Parameters
    ----------
    path : the ``.pyfg`` file.
    sigma_range_m : range std to claim; default the square root of the median
        ``EDGE_RANGE`` variance.

    Raises
    ------
    DataError naming the line of the first record this reader cannot represent.
    """
    path = Path(path)
    text = read_text_file(path, "pyfg file", DataError)
    robots: dict[str, _Robot] = {}
    landmarks: dict[int, tuple[float, float]] = {}
    landmark_z: dict[int, float] = {}
    dimension = 0
    ranges: list[tuple[float, str, int, str, int, float, float, int]] = []
    notes: list[str] = []

    def robot_of(letter: str) -> _Robot:
        return robots.setdefault(letter, _Robot(letter))

    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        kind = tok[0]
        if kind in _UNSUPPORTED:
            raise DataError(f"{path}:{line_no}: {kind}: {_UNSUPPORTED[kind]}")
        if kind not in _FIELDS:
            raise DataError(f"{path}:{line_no}: unknown record type '{kind}'")
        dim = _DIMENSION.get(kind, dimension)
        if dimension and dim != dimension:
            raise DataError(f"{path}:{line_no}: {kind} is a {dim}-D record in a {dimension}-D "
                            "file (a pyfg file is 2-D or 3-D throughout)")
        dimension = dim
        if kind.endswith(":PRIOR"):
            # accepted and ignored; checked for shape only
            if kind in ("VERTEX_SE2:PRIOR", "VERTEX_SE3:QUAT:PRIOR"):
                letter, idx = _name(path, line_no, tok[2])
                poses = robot_of(letter).poses
                if idx != 0 and not (poses and idx == min(poses)):
                    raise DataError(f"{path}:{line_no}: a pose prior on {tok[2]} (not the first "
                                    "pose) is not supported")
            notes.append(f"line {line_no}: {kind} ignored")
            continue
        if len(tok) != _FIELDS[kind]:
            raise DataError(f"{path}:{line_no}: {kind} needs {_FIELDS[kind]} fields, got "
                            f"{len(tok)}")
        if kind == "VERTEX_SE2":
            letter, idx = _name(path, line_no, tok[2])
            if letter == "L":
                raise DataError(f"{path}:{line_no}: pose named {tok[2]}: L is for landmarks")
            t, x, y, th = _floats(path, line_no, [tok[1], *tok[3:6]])
            poses = robot_of(letter).poses
            if idx in poses:
                raise DataError(f"{path}:{line_no}: pose {tok[2]} given twice")
            poses[idx] = (t, x, y, th)
        elif kind == "VERTEX_XY":
            letter, idx = _name(path, line_no, tok[1])
            if letter != "L":
                raise DataError(f"{path}:{line_no}: landmark named {tok[1]}: landmark names "
                                "start with L")
            x, y = _floats(path, line_no, tok[2:4])
            landmarks[idx] = (x, y)
        elif kind == "VERTEX_SE3:QUAT":
            letter, idx = _name(path, line_no, tok[2])
            if letter == "L":
                raise DataError(f"{path}:{line_no}: pose named {tok[2]}: L is for landmarks")
            t, x, y, z, *quat = _floats(path, line_no, [tok[1], *tok[3:10]])
            rot = _rotation(path, line_no, quat)
            robot = robot_of(letter)
            if idx in robot.poses:
                raise DataError(f"{path}:{line_no}: pose {tok[2]} given twice")
            robot.poses[idx] = (t, x, y, _yaw(rot))
            robot.z[idx] = z
            robot.rotations[idx] = rot
        elif kind == "VERTEX_XYZ":
            letter, idx = _name(path, line_no, tok[1])
            if letter != "L":
                raise DataError(f"{path}:{line_no}: landmark named {tok[1]}: landmark names "
                                "start with L")
            x, y, z = _floats(path, line_no, tok[2:5])
            landmarks[idx] = (x, y)
            landmark_z[idx] = z
        elif kind == "EDGE_SE2":
            robot, ib = _odometry_edge(path, line_no, tok, robots, robot_of)
            vals = _floats(path, line_no, tok[4:13])
            dx, dy, dth, c11, _, _, c22, _, c33 = vals
            if min(c11, c22, c33) < 0:
                raise DataError(f"{path}:{line_no}: EDGE_SE2 variances c11, c22 and c33 must "
                                "not be negative")
            robot.edges[ib] = (dx, dy, dth, c11, c33, _floats(path, line_no, tok[1:2])[0])
        elif kind == "EDGE_SE3:QUAT":
            robot, ib = _odometry_edge(path, line_no, tok, robots, robot_of)
            t, *vals = _floats(path, line_no, [tok[1], *tok[4:32]])
            cov = vals[7:]  # upper triangle, row by row: x y z, then the rotation
            diagonal = [cov[i] for i in (0, 6, 11, 15, 18, 20)]
            if min(diagonal) < 0:
                raise DataError(f"{path}:{line_no}: EDGE_SE3:QUAT variances (the diagonal of "
                                "its 6x6 covariance) must not be negative")
            robot.edges_3d[ib] = (np.array(vals[:3]), _rotation(path, line_no, vals[3:7]),
                                  cov[0], cov[20], t)
        else:  # EDGE_RANGE
            la, ia = _name(path, line_no, tok[2])
            lb, ib = _name(path, line_no, tok[3])
            if la == lb and la != "L":
                raise DataError(f"{path}:{line_no}: a range between two poses of one robot "
                                f"({tok[2]}, {tok[3]}) is not supported")
            t, r, var = _floats(path, line_no, [tok[1], tok[4], tok[5]])
            # a noisy range of two members side by side (a node dropped at the rover) can
            # read below zero; only its variance must be positive
            if not var > 0:
                raise DataError(f"{path}:{line_no}: EDGE_RANGE variance must be positive")
            ranges.append((t, la, ia, lb, ib, r, var, line_no))

    if not any(rb.poses for rb in robots.values()):
        raise DataError(f"{path}: no pose record (VERTEX_SE2 or VERTEX_SE3:QUAT: a pyfg "
                        "recording needs the robot's poses)")
    letters = sorted(robots)
    team = len(letters) > 1
    known_z = [_planar_edges(robots[a]) for a in letters] if dimension == 3 else []
    tracks = [_robot_track(path, robots[a], f"robot {a}: " if team else "", notes)
              for a in letters]
    # the team's steps: every robot's own steps merged by time (stable: robot order on ties)
    rover_of_step = np.concatenate([np.full(t["odometry"].shape[0], r, dtype=np.int64)
                                    for r, t in enumerate(tracks)])
    odometry = np.concatenate([t["odometry"] for t in tracks])
    order = np.argsort(odometry[:, 0], kind="stable")
    odometry, rover_of_step = odometry[order], rover_of_step[order]
    team_step = np.empty(order.size, dtype=np.int64)
    team_step[order] = np.arange(1, order.size + 1)
    offsets = np.cumsum([0] + [t["odometry"].shape[0] for t in tracks])
    # step_of[r][k]: the team step that ends robot r's own step k (0: its first pose)
    step_of = [np.concatenate([[0], team_step[offsets[r]:offsets[r + 1]]])
               for r in range(len(tracks))]
    t0 = min(float(t["times"][0]) for t in tracks)
    times = np.concatenate([[t0], odometry[:, 0]])

    beacon_ids = np.array(sorted(landmarks), dtype=np.int64)
    beacon_xy = np.array([landmarks[int(b)] for b in beacon_ids]).reshape(-1, 2)
    rank = {a: r for r, a in enumerate(letters)}
    r_t, r_step, r_from, r_to, r_val, r_var = [], [], [], [], [], []
    for t, la, ia, lb, ib, r, var, line_no in ranges:
        # a range between landmarks happens at its own time; one with a pose at that pose's
        ends, step = [], int(np.searchsorted(times, t, side="left"))
        if la != "L" or lb != "L":
            step = 0
        for letter, i in ((la, ia), (lb, ib)):
            if letter == "L":
                if i not in landmarks:
                    raise DataError(f"{path}:{line_no}: range to landmark L{i}, which has no "
                                    "VERTEX_XY / VERTEX_XYZ record")
                ends.append(i)
                continue
            if letter not in rank or i not in robots[letter].poses:
                raise DataError(f"{path}:{line_no}: range from pose {letter}{i}, which has "
                                "no pose record")
            rover = rank[letter]
            ends.append(rover_member(rover))
            own = tracks[rover]["step_of_pose"][i - tracks[rover]["first"]]
            step = max(step, int(step_of[rover][own]))
        a, b = ends
        if b < 0 <= a:
            a, b = b, a  # the rover measures; between two rovers, the first one named
        # a team orders a step's ranges by their own times (see to_stream)
        r_t.append(t if team or (la == "L" and lb == "L") else float(times[step]))
        r_step.append(step)
        r_from.append(a)
        r_to.append(b)
        r_val.append(r)
        r_var.append(var)
    r_steps = np.array(r_step, dtype=np.int64)
    by_step = np.lexsort((np.array(r_t), r_steps))
    sig_r = sigma_range_m
    if sig_r is None:
        sig_r = float(math.sqrt(np.median(r_var))) if r_var else 0.3
    var_e = np.concatenate([t["var"] for t in tracks])
    dt_e = np.concatenate([t["dt"] for t in tracks])
    sig_v = float(np.median(np.sqrt(var_e[:, 0]) / dt_e)) if dt_e.size else None
    sig_w = float(np.median(np.sqrt(var_e[:, 1]) / dt_e)) if dt_e.size else None
    # each robot's true pose at every team step: held between its own steps
    held = np.stack([t["poses"][np.searchsorted(s, np.arange(times.size), side="right") - 1]
                     for t, s in zip(tracks, step_of, strict=True)], axis=1)
    start_poses = np.array([t["poses"][0] for t in tracks])
    return Recording(
        name=path.stem,
        source=str(path),
        times_s=times,
        odometry=odometry,
        start_pose=start_poses[0].copy(),
        true_poses=None if team else tracks[0]["poses"],
        beacon_ids=beacon_ids,
        beacon_xy=beacon_xy,
        range_t_s=np.array(r_t)[by_step],
        range_from=np.array(r_from, dtype=np.int64)[by_step],
        range_to=np.array(r_to, dtype=np.int64)[by_step],
        range_m=np.array(r_val, dtype=float)[by_step],
        sigma_range_m=sig_r,
        sigma_range_stated=bool(r_var) or sigma_range_m is not None,
        sigma_speed_mps=sig_v,
        sigma_turn_rate_radps=sig_w,
        notes=tuple(notes),
        robots=tuple(letters),
        odometry_rover=rover_of_step,
        start_poses=start_poses,
        team_true_poses=held,
        range_steps_given=r_steps[by_step],
        **(_heights_3d([robots[a] for a in letters], tracks, step_of, known_z, beacon_ids,
                       landmark_z) if dimension == 3 else {}),
    )


def _heights_3d(robots: list[_Robot], tracks: list[dict[str, Any]], step_of: list[IntArray],
                known_z: list[dict[int, float]], beacon_ids: IntArray,
                landmark_z: dict[int, float]) -> dict[str, FloatArray]:
    """The :class:`Recording` height fields of a 3-D file: true and known (integrated)
    heights at the steps (K+1,), or for a team at every team step per robot (K+1, R), held
    between its own steps; the beacons' surveyed heights."""
    n_steps = int(max(s[-1] for s in step_of)) + 1
    true_z, own_z = [], []
    for robot, track, steps, known in zip(robots, tracks, step_of, known_z, strict=True):
        poses = [int(k) for k in track["pose_index"]]
        held = np.searchsorted(steps, np.arange(n_steps), side="right") - 1
        true_z.append(np.array([robot.z[k] for k in poses])[held])
        own_z.append(np.array([known[k] for k in poses])[held])
    team = len(robots) > 1
    return {"true_z_m": np.stack(true_z, axis=1) if team else true_z[0],
            "rover_z_m": np.stack(own_z, axis=1) if team else own_z[0],
            "beacon_z_m": np.array([landmark_z[int(b)] for b in beacon_ids], dtype=float)}


def _fmt(x: float) -> str:
    return repr(float(x))


def _team_letters(n: int, first: str = "A") -> list[str]:
    """``n`` robot letters from ``first`` on, skipping ``L`` (reserved for landmarks)."""
    letters = [c for c in "ABCDEFGHIJKMNOPQRSTUVWXYZ" if c >= first]
    if n > len(letters):
        raise DataError(f"a pyfg file names at most {len(letters)} robots from '{first}'")
    return letters[:n]


@dataclass(frozen=True)
class _Track:
    """One rover of a simulation as written: its letter, its own steps (team steps), its
    true poses (K_r+1, 3) and ground heights (K_r+1,; ``None`` flat) at them, and the
    odometry sigmas the estimator is told (speed m/s, turn rate rad/s)."""

    letter: str
    steps: IntArray
    poses: FloatArray
    ground_z_m: FloatArray | None
    sigma_speed_mps: float
    sigma_turn_rate_radps: float


def _tracks(result: Any, robot: str) -> tuple[list[_Track], Any]:
    """Every rover's :class:`_Track` and the estimator setup of the run (its map)."""
    truth = result.truth
    if hasattr(truth, "rover_steps"):  # a team (phalanx.simulation.team)
        from phalanx.simulation.team import team_setup

        setup = team_setup(result.scenario, truth, truth.start_poses)
        z = truth.rover_z_m
        return [_Track(letter, truth.rover_steps[r], truth.rover_poses(r),
                       None if z is None else z[truth.rover_steps[r], r],
                       *setup.odometry_sigmas(r))
                for r, letter in enumerate(_team_letters(truth.n_rovers, robot))], setup
    from phalanx.simulation.run import estimator_setup

    setup = estimator_setup(result.scenario, truth)
    poses = truth.rover_poses
    return [_Track(robot, np.arange(poses.shape[0]), poses, truth.rover_z_m,
                   setup.sigma_speed_mps, setup.sigma_turn_rate_radps)], setup


def _lines_2d(result: Any, tracks: list[_Track]) -> list[str]:
    """The vertex and odometry records of a flat simulation (``VERTEX_SE2``, ``EDGE_SE2``)."""
    stream, times = result.stream, result.stream.times_s
    lines: list[str] = []
    for tr in tracks:
        for k in range(tr.poses.shape[0]):
            x, y, th = tr.poses[k]
            lines.append(f"VERTEX_SE2 {_fmt(times[tr.steps[k]])} {tr.letter}{k} {_fmt(x)} "
                         f"{_fmt(y)} {_fmt(th)}")
    for node in sorted(stream.node_ids):
        x, y = result.truth.node_xy[node]
        lines.append(f"VERTEX_XY L{node} {_fmt(x)} {_fmt(y)}")
    for tr in tracks:
        for k in range(1, tr.poses.shape[0]):
            t, dt, v, w = stream.odometry[tr.steps[k] - 1]
            var_xy = (tr.sigma_speed_mps * dt) ** 2
            var_th = (tr.sigma_turn_rate_radps * dt) ** 2
            cov = [var_xy, 0.0, 0.0, var_xy, 0.0, var_th]
            lines.append(
                f"EDGE_SE2 {_fmt(t)} {tr.letter}{k - 1} {tr.letter}{k} {_fmt(v * dt)} 0.0 "
                f"{_fmt(w * dt)} " + " ".join(_fmt(c) for c in cov)
            )
    return lines


def _upper_triangle(diagonal: list[float]) -> list[float]:
    """The upper triangle, row by row, of the diagonal matrix with ``diagonal``."""
    n = len(diagonal)
    return [diagonal[i] if i == j else 0.0 for i in range(n) for j in range(i, n)]


def _lines_3d(result: Any, tracks: list[_Track], setup: Any) -> list[str]:
    """The vertex and odometry records of a run on terrain, one rover or a team
    (``VERTEX_SE3:QUAT``, ``VERTEX_XYZ``, ``EDGE_SE3:QUAT``): the antennas' true positions
    (the ground height plus the antenna height, so that every range is the distance between
    its two vertices), each rover's attitude from its heading and the slope along it (no
    roll), and per step the odometry's distance along the body's x axis (along the ground)
    with the relative rotation of the turn and the change of pitch, as an IMU-aided
    odometry reports it."""
    truth, stream, times = result.truth, result.stream, result.stream.times_s
    if setup.terrain is None:
        raise DataError("3-D pyfg export needs the run's terrain (the scenario's [terrain])")
    antenna = setup.antenna_height_m
    pitches = []
    lines: list[str] = []
    for tr in tracks:
        assert tr.ground_z_m is not None  # a run on terrain has its heights
        u = np.column_stack([np.cos(tr.poses[:, 2]), np.sin(tr.poses[:, 2])])
        pitch = np.arctan(np.sum(setup.terrain.gradient(tr.poses[:, :2]) * u, axis=1))
        pitches.append(pitch)
        for k in range(tr.poses.shape[0]):
            x, y, th = tr.poses[k]
            quat = " ".join(_fmt(q) for q in _quaternion(_attitude(th, pitch[k])))
            lines.append(f"VERTEX_SE3:QUAT {_fmt(times[tr.steps[k]])} {tr.letter}{k} {_fmt(x)} "
                         f"{_fmt(y)} {_fmt(tr.ground_z_m[k] + antenna)} {quat}")
    for node in sorted(stream.node_ids):
        x, y = truth.node_xy[node]
        lines.append(f"VERTEX_XYZ L{node} {_fmt(x)} {_fmt(y)} "
                     f"{_fmt(truth.node_z_m[node] + antenna)}")
    for tr, pitch in zip(tracks, pitches, strict=True):
        for k in range(1, tr.poses.shape[0]):
            t, dt, v, w = stream.odometry[tr.steps[k] - 1]
            rel = _attitude(0.0, pitch[k - 1]).T @ _attitude(w * dt, pitch[k])
            quat = " ".join(_fmt(q) for q in _quaternion(rel))
            cov = _upper_triangle([(tr.sigma_speed_mps * dt) ** 2] * 3
                                  + [(tr.sigma_turn_rate_radps * dt) ** 2] * 3)
            lines.append(f"EDGE_SE3:QUAT {_fmt(t)} {tr.letter}{k - 1} {tr.letter}{k} "
                         f"{_fmt(v * dt)} 0.0 0.0 {quat} " + " ".join(_fmt(c) for c in cov))
    return lines


def write_pyfg(result: SimulationResult | TeamSimulationResult, path: str | Path,
               robot: str = "A") -> Path:
    """Write a phalanx simulation (truth and measurements) as a pyfg file.

    Parameters
    ----------
    result : from :func:`phalanx.simulate`, or a team's from
        :func:`phalanx.simulation.team.simulate_team` (robots ``A, B, ...``, ranges between
        rovers as pose-pose ``EDGE_RANGE``). A run on terrain is written in 3-D
        (``VERTEX_SE3:QUAT``, ``VERTEX_XYZ``, ``EDGE_SE3:QUAT``; one rover or a team).
    path : output file (written atomically).
    robot : the (first) robot's letter (not ``L``).

    Returns
    -------
    The path written.
    """
    if not (len(robot) == 1 and robot.isupper() and robot != "L"):
        raise DataError(f"robot letter must be one capital letter other than L, got '{robot}'")
    stream = result.stream
    tracks, setup = _tracks(result, robot)
    if result.truth.rover_z_m is not None:
        lines = _lines_3d(result, tracks, setup)
    else:
        lines = _lines_2d(result, tracks)

    def name(member: int, step: int) -> str:
        if member >= 0:
            return f"L{member}"
        tr = tracks[-1 - member]
        return f"{tr.letter}{int(np.searchsorted(tr.steps, step, side='right')) - 1}"

    for step, member, other, t, r, sigma in zip(
        stream.range_step, stream.range_member, stream.range_other, stream.range_t_s,
        stream.range_m, stream.range_sigmas(), strict=True,
    ):
        lines.append(f"EDGE_RANGE {_fmt(t)} {name(member, step)} {name(other, step)} "
                     f"{_fmt(r)} {_fmt(sigma**2)}")
    from phalanx.io.atomic import atomic_write_bytes

    out = Path(path)
    atomic_write_bytes(out, ("\n".join(lines) + "\n").encode())
    return out
