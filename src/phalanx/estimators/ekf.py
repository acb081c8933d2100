"""The thesis EKF (§3.1): unicycle prediction, per-member stacked range updates in Joseph
form, state augmentation at launch, anchor replacement.

Odometry scale (SPEC.md): with ``odometry_scale = "state"`` (default) the per-run scale is a
fourth rover state with prior ``N(1, sigma_s^2)`` that the ranges make observable; with
``"inflate"`` the speed sigma handed in already covers it (see
:func:`phalanx.models.noise.filter_sigmas`).

Options (``EstimatorSetup.options``):

``gate_sigma`` (float, default none)
    reject a range whose normalized innovation exceeds this many sigmas.
``huber_k`` (float, default none)
    Huber down-weighting beyond this many sigmas.
``tukey_c`` (float, default none)
    Tukey biweight: down-weighting that reaches zero (refusal) at this many sigmas.
``gyro_bias_state`` (bool, default true)
    carry the gyro bias as a rover state (after the odometry scale) with the exact random-walk
    model of the simulator (``EstimatorSetup.sigma_gyro_*``), whenever that model has a bias
    (``bias_walk`` reading; under ``heading_walk``, or without a gyro model as on real data,
    the white turn-rate noise is used and is the exact model). ``false``: the thesis' white
    turn-rate noise matched to the heading variance at the end of the drive, which covers a
    bias conservatively.
``iterations`` (int, default 1)
    Gauss-Newton iterations of each member's stacked update (iterated EKF); 1 = plain EKF.
``first_estimate_jacobians`` (bool, default false)
    linearize every node-node range at the two nodes' first estimates (their means when
    they entered the state; an anchor fix resets a node's), the predicted range still at
    the current state: first-estimate Jacobians (FEJ, Huang, Mourikis & Roumeliotis 2008)
    for the static pairs. Relinearized at moving estimates, repeated ranges of a static
    pair add information across the pair's separation that it never measured, and the
    filter grows overconfident; on the built-in ``crater`` scenario this made a quarter of
    the runs diverge, flat or on terrain (docs/terrain.md "EKF divergence"). Off by
    default: the thesis EKF, and every number measured with it.
``calibrate_range`` (bool, default false)
    estimate a common range bias and scale error as two extra states
    (:mod:`phalanx.estimators.calibration`), priors ``sigma_range_bias_m`` (default 0.5 m)
    and ``sigma_range_scale`` (default 0.01).
``node_height`` (``"map"`` | ``"state"``, default ``"map"``)
    in 3-D (a terrain or a 3-D recording): ``"map"`` keeps two columns per node and takes
    its height from the map, ``z = h(x, y)`` (or the recording's known height);
    ``"state"`` estimates it: three columns ``x_m, y_m, z_m`` per node (``z_m`` the height
    of the node's ground point; its antenna ``antenna_height_m`` above it), the range
    model :func:`phalanx.models.ranging.member_range_jacobian` with the rover's height
    still the map's. A launched node's height enters as the map's at its landing point,
    correlated through the landing's Jacobian, plus the variance ``sigma_node_height_m``
    (default 0.2 m; *assumption*: the vertical error of a metre-scale elevation model and
    of how a node settles, tens of centimetres; not fitted); a prior or an anchor without a
    height takes the map's at its position the same way. ``"map"`` is the default: it is
    what a rover with a map does, and every terrain number was measured with it
    (docs/terrain.md "Node heights as states"). Refused on flat ground without heights.

Every option runs in the one compiled whole-stream loop except ``iterations > 1`` and
``node_height = "state"`` without a map (a 3-D recording), which drive the compiled kernels
event by event.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from phalanx.core.config import StrictModel
from phalanx.errors import ConfigError
from phalanx.estimators import _ekf_kernels as kern
from phalanx.estimators.base import (  # parse_options: re-exported from its old home
    Estimate,
    Estimator,
    EstimatorOutput,
    EstimatorSetup,
    parse_options,
    with_heights,
)
from phalanx.estimators.state import GaussianState, StateLayout
from phalanx.events import (
    ROVER,
    EventStream,
    NodeAnchorized,
    NodeLaunched,
    NodePrior,
    Odometry,
)
from phalanx.events import Ranges as RangesEvent
from phalanx.models.deployment import (
    LAUNCH_SAMPLES_PER_CELL,
    landing_jacobians,
    landing_point,
    terrain_landing_jacobians,
)
from phalanx.models.terrain import Terrain
from phalanx.types import FloatArray

NODE_HEIGHT_STATES = "batch, ekf, ekf_batch, ekf_fej, ekf_thesis, isam2, mhekf, rbpf and ukf"
"""The estimators that implement ``node_height = "state"`` (held to the registry by
tests/test_node_height_smoothers.py)."""


class EkfOptions(StrictModel):
    """Validated EKF options."""

    gate_sigma: float | None = Field(None, gt=0.0)
    huber_k: float | None = Field(None, gt=0.0)
    tukey_c: float | None = Field(None, gt=0.0)
    iterations: int = Field(1, ge=1, le=50)
    calibrate_range: bool = False
    gyro_bias_state: bool = True
    first_estimate_jacobians: bool = False
    sigma_range_bias_m: float = Field(0.5, gt=0.0)
    sigma_range_scale: float = Field(0.01, gt=0.0)
    node_height: Literal["map", "state"] = "map"
    sigma_node_height_m: float = Field(0.2, gt=0.0)
    node_height_states: ClassVar[bool] = True
    """Whether the estimator behind these options implements ``node_height = "state"``."""

    @model_validator(mode="after")
    def _node_height_built(self) -> EkfOptions:
        if self.node_height == "state" and not self.node_height_states:
            raise ValueError(f"node_height = 'state' is built for {NODE_HEIGHT_STATES} only")
        return self

    @property
    def tukey(self) -> float:
        return 0.0 if self.tukey_c is None else self.tukey_c

    @property
    def compiled_run(self) -> bool:
        """True when the whole-stream compiled loop implements these options (node heights
        as states: on terrain only, :meth:`ExtendedKalmanFilter.run`)."""
        return self.iterations == 1

    @property
    def gate(self) -> float:
        return math.inf if self.gate_sigma is None else self.gate_sigma**2

    @property
    def huber(self) -> float:
        return 0.0 if self.huber_k is None else self.huber_k


class ExtendedKalmanFilter(Estimator):
    """The thesis EKF on a :class:`~phalanx.estimators.state.GaussianState`; ``run``
    executes the whole stream in one compiled loop."""

    name: ClassVar[str] = "ekf"
    summary: ClassVar[str] = (
        "thesis EKF: stacked per-member range updates, Joseph form, launch augmentation"
    )
    options_model: ClassVar[type[StrictModel]] = EkfOptions
    supports_team: ClassVar[bool] = True
    supports_3d: ClassVar[bool] = True

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16,
                 options: dict[str, Any] | None = None) -> None:
        super().__init__(setup, options)
        o = self.options
        check_node_height(self.name, o.node_height, setup)
        self.layout = StateLayout.for_setup(setup, o.gyro_bias_state, o.calibrate_range,
                                            o.node_height)
        self.state = GaussianState(self.layout, setup, o.sigma_range_bias_m,
                                   o.sigma_range_scale, capacity_nodes)
        self._terrain = kernel_terrain(setup.terrain)
        self._first: FloatArray | None = (
            np.zeros(self.state.capacity) if o.first_estimate_jacobians else None)
        self._held: dict[int, tuple[FloatArray, float]] = {}
        """Column of a held node -> (the position it is linearized at, its release
        variance): :meth:`hold_linearization`."""

    # --- noise ----------------------------------------------------------------------
    def step_variances(
        self, rover: int, speed_mps: Any, turn_rate_radps: Any, dt_s: Any
    ) -> FloatArray:
        """(..., 3) speed, turn-rate and gyro-bias-walk variances of odometry steps of
        rover ``rover``: its white sigmas plus the motion-scaled noise of the setup
        (:func:`phalanx.models.motion.input_variances`)."""
        with_bias = self.layout.with_bias
        var_v, var_w = self.setup.input_variances(
            speed_mps, turn_rate_radps, dt_s, with_bias, rover)
        var_b = self.setup.sigma_gyro_bias_walk_radps**2 if with_bias else 0.0
        return np.stack(np.broadcast_arrays(var_v, var_w, var_b), axis=-1)

    def rover_variances(self, rover: int) -> tuple[float, float, float]:
        """Speed, turn-rate and gyro-bias-walk variances per step of rover ``rover``."""
        setup = self.setup
        sigma_v, sigma_w = setup.odometry_sigmas(rover)
        if self.layout.with_bias:
            return (sigma_v**2, setup.sigma_gyro_white_radps**2,
                    setup.sigma_gyro_bias_walk_radps**2)
        return sigma_v**2, sigma_w**2, 0.0

    # --- handlers -----------------------------------------------------------------
    def predict(self, event: Odometry) -> None:
        var_v, var_w, var_b = self.step_variances(
            event.rover, event.speed_mps, event.turn_rate_radps, event.dt_s).tolist()
        st, lay = self.state, self.layout
        base, scale_col, bias_col = lay.rover_columns(event.rover)
        kern.ekf_predict(
            st.x, st.P, st.n, base, scale_col, bias_col,
            event.speed_mps, event.turn_rate_radps, event.dt_s, var_v, var_w, var_b,
            lay.turn_column(event.rover), *self._terrain,
        )

    def add_launched_node(self, event: NodeLaunched) -> None:
        full = self.setup.augmentation == "full"
        var_height = self.options.sigma_node_height_m**2
        if self.layout.node_width == 3 and not self._terrain:  # a 3-D recording's launch
            add_launched_node_3d(self.state, event, self.setup, full, var_height,
                                 self.steps_seen)
        elif self._terrain and event.range_m > 0.0:
            add_ground_launched_node(self.state, event, self.setup, self._terrain, full)
        else:
            add_launched_node(self.state, event, full)  # flat, or a drop
        if self.layout.node_width == 3 and self._terrain:
            # the landing's height, as the compiled loop (ekf_append_height)
            st = self.state
            st.n = kern.ekf_append_height(st.x, st.P, st.n, *self._terrain, var_height)
        self._remember_first(event.node)

    def add_node_prior(self, event: NodePrior) -> None:
        if self.layout.node_width == 3:
            add_node_prior_3d(self.state, event, self.setup,
                              self.options.sigma_node_height_m**2)
        else:
            add_node_prior(self.state, event)
        self._remember_first(event.node)

    def _remember_first(self, node: int) -> None:
        """Keep ``node``'s current mean as its first estimate (first-estimate Jacobians)."""
        if self._first is None:
            return
        st = self.state
        if self._first.shape[0] < st.capacity:  # the state's arrays grew
            self._first = np.concatenate([self._first,
                                          np.zeros(st.capacity - self._first.shape[0])])
        col, w = st.column(node), self.layout.node_width
        self._first[col:col + w] = st.x[col:col + w]

    def hold_linearization(self, node: int, position_m: FloatArray, release_std_m: float
                           ) -> None:
        """Linearize every range to ``node`` at ``position_m`` (its initial fit) instead of
        at its current estimate, until the node's position std (largest axis) falls below
        ``release_std_m``; the predicted range stays the model's at the current state, the
        rover (and any other member) is linearized at its estimate. An anchor fix of the
        node releases it. The iterated update (``iterations > 1``) relinearizes everything
        else at each iterate and keeps the held nodes where held.

        Why: a node placed from a fit enters with a weak prior (the delayed
        initialization's replay, :mod:`phalanx.estimators.initialization`); ranges from a
        rover passing far from it, relinearized at an estimate that each of them moves by
        metres, walk the node along its range circle (docs/datasets.md, "Starts while
        driving"). The fit is the better linearization point until the filter knows the
        node at least as well as the fit did, which is what ``release_std_m`` (the fit's
        own std) says."""
        col = self.state.column(node)
        if col < 0:
            raise ValueError(f"node {node} is not in the state")
        self._held[col] = (np.asarray(position_m, dtype=float).copy(), release_std_m**2)

    def _linearization_point(self, x_lin: FloatArray) -> None:
        """``x_lin`` (cap,): the state, with every held node at its held position."""
        n = self.state.n
        x_lin[:n] = self.state.x[:n]
        for col, (pos, _) in self._held.items():
            x_lin[col:col + pos.shape[0]] = pos

    def _held_update(self, update: Any, x_lin: FloatArray) -> tuple[float, int, int, int]:
        """``update(x_lin)`` (one group's update linearized at ``x_lin``) with every held
        node at its held position; with ``iterations > 1`` the iterated update of
        :func:`~phalanx.estimators._ekf_kernels.ekf_iterated_update_group` (each further
        pass restarts from the state on entry, linearized at the previous iterate), the held
        nodes at their held positions in every pass. Returns the first pass's NIS and dof
        and the last pass's used / rejected counts, as the kernel."""
        st, n = self.state, self.state.n
        passes = self.options.iterations
        x0, p0 = (st.x[:n].copy(), st.P[:n, :n].copy()) if passes > 1 else (None, None)
        self._linearization_point(x_lin)
        nis, dof, used, rejected = update(x_lin)
        for _ in range(1, passes):
            self._linearization_point(x_lin)  # the iterate, held nodes where held
            st.x[:n], st.P[:n, :n] = x0, p0
            _, _, used, rejected = update(x_lin)
        return nis, dof, used, rejected

    def _release_determined(self) -> None:
        """Stop holding the nodes whose position std (largest axis) fell below their
        release std."""
        P = self.state.P  # noqa: N806
        for col in [c for c, (_, var) in self._held.items()
                    if np.linalg.eigvalsh(P[c:c + 2, c:c + 2])[-1] < var]:
            del self._held[col]

    def update_ranges(self, event: RangesEvent) -> None:
        st = self.state
        col_a = np.full(event.others.shape[0], st.column(event.member), dtype=np.int64)
        col_b = np.array([st.column(int(o)) for o in event.others], dtype=np.int64)
        z = np.asarray(event.range_m, dtype=float)
        o = self.options
        var = event.sigma_m**2
        cap = st.capacity
        x_lin, p = np.empty(cap), np.empty(cap)
        lifted = self._lifted_args(np.full(z.shape, self.steps_seen),
                                   np.full(z.shape, event.member), event.others)
        # every trailing argument given (None where off): numba's dispatcher re-types a
        # call that omits optional arguments each time, 8x the cost of the update itself
        z_col = self.layout.rover_size if self.layout.node_width == 3 else -1
        lifted = (*(lifted + (None, None, None))[:3], self._first, self.layout.rover_size,
                  z_col)
        if self._held:
            nis, dof, used, rejected = self._held_update(lambda at: kern.ekf_update_group_at(
                st.x, st.P, st.n, col_a, col_b, z, var, o.gate, o.huber, o.tukey,
                self.layout.calibration_col, at, p, *lifted,
            ), x_lin)
            self._release_determined()
        elif o.iterations > 1:
            nis, dof, used, rejected = kern.ekf_iterated_update_group(
                st.x, st.P, st.n, col_a, col_b, z, var, o.gate, o.huber, o.tukey,
                self.layout.calibration_col, o.iterations, x_lin, p, np.empty(cap),
                np.empty((cap, cap)), *lifted,
            )
        else:
            nis, dof, used, rejected = kern.ekf_update_group(
                st.x, st.P, st.n, col_a, col_b, z, var, o.gate, o.huber, o.tukey,
                self.layout.calibration_col, x_lin, p, *lifted,
            )
        self._record_group(nis, dof, used, rejected)

    def _lifted_args(self, steps: Any, members: Any, others: Any) -> tuple[Any, ...]:
        """The kernels' trailing 3-D arguments ``(dz_off, tgrid, tgeo)`` for these ranges
        (none when flat, so that the flat model compiles and runs as before)."""
        if not self.setup.lifted:
            return ()
        dz_off = np.ascontiguousarray(self.setup.range_offsets(
            steps, members, others, self.layout.node_width == 3), dtype=float)
        return (dz_off, *self._terrain)

    def anchorize(self, event: NodeAnchorized) -> None:
        self._held.pop(self.state.column(event.node), None)
        if self.layout.node_width == 3:
            anchorize_3d(self.state, event, self.setup, self.options.sigma_node_height_m**2)
        else:
            anchorize(self.state, event)
        self._remember_first(event.node)

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Every rover's pose (R, 3), heading wrapped, and covariance (R, 3, 3)."""
        return self.state.team_estimate()

    def estimate(self) -> Estimate:
        return self.state.estimate()

    def extras(self) -> dict[str, Any]:
        return self.state.extras()

    # --- the compiled whole-stream path ---------------------------------------------
    def compiles(self, stream: EventStream) -> bool:
        """Whether the whole-stream compiled loop implements ``stream`` with these options
        (not an iterated update, a ballistic launch on terrain, or node heights from
        elsewhere than the map)."""
        lay = self.layout
        ballistic = self.setup.terrain is not None and self.setup.launch_mode != "along_ground"
        # node heights as states compiled on terrain, where the map gives every new node's
        # height (not a 3-D recording's, nor a 3-D prior or fix)
        heights_elsewhere = lay.node_width == 3 and (self.setup.terrain is None or any(
            np.size(getattr(e, "position_m", None)) == 3
            for e in (*stream.deployments, *stream.anchorizations)))
        return self.options.compiled_run and not ballistic and not heights_elsewhere

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Same result as the event-by-event loop, in one compiled call."""
        st, lay = self.state, self.layout
        if st.slots or st.n != lay.rover_size or not self.compiles(stream):
            return super().run(stream)
        self.check_team(stream)
        st.reset(len(stream.deployments))
        if self._first is not None:
            self._first = np.zeros(st.capacity)
        return self.run_compiled(stream)

    def run_compiled(self, stream: EventStream) -> EstimatorOutput:
        """The compiled loop over ``stream`` from the current state: the nodes already in it
        keep their columns, the stream's deployments follow them (``mhekf`` runs its
        stretches without ambiguity through it). The caller checked :meth:`compiles`; a
        setup with known member heights (a 3-D recording) takes the stream's steps as the
        run's."""
        st, lay = self.state, self.layout
        packed = _pack(stream, lay.rover_size, lay.motion_size,
                       self.setup.augmentation == "full", lay.node_width, st.slots)
        st.ensure_room(lay.node_width * len(stream.deployments))
        if self._first is not None and self._first.shape[0] < st.capacity:
            self._first = np.concatenate([self._first,
                                          np.zeros(st.capacity - self._first.shape[0])])
        od = stream.odometry
        odo_var = np.zeros((od.shape[0], 3))
        for r in range(lay.n_rovers):
            rows = stream.odometry_rover == r
            odo_var[rows] = self.step_variances(r, od[rows, 2], od[rows, 3], od[rows, 1])
        traj, traj_cov, nis, dof, n, used, rejected = kern.ekf_run(
            st.x, st.P, st.n, lay.motion_size, lay.scale_col, lay.bias_col,
            lay.turn_col, od, stream.odometry_rover, odo_var, lay.n_rovers,
            packed["dep_step"], packed["dep_kind"], packed["dep_par"], packed["dep_rover"],
            packed["full"],
            packed["grp_step"], packed["grp_start"], packed["grp_stop"], packed["grp_var"],
            packed["col_a"], packed["col_b"], stream.range_m,
            self.options.gate, self.options.huber, self.options.tukey, lay.calibration_col,
            packed["anc_step"], packed["anc_col"], packed["anc_xy"], packed["anc_var"],
            *self._lifted_args(stream.range_step, stream.range_member, stream.range_other),
            launch_samples=float(LAUNCH_SAMPLES_PER_CELL),
            **({} if self._first is None else {
                "x_first": self._first, "first_col": lay.rover_size}),
            **({} if lay.node_width == 2 else {
                "node_width": 3, "var_height": self.options.sigma_node_height_m**2,
                "z_col": lay.rover_size}),
        )
        st.n = int(n)
        st.slots = packed["slots"]
        keep = dof > 0
        team = lay.n_rovers > 1
        return with_heights(EstimatorOutput(
            times_s=stream.times_s,
            rover_pose=np.ascontiguousarray(traj[:, 0]),
            rover_cov=np.ascontiguousarray(traj_cov[:, 0]),
            final=self.estimate(),
            nis=nis[keep],
            nis_dof=dof[keep],
            n_ranges_used=int(used),
            n_ranges_rejected=int(rejected),
            extras=self.extras(),
            team_pose=traj if team else None,
            team_cov=traj_cov if team else None,
        ), self.setup)


