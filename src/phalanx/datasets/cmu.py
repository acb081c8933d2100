"""Loader for the CMU "ranging radios" recordings (Djugash, Hamner, Roth 2009).

Two layouts of one recording are read:

``.mat`` (``scipy.io.loadmat``), one row per record:

======  ==========================================  =====================================
name    columns                                     meaning
======  ==========================================  =====================================
``GT``  time s, x m, y m, heading rad               ground-truth robot path (RTK GPS)
``DR``  time s, delta distance m, delta heading rad  odometry input
``DRp`` time s, x m, y m, heading rad               dead-reckoned path from ``DR`` (optional)
``TL``  beacon id, x m, y m                         surveyed beacon positions
``TD``  time s, sender id, receiver id, range m     range measurements
======  ==========================================  =====================================

Text pair ``NAME_DR.txt`` + ``NAME_TD.txt`` (whitespace separated, columns as ``DR`` and
``TD``). The pair holds no ground truth and no beacon survey; ``NAME_GT.txt`` and
``NAME_TL.txt`` beside them are used when they exist. Without them the recording has no
truth (``unknown`` mode only, no error metrics) and its frame is the start pose.

Members: ids listed in ``TL`` are beacons; any other id in ``TD`` is a radio on the robot and
becomes ``ROVER``. A range between two beacons is a node-to-node range; one between two
robot radios says nothing about the map and is dropped (counted in the notes). Without
``TL``, senders are robot radios and receivers beacons.

Heading convention (checked, not assumed): the ``GT`` heading column of these files is not
always the direction of travel (in Plaza 2 it points backwards: travel = ``pi + GT``).
:func:`heading_convention` compares the column, under each candidate convention (as is,
``+ pi``, compass ``pi/2 - h`` and its reverse), with the direction of travel measured from
the ``GT`` positions wherever the robot moves, and keeps the one that agrees (median
difference under 20 degrees); if none does, the start heading comes from the first metres
of ``GT`` travel. Odometry replays as the unicycle of :mod:`phalanx.models.motion`: each
``DR`` record moves ``delta distance`` along the heading it starts with, then turns by
``delta heading``; from the start pose this reproduces ``DRp``
(:func:`dead_reckoning_mismatch_m`).

Time base: see :mod:`phalanx.datasets.recording`. The step times are the ``DR`` times,
preceded by the start time (the first ``GT`` time when it precedes the first ``DR`` record,
else one median ``DR`` period before it).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from phalanx.datasets.recording import Recording, travel_chords
from phalanx.errors import DataError
from phalanx.events import ROVER
from phalanx.io.text import read_text_file
from phalanx.models.angles import wrap_angle
from phalanx.types import FloatArray, IntArray

DEFAULT_SIGMA_RANGE_M = 0.46
"""Range std of these UWB radios where a recording shows none itself: the spread of Plaza 2's
ranges during its 21 s initial standstill (97 ranges to 4 beacons, robust;
:func:`~phalanx.datasets.recording.standstill_range_spread`), a property of the radios
measured without ground truth (0.44 m from 85 ranges while the standstill threshold was
0.02 m/s, which cut the standstill at 17 s). A recording with enough ranges while driving
or at a standstill uses its own spread (:func:`phalanx.datasets.evaluate.range_sigma`), so
this is used only without either: exactly where a one-rover recording has fewer than
:data:`~phalanx.datasets.recording.DRIVING_RANGES_MIN` (50) driving ranges that qualify
(odometry above the standstill speed, no dropout in the 5-range window) and fewer than
:data:`~phalanx.datasets.recording.STANDSTILL_RANGES_MIN` (20) standstill ranges in groups of
5 or more per pair and stretch, and for every team recording (both spreads are one-rover
only); ``--plain`` also keeps it. Its provenance is Plaza 2 alone, the only recording of
these radios here; Plaza 2's own driving ranges are noisier (0.56 m), so on a recording of
ranges taken while driving it is about 18 % low (docs/datasets.md "Range sigma").
Before: an assumed 0.3 m."""

HEADING_AGREEMENT_RAD = math.radians(20.0)
"""A heading convention is accepted when its median difference to travel is below this."""

TRAVEL_WINDOW_M = 1.0
"""Displacement over which the direction of travel is measured from ground truth."""

MIN_ROWS = 2
"""Fewest rows of any table (see :func:`_check_table`)."""

MAX_ID = 2**31 - 1
"""Largest radio id (ids are matrix entries stored as floats; beyond this they are noise)."""

_COLUMNS = {"GT": 4, "DR": 3, "DRp": 4, "TL": 3, "TD": 4}
_CONVENTIONS: tuple[tuple[str, float, float], ...] = (
    # name, sign, offset: heading = sign * h + offset
    ("as is", 1.0, 0.0),
    ("reversed (pi + h)", 1.0, math.pi),
    ("compass (pi/2 - h)", -1.0, math.pi / 2),
    ("reversed compass (3 pi/2 - h)", -1.0, 3 * math.pi / 2),
)


def load_cmu(path: str | Path, sigma_range_m: float = DEFAULT_SIGMA_RANGE_M) -> Recording:
    """Read a CMU ranging-radio recording: a ``.mat`` file or one file of the text pair.

    Parameters
    ----------
    path : ``NAME.mat``, ``NAME_DR.txt`` or ``NAME_TD.txt``.
    sigma_range_m : range std the recording claims for its estimators.

    Raises
    ------
    DataError naming the file and what is wrong.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    if path.suffix.lower() == ".mat":
        tables = _read_mat(path)
    elif path.name.endswith(("_DR.txt", "_TD.txt")):
        tables = _read_text_pair(path)
    else:
        raise DataError(
            f"{path}: not a CMU ranging recording (expected NAME.mat, NAME_DR.txt or NAME_TD.txt)"
        )
    return _build(path, tables, sigma_range_m)


