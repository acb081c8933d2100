"""The one small interface every estimator implements, and what it returns.

An estimator is built from an :class:`EstimatorSetup` (initial pose, its covariance, the
process and ranging noise it assumes), consumes events one by one through
:meth:`Estimator.process`, and reports :meth:`Estimator.estimate`. :meth:`Estimator.run`
feeds a whole :class:`~phalanx.events.EventStream` and records the rover estimate after every
step; an estimator may override it with a faster equivalent.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from phalanx.core.config import StrictModel
from phalanx.core.validation import validate_mapping
from phalanx.events import (
    Event,
    EventStream,
    NodeAnchorized,
    NodeLaunched,
    NodePrior,
    Odometry,
    Ranges,
)
from phalanx.models.deployment import terrain_landing_point
from phalanx.models.motion import MotionNoise, input_variances
from phalanx.models.ranging import MemberHeights
from phalanx.models.terrain import Terrain
from phalanx.types import FloatArray


@dataclass(frozen=True)
class EstimatorSetup:
    """What an estimator is told before the first event.

    Attributes
    ----------
    initial_pose : (3,) ``x_m, y_m, heading_rad`` in the world frame; for a team of ``R``
        rovers (R, 3), one row per rover.
    initial_cov : (3, 3) its covariance (zeros: the start pose defines the frame); for a team
        the joint (3R, 3R) covariance of all start poses (a prior on their relative poses).
    sigma_speed_mps, sigma_turn_rate_radps : white process noise on the odometry inputs.
    sigma_odometry_scale : prior std of the odometry scale (used when it is a state).
    odometry_scale : ``"state"`` (estimate it) or ``"inflate"`` (sigmas already cover it).
    augmentation : ``"full"`` (first-order exact) or ``"thesis"`` (thesis eq. 37).
    options : estimator-specific settings (validated by the estimator).
    sigma_gyro_white_radps, sigma_gyro_bias_radps, sigma_gyro_bias_walk_radps : the gyro
        model for an estimator that carries the gyro bias as a state (EKF option
        ``gyro_bias_state``): white rate noise std per step, initial bias std, bias
        random-walk std per step (rad/s). ``sigma_turn_rate_radps`` is the white equivalent
        for estimators without that state.
    rng : the generator of an estimator that draws random numbers (a particle filter);
        derived from the run's seed (:func:`phalanx.simulation.run.estimator_rng`), so
        results are identical across workers and resume. ``None``: such an estimator seeds
        a fixed ``default_rng(0)``.
    rover_sigmas : per rover ``(sigma_speed_mps, sigma_turn_rate_radps)`` of a team whose
        rovers differ (empty: every rover has the two above).
    sigma_turn_scale : prior std of the turn scale ``k`` (heading moves by ``dt (k w + b)``),
        carried as a state where it is positive (default 0: no state, ``k = 1``).
    motion_noise : odometry noise that scales with the motion and stops at a standstill
        (:class:`~phalanx.models.motion.MotionNoise`; default none: only the white sigmas).
    terrain : the map of the ground (:class:`~phalanx.models.terrain.Terrain`), as a rover
        with a map has it; ``None`` on flat ground. On terrain the odometry's speed is along
        the ground (:func:`~phalanx.models.motion.ground_motion_step`) and ranges are 3-D
        between antennas ``antenna_height_m`` above it; the state stays horizontal and every
        antenna sits at ``z = h(x, y) + a`` (:func:`phalanx.models.ranging.lifted_range`).
        An estimator without the 3-D model refuses it (``supports_3d``).
    antenna_height_m : height of every antenna above the ground on terrain (m).
    launch_mode, launch_elevation_rad : how a launched node reaches the ground on terrain
        (:func:`phalanx.models.deployment.terrain_landing_point`): ``"along_ground"`` (the
        launch range along the surface) or ``"ballistic"`` at that elevation.
    heights : the members' known heights when they differ (one antenna height cancels in
        every range): above the terrain, or, without a terrain, above ``z = 0`` (a 3-D
        recording: the vehicle's height per step, the beacons' surveyed heights). ``None``
        without a terrain: the flat 2-D model, on today's code path.
    """

    initial_pose: FloatArray
    initial_cov: FloatArray
    sigma_speed_mps: float
    sigma_turn_rate_radps: float
    sigma_odometry_scale: float = 0.05
    odometry_scale: str = "state"
    augmentation: str = "full"
    options: dict[str, Any] = field(default_factory=dict)
    sigma_gyro_white_radps: float = 0.0
    sigma_gyro_bias_radps: float = 0.0
    sigma_gyro_bias_walk_radps: float = 0.0
    rng: np.random.Generator | None = None
    rover_sigmas: tuple[tuple[float, float], ...] = ()
    sigma_turn_scale: float = 0.0
    motion_noise: MotionNoise = field(default_factory=MotionNoise)
    terrain: Terrain | None = None
    antenna_height_m: float = 0.0
    launch_mode: str = "along_ground"
    launch_elevation_rad: float = math.pi / 4
    heights: MemberHeights | None = None

    def launch_reach_m(self, pose: FloatArray, range_m: float, azimuth_rad: float) -> float:
        """Horizontal distance (m) from ``pose`` (3,) to where a node launched toward
        ``range_m``, ``azimuth_rad`` lands on the terrain (``range_m`` when flat)."""
        if self.terrain is None or range_m <= 0.0:
            return range_m
        xy = np.asarray(pose[:2], dtype=float)
        land = terrain_landing_point(xy, float(pose[2]) + azimuth_rad, range_m, self.terrain,
                                     self.launch_mode, self.launch_elevation_rad)
        return float(np.hypot(*(land - xy)))

    def ground_launch(self, pose: FloatArray, event: NodeLaunched) -> NodeLaunched:
        """``event`` as the level-ground launch model sees it from ``pose`` (3,) on terrain:
        its range replaced by the horizontal reach on the map (:meth:`launch_reach_m`), the
        range sigma scaled alike (the reach's derivative w.r.t. the pose is neglected: the
        map's slope changes slowly over the pose's uncertainty). Unchanged when flat or a
        drop."""
        if self.terrain is None or event.range_m <= 0.0:
            return event
        reach = self.launch_reach_m(pose, event.range_m, event.azimuth_rad)
        return replace(event, range_m=reach,
                       sigma_range_m=event.sigma_range_m * reach / event.range_m)

    @property
    def lifted(self) -> bool:
        """True when ranges are 3-D (a terrain or known heights): the lifted range model."""
        return self.terrain is not None or self.heights is not None

    def range_offsets(self, steps: Any, members: Any, others: Any,
                      node_height_state: bool = False) -> FloatArray:
        """(R,) known height differences of the antennas of each range above the terrain
        (``dz_offset_m`` of :func:`phalanx.models.ranging.lifted_range`). With
        ``node_height_state`` (nodes' heights estimated) and no terrain, a node's known
        height is not used: its state is its height, only the rover's is known."""
        if self.heights is None:
            return np.zeros(np.shape(members))
        heights = self.heights
        if node_height_state and self.terrain is None:
            heights = replace(heights, node_m=0.0, default_node_m=0.0)
        return heights.offsets(steps, members, others)

    def generator(self) -> np.random.Generator:
        """The generator to draw from (see ``rng``)."""
        return self.rng if self.rng is not None else np.random.default_rng(0)

    @property
    def has_gyro_bias(self) -> bool:
        """Whether the gyro model has a bias to carry as a state (``bias_walk`` reading)."""
        return self.sigma_gyro_bias_radps > 0.0 or self.sigma_gyro_bias_walk_radps > 0.0

    @property
    def n_rovers(self) -> int:
        """Team size (1 for a single rover)."""
        return 1 if np.ndim(self.initial_pose) == 1 else int(np.shape(self.initial_pose)[0])

    def start_poses(self) -> FloatArray:
        """(R, 3) every rover's start pose."""
        return np.asarray(self.initial_pose, dtype=float).reshape(-1, 3)

    def odometry_sigmas(self, rover: int) -> tuple[float, float]:
        """``(sigma_speed_mps, sigma_turn_rate_radps)`` of rover ``rover``."""
        if self.rover_sigmas:
            return self.rover_sigmas[rover]
        return self.sigma_speed_mps, self.sigma_turn_rate_radps

    def input_variances(
        self, speed_mps: Any, turn_rate_radps: Any, dt_s: Any, gyro_bias_state: bool = False,
        rover: int = 0,
    ) -> tuple[FloatArray, FloatArray]:
        """Speed and turn-rate noise variances of odometry steps of rover ``rover``
        (:func:`phalanx.models.motion.input_variances`); with ``gyro_bias_state`` the white
        gyro noise replaces the turn-rate sigma that covers the bias."""
        sigma_v, sigma_w = self.odometry_sigmas(rover)
        if gyro_bias_state:
            sigma_w = self.sigma_gyro_white_radps
        return input_variances(speed_mps, turn_rate_radps, dt_s, sigma_v, sigma_w,
                               self.motion_noise)


@dataclass(frozen=True)
class Estimate:
    """A snapshot: rover pose (3,) and covariance (3, 3); nodes in deployment order with
    positions (n, 2) and their joint covariance (2n, 2n); in 3-D the nodes' estimated
    ground heights ``node_z_m`` (n,) (``None``: flat); with node heights as states
    (``node_height = "state"``) also the joint covariance of every node's ``x, y, z``
    ``node_cov_3d`` (3n, 3n), node by node (``None`` otherwise)."""

    rover_pose: FloatArray
    rover_cov: FloatArray
    node_ids: tuple[int, ...]
    node_xy: FloatArray
    map_cov: FloatArray
    node_z_m: FloatArray | None = None
    node_cov_3d: FloatArray | None = None

    def node_cov(self, index: int) -> FloatArray:
        """(2, 2) marginal covariance of the node at ``index`` in deployment order."""
        return self.map_cov[2 * index : 2 * index + 2, 2 * index : 2 * index + 2].copy()

    def node_covs(self) -> FloatArray:
        """(n, 2, 2) marginal covariances of all nodes, in deployment order."""
        return np.array([self.node_cov(i) for i in range(len(self.node_ids))]).reshape(-1, 2, 2)


@dataclass(frozen=True)
class EstimatorOutput:
    """What a whole run of an estimator leaves.

    Attributes
    ----------
    times_s : (K+1,) step times.
    rover_pose : (K+1, 3) rover estimate after each step (filtered, not smoothed).
    rover_cov : (K+1, 3, 3) its covariance.
    final : the estimate after the last event (a smoother's is smoothed).
    nis : (G,) normalized innovation squared of each range group actually used.
    nis_dof : (G,) its degrees of freedom (ranges used in the group).
    n_ranges_used, n_ranges_rejected : ranges applied and refused (gated, degenerate).
    extras : estimator-specific values (e.g. estimated odometry scale).
    team_pose, team_cov : (K+1, R, 3) and (K+1, R, 3, 3) every rover of a team after each
        step (``None`` for a single rover: :attr:`rover_pose` is rover 0).
    rover_z_m : (K+1,) the rover's estimated ground height after each step in 3-D
        (``None``: flat); see :func:`with_heights`.
    """

    times_s: FloatArray
    rover_pose: FloatArray
    rover_cov: FloatArray
    final: Estimate
    nis: FloatArray
    nis_dof: FloatArray
    n_ranges_used: int
    n_ranges_rejected: int
    extras: dict[str, Any] = field(default_factory=dict)
    team_pose: FloatArray | None = None
    team_cov: FloatArray | None = None
    rover_z_m: FloatArray | None = None

    @property
    def n_rovers(self) -> int:
        """Team size of the run."""
        return 1 if self.team_pose is None else int(self.team_pose.shape[1])

    def rover_track(self, rover: int) -> tuple[FloatArray, FloatArray]:
        """Rover ``rover``'s estimate (K+1, 3) and covariance (K+1, 3, 3) after each step."""
        if self.team_pose is None or self.team_cov is None:
            if rover != 0:
                raise IndexError(f"rover {rover} of a single-rover run")
            return self.rover_pose, self.rover_cov
        return self.team_pose[:, rover], self.team_cov[:, rover]


@dataclass
class RangeStats:
    """What an estimator's range updates left: NIS and degrees of freedom of each group
    used, and the ranges applied and refused."""

    nis: list[float] = field(default_factory=list)
    dof: list[int] = field(default_factory=list)
    used: int = 0
    rejected: int = 0

    def record(self, nis: float, dof: int, used: int, rejected: int) -> None:
        """One range group (its NIS counts only when ``dof > 0``)."""
        if dof > 0:
            self.nis.append(nis)
            self.dof.append(dof)
        self.used += used
        self.rejected += rejected


def with_heights(output: EstimatorOutput, setup: EstimatorSetup) -> EstimatorOutput:
    """``output`` with its 3-D estimate: the rover's and the nodes' ground heights from the
    map at their estimated horizontal positions (``z = h(x, y)``), or, without a map, the
    known heights of :attr:`EstimatorSetup.heights` (a 3-D recording's). Unchanged when
    flat."""
    if not setup.lifted:
        return output
    final = output.final
    estimated = final.node_z_m  # node heights as states: the estimator's own
    if setup.terrain is not None:
        rover_z = np.asarray(setup.terrain.height(output.rover_pose[:, :2]), dtype=float)
        node_z = np.asarray(setup.terrain.height(final.node_xy.reshape(-1, 2)), dtype=float)
    else:
        assert setup.heights is not None
        steps = np.arange(output.rover_pose.shape[0])
        rover_z = setup.heights.of(np.full(steps.shape, -1), steps)
        node_z = setup.heights.of(np.array(final.node_ids, dtype=np.int64),
                                  np.zeros(len(final.node_ids), dtype=np.int64))
    if estimated is not None:
        node_z = estimated
    return replace(output, rover_z_m=rover_z, final=replace(final, node_z_m=node_z))


def parse_options(model: type[StrictModel], options: dict[str, Any], estimator: str) -> Any:
    """Validate ``options`` for ``estimator`` or raise :class:`~phalanx.errors.ConfigError`."""
    return validate_mapping(model, options, f"estimator '{estimator}' options")


class NoOptions(StrictModel):
    """An estimator without options: any key given is an error."""


class Estimator(ABC):
    """Base class: dispatch events, record the rover estimate after each step.

    ``options_model`` declares the estimator's options; the constructor validates
    ``setup.options`` (or ``options``, for a wrapper with options of its own) against it into
    ``self.options``, so a subclass never parses options itself.
    """

    name: ClassVar[str] = "estimator"
    summary: ClassVar[str] = ""
    initializes_nodes: ClassVar[bool] = False
    """True when the estimator initialises nodes without a position prior itself (blind
    drops, unknown beacons); otherwise the pipeline wraps it in
    :class:`~phalanx.estimators.initialization.DelayedInitialization`."""
    supports_team: ClassVar[bool] = False
    """True when the estimator handles a stream of several rovers jointly."""
    online_estimate: ClassVar[bool] = True
    """False for an offline smoother: no rover estimate before the end of the stream (it
    cannot place blind drops or unknown beacons from the rover's path as it goes)."""
    supports_3d: ClassVar[bool] = False
    """True when the estimator implements the 3-D range model (a terrain or known heights in
    the setup: :attr:`EstimatorSetup.lifted`); the others refuse such a setup."""
    options_model: ClassVar[type[StrictModel]] = NoOptions

    def __init__(self, setup: EstimatorSetup, options: dict[str, Any] | None = None) -> None:
        self.setup = setup
        self.options: Any = self.parse_options(setup.options if options is None else options)
        if setup.lifted and not self.supports_3d:
            from phalanx.errors import ConfigError

            raise ConfigError(f"estimator '{self.name}' has no 3-D range model; on terrain or a "
                              "3-D recording use one that has (batch, ekf, ekf_batch, ekf_fej, "
                              "ekf_thesis, isam2, mhekf, rbpf, ukf)")
        self.stats = RangeStats()
        self.steps_seen = 0
        """Odometry steps processed so far (the step of the next ranges)."""

    @classmethod
    def parse_options(cls, options: dict[str, Any]) -> Any:
        """``options`` validated against :attr:`options_model` (:class:`ConfigError` if not)."""
        return parse_options(cls.options_model, options, cls.name)

    # --- event handlers -------------------------------------------------------------
    @abstractmethod
    def predict(self, event: Odometry) -> None:
        """Propagate through one odometry step."""

    @abstractmethod
    def add_launched_node(self, event: NodeLaunched) -> None:
        """Add a node launched from the current rover pose."""

    @abstractmethod
    def add_node_prior(self, event: NodePrior) -> None:
        """Add a node with an absolute prior (or none)."""

    @abstractmethod
    def update_ranges(self, event: Ranges) -> None:
        """Use one member's stacked ranges; call :meth:`_record_group` for statistics."""

    @abstractmethod
    def anchorize(self, event: NodeAnchorized) -> None:
        """Replace a node's estimate by an external fix."""

    @abstractmethod
    def estimate(self) -> Estimate:
        """Current estimate."""

    def hold_linearization(self, node: int, position_m: FloatArray, release_std_m: float
                           ) -> None:
        """Linearize the ranges to ``node`` at ``position_m`` until its position std falls
        below ``release_std_m`` (a node just placed from a fit). Default: nothing, for
        estimators that do not linearize at their current estimate (sigma points,
        particles, a smoother that relinearizes); the EKF overrides it."""
        return None

    def extras(self) -> dict[str, Any]:
        """Estimator-specific values reported with the output."""
        return {}

    def rover_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Current rover pose (3,) and covariance (3, 3); override when :meth:`estimate` is
        costly (a smoother's joint map marginal)."""
        snap = self.estimate()
        return snap.rover_pose, snap.rover_cov

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Every rover's pose (R, 3) and covariance (R, 3, 3); a team estimator overrides."""
        pose, cov = self.rover_estimate()
        return pose[None], cov[None]

    # --- driving ------------------------------------------------------------------
    def process(self, event: Event) -> None:
        """Dispatch one event to its handler."""
        if isinstance(event, Odometry):
            self.predict(event)
            self.steps_seen += 1
        elif isinstance(event, Ranges):
            self.update_ranges(event)
        elif isinstance(event, NodeLaunched):
            self.add_launched_node(event)
        elif isinstance(event, NodePrior):
            self.add_node_prior(event)
        elif isinstance(event, NodeAnchorized):
            self.anchorize(event)
        else:  # pragma: no cover - Event is a closed union
            raise TypeError(f"unknown event {event!r}")

    def _record_group(self, nis: float, dof: int, used: int, rejected: int) -> None:
        self.stats.record(nis, dof, used, rejected)

    def finalize(self) -> Estimate:
        """Called after the last event; a smoother optimises here. Default: :meth:`estimate`."""
        return self.estimate()

    def check_team(self, stream: EventStream) -> None:
        """Refuse a stream whose team this estimator cannot or was not set up to handle."""
        from phalanx.errors import ConfigError

        if stream.n_rovers > 1 and not self.supports_team:
            raise ConfigError(f"estimator '{self.name}' handles one rover; this stream has a "
                              f"team of {stream.n_rovers} (team estimators: ekf, ukf, isam2, "
                              "batch, ekf_batch, mhekf, rbpf)")
        if stream.n_rovers != self.setup.n_rovers:
            raise ConfigError(f"the stream has {stream.n_rovers} rovers but the estimator "
                              f"setup {self.setup.n_rovers} start poses")

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Feed every event of ``stream`` in order; record the rovers after each step."""
        self.check_team(stream)
        k, team = stream.n_steps, stream.n_rovers
        poses = np.zeros((k + 1, team, 3))
        covs = np.zeros((k + 1, team, 3, 3))
        step = 0
        for event in stream:
            if isinstance(event, Odometry):
                poses[step], covs[step] = self.team_estimate()
                step += 1
            self.process(event)
        poses[step], covs[step] = self.team_estimate()
        return with_heights(EstimatorOutput(
            times_s=stream.times_s,
            rover_pose=np.ascontiguousarray(poses[:, 0]),
            rover_cov=np.ascontiguousarray(covs[:, 0]),
            final=self.finalize(),
            nis=np.asarray(self.stats.nis, dtype=float),
            nis_dof=np.asarray(self.stats.dof, dtype=float),
            n_ranges_used=self.stats.used,
            n_ranges_rejected=self.stats.rejected,
            extras=self.extras(),
            team_pose=poses if team > 1 else None,
            team_cov=covs if team > 1 else None,
        ), self.setup)
