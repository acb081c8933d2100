"""The one language between data sources and estimators: a time-ordered stream of events.

The simulator and every real-data loader produce an :class:`EventStream`; every estimator
consumes it. This module sits at the bottom of the package: it imports nothing else from
phalanx, so estimators never import the simulator and vice versa.

Frames and units: positions are metres in the world frame, which is the rover's start frame
unless a data source says otherwise; angles are radians, counter-clockwise from +x; times are
seconds since the start of the record.

Ordering
--------
Events are grouped by *step*. Step ``k`` (``1 <= k <= K``) begins with the ``k``-th odometry
event (the motion from ``t[k-1]`` to ``t[k]``); step 0 holds what happens before the first
motion. Within a step the order is fixed: odometry, node deployments, range groups (member
by member, rover first, then nodes in deployment order), anchorizations.

The stream is stored columnar (NumPy arrays) so that a compiled estimator can consume it
without per-event Python objects; iterating over it yields the small frozen event objects
below, in order, for estimators written event by event.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from phalanx.types import FloatArray, IntArray

ROVER: Final[int] = -1
"""Member id of the rover (rover 0 of a team); nodes have ids ``0, 1, ...``."""


def rover_member(rover: int) -> int:
    """Member id of rover ``rover`` (0, 1, ...) of a team: ``-1 - rover``."""
    return -1 - rover


def member_rover(member: int) -> int:
    """Rover index of a rover member id (inverse of :func:`rover_member`); -1 for a node."""
    return -1 - member if member < 0 else -1


@dataclass(frozen=True, slots=True)
class Odometry:
    """Rover motion input over one step: commanded/measured speed and turn rate.

    ``speed_mps`` m/s along the heading, ``turn_rate_radps`` rad/s, held for ``dt_s`` seconds,
    ending at time ``t_s``; ``rover`` is the team index of the rover that moves.
    """

    t_s: float
    dt_s: float
    speed_mps: float
    turn_rate_radps: float
    rover: int = 0


@dataclass(frozen=True, slots=True)
class NodeLaunched:
    """Node ``node`` was launched from rover ``rover``'s current pose toward a target.

    Target ``range_m`` and ``azimuth_rad`` (relative to the rover heading) with the launch
    accuracy ``sigma_range_m`` and ``sigma_azimuth_rad``. A drop at the rover has range 0.
    """

    t_s: float
    node: int
    range_m: float
    azimuth_rad: float
    sigma_range_m: float
    sigma_azimuth_rad: float
    rover: int = 0


@dataclass(frozen=True, slots=True)
class NodePrior:
    """Node ``node`` joins the map with an absolute prior in the world frame.

    ``position_m`` shape (2,); ``covariance_m2`` shape (2, 2), or ``None`` when nothing is
    known (the estimator must initialise the node from ranges itself). A blind drop may
    still know how far from the rover's current pose the node went: ``launch_range_m``
    (with std ``sigma_launch_range_m``) puts it on a ring around that pose, direction unknown.
    ``rover``: the team index of the rover that dropped it (whose pose the ring is around).
    """

    t_s: float
    node: int
    position_m: FloatArray | None
    covariance_m2: FloatArray | None
    launch_range_m: float | None = None
    sigma_launch_range_m: float = 0.0
    rover: int = 0


@dataclass(frozen=True, slots=True)
class Ranges:
    """The ranges one member measured at ``t_s``, stacked (thesis §3.1.2).

    ``member`` measured ``range_m[i]`` metres to ``others[i]``; each range has standard
    deviation ``sigma_m`` as far as the data source knows.
    """

    t_s: float
    member: int
    others: IntArray
    range_m: FloatArray
    sigma_m: float


@dataclass(frozen=True, slots=True)
class NodeAnchorized:
    """Node ``node`` was localized by external means at ``position_m`` (2,), std ``sigma_m``
    (by rover ``rover``'s cameras; the fix is in the world frame, so the estimators need not
    know which rover made it)."""

    t_s: float
    node: int
    position_m: FloatArray
    sigma_m: float
    rover: int = 0


Event = Odometry | NodeLaunched | NodePrior | Ranges | NodeAnchorized
Deployment = NodeLaunched | NodePrior


def _empty_int() -> IntArray:
    return np.zeros(0, dtype=np.int64)


def _empty_float() -> FloatArray:
    return np.zeros(0, dtype=np.float64)


@dataclass(frozen=True)
class EventStream:
    """A whole record, columnar.

    Attributes
    ----------
    odometry : (K, 4) float array
        Columns ``t_s, dt_s, speed_mps, turn_rate_radps``; row ``k-1`` opens step ``k``.
    odometry_rover : (K,) int array
        The rover each odometry row moves (team index, default all 0).
    n_rovers : int
        Team size (default 1; at least one more than the largest rover index used).
    t0_s : float
        Time of step 0.
    range_step, range_member, range_other : (R,) int arrays
        Step of each range, the measuring member and the ranged member (rover ``r`` is
        ``rover_member(r) = -1 - r``; ``ROVER = -1``).
        Sorted by step, then by group (consecutive rows with one step and member form one
        :class:`Ranges` group).
    range_t_s, range_m : (R,) float arrays
        Time and value of each range.
    sigma_range_m : float
        Range standard deviation the source claims.
    range_sigma_m : (R,) float array or None
        Per-range standard deviation where ranges differ (a team's rover-to-rover radios);
        ``None``: every range has ``sigma_range_m``. A range group never mixes sigmas.
    deployments, deployment_steps : tuple of events and their steps (ascending).
    anchorizations, anchorization_steps : likewise for anchorizations.
    """

    odometry: FloatArray
    t0_s: float = 0.0
    range_step: IntArray = field(default_factory=_empty_int)
    range_member: IntArray = field(default_factory=_empty_int)
    range_other: IntArray = field(default_factory=_empty_int)
    range_t_s: FloatArray = field(default_factory=_empty_float)
    range_m: FloatArray = field(default_factory=_empty_float)
    sigma_range_m: float = 0.2
    deployments: tuple[Deployment, ...] = ()
    deployment_steps: tuple[int, ...] = ()
    anchorizations: tuple[NodeAnchorized, ...] = ()
    anchorization_steps: tuple[int, ...] = ()
    odometry_rover: IntArray = None  # type: ignore[assignment]  # None: all rover 0
    n_rovers: int = 1
    range_sigma_m: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.odometry.ndim != 2 or self.odometry.shape[1] != 4:
            raise ValueError(f"odometry must have shape (K, 4), got {self.odometry.shape}")
        if self.odometry_rover is None:
            object.__setattr__(self, "odometry_rover", np.zeros(self.n_steps, dtype=np.int64))
        elif self.odometry_rover.shape != (self.n_steps,):
            raise ValueError(f"odometry_rover must have shape ({self.n_steps},)")
        n = self.range_m.shape[0]
        for name in ("range_step", "range_member", "range_other", "range_t_s"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must have shape ({n},)")
        if self.range_sigma_m is not None and self.range_sigma_m.shape != (n,):
            raise ValueError(f"range_sigma_m must have shape ({n},)")
        if n and np.any(np.diff(self.range_step) < 0):
            raise ValueError("ranges must be sorted by step")
        if len(self.deployments) != len(self.deployment_steps):
            raise ValueError("one step per deployment")
        if len(self.anchorizations) != len(self.anchorization_steps):
            raise ValueError("one step per anchorization")
        highest = int(self.odometry_rover.max()) if self.n_steps else 0
        if n:
            highest = max(highest, -1 - int(min(self.range_member.min(), self.range_other.min())))
        if not 0 <= highest < self.n_rovers:
            raise ValueError(f"rover index {highest} is outside the team of {self.n_rovers}")

    @property
    def n_steps(self) -> int:
        """Number of odometry steps ``K``."""
        return int(self.odometry.shape[0])

    def rover_steps(self, rover: int) -> IntArray:
        """Steps (0 and every step that moves ``rover``), ascending: rover ``rover``'s own
        pose history, shape (K_r + 1,)."""
        own = np.flatnonzero(self.odometry_rover == rover) + 1
        return np.concatenate([[0], own]).astype(np.int64)

    @property
    def times_s(self) -> FloatArray:
        """Times of steps ``0..K``, shape (K+1,)."""
        return np.concatenate([[self.t0_s], self.odometry[:, 0]])

    @property
    def node_ids(self) -> tuple[int, ...]:
        """Ids of deployed nodes in deployment order."""
        return tuple(d.node for d in self.deployments)

    def range_sigmas(self) -> FloatArray:
        """(R,) standard deviation of each range."""
        if self.range_sigma_m is None:
            return np.full(self.range_m.shape[0], self.sigma_range_m)
        return self.range_sigma_m

    def range_groups(self) -> tuple[IntArray, IntArray]:
        """Start indices (G,) and stop indices (G,) of the stacked range groups."""
        n = self.range_m.shape[0]
        if n == 0:
            return _empty_int(), _empty_int()
        change = (np.diff(self.range_step) != 0) | (np.diff(self.range_member) != 0)
        if self.range_sigma_m is not None:
            change |= np.diff(self.range_sigma_m) != 0
        starts = np.concatenate([[0], np.flatnonzero(change) + 1]).astype(np.int64)
        stops = np.concatenate([starts[1:], [n]]).astype(np.int64)
        return starts, stops

    def __iter__(self) -> Iterator[Event]:
        """Yield every event as an object, in the documented order."""
        starts, stops = self.range_groups()
        sigmas = self.range_sigmas()
        g = 0
        d = 0
        a = 0
        for step in range(self.n_steps + 1):
            if step > 0:
                t, dt, v, w = self.odometry[step - 1]
                rover = int(self.odometry_rover[step - 1])
                yield Odometry(float(t), float(dt), float(v), float(w), rover)
            while d < len(self.deployments) and self.deployment_steps[d] == step:
                yield self.deployments[d]
                d += 1
            while g < len(starts) and self.range_step[starts[g]] == step:
                lo, hi = starts[g], stops[g]
                yield Ranges(
                    float(self.range_t_s[lo]),
                    int(self.range_member[lo]),
                    self.range_other[lo:hi],
                    self.range_m[lo:hi],
                    float(sigmas[lo]),
                )
                g += 1
            while a < len(self.anchorizations) and self.anchorization_steps[a] == step:
                yield self.anchorizations[a]
                a += 1