# --- reading --------------------------------------------------------------------------
def _check_table(path: Path, name: str, table: object) -> FloatArray:
    try:
        arr = np.asarray(table, dtype=float)
    except (ValueError, TypeError):
        kind = getattr(getattr(table, "dtype", None), "kind", type(table).__name__)
        raise DataError(f"{path}: {name} must be a numeric matrix (got data of kind "
                        f"'{kind}', e.g. text or cells)") from None
    columns = _COLUMNS[name]
    if arr.ndim == 1 and arr.size == columns:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] < columns:
        raise DataError(
            f"{path}: {name} must have {columns} columns (one row per record), "
            f"got shape {arr.shape}"
        )
    if arr.shape[0] <= columns < arr.shape[1] // 2:
        raise DataError(f"{path}: {name} has shape {arr.shape}: looks transposed (expected "
                        f"one row per record and {columns} columns)")
    arr = arr[:, :columns]
    if arr.shape[0] == 0:
        raise DataError(f"{path}: {name} is empty")
    if arr.shape[0] < MIN_ROWS:
        raise DataError(f"{path}: {name} has {arr.shape[0]} row; at least {MIN_ROWS} are "
                        "needed (a one-row table is more likely truncated or transposed, and "
                        "no path, range log or map is defined by one record)")
    bad = ~np.isfinite(arr)
    if name == "GT":
        bad[:, 3] = False  # a missing heading is allowed; travel gives it
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        raise DataError(f"{path}: {name} row {row + 1} holds a non-finite value")
    return arr


def _read_mat(path: Path) -> dict[str, FloatArray]:
    from scipy.io import loadmat

    try:
        raw = loadmat(path)
    except Exception as exc:  # scipy raises several types for corrupt files
        raise DataError(f"{path}: cannot be read as a MATLAB file ({exc})") from None
    missing = [k for k in ("DR", "TD") if k not in raw]
    if missing:
        raise DataError(
            f"{path}: missing matrix {', '.join(missing)} (a CMU ranging file has GT, DR, "
            "DRp, TL, TD)"
        )
    return {k: _check_table(path, k, raw[k]) for k in _COLUMNS if k in raw}