def kernel_terrain(terrain: Terrain | None) -> tuple[FloatArray, ...]:
    """The terrain as the kernels' ``(tgrid, tgeo)`` (:func:`~phalanx.estimators.
    _ekf_kernels.terrain_at`); ``()`` without one."""
    if terrain is None:
        return ()
    return (np.ascontiguousarray(terrain.heights_m, dtype=float),
            np.array([*terrain.origin_xy_m, *terrain.spacing_m], dtype=float))


def add_launched_node(state: GaussianState, event: NodeLaunched, full: bool) -> None:
    """A launched node enters ``state`` by the first-order launch augmentation (``full``:
    with its cross-covariance; otherwise the thesis' eq. 37), the compiled kernel
    ``ekf_add_launched`` (held to :func:`phalanx.models.deployment.landing_jacobians` by
    tests/test_kernels_model.py)."""
    state.new_slot(event.node)
    state.n = kern.ekf_add_launched(
        state.x, state.P, state.n, state.layout.rover_columns(event.rover)[0], event.range_m,
        event.azimuth_rad, event.sigma_range_m**2, event.sigma_azimuth_rad**2, full)


def add_ground_launched_node(state: GaussianState, event: NodeLaunched, setup: EstimatorSetup,
                             terrain: tuple[FloatArray, ...], full: bool) -> None:
    """A node launched over the terrain (``setup.terrain``; ``terrain`` its
    :func:`kernel_terrain` arrays) enters ``state`` by the launch augmentation with the
    analytic Jacobians of the landing over the map (``ekf_add_launched_ground``, held to
    :func:`phalanx.models.deployment.terrain_landing_jacobians` by
    tests/test_kernels_model.py). The reach and its derivatives: along the ground the
    compiled :func:`~phalanx.estimators._ekf_kernels.ground_reach` (the whole-stream loop's
    own), ballistic the model function's, projected on the launch direction."""
    state.new_slot(event.node)
    base = state.layout.rover_columns(event.rover)[0]
    state.n = add_ground_launch(state.x, state.P, state.n, base, event, setup, terrain, full)


