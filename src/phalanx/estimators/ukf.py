"""Unscented Kalman filter with the EKF's state layout, options and bookkeeping.

State (as :mod:`phalanx.estimators.ekf`): rover ``x, y, heading`` (+ odometry scale when
``odometry_scale = "state"``), optional range calibration ``b, e``
(:mod:`phalanx.estimators.calibration`), then two columns per node.

* Prediction: augmented-state unscented transform over ``[x; n_v, n_w(, n_b)]`` (the speed
  and turn-rate noise, and the gyro-bias walk with ``gyro_bias_state``), Merwe scaled sigma
  points; the unicycle step is the EKF's, ``x += dt (v s + n_v) cos(theta)``,
  ``theta += dt (w + b + n_w)``, ``b += n_b``.
* Heading: the weighted mean of sigma-point headings is the circular mean, and every
  heading residual is wrapped to ``[-pi, pi)`` (filterpy's ``x_mean_fn`` / ``residual_x``).
* Launch: ``launch_augmentation = "sigma"`` (default) pushes sigma points of
  ``[x; n_rho, n_beta]`` through the landing model, which gives the new node's mean,
  covariance and cross-covariance with the whole state; ``"linear"`` uses the EKF's
  first-order rule (``full`` or ``thesis`` as the setup says).
* Ranges: one unscented update per member with the ranges that exist (stacked); per-range
  Mahalanobis gating on ``nu_j^2 / S_jj`` and Huber/Tukey weights that inflate that
  range's noise (``R_jj / w_j``). The reported NIS is ``nu^T S^-1 nu`` of the used ranges
  before robust inflation.
* Node priors and anchor fixes are linear and use the EKF's handlers.

Options: every EKF option except ``iterations`` (must stay 1), plus ``alpha`` (0.5),
``beta`` (2.0), ``kappa`` (0.0) of the sigma points, and ``launch_augmentation``.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from phalanx.core.config import StrictModel
from phalanx.estimators.base import Estimator, EstimatorOutput
from phalanx.estimators.ekf import EkfOptions, ExtendedKalmanFilter
from phalanx.events import EventStream, NodeLaunched, Odometry
from phalanx.events import Ranges as RangesEvent
from phalanx.models.angles import wrap_angle
from phalanx.types import FloatArray

HEADING = 2
"""State index of the rover heading (the only angle in the state)."""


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


class UnscentedKalmanFilter(ExtendedKalmanFilter):
    """Augmented-state UKF; state storage, node priors and anchors shared with the EKF."""

    name: ClassVar[str] = "ukf"
    summary: ClassVar[str] = (
        "unscented KF: Merwe sigma points, augmented process noise, sigma-point launches"
    )
    options_model: ClassVar[type[StrictModel]] = UkfOptions
    supports_team: ClassVar[bool] = True

    @property
    def headings(self) -> tuple[int, ...]:
        """Heading column of every rover."""
        return tuple(self.rover_columns(r)[0] + HEADING for r in range(self.n_rovers))

    def _points(self, n: int) -> MerweSigmaPoints:
        o = self.options
        cache = self.__dict__.setdefault("_sigma_cache", {})
        if n not in cache:
            cache[n] = MerweSigmaPoints(n, o.alpha, o.beta, o.kappa)
        return cache[n]

    # --- handlers -----------------------------------------------------------------
    def predict(self, event: Odometry) -> None:
        n = self.n
        var_v, var_w, var_b = self.step_variances(
            event.rover, event.speed_mps, event.turn_rate_radps, event.dt_s).tolist()
        base, scale_col, bias_col = self.rover_columns(event.rover)
        turn_col = self.turn_column(event.rover)
        heading = base + HEADING
        xa = np.concatenate([self.x[:n], [0.0, 0.0, 0.0]])
        Pa = np.zeros((n + 3, n + 3))  # noqa: N806
        Pa[:n, :n] = self.P[:n, :n]
        Pa[n, n], Pa[n + 1, n + 1], Pa[n + 2, n + 2] = var_v, var_w, var_b
        if var_b == 0.0:  # no bias state: two noise inputs
            xa, Pa = xa[:-1], Pa[:-1, :-1]  # noqa: N806
        sp = self._points(xa.shape[0])
        chi = sp.points(xa, Pa)
        scale = chi[:, scale_col] if scale_col >= 0 else 1.0
        bias = chi[:, bias_col] if bias_col >= 0 else 0.0
        dist = event.dt_s * (event.speed_mps * scale + chi[:, n])
        out = chi[:, :n].copy()
        out[:, base] += dist * np.cos(chi[:, heading])
        out[:, base + 1] += dist * np.sin(chi[:, heading])
        turn = chi[:, turn_col] if turn_col >= 0 else 1.0
        out[:, heading] += event.dt_s * (turn * event.turn_rate_radps + bias + chi[:, n + 1])
        if bias_col >= 0 and var_b > 0.0:
            out[:, bias_col] += chi[:, n + 2]
        self._set_from_points(out, sp)

    def _set_from_points(self, chi: FloatArray, sp: MerweSigmaPoints) -> None:
        n = chi.shape[1]
        heading = HEADING if self.n_rovers == 1 else self.headings
        mean = state_mean(chi, sp.wm, heading)
        res = state_residual(chi, mean, heading)
        self.x[:n] = mean
        self.P[:n, :n] = (res.T * sp.wc) @ res

    def add_launched_node(self, event: NodeLaunched) -> None:
        if self.options.launch_augmentation == "linear":
            super().add_launched_node(event)
            return
        self._new_slot(event.node)
        n = self.n
        xa = np.concatenate([self.x[:n], [0.0, 0.0]])
        Pa = np.zeros((n + 2, n + 2))  # noqa: N806
        Pa[:n, :n] = self.P[:n, :n]
        Pa[n, n], Pa[n + 1, n + 1] = event.sigma_range_m**2, event.sigma_azimuth_rad**2
        sp = self._points(n + 2)
        chi = sp.points(xa, Pa)
        base = self.rover_columns(event.rover)[0]
        rho = event.range_m + chi[:, n]
        bearing = chi[:, base + HEADING] + event.azimuth_rad + chi[:, n + 1]
        out = np.empty((chi.shape[0], n + 2))
        out[:, :n] = chi[:, :n]
        out[:, n] = chi[:, base] + rho * np.cos(bearing)
        out[:, n + 1] = chi[:, base + 1] + rho * np.sin(bearing)
        self._set_from_points(out, sp)
        self.n = n + 2

    def update_ranges(self, event: RangesEvent) -> None:
        n = self.n
        o = self.options
        col_a = self.column(event.member)
        cols_b = np.array([self.column(int(b)) for b in event.others], dtype=np.int64)
        z = np.asarray(event.range_m, dtype=float)
        ok = (cols_b >= 0) & (col_a >= 0)
        rejected = int((~ok).sum())
        if not ok.any():
            self._record_group(0.0, 0, 0, rejected)
            return
        z, cols_b = z[ok], cols_b[ok]
        sp = self._points(n)
        chi = sp.points(self.x[:n], self.P[:n, :n])
        diff_x = chi[:, col_a, None] - chi[:, cols_b]
        diff_y = chi[:, col_a + 1, None] - chi[:, cols_b + 1]
        zs = np.hypot(diff_x, diff_y)
        if o.calibrate_range:
            m = self.calibration_col
            zs = (1.0 + chi[:, m + 1, None]) * zs + chi[:, m, None]
        z_mean = sp.wm @ zs
        dz = zs - z_mean
        dx = state_residual(chi, self.x[:n], HEADING if self.n_rovers == 1 else self.headings)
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
        gain = np.linalg.solve(S_r, C.T).T
        self.x[:n] += gain @ nu
        for h in self.headings:
            self.x[h] = float(wrap_angle(self.x[h]))
        P = self.P[:n, :n] - gain @ S_r @ gain.T  # noqa: N806
        self.P[:n, :n] = 0.5 * (P + P.T)
        used = int(keep.sum())
        self._record_group(nis, used, used, rejected)

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Event by event (the base driver)."""
        return Estimator.run(self, stream)


__all__ = ["MerweSigmaPoints", "UkfOptions", "UnscentedKalmanFilter"]
