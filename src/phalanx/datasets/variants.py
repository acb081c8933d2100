"""Held-out-style variants of a recording, derived from it programmatically: a longer initial
standstill, a dropped beacon, a later start.

They stand in for recordings of the same kind that differ in what issue 10 names as the
causes of failure elsewhere (a 45 s standstill before the first beacon, fewer beacons, a
start in the middle of a drive), so that a default can be checked on more than the one file
it was developed on. Each variant is a new :class:`~phalanx.datasets.recording.Recording`;
the original is not changed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from phalanx.datasets.recording import STANDSTILL_SPEED_MPS, Recording
from phalanx.errors import ConfigError


def _initial_standstill_steps(recording: Recording) -> int:
    """Number of odometry steps before the rover first moves."""
    moving = np.abs(recording.odometry[:, 2]) > STANDSTILL_SPEED_MPS
    if not moving.any():
        return recording.n_steps
    return int(np.argmax(moving))


def longer_standstill(recording: Recording, extra_s: float) -> Recording:
    """``recording`` with ``extra_s`` more seconds of standing still before it moves.

    The extra records repeat the recording's own initial standstill records cyclically (the
    gyro's bias and noise as the file has them); the rover stands at its start pose (truth
    and dead reckoning there), no ranges are added, and every later time shifts by the
    inserted duration.
    """
    k0 = _initial_standstill_steps(recording)
    if k0 == 0:
        raise ConfigError(f"{recording.name}: no initial standstill to extend")
    still = recording.odometry[:k0]
    n_extra = int(np.ceil(extra_s / float(np.median(still[:, 1]))))
    extra = still[np.arange(n_extra) % k0].copy()
    shift = float(extra[:, 1].sum())
    t0 = recording.times_s[0]
    extra[:, 0] = t0 + np.cumsum(extra[:, 1])
    later = recording.odometry.copy()
    later[:, 0] += shift
    times = np.concatenate([t0 + np.concatenate([[0.0], np.cumsum(extra[:, 1])]),
                            recording.times_s[1:] + shift])
    truth = recording.true_poses
    if truth is not None:
        truth = np.concatenate([np.repeat(truth[:1], n_extra, axis=0), truth])
    dr = recording.dead_reckoning_file
    if dr is not None:
        dr = np.concatenate([np.repeat(dr[:1], n_extra, axis=0), dr])
    range_t = recording.range_t_s + np.where(recording.range_t_s > t0, shift, 0.0)
    return replace(
        recording, name=f"{recording.name}+standstill{extra_s:g}s",
        times_s=times, odometry=np.concatenate([extra, later]), true_poses=truth,
        dead_reckoning_file=dr, range_t_s=range_t,
        notes=(*recording.notes, f"{n_extra} standstill records ({shift:.1f} s) inserted"))


def drop_beacon(recording: Recording, beacon: int) -> Recording:
    """``recording`` without beacon ``beacon``: its ranges and its row are removed."""
    ids = list(recording.beacon_ids)
    if beacon not in ids:
        raise ConfigError(f"{recording.name}: no beacon {beacon} (beacons: {ids})")
    keep = (recording.range_from != beacon) & (recording.range_to != beacon)
    row = np.asarray(recording.beacon_ids) != beacon
    return replace(
        recording, name=f"{recording.name}-beacon{beacon}",
        beacon_ids=recording.beacon_ids[row], beacon_xy=recording.beacon_xy[row],
        range_t_s=recording.range_t_s[keep], range_from=recording.range_from[keep],
        range_to=recording.range_to[keep], range_m=recording.range_m[keep],
        notes=(*recording.notes, f"beacon {beacon} dropped"))


def later_start(recording: Recording, start_s: float) -> Recording:
    """``recording`` from ``start_s`` seconds after its start: the rover starts at its true
    pose then (the ground truth's, as the original start), with the ranges after it."""
    if recording.true_poses is None:
        raise ConfigError(f"{recording.name}: a later start needs ground truth for the pose")
    k = int(np.searchsorted(recording.times_s, recording.times_s[0] + start_s))
    if not 0 < k < recording.n_steps:
        raise ConfigError(f"{recording.name}: start_s {start_s:g} is outside the recording")
    start = recording.true_poses[k].copy()
    if not np.isfinite(start).all():
        raise ConfigError(f"{recording.name}: no true heading at {start_s:g} s")
    keep = recording.range_t_s > recording.times_s[k]
    dr = recording.dead_reckoning_file
    return replace(
        recording, name=f"{recording.name}@{start_s:g}s",
        times_s=recording.times_s[k:], odometry=recording.odometry[k:], start_pose=start,
        true_poses=recording.true_poses[k:], range_t_s=recording.range_t_s[keep],
        range_from=recording.range_from[keep], range_to=recording.range_to[keep],
        range_m=recording.range_m[keep], dead_reckoning_file=None if dr is None else dr[k:],
        notes=(*recording.notes, f"started {start_s:g} s late (step {k})"))


__all__ = ["drop_beacon", "later_start", "longer_standstill"]