def add_ground_launch(x: FloatArray, P: FloatArray, n: int, base: int,  # noqa: N803
                      event: NodeLaunched, setup: EstimatorSetup,
                      terrain: tuple[FloatArray, ...], full: bool) -> int:
    """The augmentation of :func:`add_ground_launched_node` on the arrays of one state
    (``x``, ``P`` of ``n`` entries, the launching rover at ``base``); returns the new size
    (also the hypotheses of :mod:`phalanx.estimators.mhekf`)."""
    bearing = x[base + 2] + event.azimuth_rad
    if setup.launch_mode == "along_ground":
        reach = kern.ground_reach(*terrain, x[base], x[base + 1], bearing, event.range_m,
                                  float(LAUNCH_SAMPLES_PER_CELL))
    else:
        reach = _reach_terms(setup, x[base:base + 2], bearing, event.range_m)
    return int(kern.ekf_add_launched_ground(
        x, P, n, base, reach[0], event.azimuth_rad, *reach[1:],
        event.sigma_range_m**2, event.sigma_azimuth_rad**2, full))


def _reach_terms(setup: EstimatorSetup, xy: FloatArray, bearing: float, range_m: float
                 ) -> tuple[float, ...]:
    """``(reach, d_px, d_py, d_bearing, d_range)`` of the landing of ``setup``'s launch mode
    from :func:`~phalanx.models.deployment.terrain_landing_jacobians`: the landing is ``xy +
    reach u``, so each derivative of the reach is ``u`` times the landing's (less the
    identity for the position)."""
    assert setup.terrain is not None
    land, jac_xy, jac_bearing, jac_range = terrain_landing_jacobians(
        xy, bearing, range_m, setup.terrain, setup.launch_mode, setup.launch_elevation_rad)
    u = np.array([math.cos(bearing), math.sin(bearing)])
    d_xy = u @ (jac_xy - np.eye(2))
    return (float(u @ (land - xy)), float(d_xy[0]), float(d_xy[1]), float(u @ jac_bearing),
            float(u @ jac_range))


