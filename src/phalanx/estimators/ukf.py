"""Unscented Kalman filter with the EKF's state layout, options and bookkeeping.

State: a :class:`~phalanx.estimators.state.GaussianState` in the EKF's layout (each
rover's ``x, y, heading``, odometry scale, gyro bias and turn scale where they are states,
the range calibration ``b, e``, then two columns per node). The motion, landing and range
functions are the model's (:mod:`phalanx.models`), applied to every sigma point at once.

* Prediction: augmented-state unscented transform over ``[x; n_v, n_w(, n_b)]`` (the speed
  and turn-rate noise, and the gyro-bias walk with ``gyro_bias_state``), Merwe scaled sigma
  points; the unicycle step is the EKF's, ``x += dt (v s + n_v) cos(theta)``,
  ``theta += dt (w + b + n_w)``, ``b += n_b``.
* Heading: the weighted mean of sigma-point headings is the circular mean, and every
  heading residual is wrapped to ``[-pi, pi)`` (filterpy's ``x_mean_fn`` / ``residual_x``).
* Launch: ``launch_augmentation = "sigma"`` (default) pushes sigma points of
  ``[x; n_rho, n_beta]`` through the landing model, which gives the new node's mean,
  covariance and cross-covariance with the whole state; on terrain the landing over the
  map (:func:`~phalanx.models.deployment.terrain_landing_point`, the scenario's launch
  mode) at every sigma point, so the landing's dependence on the pose is carried;
  ``"linear"`` uses the EKF's first-order rule (``full`` or ``thesis`` as the setup says;
  on terrain with the landing's analytic Jacobian).
* Node heights as states (option ``node_height = "state"``, as the EKF's): three columns
  per node; a launch's sigma points land with ``z = h(L) + n_z``, ``n_z ~ N(0,
  sigma_node_height_m^2)``; ranges use each sigma point's node heights
  (:func:`~phalanx.models.ranging.member_range`), the rover's the map's.
* Ranges: one unscented update per member with the ranges that exist (stacked); per-range
  Mahalanobis gating on ``nu_j^2 / S_jj`` and Huber/Tukey weights that inflate that
  range's noise (``R_jj / w_j``). The reported NIS is ``nu^T S^-1 nu`` of the used ranges
  before robust inflation.
* Node priors and anchor fixes are linear: the handlers the EKF uses too.

Options: every EKF option except ``iterations`` (must stay 1), plus ``alpha`` (0.5),
``beta`` (2.0), ``kappa`` (0.0) of the sigma points, and ``launch_augmentation``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from phalanx.core.config import StrictModel
from phalanx.estimators.base import Estimate, Estimator, EstimatorSetup
from phalanx.estimators.ekf import (
    EkfOptions,
    add_ground_launched_node,
    add_launched_node,
    add_launched_node_3d,
    add_node_prior,
    add_node_prior_3d,
    anchorize,
    anchorize_3d,
    check_node_height,
    ground_height,
    kernel_terrain,
)
from phalanx.estimators.state import HEADING, GaussianState, StateLayout
from phalanx.events import NodeAnchorized, NodeLaunched, NodePrior, Odometry
from phalanx.events import Ranges as RangesEvent
from phalanx.models.angles import wrap_angle
from phalanx.models.deployment import landing_point, terrain_landing_point
from phalanx.models.motion import ground_cos_pitch, unicycle_step
from phalanx.models.ranging import calibrated_range, lifted_range, member_range, range_between
from phalanx.types import FloatArray


class UkfOptions(EkfOptions):
    """Validated UKF options (the EKF's plus the sigma-point parameters)."""

    alpha: float = Field(0.5, gt=0.0, le=1.0)
    beta: float = Field(2.0, ge=0.0)
    kappa: float = 0.0
    launch_augmentation: Literal["sigma", "linear"] = "sigma"

    @model_validator(mode="after")
    def _no_iterations(self) -> UkfOptions:
        if self.iterations != 1:
            raise ValueError("'iterations' applies to the EKF only")
        if self.first_estimate_jacobians:  # no Jacobians: the sigma points relinearize
            raise ValueError("'first_estimate_jacobians' applies to the EKF only")
        return self


class MerweSigmaPoints:
    """Van der Merwe's scaled sigma points for dimension ``n``.

    ``2n + 1`` points ``x``, ``x +/- sqrt(n + lambda) L[:, i]`` with ``L L^T = P``;
    ``lambda = alpha^2 (n + kappa) - n``.
    """

    def __init__(self, n: int, alpha: float, beta: float, kappa: float) -> None:
        lam = alpha**2 * (n + kappa) - n
        self.n = n
        self.c = math.sqrt(n + lam)
        self.wm = np.full(2 * n + 1, 0.5 / (n + lam))
        self.wc = self.wm.copy()
        self.wm[0] = lam / (n + lam)
        self.wc[0] = lam / (n + lam) + 1.0 - alpha**2 + beta

    def points(self, x: FloatArray, P: FloatArray) -> FloatArray:  # noqa: N803
        """Sigma points (2n+1, n) of mean ``x`` (n,) and covariance ``P`` (n, n)."""
        root = self.c * matrix_sqrt(P)
        return np.concatenate([x[None, :], x[None, :] + root.T, x[None, :] - root.T])


def matrix_sqrt(P: FloatArray) -> FloatArray:  # noqa: N803
    """``L`` with ``L L^T = P``: Cholesky, or the symmetric root when ``P`` is singular."""
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh(0.5 * (P + P.T))
        return vecs * np.sqrt(np.clip(vals, 0.0, None))


Headings = int | tuple[int, ...] | None
"""Heading column(s) of a state: one rover's, a team's (one per rover), or none."""


def _columns(heading: Headings) -> tuple[int, ...]:
    return () if heading is None else (heading,) if isinstance(heading, int) else heading


def state_mean(chi: FloatArray, wm: FloatArray, heading: Headings = HEADING) -> FloatArray:
    """Weighted mean of sigma points (p, n); heading columns are averaged on the circle."""
    mean = wm @ chi
    for h in _columns(heading):
        mean[h] = math.atan2(wm @ np.sin(chi[:, h]), wm @ np.cos(chi[:, h]))
    return mean


def state_residual(chi: FloatArray, mean: FloatArray, heading: Headings = HEADING) -> FloatArray:
    """``chi - mean`` (p, n) with heading differences wrapped."""
    res = chi - mean[None, :]
    for h in _columns(heading):
        res[:, h] = wrap_angle(res[:, h])
    return res


def robust_weights(nu2: FloatArray, huber_k: float, tukey_c: float) -> FloatArray:
    """Weights ``w`` (m,) on squared normalized innovations: Huber ``k/|nu|`` beyond ``k``,
    Tukey ``(1 - nu^2/c^2)^2`` inside ``c`` (0 outside); 1 when both are off."""
    w = np.ones_like(nu2)
    if huber_k > 0.0:
        big = nu2 > huber_k**2
        w[big] = huber_k / np.sqrt(nu2[big])
    elif tukey_c > 0.0:
        w = np.clip(1.0 - nu2 / tukey_c**2, 0.0, None) ** 2
    return w


class UnscentedKalmanFilter(Estimator):
    """Augmented-state UKF on a :class:`~phalanx.estimators.state.GaussianState` (the
    EKF's layout; node priors and anchors are the linear handlers the EKF uses too)."""

    name: ClassVar[str] = "ukf"
    summary: ClassVar[str] = (
        "unscented KF: Merwe sigma points, augmented process noise, sigma-point launches"
    )
    options_model: ClassVar[type[StrictModel]] = UkfOptions
    supports_team: ClassVar[bool] = True
    supports_3d: ClassVar[bool] = True

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup)
        o = self.options
        check_node_height(self.name, o.node_height, setup)
        self.layout = StateLayout.for_setup(setup, o.gyro_bias_state, o.calibrate_range,
                                            o.node_height)
        self.state = GaussianState(self.layout, setup, o.sigma_range_bias_m,
                                   o.sigma_range_scale, capacity_nodes)
        self._sigma_cache: dict[int, MerweSigmaPoints] = {}

    @property
    def _headings(self) -> Headings:
        return HEADING if self.layout.n_rovers == 1 else self.layout.headings

    def _points(self, n: int) -> MerweSigmaPoints:
        if n not in self._sigma_cache:
            o = self.options
            self._sigma_cache[n] = MerweSigmaPoints(n, o.alpha, o.beta, o.kappa)
        return self._sigma_cache[n]

    def _augmented_points(self, noise_var: list[float]) -> tuple[FloatArray, MerweSigmaPoints]:
        """Sigma points of ``[x; noise]`` with independent zero-mean noise of these
        variances."""
        st, k = self.state, len(noise_var)
        n = st.n
        xa = np.concatenate([st.mean, np.zeros(k)])
        Pa = np.zeros((n + k, n + k))  # noqa: N806
        Pa[:n, :n] = st.cov
        Pa[np.arange(n, n + k), np.arange(n, n + k)] = noise_var
        sp = self._points(n + k)
        return sp.points(xa, Pa), sp

    # --- handlers -----------------------------------------------------------------
    def predict(self, event: Odometry) -> None:
        lay = self.layout
        n = self.state.n
        var_v, var_w, var_b = self.step_variances(event)
        base, scale_col, bias_col = lay.rover_columns(event.rover)
        turn_col = lay.turn_column(event.rover)
        # no bias state: two noise inputs
        chi, sp = self._augmented_points([var_v, var_w] + ([var_b] if var_b > 0.0 else []))
        rover = chi[:, base : base + 3].T
        scale = chi[:, scale_col] if scale_col >= 0 else 1.0
        bias = chi[:, bias_col] if bias_col >= 0 else 0.0
        turn = chi[:, turn_col] if turn_col >= 0 else 1.0
        dist = event.dt_s * (event.speed_mps * scale + chi[:, n])
        if self.setup.terrain is not None:  # along the ground: its horizontal share
            dist = dist * ground_cos_pitch(self.setup.terrain, rover[:2].T, rover[2])[0]
        heading_change = event.dt_s * (turn * event.turn_rate_radps + bias + chi[:, n + 1])
        out = chi[:, :n].copy()
        out[:, base : base + 3] = unicycle_step(rover, dist, heading_change).T
        if bias_col >= 0 and var_b > 0.0:
            out[:, bias_col] += chi[:, n + 2]
        self._set_from_points(out, sp)

    def step_variances(self, event: Odometry) -> list[float]:
        """Speed, turn-rate and gyro-bias-walk variances of this odometry step (the EKF's
        noise model, :meth:`EstimatorSetup.input_variances`)."""
        with_bias = self.layout.with_bias
        var_v, var_w = self.setup.input_variances(
            event.speed_mps, event.turn_rate_radps, event.dt_s, with_bias, event.rover)
        var_b = self.setup.sigma_gyro_bias_walk_radps**2 if with_bias else 0.0
        return [float(var_v), float(var_w), var_b]

    def _set_from_points(self, chi: FloatArray, sp: MerweSigmaPoints) -> None:
        mean = state_mean(chi, sp.wm, self._headings)
        res = state_residual(chi, mean, self._headings)
        self.state.assign(mean, (res.T * sp.wc) @ res)

    def add_launched_node(self, event: NodeLaunched) -> None:
        setup, st = self.setup, self.state
        width = self.layout.node_width
        var_height = self.options.sigma_node_height_m**2
        if self.options.launch_augmentation == "linear":
            full = setup.augmentation == "full"
            if width == 3:
                add_launched_node_3d(st, event, setup, full, var_height, self.steps_seen)
            elif setup.terrain is not None and event.range_m > 0.0:
                add_ground_launched_node(st, event, setup, kernel_terrain(setup.terrain), full)
            else:
                add_launched_node(st, event, full)
            return
        st.new_slot(event.node)
        n = st.n
        noise = [event.sigma_range_m**2, event.sigma_azimuth_rad**2]
        chi, sp = self._augmented_points(noise + ([var_height] if width == 3 else []))
        base = self.layout.rover_columns(event.rover)[0]
        out = np.empty((chi.shape[0], n + width))
        out[:, :n] = chi[:, :n]
        out[:, n:n + 2] = self._landings(chi[:, base : base + 3], event.range_m + chi[:, n],
                                         event.azimuth_rad + chi[:, n + 1])
        if width == 3:
            out[:, n + 2] = self._ground_heights(out[:, n:n + 2]) + chi[:, n + 2]
        self._set_from_points(out, sp)

    def _landings(self, poses: FloatArray, range_m: FloatArray, azimuth_rad: FloatArray
                  ) -> FloatArray:
        """(S, 2) landing points of launches from sigma-point poses (S, 3): over the map
        at each point on terrain (:func:`terrain_landing_point`), else :func:`landing_point`."""
        terrain = self.setup.terrain
        if terrain is None or float(np.max(range_m)) <= 0.0:
            return landing_point(poses.T, range_m, azimuth_rad).T
        return np.array([
            terrain_landing_point(p[:2], float(p[2] + b), float(r), terrain,
                                  self.setup.launch_mode, self.setup.launch_elevation_rad)
            for p, r, b in zip(poses, range_m, azimuth_rad, strict=True)])

    def _ground_heights(self, xy: FloatArray) -> FloatArray:
        """(S,) the height a node at each of ``xy`` (S, 2) takes: the map's, else the
        rover's known one (:func:`phalanx.estimators.ekf.ground_height`)."""
        if self.setup.terrain is not None:
            return np.asarray(self.setup.terrain.height(xy), dtype=float)
        return np.full(xy.shape[0], ground_height(self.setup, xy[0], self.steps_seen)[0])

    def add_node_prior(self, event: NodePrior) -> None:
        if self.layout.node_width == 3:
            add_node_prior_3d(self.state, event, self.setup,
                              self.options.sigma_node_height_m**2)
        else:
            add_node_prior(self.state, event)

    def anchorize(self, event: NodeAnchorized) -> None:
        if self.layout.node_width == 3:
            anchorize_3d(self.state, event, self.setup, self.options.sigma_node_height_m**2)
        else:
            anchorize(self.state, event)

    def _heights(self, chi: FloatArray, col: int) -> FloatArray:
        """(S,) the height of the member at state column ``col`` at every sigma point
        (S, n): a node's height state, or the map's ground under the rover (0 without)."""
        if self.layout.node_width == 3 and col >= self.layout.rover_size:
            return chi[:, col + 2]
        if self.setup.terrain is None:
            return np.zeros(chi.shape[0])
        return np.asarray(self.setup.terrain.height(chi[:, col:col + 2]), dtype=float)

    def update_ranges(self, event: RangesEvent) -> None:
        st, o = self.state, self.options
        n = st.n
        col_a = st.column(event.member)
        cols_b = np.array([st.column(int(b)) for b in event.others], dtype=np.int64)
        z = np.asarray(event.range_m, dtype=float)
        ok = (cols_b >= 0) & (col_a >= 0)
        rejected = int((~ok).sum())
        if not ok.any():
            self._record_group(0.0, 0, 0, rejected)
            return
        z, cols_b = z[ok], cols_b[ok]
        sp = self._points(n)
        chi = sp.points(st.mean, st.cov)
        xy_b = np.stack([chi[:, cols_b], chi[:, cols_b + 1]], axis=-1)
        if self.layout.node_width == 3:  # node heights from the state, the rover's the map's
            dz_off = self.setup.range_offsets(np.full(z.shape, self.steps_seen),
                                              np.full(z.shape, event.member),
                                              np.asarray(event.others)[ok], True)
            z_b = np.stack([self._heights(chi, int(c)) for c in cols_b], axis=-1)
            zs = member_range(chi[:, None, col_a : col_a + 2], self._heights(chi, col_a)[:, None],
                              xy_b, z_b, dz_off)
        elif self.setup.lifted:  # the 3-D model at every sigma point (S, m)
            dz_off = self.setup.range_offsets(np.full(z.shape, self.steps_seen),
                                              np.full(z.shape, event.member),
                                              np.asarray(event.others)[ok])
            zs = lifted_range(chi[:, None, col_a : col_a + 2], xy_b, dz_off, self.setup.terrain)
        else:
            zs = range_between(chi[:, None, col_a : col_a + 2], xy_b)
        if o.calibrate_range:
            m = self.layout.calibration_col
            zs = calibrated_range(zs, chi[:, m, None], chi[:, m + 1, None])
        z_mean = sp.wm @ zs
        dz = zs - z_mean
        dx = state_residual(chi, st.mean, self._headings)
        var_r = event.sigma_m**2
        S = (dz.T * sp.wc) @ dz + var_r * np.eye(z.shape[0])  # noqa: N806
        C = (dx.T * sp.wc) @ dz  # noqa: N806
        nu = z - z_mean
        nu2 = nu**2 / np.diag(S)
        keep = nu2 <= o.gate
        w = robust_weights(nu2, o.huber, o.tukey)
        keep &= w > 0.0
        rejected += int((~keep).sum())
        if not keep.any():
            self._record_group(0.0, 0, 0, rejected)
            return
        S, C, nu, w = S[np.ix_(keep, keep)], C[:, keep], nu[keep], w[keep]  # noqa: N806
        nis = float(nu @ np.linalg.solve(S, nu))
        S_r = S + np.diag(var_r * (1.0 / w - 1.0))  # noqa: N806
        st.correct(np.linalg.solve(S_r, C.T).T, nu, S_r)
        used = int(keep.sum())
        self._record_group(nis, used, used, rejected)

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.state.team_estimate()

    def estimate(self) -> Estimate:
        return self.state.estimate()

    def extras(self) -> dict[str, Any]:
        return self.state.extras()


__all__ = ["MerweSigmaPoints", "UkfOptions", "UnscentedKalmanFilter"]
