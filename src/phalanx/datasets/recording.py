"""A recorded drive (real data or a file from another tool) and its event stream.

A :class:`Recording` holds what a data file says, already in phalanx terms: step times, the
odometry input per step, ground truth at the step times (when the file has it), the static
beacons (ids and surveyed positions) and the raw ranges with their times. :func:`to_stream`
turns it into the same :class:`~phalanx.events.EventStream` the simulator produces, in one of
two modes:

``deployed``
    every beacon joins at step 0 with a :class:`~phalanx.events.NodePrior`: its surveyed
    position plus seeded Gaussian noise of ``sigma_prior_m`` (covariance ``sigma^2 I``), as a
    PHALANX rover would know the target it launched a node toward.
``unknown``
    every beacon joins at step 0 with a prior of ``None``: the estimator must initialise it
    from the ranges (see :mod:`phalanx.estimators.initialization`).

Time base: steps sit at the odometry records. Step ``k`` (``1..K``) is the motion from
``times_s[k-1]`` to ``times_s[k]``; a range taken at ``t`` attaches to the step whose
interval ``(times_s[k-1], times_s[k]]`` contains it, so it is applied at the end of that
interval (at most one odometry period late). Ranges at or before ``times_s[0]`` attach to
step 0; ranges after the last step are dropped and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Final, Literal

import numpy as np

from phalanx.events import ROVER, EventStream, NodePrior, rover_member
from phalanx.models.angles import wrap_angle
from phalanx.models.motion import integrate_poses
from phalanx.models.ranging import MemberHeights
from phalanx.types import FloatArray, IntArray

Mode = Literal["deployed", "unknown"]
MODES: Final[tuple[str, ...]] = ("deployed", "unknown")


@dataclass(frozen=True)
class Recording:
    """One recorded drive in the world frame (metres, radians, seconds since file start).

    Attributes
    ----------
    name : short name (file stem).
    source : where it was read from.
    times_s : (K+1,) step times; ``times_s[0]`` is the start pose's time.
    odometry : (K, 4) ``t_s, dt_s, speed_mps, turn_rate_radps`` per step, as in
        :attr:`phalanx.events.EventStream.odometry`.
    start_pose : (3,) ``x_m, y_m, heading_rad`` at ``times_s[0]`` (heading along travel).
    true_poses : (K+1, 3) ground truth at the step times (heading NaN where the file has
        none); ``None`` when the file has no ground truth.
    beacon_ids : (N,) member ids of the static beacons (non-negative ints).
    beacon_xy : (N, 2) their surveyed / true positions; NaN rows where unknown.
    range_t_s, range_m : (R,) time and value of each range, sorted by time.
    range_from, range_to : (R,) members of each range (``ROVER`` = -1 or a beacon id).
    sigma_range_m : range standard deviation the estimators are told by default.
    sigma_range_stated : True when the file states ``sigma_range_m`` (a pyfg range variance);
        False when it is the loader's assumption, which the evaluation replaces by the
        spread the recording shows at a standstill (:func:`standstill_range_sigma`).
    dead_reckoning_file : (K+1, 3) the dead-reckoned path stored in the file, if any.
    sigma_speed_mps, sigma_turn_rate_radps : odometry noise the file states (pyfg edge
        covariances); ``None`` lets the evaluation use its documented defaults.
    notes : what the loader found and decided (heading convention, dropped records...).
    robots : names of the rovers of a team recording, in team order (empty: one rover).
    odometry_rover : (K,) the rover each odometry row moves (``None``: all rover 0).
    start_poses : (n_rovers, 3) every rover's start pose (``None``: ``start_pose`` only).
    team_true_poses : (K+1, n_rovers, 3) every rover's true pose at each step, held between
        its own steps (a team recording's ground truth; ``true_poses`` is then ``None``).
    range_steps_given : (R,) the step of each range when the loader knows it exactly (a team
        recording: the later of the two poses' steps); ``None``: from the range times.
    beacon_z_m : (N,) the beacons' surveyed heights in a 3-D recording (``None``: 2-D).
    true_z_m : (K+1,) the vehicle's true height at the steps (3-D; ``None``: 2-D); a
        team's (K+1, R), every robot's at every team step (held between its own steps),
        as ``rover_z_m``.
    rover_z_m : (K+1,) the vehicle's height as it knows it at the steps (3-D: its 3-D
        odometry integrated from the start pose, as :mod:`phalanx.io.pyfg` reads it); the
        estimators take it and the beacon heights as known
        (:class:`~phalanx.models.ranging.MemberHeights`) and the ranges as 3-D.
    """

    name: str
    source: str
    times_s: FloatArray
    odometry: FloatArray
    start_pose: FloatArray
    true_poses: FloatArray | None
    beacon_ids: IntArray
    beacon_xy: FloatArray
    range_t_s: FloatArray
    range_from: IntArray
    range_to: IntArray
    range_m: FloatArray
    sigma_range_m: float = 0.3
    sigma_range_stated: bool = False
    dead_reckoning_file: FloatArray | None = None
    sigma_speed_mps: float | None = None
    sigma_turn_rate_radps: float | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    robots: tuple[str, ...] = ()
    odometry_rover: IntArray | None = None
    start_poses: FloatArray | None = None
    team_true_poses: FloatArray | None = None
    range_steps_given: IntArray | None = None
    beacon_z_m: FloatArray | None = None
    true_z_m: FloatArray | None = None
    rover_z_m: FloatArray | None = None

    @property
    def is_3d(self) -> bool:
        """True for a 3-D recording (heights of the vehicle and the beacons)."""
        return self.rover_z_m is not None

    def member_heights(self) -> MemberHeights | None:
        """The known heights of a 3-D recording for the range model (``None``: 2-D)."""
        if self.rover_z_m is None or self.beacon_z_m is None:
            return None
        return MemberHeights(rover_m=self.rover_z_m, node_m={
            int(b): float(z) for b, z in zip(self.beacon_ids, self.beacon_z_m, strict=True)})

    @property
    def n_rovers(self) -> int:
        """Team size (1 for a single-rover recording)."""
        return 1 if self.start_poses is None else int(self.start_poses.shape[0])

    @property
    def rovers_of_steps(self) -> IntArray:
        """(K,) the rover each step moves."""
        if self.odometry_rover is None:
            return np.zeros(self.n_steps, dtype=np.int64)
        return self.odometry_rover

    def rover_steps(self, rover: int) -> IntArray:
        """Steps of rover ``rover``'s own poses: 0 and the steps that move it, (K_r+1,)."""
        return np.concatenate([[0], np.flatnonzero(self.rovers_of_steps == rover) + 1])

    def rover_true_poses(self, rover: int) -> FloatArray | None:
        """(K_r+1, 3) rover ``rover``'s ground truth at its own poses (``None`` if none)."""
        if self.team_true_poses is not None:
            return self.team_true_poses[self.rover_steps(rover), rover]
        return self.true_poses

    def rover_dead_reckoning(self, rover: int) -> FloatArray:
        """(K_r+1, 3) rover ``rover``'s poses from replaying its own odometry."""
        od = self.odometry[self.rovers_of_steps == rover]
        start = self.start_pose if self.start_poses is None else self.start_poses[rover]
        return integrate_poses(start, od[:, 2], od[:, 3], od[:, 1])

    @property
    def n_steps(self) -> int:
        """Number of odometry steps ``K``."""
        return int(self.odometry.shape[0])

    @property
    def n_ranges(self) -> int:
        """Number of ranges ``R`` in the file (before time-base filtering)."""
        return int(self.range_m.shape[0])

    def dead_reckoning(self) -> FloatArray:
        """(K+1, 3) poses from replaying the odometry from :attr:`start_pose` (one rover)."""
        return self.rover_dead_reckoning(0)

    def range_steps(self) -> IntArray:
        """(R,) step each range attaches to (see the module doc); -1 for dropped ones."""
        if self.range_steps_given is not None:
            steps = self.range_steps_given.astype(np.int64)
        else:
            steps = np.searchsorted(self.times_s, self.range_t_s, side="left").astype(np.int64)
        steps[steps > self.n_steps] = -1
        return steps


STANDSTILL_SPEED_MPS = 0.05
"""At or below this odometry speed (m/s) the robot counts as standing still: the one
threshold of every real-data standstill (the initial standstill that the turn-rate bias, the
gyro noise and the range spread are measured on, the variants' standstill, and
:class:`~phalanx.datasets.evaluate.RealDataNoise`'s motion-scaled noise). Chosen from what a
wheel odometer reports while its wheels do not turn: speeds derived from encoder ticks
jitter at the millimetres-per-second level and drift by a few centimetres per second when the
robot is about to start (Plaza 2: up to 0.028 m/s over the 4 s before it starts, while its
RTK ground truth moves 0.007 m/s), and a ground robot drives at 0.3 m/s or more; 5 cm/s lies
above the first and far below the second. Not fitted: on Plaza 2 any value from 0.03 to
0.07 m/s finds the same initial standstill (209 records, 20.9 s; 0.1 m/s one record more,
0.02 m/s, the value before, 16.8 s, cut at the first 0.023 m/s record)."""

STANDSTILL_MIN_S = 5.0
"""An initial standstill shorter than this gives no turn-rate bias estimate."""


def standstill_turn_rate_bias(
    odometry: FloatArray,
    speed_threshold_mps: float = STANDSTILL_SPEED_MPS,
    min_duration_s: float = STANDSTILL_MIN_S,
) -> float:
    """Turn-rate bias (rad/s) seen while the robot stands still at the start of a record.

    A robot that has not moved yet should not turn; the mean turn rate reported over the
    initial standstill (consecutive steps below ``speed_threshold_mps`` from step 1) is the
    heading sensor's bias, as a rover calibrates its gyro before driving. Only the initial
    standstill is used, so an online estimator could do the same. NaN when the record does
    not start with at least ``min_duration_s`` of standstill.

    Parameters
    ----------
    odometry : (K, 4) ``t_s, dt_s, speed_mps, turn_rate_radps``.
    """
    k = _initial_standstill(odometry, speed_threshold_mps, min_duration_s)
    if k == 0:
        return math.nan
    dt = odometry[:k, 1]
    return float(np.sum(odometry[:k, 3] * dt) / dt.sum())


def _initial_standstill(odometry: FloatArray, speed_threshold_mps: float,
                        min_duration_s: float) -> int:
    """Odometry rows of the initial standstill (0 when shorter than ``min_duration_s``)."""
    moving = np.abs(odometry[:, 2]) > speed_threshold_mps
    k = int(np.argmax(moving)) if moving.any() else odometry.shape[0]
    return k if odometry[:k, 1].sum() >= min_duration_s else 0


def standstill_turn_rate_noise(
    odometry: FloatArray,
    speed_threshold_mps: float = STANDSTILL_SPEED_MPS,
    min_duration_s: float = STANDSTILL_MIN_S,
) -> float:
    """White turn-rate noise density (rad/sqrt(s)) seen during the initial standstill: the
    standard deviation of the reported turn rates about their mean (the bias,
    :func:`standstill_turn_rate_bias`) times the square root of the median period. A heading
    sensor that reports a noisy rate while the robot stands still is a gyro, and this is
    its white noise (angle random walk), from the data alone. NaN without a standstill of
    ``min_duration_s``.
    """
    k = _initial_standstill(odometry, speed_threshold_mps, min_duration_s)
    if k < 2:
        return math.nan
    return float(np.std(odometry[:k, 3], ddof=1) * math.sqrt(np.median(odometry[:k, 1])))


STANDSTILL_RANGE_GROUP_MIN = 5
"""Fewest ranges of one pair in one standstill stretch that count towards the spread."""

STANDSTILL_RANGES_MIN = 20
"""Fewest standstill ranges in all that give a range-noise estimate."""


@dataclass(frozen=True)
class StandstillRangeSpread:
    """The range noise a recording shows while its rover stands still.

    Attributes
    ----------
    sigma_m : robust pooled standard deviation (m): 1.4826 x the median absolute deviation
        of each range from the median of its group (one pair of radios in one standstill
        stretch), corrected for the fitted medians (``sqrt(n / (n - groups))``); NaN when
        fewer than :data:`STANDSTILL_RANGES_MIN` ranges qualify.
    n_ranges, n_groups : ranges and groups it rests on.
    """

    sigma_m: float
    n_ranges: int
    n_groups: int


def standstill_range_spread(
    recording: Recording,
    speed_threshold_mps: float = STANDSTILL_SPEED_MPS,
    min_group: int = STANDSTILL_RANGE_GROUP_MIN,
    min_ranges: int = STANDSTILL_RANGES_MIN,
) -> StandstillRangeSpread:
    """Range noise from the recording itself: while the odometry says the rover stands
    still, the true distance to a static beacon does not change, so the spread of the
    ranges of one pair is the radios' noise (no ground truth, no estimator involved).

    A range counts when the odometry step it attaches to (and, for a range at step 0, the
    first step) is below ``speed_threshold_mps``; ranges between two beacons count always.
    Groups are (standstill stretch, pair); groups with fewer than ``min_group`` ranges are
    left out. Robust (median absolute deviation), so that non-line-of-sight outliers do not
    inflate it. One-rover recordings only (a team: NaN).
    """
    none = StandstillRangeSpread(math.nan, 0, 0)
    if recording.n_rovers != 1 or recording.n_steps == 0 or recording.n_ranges == 0:
        return none
    still_row = np.abs(recording.odometry[:, 2]) <= speed_threshold_mps
    # stretch id of each step: steps 0..K, step k moved by odometry row k-1
    still_step = np.concatenate([[still_row[0]], still_row])
    stretch = np.cumsum(~still_step)
    steps = recording.range_steps()
    rover_end = (recording.range_from == ROVER) | (recording.range_to == ROVER)
    ok = (steps >= 0) & (~rover_end | still_step[np.maximum(steps, 0)])
    if not ok.any():
        return none
    key = np.stack([np.where(rover_end, stretch[np.maximum(steps, 0)], -1),
                    recording.range_from, recording.range_to], axis=1)[ok]
    z = recording.range_m[ok]
    _, group, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    big = counts[group] >= min_group
    if big.sum() < min_ranges:
        return none
    z, group = z[big], group[big]
    medians = np.zeros(counts.shape[0])
    for g in np.unique(group):
        medians[g] = np.median(z[group == g])
    dev = z - medians[group]
    n, n_groups = int(dev.size), int(np.unique(group).size)
    sigma = 1.4826 * float(np.median(np.abs(dev))) * math.sqrt(n / (n - n_groups))
    return StandstillRangeSpread(sigma, n, n_groups)


DRIVING_RANGE_WINDOW = 5
"""Consecutive ranges of one radio pair that a local quadratic in time is fitted to."""

DRIVING_RANGES_FIRST = 250
"""The driving range spread rests on this many ranges, the first ones taken while driving."""

DRIVING_RANGES_MIN = 50
"""Fewest driving ranges that give a driving range spread."""


@dataclass(frozen=True)
class DrivingRangeSpread:
    """The range noise a recording shows while its rover drives.

    Attributes
    ----------
    sigma_m : robust standard deviation (m): 1.4826 x the median absolute deviation of the
        normalized residuals of each range from a quadratic in time fitted to it and its
        neighbours of the same radio pair; NaN when fewer than :data:`DRIVING_RANGES_MIN`
        ranges qualify.
    n_ranges, n_pairs : ranges and radio pairs it rests on.
    """

    sigma_m: float
    n_ranges: int
    n_pairs: int


def _local_quadratic_residuals(t: FloatArray, z: FloatArray, centre: IntArray,
                               window: int, scale_m: float | None = None) -> FloatArray:
    """Residual of ``z[i]`` from the quadratic in time fitted to the ``window`` ranges
    centred on it, for each ``i`` in ``centre``, divided by ``sqrt(1 - h_ii)`` (its
    leverage) so that each has the range noise's variance where the quadratic holds.
    With ``scale_m`` the fit is Huber-weighted (k = 1.5 ``scale_m``, a few reweightings),
    so that one outlier in a window does not move its neighbours' residuals."""
    half = window // 2
    out = np.empty(centre.shape[0])
    for j, i in enumerate(centre):
        tt = t[i - half:i + half + 1] - t[i]
        zz = z[i - half:i + half + 1]
        a = np.column_stack([np.ones(window), tt, tt**2])
        w = np.ones(window)
        for _ in range(1 if scale_m is None else 5):
            aw = a * w[:, None]
            coef = np.linalg.lstsq(aw, zz * w, rcond=None)[0]
            res = zz - a @ coef
            if scale_m is not None:
                u = np.abs(res) / (1.5 * scale_m)
                w = np.sqrt(np.minimum(1.0, 1.0 / np.maximum(u, 1e-12)))
        hat = a @ np.linalg.pinv(a)
        out[j] = res[half] / math.sqrt(max(1.0 - hat[half, half], 1e-12))
    return out


def driving_range_spread(
    recording: Recording,
    speed_threshold_mps: float = STANDSTILL_SPEED_MPS,
    window: int = DRIVING_RANGE_WINDOW,
    first: int = DRIVING_RANGES_FIRST,
    min_ranges: int = DRIVING_RANGES_MIN,
) -> DrivingRangeSpread:
    """Range noise while driving, from the ranges alone (no ground truth, no estimator).

    The true range from a moving rover to a static beacon is a smooth function of time: over
    a few seconds a quadratic follows it to centimetres (at 4 m/s and 10 m or more from the
    beacon), so the residual of each range from the quadratic fitted to it and its
    neighbours of the same pair is range noise. A range counts when the odometry step it
    attaches to moves (above ``speed_threshold_mps``) and its ``window`` ranges span at most
    1.5 times the pair's median spacing per gap (no dropouts); the first ``first`` such ranges
    in time are used (a calibration over the start of the drive, about a minute on Plaza 2).
    Robust (median absolute deviation), so that NLOS outliers do not inflate it. Rover-beacon
    pairs of one-rover recordings only (a team: NaN).
    """
    none = DrivingRangeSpread(math.nan, 0, 0)
    if recording.n_rovers != 1 or recording.n_steps == 0 or recording.n_ranges < window:
        return none
    steps = recording.range_steps()
    moving_row = np.abs(recording.odometry[:, 2]) > speed_threshold_mps
    moving_step = np.concatenate([[moving_row[0]], moving_row])
    half = window // 2
    times, residuals, pair_of = [], [], []
    fits: list[tuple[FloatArray, FloatArray, IntArray]] = []
    pairs = np.stack([recording.range_from, recording.range_to], axis=1)
    for p, pair in enumerate(np.unique(pairs[(pairs == ROVER).any(axis=1)], axis=0)):
        m = (pairs == pair).all(axis=1) & (steps >= 0)
        t, z, st = recording.range_t_s[m], recording.range_m[m], steps[m]
        if t.size < window:
            continue
        idx = np.arange(half, t.size - half)
        span = t[idx + half] - t[idx - half]
        ok = moving_step[st[idx]] & (span <= 1.5 * (window - 1) * np.median(np.diff(t)))
        idx = idx[ok]
        fits.append((t, z, idx))
        times.append(t[idx])
        residuals.append(_local_quadratic_residuals(t, z, idx, window))
        pair_of.append(np.full(idx.size, p))
    if not times:
        return none
    order = np.argsort(np.concatenate(times), kind="stable")[:first]
    if order.size < min_ranges:
        return none
    e = np.concatenate(residuals)[order]
    sigma = _mad_sigma(e)
    # again with the windows Huber-weighted at that scale: an outlier spoils one residual,
    # not its whole window's
    e = np.concatenate([_local_quadratic_residuals(tp, zp, idx, window, sigma)
                        for tp, zp, idx in fits])[order]
    return DrivingRangeSpread(_mad_sigma(e), int(e.size),
                              int(np.unique(np.concatenate(pair_of)[order]).size))


def _mad_sigma(e: FloatArray) -> float:
    """1.4826 x the median absolute deviation: a Gaussian std robust to outliers."""
    return 1.4826 * float(np.median(np.abs(e - np.median(e))))


def travel_chords(xy: FloatArray, window_m: float) -> tuple[IntArray, IntArray]:
    """Rows ``i`` (M,) of a path ``xy`` (n, 2) and for each the first later row ``j`` (M,)
    at least ``window_m`` along the path, where the chord itself is at least 0.8
    ``window_m`` long (no jitter around a standing robot): the chords whose direction is
    the direction of travel."""
    n = xy.shape[0]
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # cumulative path length is monotone, so a searchsorted finds j for every i at once
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    j = np.searchsorted(s, s + window_m, side="left")
    ok = j < n
    i, j = np.flatnonzero(ok), j[ok]
    moving = np.linalg.norm(xy[j] - xy[i], axis=1) >= 0.8 * window_m
    return i[moving].astype(np.int64), j[moving].astype(np.int64)


@dataclass(frozen=True)
class HeadingErrors:
    """How a recording's odometry heading departs from the direction of travel of its
    ground truth (:func:`odometry_heading_errors`); angles in rad.

    Attributes
    ----------
    turn_scale, bias_radps : ``k`` and ``b`` of ``true heading = c + k * odometry turn since
        the start + b t`` over the whole drive (``c``: the start heading and the offset
        between heading and travel).
    window_s : the length of the windows below (one every ``window_s / 10`` s).
    residual_median_rad, residual_max_rad : per window, the RMS of what is left once that
        window's own ``c``, ``k`` and ``b`` are taken out (a heading random walk, slip and
        the chords' own noise); median and largest over the windows.
    model_walk_median_rad : per window, the std at its end of a heading random walk of the
        given densities over the window's distance and turned angle; median over windows.
    """

    turn_scale: float
    bias_radps: float
    window_s: float
    residual_median_rad: float
    residual_max_rad: float
    model_walk_median_rad: float


def _heading_fit(turned: FloatArray, t: FloatArray, travel: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
    """Least-squares ``(c, k, b)`` of ``travel ~ c + k turned + b t`` (angles unwrapped
    about a first fit with ``k = 1, b = 0``) and the wrapped residuals."""
    a = np.column_stack([np.ones_like(t), turned, t])
    first = wrap_angle(travel - turned)
    c0 = math.atan2(np.mean(np.sin(first)), np.mean(np.cos(first)))
    unwrapped = turned + c0 + wrap_angle(travel - turned - c0)
    sol = np.linalg.lstsq(a, unwrapped, rcond=None)[0]
    return sol, wrap_angle(unwrapped - a @ sol)


def odometry_heading_errors(recording: Recording, window_s: float = 100.0,
                            q_heading_rad_per_sqrt_m: float = 0.003,
                            q_turn_rad_per_sqrt_rad: float = 0.02,
                            chord_m: float = 2.0) -> HeadingErrors:
    """A diagnosis for recordings with ground-truth positions: how much of the odometry's
    heading error is systematic (a turn scale and a turn-rate bias, which estimator states
    carry) and how much is left for a heading random walk, beside what a random walk of
    the given densities (the defaults of
    :class:`phalanx.datasets.evaluate.RealDataNoise`) allows over the same stretch.

    The true heading is the direction of the ground truth's chords of ``chord_m`` (the
    positions only, not a heading column of unknown origin), compared with the odometry's
    heading along the chord (the mean over its steps: a step moves along the heading it
    starts with, :func:`phalanx.models.motion.integrate_poses`). Raises ``ValueError``
    without ground truth or with a drive shorter than ``window_s``."""
    tp = recording.true_poses
    if tp is None:
        raise ValueError(f"{recording.name}: no ground truth")
    od = recording.odometry
    t_end = recording.times_s[-1] - recording.times_s[0]
    if t_end < window_s:
        raise ValueError(f"{recording.name}: a drive of {t_end:.0f} s is shorter than a "
                         f"window of {window_s:g} s")
    ok = np.isfinite(tp[:, :2]).all(axis=1)
    i, j = travel_chords(tp[ok, :2], chord_m)
    rows = np.flatnonzero(ok)
    i, j = rows[i], rows[j]
    turned = np.concatenate([[0.0], np.cumsum(od[:, 1] * od[:, 3])])
    # a step moves along the heading it starts with: the chord's heading is the mean of
    # the headings at rows i .. j - 1
    running = np.concatenate([[0.0], np.cumsum(turned)])
    mid_turned = (running[j] - running[i]) / (j - i)
    t = 0.5 * (recording.times_s[i] + recording.times_s[j]) - recording.times_s[0]
    d = tp[j, :2] - tp[i, :2]
    travel = np.arctan2(d[:, 1], d[:, 0])
    (_, k, bias), _ = _heading_fit(mid_turned, t, travel)
    distance = np.concatenate([[0.0], np.cumsum(np.abs(od[:, 2]) * od[:, 1])])
    turned_abs = np.concatenate([[0.0], np.cumsum(np.abs(od[:, 3]) * od[:, 1])])
    step_t = recording.times_s - recording.times_s[0]
    residual, walk = [], []
    for start in np.arange(0.0, t_end - window_s + 1e-9, window_s / 10.0):
        sl = (t >= start) & (t < start + window_s)
        if sl.sum() < 10:
            continue
        residual.append(float(np.sqrt(np.mean(_heading_fit(mid_turned[sl], t[sl],
                                                           travel[sl])[1] ** 2))))
        a, b = np.searchsorted(step_t, [start, start + window_s])
        b = min(b, step_t.shape[0] - 1)
        walk.append(math.sqrt(q_heading_rad_per_sqrt_m**2 * (distance[b] - distance[a])
                              + q_turn_rad_per_sqrt_rad**2 * (turned_abs[b] - turned_abs[a])))
    return HeadingErrors(float(k), float(bias), window_s, float(np.median(residual)),
                         float(np.max(residual)), float(np.median(walk)))


def remove_turn_rate_bias(recording: Recording, bias_radps: float) -> Recording:
    """A copy of ``recording`` whose odometry turn rates have ``bias_radps`` subtracted."""
    od = recording.odometry.copy()
    od[:, 3] -= bias_radps
    note = f"turn-rate bias {bias_radps:.6f} rad/s (initial standstill) removed from odometry"
    return replace(recording, odometry=od, notes=recording.notes + (note,))


def remove_standstill_biases(recording: Recording) -> Recording:
    """Every rover's initial-standstill turn-rate bias
    (:func:`standstill_turn_rate_bias` of its own odometry) removed from its odometry; a
    rover without a long enough initial standstill keeps its odometry."""
    od = recording.odometry.copy()
    notes = list(recording.notes)
    rovers = recording.rovers_of_steps
    for r in range(recording.n_rovers):
        own = rovers == r
        bias = standstill_turn_rate_bias(od[own])
        if not math.isnan(bias):
            od[own, 3] -= bias
            who = f"{recording.robots[r]}: " if recording.robots else ""
            notes.append(f"{who}turn-rate bias {bias:.6f} rad/s (initial standstill) removed "
                         "from odometry")
    return replace(recording, odometry=od, notes=tuple(notes))


def rover_alone(recording: Recording, rover: int) -> Recording:
    """Rover ``rover`` of a team recording on its own data only: its odometry, ground truth
    and its ranges to the beacons (ranges to other rovers dropped), as a one-rover
    recording."""
    own = recording.rovers_of_steps == rover
    steps = recording.rover_steps(rover)
    member = rover_member(rover)
    keep = ((recording.range_from == member) & (recording.range_to >= 0)) | (
        (recording.range_to == member) & (recording.range_from >= 0))
    # a range at team step k belongs to this rover's latest own step at or before k
    given = recording.range_steps()[keep]
    own_step = np.searchsorted(steps, given, side="right") - 1
    start = recording.start_pose if recording.start_poses is None else recording.start_poses[rover]
    name = recording.robots[rover] if recording.robots else str(rover)
    frm = np.where(recording.range_from[keep] == member, ROVER, recording.range_from[keep])
    to = np.where(recording.range_to[keep] == member, ROVER, recording.range_to[keep])
    return replace(
        recording,
        name=f"{recording.name}-{name}",
        times_s=recording.times_s[steps],
        odometry=recording.odometry[own],
        start_pose=start.copy(),
        true_poses=recording.rover_true_poses(rover),
        range_t_s=recording.range_t_s[keep],
        range_from=frm,
        range_to=to,
        range_m=recording.range_m[keep],
        robots=(),
        odometry_rover=None,
        start_poses=None,
        team_true_poses=None,
        range_steps_given=own_step.astype(np.int64),
        notes=recording.notes + (f"robot {name} alone: its odometry and its beacon ranges",),
        **({} if recording.rover_z_m is None or recording.true_z_m is None
           or recording.rover_z_m.ndim == 1 else {
            "true_z_m": recording.true_z_m[steps, rover],
            "rover_z_m": recording.rover_z_m[steps, rover]}),
    )


def _group_order(
    steps: IntArray, members: IntArray, times: FloatArray, member_rank: dict[int, int],
    by_time: bool = False,
) -> IntArray:
    """Row order: by step, then member (rovers first, then nodes in deployment order), then
    time (stable). ``by_time``: by step, then time, then member: a team's ranges within a
    step in the order they were measured, so that the rovers' numbering does not change the
    order of the updates."""
    rank = np.array([member_rank[int(m)] for m in members], dtype=np.int64)
    keys = (rank, times, steps) if by_time else (times, rank, steps)
    return np.lexsort(keys).astype(np.int64)


def to_stream(
    recording: Recording,
    mode: Mode = "deployed",
    sigma_prior_m: float = 1.0,
    rng: np.random.Generator | None = None,
    sigma_range_m: float | None = None,
) -> EventStream:
    """The recording as a time-ordered :class:`~phalanx.events.EventStream`.

    Parameters
    ----------
    recording : the drive.
    mode : ``"deployed"`` (seeded priors around the surveyed positions) or ``"unknown"``
        (priors of ``None``).
    sigma_prior_m : std (m) of the prior noise per axis in ``deployed`` mode.
    rng : generator of the prior noise (``deployed`` mode needs one).
    sigma_range_m : range std the stream claims; default the recording's.

    Returns
    -------
    EventStream whose nodes are the beacons (ids as in the file) and whose ranges are those
    inside the odometry time span, rover ``r`` member ``rover_member(r)``.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    deployments: list[NodePrior] = []
    t0 = float(recording.times_s[0])
    if mode == "deployed":
        if rng is None:
            raise ValueError("deployed mode needs a numpy.random.Generator for the prior noise")
        if np.isnan(recording.beacon_xy).any():
            raise ValueError("deployed mode needs the surveyed position of every beacon")
        noise = rng.normal(0.0, sigma_prior_m, size=recording.beacon_xy.shape)
        cov = sigma_prior_m**2 * np.eye(2)
        for node, xy, dxy in zip(recording.beacon_ids, recording.beacon_xy, noise, strict=True):
            deployments.append(NodePrior(t0, int(node), xy + dxy, cov.copy()))
    else:
        for node in recording.beacon_ids:
            deployments.append(NodePrior(t0, int(node), None, None))

    steps = recording.range_steps()
    keep = steps >= 0
    members = recording.range_from[keep]
    others = recording.range_to[keep]
    times = recording.range_t_s[keep]
    values = recording.range_m[keep]
    steps = steps[keep]
    n_rovers = recording.n_rovers
    member_rank = {rover_member(r): r for r in range(n_rovers)}
    member_rank |= {int(b): n_rovers + i for i, b in enumerate(recording.beacon_ids)}
    order = _group_order(steps, members, times, member_rank, by_time=n_rovers > 1)
    return EventStream(
        odometry=recording.odometry.copy(),
        t0_s=t0,
        range_step=steps[order],
        range_member=members[order],
        range_other=others[order],
        range_t_s=times[order],
        range_m=values[order],
        sigma_range_m=recording.sigma_range_m if sigma_range_m is None else sigma_range_m,
        deployments=tuple(deployments),
        deployment_steps=tuple(0 for _ in deployments),
        odometry_rover=recording.rovers_of_steps.copy(),
        n_rovers=n_rovers,
    )