def check_node_height(estimator: str, node_height: str, setup: EstimatorSetup) -> None:
    """Refuse ``node_height = "state"`` where there is no height to estimate (flat ground
    without known heights: the 2-D model) or for a team without a map (a team's rovers
    take their heights from the map; a 3-D recording's known heights are one rover's)."""
    if node_height != "state":
        return
    if not setup.lifted:
        raise ConfigError(f"estimator '{estimator}': node_height = 'state' needs 3-D ranges "
                          "(a [terrain] section or a 3-D recording); on flat ground nodes "
                          "have no height")
    if setup.n_rovers > 1 and setup.terrain is None:
        raise ConfigError(f"estimator '{estimator}': node_height = 'state' for a team needs "
                          f"the map ([terrain]); this setup has {setup.n_rovers} rovers and "
                          "none")


def ground_height(setup: EstimatorSetup, xy: FloatArray, step: int = 0
                  ) -> tuple[float, FloatArray]:
    """The height (m) a node at ``xy`` (2,) takes when nothing else gives it, and its
    gradient (2,): the map's ground there; without a map (a 3-D recording) the rover's
    known height at ``step`` (its ground), gradient zero."""
    if setup.terrain is not None:
        return (float(setup.terrain.height(xy)),
                np.asarray(setup.terrain.gradient(xy), dtype=float))
    z = 0.0 if setup.heights is None else float(
        setup.heights.of(np.array([ROVER]), np.array([step]))[0])
    return z, np.zeros(2)


