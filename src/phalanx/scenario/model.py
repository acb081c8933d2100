"""The validated scenario: rover drive, node plan, noise, ranging, anchoring, estimator.

Every default that the thesis does not fix is marked ``assumption`` in its field description
and listed in ``docs/assumptions.md``. Units are in the field names.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field, field_validator, model_serializer, model_validator

from phalanx.core.config import StrictModel

MAX_LAUNCH_RANGE_M = 40.0

# Physical upper bounds of a scenario (docs/inputs.md says why each value was chosen). They
# are checked on the document, before anything is allocated, so that an absurd request is
# refused with a message naming the bound instead of exhausting memory or never ending.
MIN_DT_S = 0.01
MAX_DT_S = 60.0
MAX_DURATION_S = 100_000.0
MAX_DRIVE_LENGTH_M = 10_000.0
MAX_STEPS = 200_000
MAX_COORDINATE_M = 100_000.0
MAX_NODES = 100
MAX_ROVERS = 8
MAX_SIGMA_M = 10.0
MAX_SPEED_MPS = 5.0
MAX_TURN_RATE_DPS = 360.0
MAX_ANGLE_DEG = 360.0
MAX_SIMULATION_BYTES = 2 * 1024**3
MAX_FILTER_WORK = 1e12
BYTES_PER_RANGE_SLOT = 32
"""Truth simulation memory per (ranging step, member, member) cell: distances, masks, noise."""


class Command(StrictModel):
    """A constant command held for ``duration_s``."""

    speed_mps: float = Field(ge=0.0, le=MAX_SPEED_MPS)
    turn_rate_dps: float = Field(0.0, ge=-MAX_TURN_RATE_DPS, le=MAX_TURN_RATE_DPS)
    duration_s: float = Field(gt=0.0, le=MAX_DURATION_S)


class RoverConfig(StrictModel):
    """The rover and its planned drive, in the world (start) frame."""

    start_xy_m: tuple[float, float] = (0.0, 0.0)
    start_heading_deg: float = Field(0.0, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)
    speed_mps: float = Field(0.1, gt=0.0, le=MAX_SPEED_MPS, description="assumption: cruise speed")
    dt_s: float = Field(
        1.0, ge=MIN_DT_S, le=MAX_DT_S, description="assumption: filter and ranging step"
    )
    max_turn_rate_dps: float = Field(
        10.0, gt=0.0, le=MAX_TURN_RATE_DPS,
        description="assumption: in-place turn rate at waypoints",
    )
    waypoints_m: list[tuple[float, float]] | None = Field(
        None, description="planned path; the rover turns in place, then drives straight"
    )
    commands: list[Command] | None = Field(None, description="explicit commands instead")

    @model_validator(mode="after")
    def _one_plan(self) -> RoverConfig:
        if (self.waypoints_m is None) == (self.commands is None):
            raise ValueError("give exactly one of 'waypoints_m' or 'commands'")
        if self.waypoints_m is not None and len(self.waypoints_m) < 1:
            raise ValueError("'waypoints_m' needs at least one point")
        points = [self.start_xy_m, *(self.waypoints_m or [])]
        if max(abs(c) for p in points for c in p) > MAX_COORDINATE_M:
            raise ValueError(
                f"coordinates (start_xy_m, waypoints_m) beyond the bound of "
                f"{MAX_COORDINATE_M:g} m from the origin"
            )
        length, duration, steps = self.planned_extent()
        for what, value, bound, unit in (
            ("drive length", length, MAX_DRIVE_LENGTH_M, " m"),
            ("drive duration", duration, MAX_DURATION_S, " s"),
            ("number of steps", steps, MAX_STEPS, ""),
        ):
            if value > bound:
                raise ValueError(
                    f"the planned {what} is {value:.4g}{unit}, beyond the bound of "
                    f"{bound:g}{unit} (dt_s = {self.dt_s:g} s; see docs/inputs.md)"
                )
        return self

    def planned_extent(self) -> tuple[float, float, int]:
        """Path length (m), duration (s) and steps of the planned drive, computed without
        building it (an upper estimate for waypoint turns), so bounds hold before any
        allocation."""
        if self.commands is not None:
            steps = sum(max(1, round(c.duration_s / self.dt_s)) for c in self.commands)
            length = sum(c.speed_mps * c.duration_s for c in self.commands)
            return length, steps * self.dt_s, steps
        assert self.waypoints_m is not None
        turn_steps = math.ceil(180.0 / (self.max_turn_rate_dps * self.dt_s))
        step_m = self.speed_mps * self.dt_s
        length, steps = 0.0, 0
        previous = self.start_xy_m
        for point in self.waypoints_m:
            dist = math.hypot(point[0] - previous[0], point[1] - previous[1])
            length += dist
            steps += turn_steps + math.ceil(dist / step_m)
            previous = point
        return length, steps * self.dt_s, steps


class NodePlan(StrictModel):
    """One node: when it is launched, where it is aimed, whether it becomes an anchor.

    Launch time, exactly one of: ``launch_at_waypoint`` (when the planned drive reaches
    ``rover.waypoints_m[i]``), ``launch_at_s`` (0 launches before the rover moves), or
    ``launch_at_distance_m`` (once the planned drive has covered that path length).
    Target, exactly one of: ``range_m`` and ``azimuth_deg`` relative to the rover heading,
    ``target_xy_m`` in the world frame (converted with the planned pose), or ``drop = true``
    (left at the rover's position).
    """

    launch_at_waypoint: int | None = Field(None, ge=0)
    launch_at_s: float | None = Field(None, ge=0.0)
    launch_at_distance_m: float | None = Field(
        None, ge=0.0, description="launch once the planned drive has covered this distance"
    )
    range_m: float | None = Field(None, ge=0.0)
    azimuth_deg: float | None = Field(None, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)
    target_xy_m: tuple[float, float] | None = None
    drop: bool = False
    anchor: bool = False
    anchor_at_s: float | None = Field(
        None, ge=0.0, description="anchorize at this time instead of when the rover is near"
    )
    blind: Literal["none", "range_only", "unknown"] = Field(
        "none",
        description=(
            "blind drop: the estimator is not told the launch azimuth ('range_only': only the"
            " launch range; 'unknown': nothing), so the node's position is ambiguous"
        ),
    )

    @model_validator(mode="after")
    def _one_time_one_target(self) -> NodePlan:
        times = (self.launch_at_waypoint, self.launch_at_s, self.launch_at_distance_m)
        if sum(t is not None for t in times) != 1:
            raise ValueError(
                "give exactly one of 'launch_at_waypoint', 'launch_at_s', 'launch_at_distance_m'"
            )
        polar = self.range_m is not None or self.azimuth_deg is not None
        if polar and (self.range_m is None or self.azimuth_deg is None):
            raise ValueError("'range_m' and 'azimuth_deg' go together")
        if sum([polar, self.target_xy_m is not None, self.drop]) != 1:
            raise ValueError(
                "give exactly one target: 'range_m'+'azimuth_deg', 'target_xy_m' or 'drop'"
            )
        if self.range_m is not None and self.range_m > MAX_LAUNCH_RANGE_M:
            raise ValueError(
                f"launch range {self.range_m} m exceeds the launcher's {MAX_LAUNCH_RANGE_M} m"
            )
        if self.anchor_at_s is not None and not self.anchor:
            raise ValueError("'anchor_at_s' needs 'anchor = true'")
        if self.blind == "range_only" and self.drop:
            raise ValueError("blind = 'range_only' needs a launch range ('drop' has none)")
        if self.target_xy_m is not None and max(map(abs, self.target_xy_m)) > MAX_COORDINATE_M:
            raise ValueError(f"target_xy_m beyond the bound of {MAX_COORDINATE_M:g} m")
        return self


class NoiseConfig(StrictModel):
    """Ground-truth noise (what the world does); SPEC.md defaults."""

    sigma_range_m: float = Field(0.20, ge=0.0, le=10.0, description="UWB range std (thesis)")
    sigma_odometry_scale: float = Field(
        0.05, ge=0.0, le=1.0, description="per-run odometry scale std: '5 % of distance' (thesis)"
    )
    sigma_speed_mps: float = Field(
        0.005, ge=0.0, le=MAX_SPEED_MPS, description="assumption: white per-step speed noise"
    )
    gyro_drift_model: Literal["bias_walk", "heading_walk"] = Field(
        "bias_walk",
        description=(
            "reading of the thesis' '1-2 deg/h, time-dependent increasing variance' gyro"
            " drift: 'bias_walk' (default) a rate bias that random-walks (gyro_drift_dph);"
            " 'heading_walk' a heading random walk (gyro_heading_walk_deg_per_sqrt_h)"
        ),
    )
    gyro_drift_dph: float = Field(
        1.5, ge=0.0, le=3600.0,
        description="bias_walk: bias initial std and random-walk growth per hour",
    )
    gyro_heading_walk_deg_per_sqrt_h: float = Field(
        1.5, ge=0.0, le=100.0, description="heading_walk: heading random-walk coefficient"
    )
    gyro_arw_deg_per_sqrt_h: float = Field(
        0.15, ge=0.0, le=100.0, description="assumption: gyro angle random walk (white rate noise)"
    )
    sigma_launch_range_fraction: float = Field(
        0.10, ge=0.0, le=1.0, description="assumption: launch range std as a fraction of target"
    )
    sigma_launch_azimuth_deg: float = Field(
        5.0, ge=0.0, le=180.0, description="assumption: launch azimuth std"
    )
    sigma_anchor_m: float = Field(0.20, ge=0.0, le=10.0, description="anchorization std (thesis)")
    range_outlier_probability: float = Field(
        0.0, ge=0.0, le=1.0, description="chance a range is NLOS/multipath (default off)"
    )
    range_outlier_mean_m: float = Field(
        2.0, ge=0.0, le=100.0, description="mean of the positive exponential NLOS excess"
    )
    sigma_radio_bias_m: float = Field(
        0.0, ge=0.0, le=10.0, description="per-radio range bias std (antenna delay); default off"
    )
    sigma_radio_scale: float = Field(
        0.0, ge=0.0, le=0.5, description="per-radio range scale error std (clock rate); default off"
    )


class RangingConfig(StrictModel):
    """Who ranges to whom, and when."""

    comm_range_m: float = Field(30.0, gt=0.0, le=1000.0, description="communication range (thesis)")
    dropout_probability: float = Field(
        0.0, ge=0.0, lt=1.0, description="chance an in-range measurement is missing"
    )
    pairs: Literal["all", "once", "rover"] = Field(
        "all",
        description=(
            "'all': every member ranges to every connected member, both directions (thesis);"
            " 'once': each pair once; 'rover': only rover-node ranges"
        ),
    )
    every_n_steps: int = Field(
        1, ge=1, le=MAX_STEPS, description="assumption: ranging at every step"
    )


class AnchoringConfig(StrictModel):
    """When an anchor node is localized by the rover's cameras."""

    within_m: float = Field(
        30.0, gt=0.0, le=1000.0,
        description="assumption: anchorize when the rover first comes this near",
    )


class EstimatorConfig(StrictModel):
    """Which estimator runs and how it models what it cannot know.

    ``options`` carries estimator-specific settings; each estimator validates its own.
    """

    name: str = "ekf"
    augmentation: Literal["full", "thesis"] = Field(
        "full", description="'full': standard first-order augmentation; 'thesis': eq. (37)"
    )
    odometry_scale: Literal["state", "inflate"] = Field(
        "state",
        description="'state': the scale is an extra estimated state; 'inflate': white sigma_v",
    )
    sigma_speed_mps: float | None = Field(
        None, ge=0.0, le=MAX_SPEED_MPS, description="None: matched to truth"
    )
    sigma_turn_rate_radps: float | None = Field(
        None, ge=0.0, le=1.0, description="None: covers the gyro model over the drive"
    )
    options: dict[str, Any] = Field(default_factory=dict)


class MetricsConfig(StrictModel):
    """How metrics sample the run."""

    rover_samples: int = Field(
        100, ge=1, le=MAX_STEPS, description="evenly spaced samples for rover RMSE"
    )


class TeamRover(RoverConfig):
    """One rover of a team (``[[rovers]]``): its drive as :class:`RoverConfig`, its own node
    launches (``[[rovers.nodes]]``) and optionally its own truth noise (odometry and gyro;
    ``None``: the scenario's ``noise``)."""

    name: str = ""
    nodes: list[NodePlan] = Field(default_factory=list, max_length=MAX_NODES)
    noise: NoiseConfig | None = None


class TeamConfig(StrictModel):
    """How the rovers of a team range each other and what they know of their start poses."""

    rover_to_rover: bool = Field(True, description="rovers range each other")
    sigma_rover_range_m: float = Field(
        0.20, ge=0.0, le=MAX_SIGMA_M, description="assumption: rover-to-rover range std"
    )
    rover_comm_range_m: float = Field(
        30.0, gt=0.0, le=MAX_COORDINATE_M, description="assumption: rover-to-rover range"
    )
    start: Literal["known", "prior"] = Field(
        "known", description="'known': exact start poses; 'prior': rovers 1.. start uncertain"
    )
    sigma_start_xy_m: float = Field(
        1.0, ge=0.0, le=MAX_SIGMA_M, description="prior start position std (start = prior)"
    )
    sigma_start_heading_deg: float = Field(
        5.0, ge=0.0, le=180.0, description="prior start heading std (start = prior)"
    )


class CraterParams(StrictModel):
    """A bowl crater (:func:`phalanx.models.terrain.crater`); defaults: a small fresh crater
    of the thesis' area scale (an 80 m wide bowl inside a 100 m x 100 m area), depth/diameter
    0.1 and a rim a third of the depth, within the range of small simple lunar and Martian
    craters (depth/diameter about 0.1-0.2)."""

    centre_xy_m: tuple[float, float] = Field((0.0, 0.0), description="crater centre")
    radius_m: float = Field(40.0, gt=0.0, le=MAX_COORDINATE_M, description="rim crest radius")
    depth_m: float = Field(8.0, ge=0.0, le=1000.0, description="floor below the plain")
    rim_height_m: float = Field(3.0, ge=0.0, le=1000.0, description="rim crest above the plain")
    rim_falloff_m: float = Field(15.0, gt=0.0, le=MAX_COORDINATE_M,
                                 description="e-folding length of the outer flank")
    roughness_m: float = Field(0.2, ge=0.0, le=100.0, description="RMS of the added roughness")
    roughness_length_m: float = Field(5.0, gt=0.0, le=1000.0,
                                      description="correlation length of the roughness")


class RidgeParams(StrictModel):
    """A straight ridge with a Gaussian cross-section (:func:`phalanx.models.terrain.ridge`);
    defaults: 6 m high, 10 m half-width (slopes up to about 20 degrees), across the
    default drive's first leg."""

    point_xy_m: tuple[float, float] = Field((50.0, 0.0), description="a point on the crest")
    azimuth_deg: float = Field(90.0, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG,
                               description="crest direction from +x, counter-clockwise")
    height_m: float = Field(6.0, ge=0.0, le=1000.0, description="crest height")
    half_width_m: float = Field(10.0, gt=0.0, le=MAX_COORDINATE_M,
                                description="std of the Gaussian cross-section")
    roughness_m: float = Field(0.2, ge=0.0, le=100.0, description="RMS of the added roughness")
    roughness_length_m: float = Field(5.0, gt=0.0, le=1000.0,
                                      description="correlation length of the roughness")


class RoughParams(StrictModel):
    """Rolling rough ground (:func:`phalanx.models.terrain.rough`); defaults: 1.5 m RMS over
    8 m, chosen so that the slopes resemble the Gale crater DEM's (95th percentile 17-18.5
    degrees over three seeds vs Gale's 17.9; median 8.5-9.4 vs 6.7: docs/terrain.md)."""

    rms_height_m: float = Field(1.5, ge=0.0, le=100.0, description="RMS height")
    correlation_length_m: float = Field(8.0, gt=0.0, le=1000.0,
                                        description="correlation length (Gaussian kernel std)")


class TerrainConfig(StrictModel):
    """The ground the rover drives on (``[terrain]``); no section: flat ground.

    Exactly one of ``dem`` (a GeoTIFF or ``.npy`` elevation model; a relative path is read
    from the scenario file's folder) or ``kind`` (a seeded synthetic terrain, parameters in
    ``[terrain.crater]`` / ``[terrain.ridge]`` / ``[terrain.rough]``). docs/terrain.md gives
    the model and how each default was chosen.
    """

    dem: str | None = Field(None, description="elevation model file (.tif, .tiff, .npy)")
    kind: Literal["crater", "ridge", "rough"] | None = Field(
        None, description="built-in synthetic terrain")
    resolution_m: float | None = Field(
        None, gt=0.0, le=1000.0,
        description="cell size: required for a .npy dem; synthetic terrains (default 1 m)")
    origin_m: tuple[float, float] | None = Field(
        None, description="map coordinates (CRS units in metres) of the scenario origin; "
        "None: the centre of the dem")
    assume_metres: bool = Field(
        False, description="accept a GeoTIFF without a CRS or linear unit, its pixel sizes "
        "taken as metres")
    fill_nodata: bool = Field(
        False, description="fill nodata pixels from their nearest valid one (default: refuse)")
    extent_m: tuple[float, float, float, float] | None = Field(
        None, description="synthetic terrain (x_min, x_max, y_min, y_max); None: the planned "
        "drive's bounding box with margin_m around it")
    margin_m: float = Field(
        80.0, ge=0.0, le=MAX_COORDINATE_M,
        description="assumption: synthetic map margin around the drive (launch reach 40 m "
        "+ communication range 30 m + 10 m)")
    seed: int | None = Field(
        None, ge=0, description="synthetic terrain seed: the same map in every run; None: a "
        "new map per run, drawn from the run's generator")
    crater: CraterParams = CraterParams()
    ridge: RidgeParams = RidgeParams()
    rough: RoughParams = RoughParams()
    antenna_height_m: float = Field(
        0.5, ge=0.0, le=100.0,
        description="assumption: every antenna's height above the ground (rover mast and "
        "node alike)")
    blocked: Literal["drop", "nlos"] = Field(
        "drop", description="a link whose line of sight the ground blocks: 'drop' gives no "
        "range; 'nlos' a range with a positive excess (nlos_bias_m + exponential tail)")
    clearance_m: float = Field(
        0.0, ge=0.0, le=100.0,
        description="line of sight needs the ground this far below the segment")
    nlos_bias_m: float = Field(
        0.5, ge=0.0, le=100.0, description="assumption: fixed excess of an NLOS range")
    nlos_tail_mean_m: float = Field(
        1.0, ge=0.0, le=100.0,
        description="assumption: mean of the exponential excess of an NLOS range on top")
    launch: Literal["along_ground", "ballistic"] = Field(
        "along_ground", description="'along_ground': the node lands the launch range along "
        "the surface (the rover aims with its map); 'ballistic': a shot at "
        "launch_elevation_deg that would fly the launch range on level ground, landing where "
        "its arc meets the terrain")
    launch_elevation_deg: float = Field(
        45.0, gt=0.0, lt=90.0, description="ballistic launch elevation")

    @model_validator(mode="after")
    def _one_source(self) -> TerrainConfig:
        if (self.dem is None) == (self.kind is None):
            raise ValueError("give exactly one of 'dem' (an elevation model file) or 'kind' "
                             "(a synthetic terrain)")
        if self.dem is not None and self.dem.lower().endswith(".npy") and (
                self.resolution_m is None):
            raise ValueError("a .npy dem needs 'resolution_m' (metres per cell)")
        if self.extent_m is not None:
            x_min, x_max, y_min, y_max = self.extent_m
            if not (x_max > x_min and y_max > y_min):
                raise ValueError("'extent_m' is (x_min, x_max, y_min, y_max) with min < max")
        return self


class Scenario(StrictModel):
    """A whole simulation set-up. Load one with :func:`phalanx.scenario.load_scenario`."""

    name: str = "scenario"
    description: str = ""
    rover: RoverConfig | None = None
    nodes: list[NodePlan] = Field(default_factory=list, max_length=MAX_NODES)
    rovers: list[TeamRover] = Field(
        default_factory=list, max_length=MAX_ROVERS,
        description="a team: each rover's drive and launches (instead of rover and nodes)",
    )
    team: TeamConfig = TeamConfig()
    noise: NoiseConfig = NoiseConfig()
    ranging: RangingConfig = RangingConfig()
    anchoring: AnchoringConfig = AnchoringConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    metrics: MetricsConfig = MetricsConfig()
    terrain: TerrainConfig | None = Field(
        None, description="the ground ([terrain]); None: flat, today's code path; a string "
        "is a shorthand: 'flat' (None) or a synthetic kind with its defaults ('rough')")

    @field_validator("terrain", mode="before")
    @classmethod
    def _terrain_shorthand(cls, value: Any) -> Any:
        """``terrain = "flat"`` or ``terrain = "crater"``: a study can sweep the ground."""
        if isinstance(value, str):
            return None if value == "flat" else {"kind": value}
        return value

    @model_serializer(mode="wrap")
    def _flat_dumps_as_before(self, handler: Any) -> Any:
        """A flat scenario dumps (and hashes: ``config_hash``) exactly as before terrain
        existed: no ``terrain`` key."""
        data = handler(self)
        if self.terrain is None and isinstance(data, dict):
            data.pop("terrain", None)
        return data

    @model_validator(mode="after")
    def _waypoint_launches_exist(self) -> Scenario:
        if (self.rover is None) == (not self.rovers):
            raise ValueError("give exactly one of 'rover' (one rover) or '[[rovers]]' (a team)")
        if self.rovers and self.nodes:
            raise ValueError("a team launches its nodes per rover: '[[rovers.nodes]]', not "
                             "'[[nodes]]'")
        if len({r.dt_s for r in self.team_rovers}) > 1:
            raise ValueError("the rovers of a team share one dt_s")
        if self.rovers and sum(len(r.nodes) for r in self.rovers) > MAX_NODES:
            raise ValueError(f"the team launches {sum(len(r.nodes) for r in self.rovers)} "
                             f"nodes, beyond the bound of {MAX_NODES} (see docs/inputs.md)")
        for r, rover in enumerate(self.team_rovers):
            where = "nodes" if self.rover is not None else f"rovers[{r}].nodes"
            drive = "rover" if self.rover is not None else f"rovers[{r}]"
            for i, node in enumerate(rover.nodes):
                wp = node.launch_at_waypoint
                if wp is not None:
                    if rover.waypoints_m is None:
                        raise ValueError(f"{where}[{i}].launch_at_waypoint needs "
                                         f"{drive}.waypoints_m")
                    if wp >= len(rover.waypoints_m):
                        raise ValueError(
                            f"{where}[{i}].launch_at_waypoint = {wp} but the path has "
                            f"{len(rover.waypoints_m)} waypoints"
                        )
        memory, work = self.cost_estimate()
        if memory > MAX_SIMULATION_BYTES:
            raise ValueError(
                f"the simulation would need about {memory / 1024**3:.3g} GiB for its range "
                f"table, beyond the bound of {MAX_SIMULATION_BYTES / 1024**3:g} GiB (fewer "
                "nodes, a shorter drive, a larger dt_s or ranging.every_n_steps)"
            )
        if work > MAX_FILTER_WORK:
            raise ValueError(
                f"the filter would do up to {work:.3g} multiply-adds, beyond the bound of "
                f"{MAX_FILTER_WORK:g} (fewer nodes, a shorter drive or sparser ranging)"
            )
        return self

    def cost_estimate(self) -> tuple[float, float]:
        """Upper estimates, from the document alone, of the truth simulation's range-table
        memory (bytes) and of the filter's work (multiply-adds: one state-sized covariance
        update per possible range)."""
        steps = max(r.planned_extent()[2] for r in self.team_rovers)
        ranging_steps = steps / self.ranging.every_n_steps + 1
        members = self.n_nodes + self.n_rovers
        memory = ranging_steps * members**2 * BYTES_PER_RANGE_SLOT
        pairs = {"all": members * (members - 1), "once": members * (members - 1) / 2,
                 "rover": self.n_nodes}[self.ranging.pairs]
        state = 3 * self.n_rovers + 2 * self.n_nodes
        return memory, ranging_steps * pairs * state**2

    @property
    def team_rovers(self) -> tuple[TeamRover, ...]:
        """Every rover with its own nodes: ``[[rovers]]``, or the one ``rover`` with
        ``nodes`` (a team of one)."""
        if self.rover is not None:
            return (TeamRover(**dict(self.rover), nodes=list(self.nodes)),)
        return tuple(self.rovers)

    @property
    def n_rovers(self) -> int:
        return 1 if self.rover is not None else len(self.rovers)

    def solo(self, rover: int) -> Scenario:
        """Rover ``rover`` of the team as a one-rover scenario: its drive, its nodes and
        its noise (the scenario's where it has none of its own)."""
        if self.rover is not None:
            return self
        own = self.rovers[rover]
        drive = RoverConfig(**{k: v for k, v in dict(own).items() if k in RoverConfig.model_fields})
        return self.model_copy(update={"rover": drive, "rovers": [], "nodes": list(own.nodes),
                                       "noise": own.noise or self.noise})

    @property
    def all_nodes(self) -> list[NodePlan]:
        """Every node of the scenario, in node-id order (a team: rover by rover)."""
        return [node for rover in self.team_rovers for node in rover.nodes]

    @property
    def n_nodes(self) -> int:
        return len(self.all_nodes)

    def with_blind(self, nodes: set[int],
                   kind: Literal["range_only", "unknown"] = "range_only") -> Scenario:
        """This scenario with the nodes ``nodes`` (node ids, numbered across rovers as in
        ``all_nodes``) made blind drops of ``kind``; every other field unchanged."""
        def blinded(plans: list[NodePlan], first: int) -> list[NodePlan]:
            return [p.model_copy(update={"blind": kind}) if first + i in nodes else p
                    for i, p in enumerate(plans)]
        if self.rover is not None:
            return self.model_copy(update={"nodes": blinded(list(self.nodes), 0)})
        rovers, first = [], 0
        for rover in self.rovers:
            rovers.append(rover.model_copy(update={"nodes": blinded(list(rover.nodes), first)}))
            first += len(rover.nodes)
        return self.model_copy(update={"rovers": rovers})

    @property
    def anchor_nodes(self) -> tuple[int, ...]:
        return tuple(i for i, n in enumerate(self.all_nodes) if n.anchor)
