"""The validated scenario: rover drive, node plan, noise, ranging, anchoring, estimator.

Every default that the thesis does not fix is marked ``assumption`` in its field description
and listed in ``docs/assumptions.md``. Units are in the field names.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

MAX_LAUNCH_RANGE_M = 40.0


class StrictModel(BaseModel):
    """Frozen, no unknown keys: a typo in a scenario file is an error, not a silent default."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Command(StrictModel):
    """A constant command held for ``duration_s``."""

    speed_mps: float = Field(ge=0.0)
    turn_rate_dps: float = 0.0
    duration_s: float = Field(gt=0.0)


class RoverConfig(StrictModel):
    """The rover and its planned drive, in the world (start) frame."""

    start_xy_m: tuple[float, float] = (0.0, 0.0)
    start_heading_deg: float = 0.0
    speed_mps: float = Field(0.1, gt=0.0, description="assumption: cruise speed")
    dt_s: float = Field(1.0, gt=0.0, description="assumption: filter and ranging step")
    max_turn_rate_dps: float = Field(
        10.0, gt=0.0, description="assumption: in-place turn rate at waypoints"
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
        return self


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
    azimuth_deg: float | None = None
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
        return self


class NoiseConfig(StrictModel):
    """Ground-truth noise (what the world does); SPEC.md defaults."""

    sigma_range_m: float = Field(0.20, ge=0.0, description="UWB range std (thesis)")
    sigma_odometry_scale: float = Field(
        0.05, ge=0.0, description="per-run odometry scale std: '5 % of distance' (thesis)"
    )
    sigma_speed_mps: float = Field(
        0.005, ge=0.0, description="assumption: white per-step speed noise"
    )
    gyro_drift_dph: float = Field(
        1.5, ge=0.0, description="gyro bias: initial std and random-walk growth per hour"
    )
    gyro_arw_deg_per_sqrt_h: float = Field(
        0.15, ge=0.0, description="assumption: gyro angle random walk (white rate noise)"
    )
    sigma_launch_range_fraction: float = Field(
        0.10, ge=0.0, description="assumption: launch range std as a fraction of target"
    )
    sigma_launch_azimuth_deg: float = Field(
        5.0, ge=0.0, description="assumption: launch azimuth std"
    )
    sigma_anchor_m: float = Field(0.20, ge=0.0, description="anchorization std (thesis)")
    range_outlier_probability: float = Field(
        0.0, ge=0.0, le=1.0, description="chance a range is NLOS/multipath (default off)"
    )
    range_outlier_mean_m: float = Field(
        2.0, ge=0.0, description="mean of the positive exponential NLOS excess"
    )
    sigma_radio_bias_m: float = Field(
        0.0, ge=0.0, description="per-radio range bias std (antenna delay); default off"
    )
    sigma_radio_scale: float = Field(
        0.0, ge=0.0, description="per-radio range scale error std (clock rate); default off"
    )


class RangingConfig(StrictModel):
    """Who ranges to whom, and when."""

    comm_range_m: float = Field(30.0, gt=0.0, description="communication range (thesis)")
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
    every_n_steps: int = Field(1, ge=1, description="assumption: ranging at every step")


class AnchoringConfig(StrictModel):
    """When an anchor node is localized by the rover's cameras."""

    within_m: float = Field(
        30.0, gt=0.0, description="assumption: anchorize when the rover first comes this near"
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
    sigma_speed_mps: float | None = Field(None, ge=0.0, description="None: matched to truth")
    sigma_turn_rate_radps: float | None = Field(
        None, ge=0.0, description="None: covers the gyro model over the drive"
    )
    options: dict[str, Any] = Field(default_factory=dict)


class MetricsConfig(StrictModel):
    """How metrics sample the run."""

    rover_samples: int = Field(100, ge=1, description="evenly spaced samples for rover RMSE")


class Scenario(StrictModel):
    """A whole simulation set-up. Load one with :func:`phalanx.scenario.load_scenario`."""

    name: str = "scenario"
    description: str = ""
    rover: RoverConfig
    nodes: list[NodePlan] = Field(default_factory=list)
    noise: NoiseConfig = NoiseConfig()
    ranging: RangingConfig = RangingConfig()
    anchoring: AnchoringConfig = AnchoringConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    metrics: MetricsConfig = MetricsConfig()

    @model_validator(mode="after")
    def _waypoint_launches_exist(self) -> Scenario:
        for i, node in enumerate(self.nodes):
            wp = node.launch_at_waypoint
            if wp is not None:
                if self.rover.waypoints_m is None:
                    raise ValueError(f"nodes[{i}].launch_at_waypoint needs rover.waypoints_m")
                if wp >= len(self.rover.waypoints_m):
                    raise ValueError(
                        f"nodes[{i}].launch_at_waypoint = {wp} but the path has "
                        f"{len(self.rover.waypoints_m)} waypoints"
                    )
        return self

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def anchor_nodes(self) -> tuple[int, ...]:
        return tuple(i for i, n in enumerate(self.nodes) if n.anchor)