def add_launched_node_3d(state: GaussianState, event: NodeLaunched, setup: EstimatorSetup,
                         full: bool, var_height: float, step: int = 0) -> None:
    """A launched node enters a state with node heights (``x, y, z`` per node): the
    landing point ``L`` of the model (:func:`~phalanx.models.deployment.
    terrain_landing_jacobians` on terrain, in the scenario's launch mode, else
    :func:`~phalanx.models.deployment.landing_point`) and ``z = h(L)`` (:func:`ground_height`),
    whose Jacobians chain through the landing: ``dz = grad h(L) . dL``; ``var_height`` is
    added to ``z``'s variance (the map's and the landing's height error). ``full``: the
    first-order augmentation with its cross-covariance; otherwise thesis eq. 37 (the
    rover's position block carried to the node, no cross terms)."""
    col = state.new_slot(event.node)
    base = state.layout.rover_columns(event.rover)[0]
    pose = state.x[base:base + 3].copy()
    bearing = float(pose[2]) + event.azimuth_rad
    if setup.terrain is not None and event.range_m > 0.0:
        land, jac_xy, jac_bearing, jac_range = terrain_landing_jacobians(
            pose[:2], bearing, event.range_m, setup.terrain, setup.launch_mode,
            setup.launch_elevation_rad)
        jac_pose = np.column_stack([jac_xy, jac_bearing])
        jac_launch = np.column_stack([jac_range, jac_bearing])
    else:
        land = landing_point(pose, event.range_m, event.azimuth_rad)
        jac_pose, jac_launch = landing_jacobians(pose, event.range_m, event.azimuth_rad)
    z, grad = ground_height(setup, land, step)
    lift = np.vstack([np.eye(2), grad[None, :]])  # (3, 2): d(x, y, z) / d(x, y) of L
    g_pose, g_launch = lift @ jac_pose, lift @ jac_launch
    launch_cov = np.diag([event.sigma_range_m**2, event.sigma_azimuth_rad**2])
    block = g_launch @ launch_cov @ g_launch.T
    block[2, 2] += var_height
    n = state.n
    assert col == n, "a node's columns follow the state"
    pose_cols = np.arange(base, base + 3)
    if full:
        cross = g_pose @ state.P[pose_cols, :n]
        block += cross[:, pose_cols] @ g_pose.T
    else:
        cross = None
        block += lift @ state.P[np.ix_(pose_cols[:2], pose_cols[:2])] @ lift.T
    state.augment(np.array([land[0], land[1], z]), cross, block)