def _load_txt(path: Path, name: str) -> FloatArray:
    text = read_text_file(path, "text table", DataError)
    try:
        table = np.loadtxt(io.StringIO(text), ndmin=2)
    except ValueError as exc:
        raise DataError(f"{path}: cannot be read as whitespace-separated numbers ({exc})") from None
    return _check_table(path, name, table)


def _read_text_pair(path: Path) -> dict[str, FloatArray]:
    stem = path.name[: -len("_DR.txt")]
    folder = path.parent
    tables: dict[str, FloatArray] = {}
    for name in ("DR", "TD"):
        p = folder / f"{stem}_{name}.txt"
        if not p.exists():
            raise DataError(f"{path}: its partner {p.name} is missing (the text pair is "
                            f"{stem}_DR.txt and {stem}_TD.txt)")
        tables[name] = _load_txt(p, name)
    for name in ("GT", "TL"):
        p = folder / f"{stem}_{name}.txt"
        if p.exists():
            tables[name] = _load_txt(p, name)
    return tables


# --- conventions --------------------------------------------------------------------------
def travel_headings(
    xy: FloatArray, window_m: float = TRAVEL_WINDOW_M
) -> tuple[IntArray, FloatArray]:
    """Direction of travel (rad) at rows where the path moves ``window_m`` within a few rows.

    For each row ``i`` the first later row ``j`` at least ``window_m`` away
    (:func:`~phalanx.datasets.recording.travel_chords`) gives ``atan2`` of ``xy[j] -
    xy[i]``. Returns the rows (M,) and headings (M,).
    """
    i, j = travel_chords(xy, window_m)
    d = xy[j] - xy[i]
    return i, np.arctan2(d[:, 1], d[:, 0])


def heading_convention(gt: FloatArray) -> tuple[str, float, float, float]:
    """Which convention maps the ``GT`` heading column onto the direction of travel.

    Returns ``(name, sign, offset_rad, median_abs_difference_rad)``; ``name`` is ``""`` when
    none agrees within :data:`HEADING_AGREEMENT_RAD` (or the column is missing).
    """
    rows, travel = travel_headings(gt[:, 1:3])
    heading = gt[rows, 3]
    ok = np.isfinite(heading)
    if ok.sum() < 3:
        return "", 1.0, 0.0, math.nan
    best = ("", 1.0, 0.0, math.inf)
    for name, sign, offset in _CONVENTIONS:
        diff = np.abs(wrap_angle(sign * heading[ok] + offset - travel[ok]))
        med = float(np.median(diff))
        if med < best[3]:
            best = (name, sign, offset, med)
    if best[3] > HEADING_AGREEMENT_RAD:
        return "", 1.0, 0.0, best[3]
    return best


def _start_heading_from_travel(gt: FloatArray, window_m: float = 2.0) -> float | None:
    disp = np.linalg.norm(gt[:, 1:3] - gt[0, 1:3], axis=1)
    far = np.flatnonzero(disp >= window_m)
    if far.size == 0:
        return None
    d = gt[far[0], 1:3] - gt[0, 1:3]
    return float(math.atan2(d[1], d[0]))


def _interp_poses(gt: FloatArray, times: FloatArray, sign: float, offset: float) -> FloatArray:
    out = np.full((times.shape[0], 3), np.nan)
    inside = (times >= gt[0, 0]) & (times <= gt[-1, 0])
    out[inside, 0] = np.interp(times[inside], gt[:, 0], gt[:, 1])
    out[inside, 1] = np.interp(times[inside], gt[:, 0], gt[:, 2])
    h = gt[:, 3]
    if np.isfinite(h).all():
        unwrapped = np.unwrap(sign * h + offset)
        out[inside, 2] = wrap_angle(np.interp(times[inside], gt[:, 0], unwrapped))
    return out


