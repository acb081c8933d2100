"""Gaussian-sum / multi-hypothesis EKF (``mhekf``): a bank of thesis EKFs that splits where a
node's initialisation is ambiguous and weights its hypotheses by their innovations.

Each hypothesis ``h`` is a whole EKF state (mean ``x_h``, covariance ``P_h``: rover, odometry
scale, gyro bias and calibration states as configured, every node) with a log weight. All
hypotheses share one state layout, so one compiled call updates the whole bank with the
EKF's own kernels (:mod:`phalanx.estimators._ekf_kernels`: unicycle prediction, launch
augmentation, Joseph range updates); launches, priors and anchor fixes that do not split
are the EKF's own handlers run on each hypothesis' arrays (:meth:`MultiHypothesisEkf.
_on_each`); nothing of the model is re-implemented here. The EKF's options carry over:
first-estimate Jacobians per hypothesis (unset: on with a terrain map), node heights as
states (``x, y, z`` per node), robust ranging, range calibration.

Splits (:mod:`phalanx.estimators._gaussian_sum`)
    * a node with no position prior (blind drop, unknown beacon): a ring of modes around the
      rover, of the launch range (``range_only`` blind drop, at the drop) or of the first
      rover range to the node (``unknown``; that range is the initialisation). Each mode is
      the launch augmentation from the hypothesis' rover pose (radius, mode azimuth, radial
      variance, tangential ``(dtheta R / 3)^2``), so the node carries its cross-covariance
      with the rover: the ring is tied to the rover, not to a fixed point. Node-node ranges
      to a node that has no ring yet are refused and counted (``ranges_before_init``);
    * a launch whose azimuth std exceeds ``split_azimuth_deg``: the same over ``+-3 sigma``
      with Gaussian prior weights.
    Every hypothesis splits into every mode; if that exceeds ``max_hypotheses`` the bank is
    first cut to its best ``max_hypotheses // modes`` hypotheses.

Weights: after each member's stacked ranges, ``log w_h += log N(nu_h; 0, S_h)`` (summed over
the sequential scalar updates, each capped at ``lik_nu2_cap`` so one outlier cannot kill
the right hypothesis), then normalised. Hypotheses below ``prune_ratio`` times the best are
dropped; once per step, hypotheses whose rover position and every node lie within a squared
Mahalanobis distance ``merge_chi2`` of a heavier one (in its marginals) are merged into it by
moment matching. With one hypothesis everything is exactly the EKF.

A team of rovers: the bank holds the EKF's team layout (one motion block per rover,
:class:`~phalanx.estimators.state.StateLayout`), so every hypothesis is the team EKF; each
rover's odometry predicts its own block in every hypothesis, a launch, a blind drop's ring
or an unknown node's ring (from the first range of whichever rover ranges it) is placed
from that rover's pose, rover-rover ranges update the bank like any other range, merging
compares every rover's position, and :meth:`MultiHypothesisEkf.team_estimate` reports
each rover's block as the single rover's pose is reported.

Output: the best hypothesis' mean with the mixture's second moment about it as covariance
(``report = "mode"``, default), the moment-matched mixture (``"mixture"``; heading averaged
around the best hypothesis' heading) or the best hypothesis (``"best"``). The NIS recorded
is the best hypothesis'. ``extras``: per step (K+1,) ``hypotheses`` (count),
``best_weight`` and ``effective_hypotheses`` (``1 / sum w^2``), and the EKF extras
(odometry scale, ...) of the best hypothesis.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, ClassVar, Literal

import numpy as np
from numba import njit
from pydantic import Field

from phalanx.core.config import StrictModel
from phalanx.estimators import _ekf_kernels as kern
from phalanx.estimators._gaussian_sum import ModeSet, arc_modes, normalize_log_weights, ring_modes
from phalanx.estimators.base import (
    Estimate,
    Estimator,
    EstimatorOutput,
    EstimatorSetup,
    with_heights,
)
from phalanx.estimators.ekf import (
    EkfOptions,
    ExtendedKalmanFilter,
    add_ground_launch,
    ground_height,
    kernel_terrain,
)
from phalanx.events import (
    EventStream,
    NodeAnchorized,
    NodeLaunched,
    NodePrior,
    Odometry,
    member_rover,
)
from phalanx.events import Ranges as RangesEvent
from phalanx.models.angles import wrap_angle
from phalanx.types import FloatArray

_MIN_COMPILED_STEPS = 10
"""Fewest steps the bank hands to the EKF's compiled loop once it is back to one hypothesis
(each hand-over splits the stream and packs it once: about the cost of ten steps of the
event loop)."""

_OWN_OPTIONS = (
    "max_hypotheses", "ring_spacing_m", "max_ring_modes", "split_azimuth_deg", "prune_ratio",
    "merge_chi2", "lik_nu2_cap", "report",
)


class MhekfOptions(EkfOptions):
    """The EKF's options (``iterations`` must stay 1) plus the bank's.
    ``first_estimate_jacobians`` unset: on with a terrain map, off flat (docs/estimators.md
    "First-estimate Jacobians")."""

    iterations: int = Field(1, ge=1, le=1)
    first_estimate_jacobians: bool | None = None
    max_hypotheses: int = Field(1024, ge=1, le=65536)
    ring_spacing_m: float = Field(2.0, gt=0.0)
    max_ring_modes: int = Field(24, ge=3, le=1024)
    split_azimuth_deg: float | None = Field(30.0, gt=0.0)
    prune_ratio: float = Field(1e-4, gt=0.0, lt=1.0)
    merge_chi2: float = Field(4.0, ge=0.0)
    lik_nu2_cap: float = Field(25.0, gt=0.0)
    report: Literal["mixture", "mode", "best"] = "mode"


# --- compiled bank operations (each loops the EKF kernel over the hypotheses) --------------
@njit(cache=True)
def _bank_predict(  # noqa: PLR0913
    X, P, h, n, base, scale_col, bias_col, v, w, dt, var_v, var_w, var_b,  # noqa: N803
    turn_col, tgrid=None, tgeo=None,
):
    """The EKF's prediction of every hypothesis: the rover whose motion block starts at
    column ``base`` moves (on terrain: the ground motion step)."""
    for i in range(h):
        kern.ekf_predict(X[i], P[i], n, base, scale_col, bias_col, v, w, dt, var_v, var_w,
                         var_b, turn_col, tgrid, tgeo)


@njit(cache=True)
def _bank_update(  # noqa: PLR0913
    X, P, h, n, col_a, col_b, z, var, gate, huber, tukey, cal, nu2_cap, x_lin, p,  # noqa: N803
    out, XF, first_col, z_col, dz_off=None, tgrid=None, tgeo=None,  # noqa: N803
):
    """Update every hypothesis, each linearized at its own mean; ``out[i]`` = (nis, dof,
    used, rejected, loglik). ``XF`` (H, cap): each hypothesis' first estimates, for the
    EKF's first-estimate Jacobians of node-node ranges (nodes from column ``first_col``;
    ``None``: off). In 3-D ``dz_off`` (the ranges' known antenna height differences) and
    the terrain's ``tgrid``, ``tgeo`` (None: flat); ``z_col``: the first node column when
    node heights are states (``x, y, z`` per node), else -1."""
    for i in range(h):
        for c in range(n):
            x_lin[c] = X[i, c]
        if XF is None:
            nis, dof, used, rej, ll = kern.ekf_update_group_loglik_at(
                X[i], P[i], n, col_a, col_b, z, var, gate, huber, tukey, cal, nu2_cap, x_lin,
                p, dz_off, tgrid, tgeo, None, 0, z_col,
            )
        else:
            nis, dof, used, rej, ll = kern.ekf_update_group_loglik_at(
                X[i], P[i], n, col_a, col_b, z, var, gate, huber, tukey, cal, nu2_cap, x_lin,
                p, dz_off, tgrid, tgeo, XF[i], first_col, z_col,
            )
        out[i, 0] = nis
        out[i, 1] = dof
        out[i, 2] = used
        out[i, 3] = rej
        out[i, 4] = ll


@njit(cache=True)
def _bank_split(X, P, n, base, src, mode, rng_m, azimuths, var_r, var_az, full, X_out,  # noqa: N803
                P_out):  # noqa: N803
    """Row ``r`` of ``X_out``, ``P_out``: hypothesis ``src[r]`` with the new node appended by
    the launch model from the rover at column ``base``, at the azimuth of mode ``mode[r]``."""
    for r in range(src.shape[0]):
        X_out[r, :] = X[src[r]]
        P_out[r, :, :] = P[src[r]]
        kern.ekf_add_launched(X_out[r], P_out[r], n, base, rng_m, azimuths[mode[r]], var_r,
                              var_az, full)


@njit(cache=True)
def _merge_groups(X, P, order, cols, chi2):  # noqa: N803
    """Group label (H,) of every hypothesis: in the order ``order`` (heaviest first) each
    hypothesis not yet absorbed leads a group of the free ones whose rover position and
    every node lie within squared Mahalanobis distance ``chi2`` of it (its 2x2 marginals,
    the largest over the blocks ``cols``). Labels count groups in the order they open."""
    h = order.shape[0]
    label = np.full(h, -1, dtype=np.int64)
    groups = 0
    for lead in order:
        if label[lead] >= 0:
            continue
        for other in range(h):
            if label[other] >= 0:
                continue
            worst = 0.0
            for c in cols:
                a = P[lead, c, c] + 1e-12
                b = P[lead, c, c + 1]
                d = P[lead, c + 1, c + 1] + 1e-12
                ex = X[other, c] - X[lead, c]
                ey = X[other, c + 1] - X[lead, c + 1]
                worst = max(worst, (d * ex * ex - 2.0 * b * ex * ey + a * ey * ey)
                            / (a * d - b * b))
                if worst > chi2:
                    break
            if worst <= chi2:
                label[other] = groups
        groups += 1
    return label


def split_stream(stream: EventStream, step: int) -> tuple[EventStream, EventStream | None]:
    """``stream`` cut after every event of step ``step``: the head (steps ``0..step``) and
    the tail (``None`` when ``step`` is the last), whose step 0 is ``step`` with no event
    of its own, so that running the head and then the tail is running the whole stream."""
    def part(lo: int, hi: int, shift: int) -> dict[str, Any]:
        rows = (stream.range_step >= lo) & (stream.range_step <= hi)
        deps = [(d, k - shift) for d, k in zip(stream.deployments, stream.deployment_steps,
                                                strict=True) if lo <= k <= hi]
        ancs = [(a, k - shift) for a, k in zip(stream.anchorizations,
                                                stream.anchorization_steps, strict=True)
                if lo <= k <= hi]
        return {
            "range_step": stream.range_step[rows] - shift,
            "range_member": stream.range_member[rows],
            "range_other": stream.range_other[rows], "range_t_s": stream.range_t_s[rows],
            "range_m": stream.range_m[rows],
            "range_sigma_m": None if stream.range_sigma_m is None else stream.range_sigma_m[rows],
            "deployments": tuple(d for d, _ in deps), "deployment_steps": tuple(k for _, k in deps),
            "anchorizations": tuple(a for a, _ in ancs),
            "anchorization_steps": tuple(k for _, k in ancs),
        }

    head = replace(stream, odometry=stream.odometry[:step],
                   odometry_rover=stream.odometry_rover[:step], **part(0, step, 0))
    if step >= stream.n_steps:
        return head, None
    tail = replace(stream, odometry=stream.odometry[step:], t0_s=float(stream.times_s[step]),
                   odometry_rover=stream.odometry_rover[step:],
                   **part(step + 1, stream.n_steps, step))
    return head, tail


class MultiHypothesisEkf(Estimator):
    """A weighted bank of EKFs sharing one state layout (see the module doc)."""

    name: ClassVar[str] = "mhekf"
    summary: ClassVar[str] = (
        "multi-hypothesis EKF: splits ambiguous node initialisations, weights by innovations"
    )
    options_model: ClassVar[type[StrictModel]] = MhekfOptions
    initializes_nodes: ClassVar[bool] = True
    supports_3d: ClassVar[bool] = True
    supports_team: ClassVar[bool] = True

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup)
        fej = self.options.first_estimate_jacobians
        ekf_options = {**self.ekf_options(self.options, setup.options),
                       "first_estimate_jacobians": setup.terrain is not None if fej is None
                       else fej}
        # The EKF gives the layout (scale, bias, calibration columns), the initial state and
        # the extras; its own state is only ever a view of one hypothesis.
        self.ekf = ExtendedKalmanFilter(replace(setup, options=ekf_options), capacity_nodes)
        cap = self.ekf.state.x.shape[0]
        self.X = self.ekf.state.x[None, :].copy()
        self.P = self.ekf.state.P[None, :, :].copy()
        self.logw = np.zeros(1)
        self.XF: FloatArray | None = (
            np.zeros((1, cap)) if ekf_options["first_estimate_jacobians"] else None)
        """Each hypothesis' first estimates (H, cap) of its nodes (first-estimate
        Jacobians, the EKF's ``x_first``); ``None``: off."""
        self.n = self.ekf.layout.rover_size
        self.width = self.ekf.layout.node_width
        """Columns per node: ``x, y`` (2) or ``x, y, z`` (3, ``node_height = "state"``)."""
        self.slots: dict[int, int] = {}
        self.pending: dict[int, None] = {}
        self._x_lin = np.empty(cap)
        self._p = np.empty(cap)
        self._full = setup.augmentation == "full"
        self._terrain = kernel_terrain(setup.terrain)
        self._history: list[tuple[int, float, float]] = []
        self.ranges_before_init = 0
        self.n_splits = 0
        self.max_seen = 1

    @staticmethod
    def ekf_options(options: Any, given: dict[str, Any]) -> dict[str, Any]:
        """The options of the EKF behind every hypothesis: those given, less the bank's."""
        return {k: v for k, v in given.items() if k not in _OWN_OPTIONS}

    # --- bank bookkeeping ---------------------------------------------------------------
    @property
    def size(self) -> int:
        """Number of hypotheses."""
        return int(self.logw.shape[0])

    def weights(self) -> FloatArray:
        """Normalized hypothesis weights (H,)."""
        return np.exp(self.logw)

    def _ensure_room(self) -> None:
        cap = self.X.shape[1]
        if self.n + self.width <= cap:
            return
        h = self.size
        X = np.zeros((h, 2 * cap))
        P = np.zeros((h, 2 * cap, 2 * cap))
        X[:, :cap] = self.X
        P[:, :cap, :cap] = self.P
        self.X, self.P = X, P
        if self.XF is not None:
            self.XF = np.concatenate([self.XF, np.zeros((h, cap))], axis=1)
        self._x_lin = np.empty(2 * cap)
        self._p = np.empty(2 * cap)

    def _new_slot(self, node: int) -> None:
        if node in self.slots:
            raise ValueError(f"node {node} deployed twice")
        self._ensure_room()
        self.slots[node] = len(self.slots)

    def column(self, member: int) -> int:
        """State column of a member's x coordinate (a rover of the team: its motion block's
        start); -1 when not (yet) in the state."""
        if member < 0:
            return self.ekf.layout.rover_columns(member_rover(member))[0]
        slot = self.slots.get(member)
        return -1 if slot is None else self.ekf.layout.rover_size + self.width * slot

    def _take(self, idx: np.ndarray) -> None:
        """The bank becomes its hypotheses ``idx`` (means, covariances, first estimates;
        the weights are the caller's)."""
        self.X = np.ascontiguousarray(self.X[idx])
        self.P = np.ascontiguousarray(self.P[idx])
        if self.XF is not None:
            self.XF = np.ascontiguousarray(self.XF[idx])

    def _keep(self, idx: np.ndarray) -> None:
        self._take(idx)
        self.logw = normalize_log_weights(self.logw[idx])

    def _on_each(self, handler: str, event: Any) -> None:
        """The EKF's handler ``handler`` on every hypothesis in turn, the EKF's state (and
        first estimates) pointed at that hypothesis' arrays: launches, priors and anchor
        fixes are the EKF's own code, flat, on terrain or with node heights as states, so
        that each hypothesis is exactly the EKF. A new node takes the same slot in all."""
        self._ensure_room()
        st, ekf = self.ekf.state, self.ekf
        ekf.steps_seen = self.steps_seen
        n, slots = self.n, self.slots
        for i in range(self.size):
            st.x, st.P, st.n, st.slots = self.X[i], self.P[i], n, dict(slots)
            if self.XF is not None:
                ekf._first = self.XF[i]
            getattr(ekf, handler)(event)
        self.n, self.slots = st.n, st.slots

    def _prune(self) -> None:
        if self.size == 1:
            return
        keep = np.flatnonzero(self.logw - self.logw.max() >= math.log(self.options.prune_ratio))
        if keep.size > self.options.max_hypotheses:
            keep = np.sort(keep[np.argsort(-self.logw[keep])[: self.options.max_hypotheses]])
        if keep.size < self.size:
            self._keep(keep)

    def _position_blocks(self) -> np.ndarray:
        """Columns of the 2-D blocks compared when merging: every rover's xy, then every
        node."""
        lay = self.ekf.layout
        return np.array([*(lay.rover_columns(r)[0] for r in range(lay.n_rovers)),
                         *(self.column(node) for node in self.slots)])

    def _merge(self) -> None:
        """Absorb hypotheses close to a heavier one (moment matching)."""
        if self.size == 1:
            return
        label = _merge_groups(self.X, self.P, np.argsort(-self.logw), self._position_blocks(),
                              self.options.merge_chi2)
        if label.max() + 1 == self.size:
            return
        self._absorb([np.flatnonzero(label == g) for g in range(label.max() + 1)])

    def _absorb(self, groups: list[np.ndarray]) -> None:
        """Each group of hypotheses (heaviest first) becomes one, moment-matched."""
        h_new = len(groups)
        cap = self.X.shape[1]
        X = np.zeros((h_new, cap))
        P = np.zeros((h_new, cap, cap))
        logw = np.zeros(h_new)
        n = self.n
        heads = list(self.ekf.layout.headings)
        for g, members in enumerate(groups):
            w = np.exp(self.logw[members])
            total = w.sum()
            w = w / total
            lead = members[0]
            dx = self.X[members, :n] - self.X[lead, :n]
            dx[:, heads] = wrap_angle(dx[:, heads])
            mean_dx = w @ dx
            X[g, :n] = self.X[lead, :n] + mean_dx
            X[g, heads] = wrap_angle(X[g, heads])
            spread = dx - mean_dx
            P[g, :n, :n] = np.einsum("h,hij->ij", w, self.P[members, :n, :n]) + (
                spread.T * w) @ spread
            P[g] = 0.5 * (P[g] + P[g].T)
            logw[g] = math.log(total)
        if self.XF is not None:  # a merged hypothesis keeps its heaviest member's
            self.XF = np.ascontiguousarray(self.XF[[members[0] for members in groups]])
        self.X, self.P, self.logw = X, P, normalize_log_weights(logw)

    def _split(self, modes: ModeSet, range_m: float, var_range: float,
               launch: NodeLaunched | None = None, rover: int = 0) -> None:
        """Every hypothesis x every mode: the new node placed by the launch model from
        rover ``rover`` (the launch's when given)."""
        m = modes.size
        budget = max(1, self.options.max_hypotheses // m)
        src = np.argsort(-self.logw)[:budget] if self.size > budget else np.arange(self.size)
        src = np.sort(src)
        self._append_modes(np.repeat(src, m), np.tile(np.arange(m), src.size), modes,
                           range_m, var_range, launch, rover)
        self.logw = normalize_log_weights(
            (self.logw[src][:, None] + modes.log_weight[None, :]).ravel())
        self._prune()
        self.max_seen = max(self.max_seen, self.size)

    def _append_modes(self, src: np.ndarray, mode: np.ndarray, modes: ModeSet,
                      range_m: float, var_range: float,
                      launch: NodeLaunched | None = None, rover: int = 0) -> None:
        """The bank becomes hypotheses ``src`` (R,), each with the new node at its mode
        ``mode`` (R,) of ``modes`` around rover ``rover`` (the ``launch``'s rover when
        given; the weights are the caller's). The modes of a ``launch``
        over terrain land on the map (:func:`~phalanx.estimators.ekf.add_ground_launch`,
        each with its mode's azimuth); a ring of a range is placed at that horizontal
        radius (on terrain: the antennas taken level, the ranges correct the rest)."""
        cap = self.X.shape[1]
        X = np.zeros((src.size, cap))
        P = np.zeros((src.size, cap, cap))
        base = self.ekf.layout.rover_columns(rover if launch is None else launch.rover)[0]
        if launch is not None and self._terrain:
            X[:], P[:] = self.X[src], self.P[src]
            for r in range(src.size):
                mode_launch = replace(launch, azimuth_rad=float(modes.azimuth_rad[mode[r]]),
                                      sigma_azimuth_rad=math.sqrt(modes.var_azimuth_rad2))
                add_ground_launch(X[r], P[r], self.n, base, mode_launch, self.setup,
                                  self._terrain, self._full)
        else:
            _bank_split(self.X, self.P, self.n, base, src, mode, range_m, modes.azimuth_rad,
                        var_range, modes.var_azimuth_rad2, self._full, X, P)
        if self.width == 3:
            self._append_heights(X, P)
        self.X, self.P = X, P
        w = self.width
        if self.XF is not None:  # each mode's placement is its hypothesis' first estimate
            self.XF = np.ascontiguousarray(self.XF[src])
            self.XF[:, self.n:self.n + w] = X[:, self.n:self.n + w]
        self.n += w
        self.n_splits += 1

    def _append_heights(self, X: FloatArray, P: FloatArray) -> None:  # noqa: N803
        """Node heights as states: each row's new node (``x, y`` just appended at
        ``self.n``) gets its height as the EKF gives a landing's: on terrain the map's at
        the node, chained through its ``x, y`` (``ekf_append_height``, the compiled loop's);
        without a map (a 3-D recording) the rover's known ground height now, uncorrelated
        (:func:`~phalanx.estimators.ekf.ground_height`, gradient zero). Variance
        ``sigma_node_height_m^2`` more."""
        var_height = self.ekf.options.sigma_node_height_m**2
        n = self.n + 2
        for r in range(X.shape[0]):
            if self._terrain:
                kern.ekf_append_height(X[r], P[r], n, *self._terrain, var_height)
                continue
            X[r, n] = ground_height(self.setup, X[r, self.n:n], self.steps_seen)[0]
            P[r, n, :] = P[r, :, n] = 0.0
            P[r, n, n] = var_height

    def _add_ring(self, node: int, radius_m: float, var_radius: float, rover: int = 0
                  ) -> None:
        """Node ``node`` as a ring of modes of ``radius_m`` around rover ``rover``."""
        self.pending.pop(node, None)
        self._new_slot(node)
        o = self.options
        if self.ekf.options.calibrate_range:
            # a range read with an unknown scale error and bias: the ring's radius is that
            # uncertain too (their priors), or the true mode starts many sigmas off
            var_radius += (radius_m * o.sigma_range_scale) ** 2 + o.sigma_range_bias_m**2
        self._split(ring_modes(radius_m, o.ring_spacing_m, self._mode_cap), radius_m,
                    var_radius, rover=rover)

    def _ring_fits(self, radius_m: float) -> bool:
        """Whether a ring of ``radius_m`` can open now without cutting the bank: a node
        initialised from a rover range can wait for a later one (the ranges meanwhile are
        refused and counted in ``ranges_before_init``), and cutting a bank whose hypotheses
        are still equally likely (two rings opened at a standstill) keeps an arbitrary
        subset that may lack the truth."""
        modes = ring_modes(radius_m, self.options.ring_spacing_m, self._mode_cap).size
        return self.size == 1 or self.size * modes <= self.options.max_hypotheses

    @property
    def _mode_cap(self) -> int:
        """Modes per split: ``max_ring_modes``, but never more than the bank may hold."""
        return min(self.options.max_ring_modes, self.options.max_hypotheses)

    # --- handlers -------------------------------------------------------------------------
    def predict(self, event: Odometry) -> None:
        self._record_step()
        self._merge()
        rover = event.rover
        var_v, var_w, var_b = self.ekf.step_variances(
            rover, event.speed_mps, event.turn_rate_radps, event.dt_s).tolist()
        lay = self.ekf.layout
        base, scale_col, bias_col = lay.rover_columns(rover)
        _bank_predict(self.X, self.P, self.size, self.n, base, scale_col, bias_col,
                      event.speed_mps, event.turn_rate_radps, event.dt_s, var_v, var_w, var_b,
                      lay.turn_column(rover), *self._terrain)

    def add_launched_node(self, event: NodeLaunched) -> None:
        o = self.options
        split = (
            o.split_azimuth_deg is not None and event.range_m > 0.0
            and event.sigma_azimuth_rad > math.radians(o.split_azimuth_deg)
        )
        if not split:
            self._on_each("add_launched_node", event)
            return
        self._new_slot(event.node)
        modes = arc_modes(event.azimuth_rad, event.sigma_azimuth_rad, event.range_m,
                          o.ring_spacing_m, self._mode_cap)
        self._split(modes, event.range_m, event.sigma_range_m**2, event)

    def add_node_prior(self, event: NodePrior) -> None:
        if event.position_m is None or event.covariance_m2 is None:
            if event.launch_range_m is not None and event.launch_range_m > 0.0:
                self._add_ring(event.node, event.launch_range_m, event.sigma_launch_range_m**2,
                               event.rover)
            else:
                self.pending[event.node] = None
            return
        self._on_each("add_node_prior", event)

    def _initialize_pending(self, event: RangesEvent) -> np.ndarray:
        """Rings for pending nodes from this group's rover ranges (any rover of a team: the
        ring is around the rover that ranged); returns the mask of the ranges left for the
        update."""
        others = np.asarray(event.others)
        keep = np.ones(others.shape[0], dtype=bool)
        for i, other in enumerate(others.tolist()):
            if event.member not in self.pending and other not in self.pending:
                continue
            keep[i] = False
            rover, node = ((event.member, other) if event.member < 0 else
                           (other, event.member))
            if rover < 0 and node in self.pending:
                if self._ring_fits(float(event.range_m[i])):
                    self._add_ring(node, float(event.range_m[i]), event.sigma_m**2,
                                   member_rover(rover))
                    self.stats.used += 1
                else:
                    self.ranges_before_init += 1
                    self.stats.rejected += 1
            else:
                self.ranges_before_init += 1
                self.stats.rejected += 1
        return keep

    def update_ranges(self, event: RangesEvent) -> None:
        keep = self._initialize_pending(event) if self.pending else None
        others = np.asarray(event.others)
        z = np.asarray(event.range_m, dtype=float)
        if keep is not None:
            others, z = others[keep], z[keep]
            if others.size == 0:
                return
        col_a = np.full(others.shape[0], self.column(event.member), dtype=np.int64)
        col_b = np.array([self.column(int(o)) for o in others], dtype=np.int64)
        o = self.ekf.options
        out = np.empty((self.size, 5))
        lifted = self.ekf._lifted_args(np.full(z.shape, self.steps_seen),
                                      np.full(z.shape, event.member), others)
        _bank_update(self.X, self.P, self.size, self.n, col_a, col_b, z, event.sigma_m**2,
                     o.gate, o.huber, o.tukey, self.ekf.layout.calibration_col,
                     self.options.lik_nu2_cap, self._x_lin, self._p, out, self.XF,
                     self.ekf.layout.rover_size,
                     self.ekf.layout.rover_size if self.width == 3 else -1, *lifted)
        best = int(np.argmax(self.logw))
        self._record_group(out[best, 0], int(out[best, 1]), int(out[best, 2]),
                           int(out[best, 3]))
        if self.size > 1:
            self.logw = normalize_log_weights(self.logw + out[:, 4])
            self._prune()

    def anchorize(self, event: NodeAnchorized) -> None:
        if event.node in self.pending:
            cov = event.sigma_m**2 * np.eye(2)
            self.pending.pop(event.node)
            self.add_node_prior(NodePrior(event.t_s, event.node, event.position_m, cov))
        if self.column(event.node) < 0:
            raise ValueError(f"node {event.node} anchorized before it was deployed")
        self._on_each("anchorize", event)  # a fix resets the first estimate, as the EKF's

    # --- the compiled stretch without ambiguity --------------------------------------
    def _splits(self, event: Any) -> bool:
        """Whether a deployment event can split the bank (a ring or an arc of modes)."""
        if isinstance(event, NodePrior):
            return event.position_m is None or event.covariance_m2 is None
        o = self.options
        return (isinstance(event, NodeLaunched) and o.split_azimuth_deg is not None
                and event.range_m > 0.0
                and event.sigma_azimuth_rad > math.radians(o.split_azimuth_deg))

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Every stretch of steps where the bank holds one hypothesis and nothing waits for a
        ring runs through the EKF's compiled loop (the bank is exactly the EKF there), up to
        the step before the next deployment that can split it; the rest, from a split until
        the bank is back to one hypothesis, event by event. A stretch shorter than
        ``_MIN_COMPILED_STEPS`` stays in the event loop. With node heights known per step
        (a 3-D recording) only the stretch from the start is compiled (the compiled loop
        takes its stream's steps as the run's)."""
        self.check_team(stream)
        if self.steps_seen or self.slots or self.pending or self.size > 1 \
                or not self.ekf.compiles(stream):
            return super().run(stream)
        splits = np.array([k for dep, k in zip(stream.deployments, stream.deployment_steps,
                                               strict=True) if self._splits(dep)]
                          + [stream.n_steps + 1], dtype=np.int64)

        def next_split(step: int) -> int:  # the first split-capable step after ``step``
            return int(splits[np.searchsorted(splits, step, side="right")])

        pieces: list[tuple[FloatArray, FloatArray]] = []  # (K_i+1, R, 3) poses, covariances
        rest: EventStream | None = stream
        while rest is not None:
            now = self.steps_seen
            # the stretch's last step, in ``rest``'s steps (step 0's own events are still to
            # come at the start; a later ``rest`` starts after its step 0's events)
            stop = next_split(now if now else -1) - 1 - now
            if self.size == 1 and not self.pending and stop >= _MIN_COMPILED_STEPS \
                    and (now == 0 or self.setup.heights is None):
                head, rest = split_stream(rest, min(stop, rest.n_steps))
                pieces.append(self._compiled(head))
            else:
                piece, last = self._event_loop(rest, next_split)
                pieces.append(piece)
                rest = None if last == rest.n_steps else split_stream(rest, last)[1]
        poses = np.concatenate([pieces[0][0], *(p[1:] for p, _ in pieces[1:])])
        covs = np.concatenate([pieces[0][1], *(c[1:] for _, c in pieces[1:])])
        team = stream.n_rovers > 1
        return with_heights(EstimatorOutput(
            times_s=stream.times_s, rover_pose=np.ascontiguousarray(poses[:, 0]),
            rover_cov=np.ascontiguousarray(covs[:, 0]), final=self.finalize(),
            nis=np.asarray(self.stats.nis, dtype=float),
            nis_dof=np.asarray(self.stats.dof, dtype=float),
            n_ranges_used=self.stats.used, n_ranges_rejected=self.stats.rejected,
            extras=self.extras(), team_pose=poses if team else None,
            team_cov=covs if team else None), self.setup)

    def _compiled(self, head: EventStream) -> tuple[FloatArray, FloatArray]:
        """``head`` through the EKF's compiled loop from the bank's one hypothesis; returns
        every rover's pose and covariance after each step, (K+1, R, 3) and (K+1, R, 3, 3)."""
        st, ekf = self.ekf.state, self.ekf
        self._point_ekf(self.X[0].copy(), self.P[0].copy())
        if self.XF is not None:
            ekf._first = self.XF[0].copy()
        out = ekf.run_compiled(head)
        self.X, self.P, self.n = st.x[None, :].copy(), st.P[None, :, :].copy(), st.n
        if self.XF is not None:
            self.XF = ekf._first[None, :].copy()
        self.slots = dict(st.slots)
        self._x_lin, self._p = np.empty(st.capacity), np.empty(st.capacity)
        self.stats.nis += out.nis.tolist()
        self.stats.dof += out.nis_dof.astype(int).tolist()
        self.stats.used += out.n_ranges_used
        self.stats.rejected += out.n_ranges_rejected
        self.steps_seen += head.n_steps
        self._history += [self._step_now()] * head.n_steps
        if out.team_pose is None:
            return out.rover_pose[:, None], out.rover_cov[:, None]
        return out.team_pose, out.team_cov

    def _event_loop(self, stream: EventStream, next_split: Any
                    ) -> tuple[tuple[FloatArray, FloatArray], int]:
        """``stream`` event by event (:meth:`Estimator.run`'s loop) until the end of the
        first step after which the bank holds one hypothesis, nothing waits for a ring and
        the next split-capable deployment (``next_split(step)``, the first after run step
        ``step``) leaves a compiled stretch of ``_MIN_COMPILED_STEPS``; returns every
        rover's pose and covariance after each of ``stream``'s steps up to it, and that
        step."""
        k, team, now = stream.n_steps, stream.n_rovers, self.steps_seen
        poses, covs = np.zeros((k + 1, team, 3)), np.zeros((k + 1, team, 3, 3))
        step = 0
        for event in stream:
            if isinstance(event, Odometry):
                poses[step], covs[step] = self.team_estimate()
                if step and self.size == 1 and not self.pending and self.setup.heights is None \
                        and next_split(now + step) - now - step > _MIN_COMPILED_STEPS:
                    return (poses[:step + 1], covs[:step + 1]), step
                step += 1
            self.process(event)
        poses[step], covs[step] = self.team_estimate()
        return (poses, covs), step

    # --- output ---------------------------------------------------------------------------
    def _moments(self, stop: int, start: int = 0) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the state entries ``start:stop``: the mixture's; the best
        hypothesis' mean with the mixture's second moment about it (``"mode"``); or the best
        hypothesis alone (``"best"``). Every rover heading among them is averaged as an
        angle (differences wrapped)."""
        best = int(np.argmax(self.logw))
        if self.size == 1 or self.options.report == "best":
            return (self.X[best, start:stop].copy(),
                    self.P[best, start:stop, start:stop].copy())
        heads = [c - start for c in self.ekf.layout.headings if start <= c < stop]
        w = self.weights()
        dx = self.X[:, start:stop] - self.X[best, start:stop]
        dx[:, heads] = wrap_angle(dx[:, heads])
        mean_dx = w @ dx if self.options.report == "mixture" else np.zeros(stop - start)
        mean = self.X[best, start:stop] + mean_dx
        mean[heads] = wrap_angle(mean[heads])
        spread = dx - mean_dx
        cov = (np.einsum("h,hij->ij", w, self.P[:, start:stop, start:stop])
               + (spread.T * w) @ spread)
        return mean, 0.5 * (cov + cov.T)

    def rover_estimate(self) -> tuple[FloatArray, FloatArray]:
        mean, cov = self._moments(3)
        return mean, cov

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        """Every rover's pose (R, 3) and covariance (R, 3, 3): each rover's block reported
        as :meth:`rover_estimate` (the weighted mixture, or about the best hypothesis);
        with one hypothesis the EKF's :meth:`~phalanx.estimators.state.GaussianState.
        team_estimate`."""
        lay = self.ekf.layout
        if lay.n_rovers == 1:
            return super().team_estimate()
        if self.size == 1:
            self._point_ekf(self.X[0], self.P[0])
            return self.ekf.state.team_estimate()
        blocks = [self._moments(b + 3, b) for b in
                  (lay.rover_columns(r)[0] for r in range(lay.n_rovers))]
        return np.array([m for m, _ in blocks]), np.array([c for _, c in blocks])

    def estimate(self) -> Estimate:
        """The reported moments (:meth:`_moments`) as the EKF's state reports them (with
        node heights as states: ``node_z_m`` and the 3-D covariance too)."""
        self._point_ekf(*self._moments(self.n))
        return self.ekf.state.estimate()

    def _point_ekf(self, x: FloatArray, P: FloatArray) -> None:  # noqa: N803
        """The EKF's state becomes a view of ``x``, ``P`` with the bank's nodes."""
        st = self.ekf.state
        st.x, st.P, st.n, st.slots = x, P, self.n, dict(self.slots)

    def _record_step(self) -> None:
        self._history.append(self._step_now())

    def extras(self) -> dict[str, Any]:
        best = int(np.argmax(self.logw))
        self._point_ekf(self.X[best], self.P[best])
        out = self.ekf.extras()
        steps = [*self._history, self._step_now()]
        out |= {
            "hypotheses": np.array([s[0] for s in steps], dtype=np.int64),
            "best_weight": np.array([s[1] for s in steps]),
            "effective_hypotheses": np.array([s[2] for s in steps]),
            "max_hypotheses_seen": self.max_seen,
            "splits": self.n_splits,
            "ranges_before_init": self.ranges_before_init,
            "never_initialized": sorted(self.pending),
        }
        return out

    def _step_now(self) -> tuple[int, float, float]:
        w = self.weights()
        return self.size, float(w.max()), float(1.0 / np.sum(w**2))