def height_prior(setup: EstimatorSetup, xy: FloatArray, cov_xy: FloatArray,
                 var_height: float, z_known: float | None) -> tuple[FloatArray, FloatArray]:
    """``(x, y, z)`` (3,) and its covariance (3, 3) from a horizontal ``xy`` (2,) with
    covariance (2, 2): ``z`` the known one if given (variance ``var_height``), else the
    map's at ``xy`` with its gradient carrying the horizontal uncertainty."""
    if z_known is not None:
        z, grad = z_known, np.zeros(2)
    else:
        z, grad = ground_height(setup, xy)
    lift = np.vstack([np.eye(2), grad[None, :]])
    cov = lift @ cov_xy @ lift.T
    cov[2, 2] += var_height
    return np.array([xy[0], xy[1], z]), cov


def prior_3d(setup: EstimatorSetup, event: NodePrior, var_height: float
             ) -> tuple[FloatArray, FloatArray]:
    """A node prior as a 3-D one: ``position_m`` (3,) with ``covariance_m2`` (3, 3) as
    given; a horizontal one lifted by :func:`height_prior` (without a map, a 3-D
    recording's known node height). The EKF's and the smoothers' (``PriorFactorPoint3``)."""
    pos = np.asarray(event.position_m, dtype=float)
    cov = np.asarray(event.covariance_m2, dtype=float)
    if pos.shape[0] == 2:
        pos, cov = height_prior(setup, pos, cov, var_height,
                                known_node_height(setup, event.node))
    return pos, cov