# --- building -------------------------------------------------------------------------------
def _odometry(path: Path, dr: FloatArray, t0: float) -> tuple[FloatArray, FloatArray]:
    times = np.concatenate([[t0], dr[:, 0]])
    dt = np.diff(times)
    if np.any(dt <= 0):
        row = int(np.flatnonzero(dt <= 0)[0])
        raise DataError(
            f"{path}: DR times must increase (row {row + 1} at {times[row + 1]:.4f} s "
            f"after {times[row]:.4f} s)"
        )
    odometry = np.column_stack([dr[:, 0], dt, dr[:, 1] / dt, dr[:, 2] / dt])
    return times, odometry


def _members(
    path: Path, td: FloatArray, beacon_ids: IntArray | None
) -> tuple[IntArray, IntArray, IntArray, list[str]]:
    """(from, to, keep mask, notes) with robot radios mapped to ``ROVER``."""
    notes: list[str] = []
    ids = td[:, 1:3]
    bad_ids = (ids != np.round(ids)) | (ids < 0) | (ids > MAX_ID)
    if bad_ids.any():
        row = int(np.flatnonzero(bad_ids.any(axis=1))[0])
        raise DataError(f"{path}: TD row {row + 1}: sender and receiver ids must be "
                        "non-negative integers")
    sender = td[:, 1].astype(np.int64)
    receiver = td[:, 2].astype(np.int64)
    if beacon_ids is None:
        robot = set(np.unique(sender).tolist())
        clash = robot & set(np.unique(receiver).tolist())
        if clash:
            raise DataError(f"{path}: without a beacon survey (TL) ids {sorted(clash)} are both "
                            "senders and receivers; cannot tell robot radios from beacons")
        is_beacon_s = np.zeros(sender.shape, bool)
        is_beacon_r = np.ones(receiver.shape, bool)
    else:
        bset = set(beacon_ids.tolist())
        is_beacon_s = np.array([s in bset for s in sender])
        is_beacon_r = np.array([r in bset for r in receiver])
    frm = np.where(is_beacon_s, sender, ROVER)
    to = np.where(is_beacon_r, receiver, ROVER)
    keep = (frm != ROVER) | (to != ROVER)
    # keep the rover as the measuring member of rover-beacon ranges
    swap = (frm != ROVER) & (to == ROVER)
    frm, to = np.where(swap, to, frm), np.where(swap, frm, to)
    if (~keep).any():
        notes.append(f"{int((~keep).sum())} ranges between two robot radios dropped")
    n_bb = int(((frm != ROVER) & (to != ROVER)).sum())
    if n_bb:
        notes.append(f"{n_bb} beacon-to-beacon ranges kept as node-to-node ranges")
    return frm.astype(np.int64), to.astype(np.int64), keep, notes