def add_node_prior_3d(state: GaussianState, event: NodePrior, setup: EstimatorSetup,
                      var_height: float) -> None:
    """:func:`add_node_prior` in a state with node heights: the prior of :func:`prior_3d`."""
    if event.position_m is None or event.covariance_m2 is None:
        add_node_prior(state, event)  # the refusal
    pos, cov = prior_3d(setup, event, var_height)
    state.new_slot(event.node)
    state.augment(pos, None, cov)


def known_node_height(setup: EstimatorSetup, node: int) -> float | None:
    """A 3-D recording's known height of ``node`` without a map (its survey); ``None`` on
    terrain (the map's ground is the height) or without heights."""
    if setup.terrain is not None or setup.heights is None:
        return None
    return float(setup.heights.of(np.array([node]), np.array([0]))[0])


def anchor_3d(setup: EstimatorSetup, event: NodeAnchorized, var_height: float,
              z_estimate_m: float) -> tuple[FloatArray, FloatArray]:
    """An anchor fix of a node with a height state: all three coordinates (3,) and their
    covariance (3, 3): the height from the fix (``position_m`` (3,): variance
    ``sigma_m^2`` each), else the map's at the fixed point (variance ``sigma_m^2`` plus
    ``var_height``; without a map the known height or, lacking one, ``z_estimate_m``, the
    current estimate's). The EKF replaces the node by it, the smoothers add it as a prior."""
    pos = np.asarray(event.position_m, dtype=float)
    var = event.sigma_m**2
    if pos.shape[0] == 3:
        return pos, var * np.eye(3)
    z_known = known_node_height(setup, event.node)
    if setup.terrain is None and z_known is None:
        z_known = z_estimate_m
    return height_prior(setup, pos, var * np.eye(2), var + var_height, z_known)


def anchorize_3d(state: GaussianState, event: NodeAnchorized, setup: EstimatorSetup,
                 var_height: float) -> None:
    """:func:`anchorize` with node heights: the fix of :func:`anchor_3d`."""
    col = state.column(event.node)
    if col < 0:
        raise ValueError(f"node {event.node} anchorized before it was deployed")
    xyz, cov = anchor_3d(setup, event, var_height, float(state.x[col + 2]))
    state.fix(col, xyz, event.sigma_m**2)
    state.P[col:col + 3, col:col + 3] = cov


def add_node_prior(state: GaussianState, event: NodePrior) -> None:
    """A node with an absolute prior enters ``state`` uncorrelated with the rest (the
    linear handler every Kalman filter shares)."""
    if event.position_m is None or event.covariance_m2 is None:
        raise ConfigError(
            f"the EKF needs a prior for node {event.node}; use an estimator that "
            "initialises nodes from ranges"
        )
    state.new_slot(event.node)
    state.augment(np.asarray(event.position_m, dtype=float), None, event.covariance_m2)


def anchorize(state: GaussianState, event: NodeAnchorized) -> None:
    """Replace a node's estimate in ``state`` by an anchor fix."""
    col = state.column(event.node)
    if col < 0:
        raise ValueError(f"node {event.node} anchorized before it was deployed")
    state.fix(col, np.asarray(event.position_m, dtype=float), event.sigma_m**2)


def _column_lookup(
    stream: EventStream, slot_of: dict[int, int], rover_size: int, motion_size: int,
    node_width: int = 2,
) -> Any:
    """Vectorized member id -> state column (-1 for members never deployed); rover ``r``
    (member ``-1 - r``) is its motion block at ``r * motion_size``; ``node_width`` columns
    per node."""
    team = stream.n_rovers
    ids = np.concatenate([stream.range_member, stream.range_other, [ROVER], list(slot_of)])
    lut = np.full(int(ids.max()) + 1 + team, -1, dtype=np.int64)
    lut[:team] = motion_size * np.arange(team)[::-1]
    for node, s in slot_of.items():
        lut[node + team] = rover_size + node_width * s
    return lambda members: lut[np.asarray(members, dtype=np.int64) + team]


def _pack(stream: EventStream, rover_size: int, motion_size: int, full: bool,
          node_width: int = 2, slots: dict[int, int] | None = None) -> dict[str, Any]:
    """Arrays the compiled loop needs; members become state columns (the nodes of
    ``slots``, already in the state, first; the stream's deployments after them)."""
    slot_of = dict(slots or {})
    for node in stream.node_ids:
        slot_of[node] = len(slot_of)
    dep_par = np.zeros((len(stream.deployments), 5))
    dep_kind = np.zeros(len(stream.deployments), dtype=np.int64)
    dep_rover = np.zeros(len(stream.deployments), dtype=np.int64)
    for i, dep in enumerate(stream.deployments):
        if isinstance(dep, NodeLaunched):
            dep_rover[i] = dep.rover
            dep_par[i, :4] = (
                dep.range_m, dep.azimuth_rad, dep.sigma_range_m**2, dep.sigma_azimuth_rad**2
            )
        else:
            if dep.position_m is None or dep.covariance_m2 is None:
                raise ConfigError(
                    f"the EKF needs a prior for node {dep.node}; use an estimator that "
                    "initialises nodes from ranges"
                )
            c = dep.covariance_m2
            dep_par[i] = (dep.position_m[0], dep.position_m[1], c[0, 0], c[0, 1], c[1, 1])
            dep_kind[i] = 1
    starts, stops = stream.range_groups()
    to_col = _column_lookup(stream, slot_of, rover_size, motion_size, node_width)
    n_anc = len(stream.anchorizations)
    anc_xy: FloatArray = np.zeros((n_anc, 2))
    for i, a in enumerate(stream.anchorizations):
        anc_xy[i] = a.position_m
    return {
        "dep_step": np.asarray(stream.deployment_steps, dtype=np.int64),
        "dep_kind": dep_kind,
        "dep_par": dep_par,
        "dep_rover": dep_rover,
        "full": full,
        "grp_step": stream.range_step[starts] if starts.size else np.zeros(0, np.int64),
        "grp_start": starts,
        "grp_stop": stops,
        "grp_var": stream.range_sigmas()[starts] ** 2,
        "col_a": to_col(stream.range_member),
        "col_b": to_col(stream.range_other),
        "anc_step": np.asarray(stream.anchorization_steps, dtype=np.int64),
        "anc_col": to_col([a.node for a in stream.anchorizations]),
        "anc_var": np.array([a.sigma_m**2 for a in stream.anchorizations], dtype=float),
        "anc_xy": anc_xy,
        "slots": slot_of,
    }


__all__ = ["EkfOptions", "ExtendedKalmanFilter", "add_ground_launched_node",
           "add_launched_node", "add_launched_node_3d", "add_node_prior", "add_node_prior_3d",
           "anchor_3d", "anchorize", "anchorize_3d", "check_node_height", "ground_height",
           "kernel_terrain", "parse_options", "prior_3d", "NODE_HEIGHT_STATES"]