def _build(path: Path, tables: dict[str, FloatArray], sigma_range_m: float) -> Recording:
    dr = tables["DR"]
    td = tables["TD"]
    gt = tables.get("GT")
    tl = tables.get("TL")
    notes: list[str] = []

    if gt is not None and np.any(np.diff(gt[:, 0]) <= 0):
        raise DataError(f"{path}: GT times must increase")
    period = float(np.median(np.diff(dr[:, 0]))) if dr.shape[0] > 1 else 0.1
    if gt is not None and gt[0, 0] < dr[0, 0]:
        t0 = float(gt[0, 0])
    else:
        t0 = float(dr[0, 0] - period)
        notes.append("start time taken one median DR period before the first DR record")
    times, odometry = _odometry(path, dr, t0)

    # beacons
    if tl is not None:
        if np.any(tl[:, 0] != np.round(tl[:, 0])) or np.any(tl[:, 0] < 0) or np.any(
            tl[:, 0] > MAX_ID
        ):
            raise DataError(f"{path}: TL beacon ids must be non-negative integers")
        beacon_ids = tl[:, 0].astype(np.int64)
        if np.unique(beacon_ids).size != beacon_ids.size:
            raise DataError(f"{path}: TL lists a beacon id twice")
        beacon_xy = tl[:, 1:3].copy()
    else:
        beacon_ids = None
        notes.append("no beacon survey (TL): beacon positions unknown, no map error metric")
    frm, to, keep, member_notes = _members(path, td, beacon_ids)
    notes += member_notes
    td = td[keep]
    frm, to = frm[keep], to[keep]
    if beacon_ids is None:
        beacon_ids = np.unique(to[to != ROVER]).astype(np.int64)
        beacon_xy = np.full((beacon_ids.size, 2), np.nan)
    else:
        ranged = set(np.unique(np.concatenate([frm, to])).tolist()) - {ROVER}
        unranged = [int(b) for b in beacon_ids if int(b) not in ranged]
        if unranged:
            notes.append(f"beacons {unranged} are surveyed but never ranged")
    if np.any(td[:, 3] <= 0):
        n_bad = int((td[:, 3] <= 0).sum())
        notes.append(f"{n_bad} non-positive ranges dropped")
        good = td[:, 3] > 0
        td, frm, to = td[good], frm[good], to[good]
    order = np.argsort(td[:, 0], kind="stable")
    if np.any(np.diff(td[:, 0]) < 0):
        notes.append("TD was not in time order; sorted")
    td, frm, to = td[order], frm[order], to[order]
    late = td[:, 0] > times[-1]
    if late.any():
        notes.append(f"{int(late.sum())} ranges after the last odometry record are not used")

    # ground truth, heading convention, start pose
    true_poses = None
    if gt is not None:
        name, sign, offset, med = heading_convention(gt)
        if name:
            notes.append(
                f"GT heading convention: {name} (median difference to travel "
                f"{math.degrees(med):.1f} deg)"
            )
            # between the rows that have a heading (a missing one is allowed, see above)
            known = np.isfinite(gt[:, 3])
            start_heading = float(wrap_angle(
                sign * np.interp(t0, gt[known, 0], gt[known, 3]) + offset))
        else:
            travel = _start_heading_from_travel(gt)
            if travel is None:
                raise DataError(f"{path}: GT never moves 2 m; cannot find the start heading")
            start_heading = travel
            notes.append("GT heading column disagrees with travel under every known convention; "
                         "start heading from the first 2 m of GT travel, GT heading ignored")
            sign, offset = 1.0, math.nan
        true_poses = _interp_poses(gt, times, sign, offset)
        if not name:
            true_poses[:, 2] = np.nan
        start_xy = np.array([np.interp(t0, gt[:, 0], gt[:, 1]), np.interp(t0, gt[:, 0], gt[:, 2])])
        start_pose = np.array([start_xy[0], start_xy[1], start_heading])
    else:
        start_pose = np.zeros(3)
        notes.append("no ground truth (GT): frame = start pose, no path error metric")

    drp = None
    if "DRp" in tables and tables["DRp"].shape[0] == times.shape[0]:
        drp = tables["DRp"][:, 1:4].copy()
    return Recording(
        name=path.stem.removesuffix("_DR").removesuffix("_TD"),
        source=str(path),
        times_s=times,
        odometry=odometry,
        start_pose=start_pose,
        true_poses=true_poses,
        beacon_ids=beacon_ids,
        beacon_xy=beacon_xy,
        range_t_s=td[:, 0].copy(),
        range_from=frm,
        range_to=to,
        range_m=td[:, 3].copy(),
        sigma_range_m=sigma_range_m,
        dead_reckoning_file=drp,
        notes=tuple(notes),
    )


def dead_reckoning_mismatch_m(recording: Recording) -> float:
    """Largest distance (m) between the odometry replayed from the loader's start pose
    (:meth:`Recording.dead_reckoning`) and the file's own ``DRp``; NaN without ``DRp``.

    A small value confirms both the heading convention and the odometry replay model.
    """
    if recording.dead_reckoning_file is None:
        return math.nan
    replay = recording.dead_reckoning()
    drp = recording.dead_reckoning_file
    return float(np.max(np.linalg.norm(replay[:, :2] - drp[:, :2], axis=1)))
