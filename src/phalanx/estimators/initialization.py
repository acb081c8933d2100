"""Initialising nodes whose position nobody knows, for any estimator.

:class:`DelayedInitialization` wraps an estimator. A node that joins with a prior of
``None`` (``NodePrior(position_m=None)``, e.g. a beacon in the ``unknown`` mode of a
recording) is held back: every range to it is buffered together with the current estimate
of the other end (the rover's pose, or an initialised node) and that end's covariance. When
the buffered geometry is good enough, :func:`multilaterate` fits the node robustly, and the
fit becomes a ``NodePrior`` (position and covariance) handed to the wrapped estimator, which
from then on receives the node's ranges. Nodes with a prior and launched nodes pass
straight through.

Replay (``replay = true``, default): a node is usually initialised only once the rover has
turned (a straight drive leaves the mirror image as good as the truth), and by then the
rover's own estimate has drifted. So at each initialisation the wrapped estimator is rebuilt
and the whole history is fed again, with the new node present from its first event and a
deliberately weak prior (the fitted position, covariance ``replay_prior_std_m^2 I`` added):
the fit only chooses the basin (and the side of the mirror), and every range to the node,
the early ones measured before the drift included, is applied once by the estimator itself.
Nodes are placed together: once one node's fit is accepted, every other pending node is
fitted from its own buffer, against the same (pre-replay) rover estimates, and all that pass
join the one replay. Still-pending nodes then re-buffer their ranges against the replayed
rover estimates. (Placed one at a time, a replay with one range-only node and odometry
parameters still unknown, e.g. a turn-rate bias on a start while driving, can leave rover
estimates far worse than before, and the next nodes were fitted against those;
docs/datasets.md, "Nodes placed together".) This is causal (only past data), costs one pass
over the history per group of initialised nodes, and the
rover path reported for the past stays what was output at the time. With
``replay = false`` the fit's own covariance is the prior and the buffered ranges are not
applied again (that would count them twice). ``replay_passes > 1`` refits the node from the
replayed rover estimates and replays again (on Plaza 2 this did not help: the replayed
early estimates are not better than dead reckoning before the filter has converged).

Held linearization (``hold_linearization = true``, default): in the replay a placed node
enters with the weak prior, and an EKF linearizes its ranges at its current estimate, which
the first ranges move by metres; a rover passing 16-19 m from the node at 3.8 m/s then walks
it along its range circle (Plaza 2 started 30 s in: 0.35, 5.6, 13.9 m off within five
ranges; docs/datasets.md, "Starts while driving"). So the wrapped estimator is told
(:meth:`~phalanx.estimators.base.Estimator.hold_linearization`) to linearize the node's
ranges at the fitted position until its own std of the node (largest axis) is below the
fit's (the Gauss-Newton std scaled by the reduced chi-square, before the anchor covariance,
the inflation and the replay's weakening): from then on its estimate is at least as good a
linearization point as the fit. No threshold is tuned: the release std is each fit's own.
Estimators that do not linearize at their estimate (UKF, particles, smoothers) ignore it.

The path fit (``fit_path = true``, opt-in)
-------------------------------------------
:func:`multilaterate` takes the rover's estimates as exact anchors; before the first node
is placed they are dead reckoning, bent by the odometry's turn-rate bias and turn-scale
error (Plaza 2 started while driving: 2.2 m and 6 degrees off when its first beacon is
placed). With ``fit_path`` the wrapper keeps the dead-reckoned path from the start (the
motion model, no range) and every range to a node without a prior measured from it, and
:func:`fit_with_path` fits every placed node jointly with a correction of that path (start
pose, turn-rate bias, turn scale, odometry scale where it is a state; priors from the
setup; each range's std the range noise plus the dead reckoning's own position variance
from the odometry noise the correction does not model). The fit's positions become the
replay priors' means (and the held linearization points) when nodes are placed and again,
with a replay, whenever the ranges to placed nodes have grown by ``refit_growth`` and a
node moved by more than its fit's std. Flat, one rover (a team has no one path).

The fit (:func:`multilaterate`)
-------------------------------
Range model ``z = (1 + e) d + b`` with the common scale error ``e`` and bias ``b`` of
:mod:`phalanx.estimators.calibration` as two extra unknowns with Gaussian priors (taken from
the wrapped estimator's current calibration states when it has them, else
``N(0, sigma_range_scale^2)``, ``N(0, sigma_range_bias_m^2)``): uncalibrated radios
otherwise bend every circle. Steps:

1. a coarse grid over the area the circles can reach, scored with a Cauchy loss, which
   finds the global basin despite non-line-of-sight outliers without any random sampling;
2. the best grid point and the best one far from it (the mirror image that near-collinear
   rover positions leave) are both refined by iteratively reweighted Gauss-Newton with
   Huber weights over ``(x, y, e, b)``; ranges beyond ``outlier_sigma`` are then dropped
   and the fit repeated;
3. flip ambiguity: if the two refined candidates stay apart and their robust costs differ by
   less than ``flip_margin`` (a log-likelihood margin), the node waits for more geometry;
4. acceptance: enough inliers, rover positions spread in both directions by at least
   ``min_spread_m``, and the fitted position std below ``max_std_m``.

The prior covariance is the Gauss-Newton covariance scaled by the residuals' reduced
chi-square (when above 1), plus the mean covariance of the buffered anchor positions (their
errors are correlated, so they do not average out), times ``covariance_inflation``.

On terrain (``EstimatorSetup.terrain``) the fit's ranges are 3-D between antennas at equal
heights above the map's ground, the node's height the map's at each candidate position (the
estimators' model, :func:`phalanx.models.ranging.lifted_range`); the grid scores that model
too. Heights known without a terrain (a 3-D recording: the vehicle's height known per
step, the beacons' unknown) need a wrapped estimator with node heights as states
(``node_height = "state"``): the fit is then 3-D (:func:`multilaterate_3d`: the horizontal
fit of the ranges projected at a first height, refined over ``x, y, z`` with the anchors'
known heights and a weak prior on the height, ``sigma_height_prior_m`` around the median
anchor height), and the wrapped estimator gets a 3-D prior.

Defaults serve any recording of a ground robot ranging to static radios; none is tuned to
one file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from phalanx.core.config import StrictModel
from phalanx.errors import ConfigError
from phalanx.estimators.base import Estimate, Estimator, EstimatorOutput
from phalanx.events import (
    ROVER,
    EventStream,
    NodeAnchorized,
    NodeLaunched,
    NodePrior,
    Odometry,
    member_rover,
)
from phalanx.events import Ranges as RangesEvent
from phalanx.models.motion import motion_jacobians, motion_step
from phalanx.models.ranging import (
    HeightField,
    lifted_range,
    lifted_range_jacobian,
    member_range_jacobian,
)
from phalanx.types import BoolArray, FloatArray, IntArray


class InitOptions(StrictModel):
    """Validated options of :class:`DelayedInitialization` (see the module doc)."""

    min_ranges: int = Field(20, ge=3)
    min_spread_m: float = Field(3.0, ge=0.0)
    retry_every: int = Field(5, ge=1)
    max_std_m: float = Field(2.0, gt=0.0)
    flip_margin: float = Field(12.5, ge=0.0)
    huber_k: float = Field(2.0, gt=0.0)
    outlier_sigma: float = Field(4.0, gt=0.0)
    sigma_range_scale: float = Field(0.1, gt=0.0)
    sigma_range_bias_m: float = Field(1.0, gt=0.0)
    covariance_inflation: float = Field(2.0, ge=1.0)
    max_buffer: int = Field(600, ge=10)
    grid_cells: int = Field(160, ge=20, le=1000)
    replay: bool = True
    replay_prior_std_m: float = Field(5.0, gt=0.0)
    replay_passes: int = Field(1, ge=1, le=10)
    fit_path: bool = False
    """Refit every placed node jointly with the odometry errors of the dead-reckoned path
    (:func:`fit_with_path`) when nodes are placed and as their ranges grow (module doc,
    "The path fit"); one flat rover only. Off by default: on the Plaza 2 sweep of starts
    it did not place more starts within the EKF goal (docs/datasets.md)."""
    refit_growth: float = Field(1.25, gt=1.0)
    """With ``fit_path``: the path fit is repeated each time the ranges to placed nodes
    have grown by this factor since the last one (a geometric schedule: the replays it
    triggers cost at most ``1 / (1 - 1 / refit_growth)`` passes over the history, 5 at
    1.25), and replays the history when a node moved by more than its own std."""
    hold_linearization: bool = True
    """In the replay, the wrapped estimator linearizes a placed node's ranges at the fit
    until its own std of the node falls below the fit's (module doc, "Held
    linearization"); only the EKF does anything with it."""
    sigma_height_prior_m: float = Field(5.0, gt=0.0)
    """Std of the prior on a node's height around the median height of the anchors (a 3-D
    recording without a map): it only picks the side of the drive's plane that a level
    drive leaves ambiguous (*assumption*: a ground robot's beacons sit within metres of the
    heights it drives at)."""


@dataclass(frozen=True)
class MultilaterationFit:
    """Result of :func:`multilaterate`.

    Attributes
    ----------
    position_m : (2,) fitted node position.
    covariance_m2 : (2, 2) its covariance (before anchor covariance and inflation).
    calibration : (2,) fitted ``(e, b)``.
    inliers : (M,) ranges kept.
    cost : robust cost of the fit; ``mirror_cost`` of the best distinct other candidate
        (``inf`` when none stays distinct).
    mirror_m : (2,) that candidate's position (NaN when none).
    reduced_chi2 : weighted inlier residual sum over degrees of freedom.
    """

    position_m: FloatArray
    covariance_m2: FloatArray
    calibration: FloatArray
    inliers: BoolArray
    cost: float
    mirror_cost: float
    mirror_m: FloatArray
    reduced_chi2: float

    @property
    def ambiguous_margin(self) -> float:
        """How much worse (robust cost) the mirror candidate is."""
        return self.mirror_cost - self.cost


def _distances(xy: FloatArray, anchors: FloatArray, terrain: HeightField | None
               ) -> FloatArray:
    """Predicted distances (...,) from node positions ``xy`` (..., 2) to ``anchors``
    (..., 2) (broadcasting): horizontal when flat; on terrain the 3-D distance between
    antennas at equal heights above the ground (:func:`phalanx.models.ranging.lifted_range`:
    ``z = h(x, y) + a`` at both ends)."""
    if terrain is None:
        return np.linalg.norm(xy - anchors, axis=-1)
    return lifted_range(xy, anchors, 0.0, terrain)


def _distances_jacobian(xy: FloatArray, anchors: FloatArray, terrain: HeightField | None
                        ) -> tuple[FloatArray, FloatArray]:
    """:func:`_distances` ``d`` (M,) from one node position ``xy`` (2,) (at least 1
    micrometre) and ``g`` (M, 2) with ``d d / d xy = g / d`` (flat: ``xy - anchors``; on
    terrain with the terrain-gradient terms, :func:`phalanx.models.ranging.
    lifted_range_jacobian`)."""
    if terrain is None:
        diff = xy - anchors
        return np.maximum(np.linalg.norm(diff, axis=1), 1e-6), diff
    d, jac, _ = lifted_range_jacobian(np.broadcast_to(xy, anchors.shape), anchors, 0.0,
                                      terrain)
    return np.maximum(d, 1e-6), jac * d[:, None]


def _huber_cost(u: FloatArray, k: float) -> FloatArray:
    a = np.abs(u)
    return np.where(a <= k, 0.5 * u**2, k * a - 0.5 * k**2)


def _huber_normal_equations(jac: FloatArray, resid: FloatArray, sigma: FloatArray,
                            huber_k: float) -> tuple[FloatArray, FloatArray]:
    """The Huber-weighted normal equations ``(J^T W J, J^T W r)`` of residuals ``resid``
    (N,) = measured - predicted with stds ``sigma`` (N,) and Jacobian ``jac`` (N, p): one
    iteratively reweighted Gauss-Newton step's information and gradient."""
    u = resid / sigma
    w = np.where(np.abs(u) <= huber_k, 1.0, huber_k / np.maximum(np.abs(u), 1e-12))
    jw = jac * (w / sigma**2)[:, None]
    return jac.T @ jw, jw.T @ resid


def _refine(
    anchors: FloatArray,
    z: FloatArray,
    sigma: FloatArray,
    theta0: FloatArray,
    cal_mean: FloatArray,
    cal_std: FloatArray,
    prior_xy: FloatArray | None,
    prior_info: FloatArray | None,
    huber_k: float,
    mask: BoolArray,
    iterations: int = 25,
    terrain: HeightField | None = None,
) -> tuple[FloatArray, FloatArray, float]:
    """IRLS Gauss-Newton over ``theta = (x, y, e, b)``; returns theta, its info matrix, cost.
    ``terrain``: the 3-D ranges of :func:`_distances`."""
    theta = theta0.copy()
    info = np.eye(4)
    cost = math.inf
    a, zz, ss = anchors[mask], z[mask], sigma[mask]
    for _ in range(iterations):
        d, numer = _distances_jacobian(theta[:2], a, terrain)
        pred = (1.0 + theta[2]) * d + theta[3]
        jac = np.empty((d.shape[0], 4))
        jac[:, :2] = (1.0 + theta[2]) * numer / d[:, None]
        jac[:, 2] = d
        jac[:, 3] = 1.0
        info, grad = _huber_normal_equations(jac, zz - pred, ss, huber_k)
        cal_info = 1.0 / cal_std**2
        info[2, 2] += cal_info[0]
        info[3, 3] += cal_info[1]
        grad[2:] += cal_info * (cal_mean - theta[2:])
        if prior_xy is not None and prior_info is not None:
            info[:2, :2] += prior_info
            grad[:2] += prior_info @ (prior_xy - theta[:2])
        step = np.linalg.solve(info + 1e-9 * np.eye(4), grad)
        theta = theta + step
        if np.linalg.norm(step[:2]) < 1e-4:
            break
    d = _distances_jacobian(theta[:2], a, terrain)[0]
    u = (zz - ((1.0 + theta[2]) * d + theta[3])) / ss
    cost = float(np.sum(_huber_cost(u, huber_k)))
    cost += float(0.5 * np.sum(((theta[2:] - cal_mean) / cal_std) ** 2))
    if prior_xy is not None and prior_info is not None:
        dp = theta[:2] - prior_xy
        cost += float(0.5 * dp @ prior_info @ dp)
    return theta, info, cost


def multilaterate(
    anchors: FloatArray,
    ranges_m: FloatArray,
    sigma_m: FloatArray,
    calibration_mean: FloatArray | None = None,
    calibration_std: FloatArray | None = None,
    prior_xy: FloatArray | None = None,
    prior_cov: FloatArray | None = None,
    options: InitOptions | None = None,
    terrain: HeightField | None = None,
) -> MultilaterationFit | None:
    """Robust position of one node from ranges to known points.

    On ``terrain`` the ranges are 3-D between antennas at equal heights above the ground
    (the node's height taken from the map at each candidate position, the anchors' at
    theirs: :func:`phalanx.models.ranging.lifted_range`); without one, horizontal.

    Parameters
    ----------
    anchors : (M, 2) positions (m) the ranges were measured from.
    ranges_m : (M,) measured ranges.
    sigma_m : (M,) their standard deviations (range noise and anchor uncertainty).
    calibration_mean, calibration_std : (2,) prior of ``(e, b)`` (scale error, bias m).
    prior_xy, prior_cov : optional Gaussian prior (2,), (2, 2) on the node position.
    options : thresholds (:class:`InitOptions`).
    terrain : the map (:class:`~phalanx.models.terrain.Terrain`), or ``None`` (flat).

    Returns
    -------
    MultilaterationFit, or ``None`` when fewer than 3 ranges are given.
    """
    opt = options or InitOptions()
    m = ranges_m.shape[0]
    if m < 3:
        return None
    cal_mean = np.zeros(2) if calibration_mean is None else np.asarray(calibration_mean, float)
    cal_std = (
        np.array([opt.sigma_range_scale, opt.sigma_range_bias_m])
        if calibration_std is None
        else np.maximum(np.asarray(calibration_std, float), 1e-6)
    )
    prior_info = None if prior_cov is None else np.linalg.inv(prior_cov)
    # 1. coarse grid, Cauchy loss
    reach = float(np.max(ranges_m)) * 1.1 + 1.0
    lo = anchors.min(axis=0) - reach
    hi = anchors.max(axis=0) + reach
    cell = float(max(hi - lo) / opt.grid_cells)
    gx = np.arange(lo[0], hi[0] + cell, cell)
    gy = np.arange(lo[1], hi[1] + cell, cell)
    px, py = np.meshgrid(gx, gy)
    pts = np.column_stack([px.ravel(), py.ravel()])
    scale_g = np.maximum(sigma_m, cell)
    cost = np.zeros(pts.shape[0])
    pred_scale = 1.0 + cal_mean[0]
    for lo_i in range(0, m, 64):  # chunks bound the memory to (cells, 64)
        a = anchors[lo_i : lo_i + 64]
        d = _distances(pts[:, None, :], a[None, :, :], terrain)
        u = (ranges_m[lo_i : lo_i + 64] - pred_scale * d - cal_mean[1]) / scale_g[lo_i : lo_i + 64]
        cost += np.sum(np.log1p(u**2), axis=1)
    if prior_xy is not None and prior_info is not None:
        dp = pts - prior_xy
        cost += 0.5 * np.einsum("ij,jk,ik->i", dp, prior_info, dp)
    best = int(np.argmin(cost))
    separation = max(4.0 * cell, 0.1 * float(np.median(ranges_m)), 3.0)
    far = np.linalg.norm(pts - pts[best], axis=1) > separation
    seeds = [pts[best]]
    if far.any():
        seeds.append(pts[np.flatnonzero(far)[np.argmin(cost[far])]])

    # 2. refine each seed, drop outliers, refine again
    results = []
    for seed in seeds:
        theta0 = np.concatenate([seed, cal_mean])
        mask = np.ones(m, dtype=bool)
        theta, info, c = _refine(anchors, ranges_m, sigma_m, theta0, cal_mean, cal_std,
                                 prior_xy, prior_info, opt.huber_k, mask, terrain=terrain)
        d = _distances(theta[:2], anchors, terrain)
        u = (ranges_m - ((1.0 + theta[2]) * d + theta[3])) / sigma_m
        mask = np.abs(u) <= opt.outlier_sigma
        if mask.sum() >= 3:
            theta, info, c_in = _refine(anchors, ranges_m, sigma_m, theta, cal_mean, cal_std,
                                        prior_xy, prior_info, opt.huber_k, mask,
                                        terrain=terrain)
            # rank candidates on all ranges so that dropping outliers cannot favour one
            d = _distances(theta[:2], anchors, terrain)
            u = (ranges_m - ((1.0 + theta[2]) * d + theta[3])) / sigma_m
            c = float(np.sum(_huber_cost(u, opt.huber_k)))
        results.append((c, theta, info, mask))
    results.sort(key=lambda r: r[0])
    c1, theta, info, mask = results[0]
    mirror_cost, mirror = math.inf, np.full(2, np.nan)
    for c2, theta2, _, _ in results[1:]:
        if np.linalg.norm(theta2[:2] - theta[:2]) > 0.5 * separation:
            mirror_cost, mirror = c2, theta2[:2].copy()
    d = _distances(theta[:2], anchors[mask], terrain)
    r = (ranges_m[mask] - ((1.0 + theta[2]) * d + theta[3])) / sigma_m[mask]
    dof = max(int(mask.sum()) - 4, 1)
    chi2 = float(np.sum(r**2) / dof)
    cov = np.linalg.inv(info) * max(chi2, 1.0)
    return MultilaterationFit(
        position_m=theta[:2].copy(),
        covariance_m2=cov[:2, :2].copy(),
        calibration=theta[2:].copy(),
        inliers=mask,
        cost=c1,
        mirror_cost=mirror_cost,
        mirror_m=mirror,
        reduced_chi2=chi2,
    )


def multilaterate_3d(
    anchors: FloatArray, anchor_z: FloatArray, ranges_m: FloatArray, sigma_m: FloatArray,
    calibration_mean: FloatArray | None = None, calibration_std: FloatArray | None = None,
    options: InitOptions | None = None, iterations: int = 25,
) -> tuple[MultilaterationFit, FloatArray, FloatArray] | None:
    """Robust 3-D position of one node from ranges to points of known height.

    The node's height starts at the median anchor height ``z0``; :func:`multilaterate` fits
    ``x, y`` to the ranges projected on the horizontal at ``z0`` (``sqrt(r^2 - (z_a -
    z0)^2)``), which finds the basin and the mirror; then iteratively reweighted
    Gauss-Newton (Huber) over ``(x, y, z, e, b)`` with the 3-D ranges
    (:func:`phalanx.models.ranging.member_range_jacobian`), the calibration prior and a
    prior ``N(z0, sigma_height_prior_m^2)`` on the height.

    Parameters: ``anchors`` (M, 2) and ``anchor_z`` (M,) the anchors' antenna positions,
    the rest as :func:`multilaterate`. Returns the horizontal fit, the 3-D position (3,)
    and its covariance (3, 3) (scaled by the reduced chi-square when above 1), or ``None``
    when the horizontal fit fails.
    """
    opt = options or InitOptions()
    z0 = float(np.median(anchor_z))
    flat_ranges = np.sqrt(np.maximum(ranges_m**2 - (anchor_z - z0) ** 2, 1e-6))
    fit = multilaterate(anchors, flat_ranges, sigma_m, calibration_mean, calibration_std,
                        options=opt)
    if fit is None:
        return None
    cal_mean = np.zeros(2) if calibration_mean is None else np.asarray(calibration_mean, float)
    cal_std = (np.array([opt.sigma_range_scale, opt.sigma_range_bias_m])
               if calibration_std is None
               else np.maximum(np.asarray(calibration_std, float), 1e-6))
    prior_mean = np.r_[z0, cal_mean]
    prior_info = 1.0 / np.r_[opt.sigma_height_prior_m, cal_std] ** 2
    theta = np.r_[fit.position_m, z0, fit.calibration]  # x, y, z, e, b
    a, az, zz, ss = (anchors[fit.inliers], anchor_z[fit.inliers], ranges_m[fit.inliers],
                     sigma_m[fit.inliers])
    info = np.eye(5)
    for _ in range(iterations):
        d, jxy, jz, _, _ = member_range_jacobian(
            np.broadcast_to(theta[:2], a.shape), np.full(az.shape, theta[2]), a, az)
        d = np.maximum(d, 1e-6)
        pred = (1.0 + theta[3]) * d + theta[4]
        jac = np.column_stack([(1.0 + theta[3]) * jxy, (1.0 + theta[3]) * jz, d,
                               np.ones_like(d)])
        info, grad = _huber_normal_equations(jac, zz - pred, ss, opt.huber_k)
        info[2:, 2:] += np.diag(prior_info)
        grad[2:] += prior_info * (prior_mean - theta[2:])
        step = np.linalg.solve(info + 1e-9 * np.eye(5), grad)
        theta = theta + step
        if np.linalg.norm(step[:3]) < 1e-4:
            break
    d = member_range_jacobian(np.broadcast_to(theta[:2], a.shape),
                              np.full(az.shape, theta[2]), a, az)[0]
    r = (zz - ((1.0 + theta[3]) * d + theta[4])) / ss
    chi2 = float(np.sum(r**2) / max(int(fit.inliers.sum()) - 5, 1))
    cov = np.linalg.inv(info)[:3, :3] * max(chi2, 1.0)
    return fit, theta[:3].copy(), 0.5 * (cov + cov.T)


@dataclass(frozen=True)
class PathFit:
    """Result of :func:`fit_with_path`.

    Attributes
    ----------
    node_xy : (N, 2) node positions; ``node_cov`` (N, 2, 2) their marginal covariances
        (Gauss-Newton, scaled by the reduced chi-square when above 1).
    calibration : (2,) range scale error and bias ``(e, b)``.
    path : (6,) the path correction ``(dx, dy, dtheta, d_rate, d_turn, d_scale)`` (m, m,
        rad, rad/s, turn-scale and odometry-scale fractions) of :func:`corrected_path`.
    reduced_chi2 : weighted inlier residual sum over degrees of freedom.
    """

    node_xy: FloatArray
    node_cov: FloatArray
    calibration: FloatArray
    path: FloatArray
    reduced_chi2: float


def corrected_path(path_xy: FloatArray, tau_s: FloatArray, turned_rad: FloatArray,
                   correction: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A dead-reckoned path ``path_xy`` (P, 2) bent by odometry parameter errors, and its
    Jacobian.

    Point ``i`` becomes ``c_i = p_0 + (dx, dy) + (1 + d_scale) sum_{j<i} R(phi_j) (p_{j+1} -
    p_j)`` with ``phi_j = dtheta + d_rate tau_j + d_turn turned_j`` (``tau_s`` (P,) seconds
    and ``turned_rad`` (P,) odometry turn since the first point): each stretch turned by
    the heading error at its start, as the motion model moves along the heading a step
    starts with (:func:`phalanx.models.motion.integrate_poses`). A start pose error
    ``(dx, dy, dtheta)``, a turn-rate bias error ``d_rate``, a turn-scale error ``d_turn``
    and an odometry-scale error ``d_scale`` move a dead-reckoned path this way (to first
    order in the scale errors).

    Returns ``c`` (P, 2) and ``dc / d correction`` (P, 2, 6).
    """
    dx, dy, dtheta, d_rate, d_turn, d_scale = correction
    phi = dtheta + d_rate * tau_s[:-1] + d_turn * turned_rad[:-1]
    delta = np.diff(path_xy, axis=0)
    c, s = np.cos(phi), np.sin(phi)
    rotated = np.column_stack([c * delta[:, 0] - s * delta[:, 1],
                               s * delta[:, 0] + c * delta[:, 1]])
    normal = (1.0 + d_scale) * np.column_stack([-rotated[:, 1], rotated[:, 0]])
    zero = np.zeros((1, 2))

    def running(steps: FloatArray) -> FloatArray:
        """(P, 2) sums of ``steps`` (P-1, 2) before each point."""
        return np.vstack([zero, np.cumsum(steps, axis=0)])

    out = path_xy[0] + np.array([dx, dy]) + running((1.0 + d_scale) * rotated)
    jac = np.zeros((path_xy.shape[0], 2, 6))
    jac[:, 0, 0] = jac[:, 1, 1] = 1.0
    jac[:, :, 2] = running(normal)
    jac[:, :, 3] = running(normal * tau_s[:-1, None])
    jac[:, :, 4] = running(normal * turned_rad[:-1, None])
    jac[:, :, 5] = running(rotated)
    return out, jac


def _path_fit_residuals(theta: FloatArray, n_nodes: int, path_xy: FloatArray,
                        tau_s: FloatArray, turned_rad: FloatArray, node: IntArray,
                        on_path: IntArray) -> tuple[FloatArray, FloatArray]:
    """Predicted ranges (M,) of :func:`fit_with_path` at ``theta`` = ``(nodes (2N), e, b,
    correction (6))`` and their Jacobian (M, 2N + 8)."""
    cal = theta[2 * n_nodes: 2 * n_nodes + 2]
    path, path_jac = corrected_path(path_xy, tau_s, turned_rad, theta[2 * n_nodes + 2:])
    diff = theta[: 2 * n_nodes].reshape(n_nodes, 2)[node] - path[on_path]
    d = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
    unit = (1.0 + cal[0]) * diff / d[:, None]
    jac = np.zeros((node.shape[0], theta.shape[0]))
    rows = np.arange(node.shape[0])
    jac[rows, 2 * node] = unit[:, 0]
    jac[rows, 2 * node + 1] = unit[:, 1]
    jac[:, 2 * n_nodes] = d
    jac[:, 2 * n_nodes + 1] = 1.0
    jac[:, 2 * n_nodes + 2:] = -np.einsum("mi,mij->mj", unit, path_jac[on_path])
    return (1.0 + cal[0]) * d + cal[1], jac


def fit_with_path(
    node_xy0: FloatArray, node: IntArray, on_path: IntArray, ranges_m: FloatArray,
    sigma_m: FloatArray, path_xy: FloatArray, tau_s: FloatArray, turned_rad: FloatArray,
    prior_std: FloatArray, calibration_mean: FloatArray, huber_k: float,
    iterations: int = 30,
) -> PathFit | None:
    """Nodes fitted jointly with the odometry errors of the dead-reckoned path their
    ranges were measured from (:func:`corrected_path`).

    :func:`multilaterate` takes the rover's estimates as exact anchors; before the first
    node is placed they are dead reckoning, whose heading drifts with the turn-rate bias
    and turn-scale error of the odometry, and a fit against a bent path lands metres off.
    Here the bend is estimated with the nodes: iteratively reweighted Gauss-Newton (Huber
    weights on the ranges) over every node's position, the range scale error and bias
    ``(e, b)`` and the path correction, with zero-mean Gaussian priors on the correction
    and around ``calibration_mean`` on ``(e, b)``.

    Parameters
    ----------
    node_xy0 : (N, 2) starting positions (the nodes' own fits).
    node : (M,) which node each range goes to; ``on_path`` (M,) the index into
        ``path_xy`` of the rover position it was measured from.
    ranges_m, sigma_m : (M,) ranges and their stds.
    path_xy, tau_s, turned_rad : (P, 2), (P,), (P,) the dead-reckoned path in time order,
        seconds and odometry turn (rad) since its first point.
    prior_std : (8,) prior stds of ``(e, b, dx, dy, dtheta, d_rate, d_turn, d_scale)``; a
        zero std fixes that term at its prior mean.
    calibration_mean : (2,) prior mean of ``(e, b)``.

    Returns
    -------
    PathFit, or ``None`` when the system is singular or the fit not finite.
    """
    n = node_xy0.shape[0]
    free = np.r_[np.ones(2 * n, dtype=bool), prior_std > 0.0]
    prior_mean = np.r_[calibration_mean, np.zeros(6)]
    prior_info = 1.0 / np.where(prior_std > 0.0, prior_std, 1.0) ** 2
    theta = np.r_[node_xy0.ravel(), prior_mean]
    args = (n, path_xy, tau_s, turned_rad, node, on_path)
    sub = np.ix_(free, free)

    def normal_equations(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        pred, jac = _path_fit_residuals(theta, *args)
        info, grad = _huber_normal_equations(jac, ranges_m - pred, sigma_m, huber_k)
        info[2 * n:, 2 * n:] += np.diag(prior_info)
        grad[2 * n:] += prior_info * (prior_mean - theta[2 * n:])
        return info, grad, pred

    for _ in range(iterations):
        info, grad, _ = normal_equations(theta)
        try:
            step = np.linalg.solve(info[sub] + 1e-9 * np.eye(int(free.sum())), grad[free])
        except np.linalg.LinAlgError:
            return None
        theta[free] += step
        if np.linalg.norm(step[: 2 * n]) < 1e-4:
            break
    if not np.isfinite(theta).all():
        return None
    info, _, pred = normal_equations(theta)
    r = (ranges_m - pred) / sigma_m
    chi2 = float(np.sum(r**2) / max(r.shape[0] - int(free.sum()), 1))
    try:
        cov = np.zeros_like(info)
        cov[sub] = np.linalg.inv(info[sub]) * max(chi2, 1.0)
    except np.linalg.LinAlgError:
        return None
    node_cov = np.array([cov[2 * i: 2 * i + 2, 2 * i: 2 * i + 2] for i in range(n)])
    return PathFit(node_xy=theta[: 2 * n].reshape(n, 2).copy(),
                   node_cov=0.5 * (node_cov + np.swapaxes(node_cov, 1, 2)),
                   calibration=theta[2 * n: 2 * n + 2].copy(),
                   path=theta[2 * n + 2:].copy(), reduced_chi2=chi2)

@dataclass
class _Buffer:
    """Ranges to one pending node: anchor positions, anchor covariances, ranges, times."""

    anchors: list[FloatArray] = field(default_factory=list)
    anchor_cov: list[FloatArray] = field(default_factory=list)
    ranges: list[float] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    since_try: int = 0
    heights: list[float] = field(default_factory=list)
    """The anchors' antenna heights (3-D recordings; 0 otherwise)."""

    def add(self, xy: FloatArray, cov: FloatArray, z: float, t: float, cap: int,
            height: float = 0.0) -> None:
        self.anchors.append(xy)
        self.anchor_cov.append(cov)
        self.ranges.append(z)
        self.times.append(t)
        self.heights.append(height)
        self.since_try += 1
        if len(self.ranges) > cap:
            del self.anchors[0], self.anchor_cov[0], self.ranges[0], self.times[0]
            del self.heights[0]


def anchor_spread_m(anchors: FloatArray) -> float:
    """Smaller principal standard deviation (m) of anchor positions (M, 2)."""
    if anchors.shape[0] < 2:
        return 0.0
    vals = np.linalg.eigvalsh(np.cov(anchors.T))
    return float(math.sqrt(max(vals[0], 0.0)))


def largest_std_m(cov: FloatArray) -> float:
    """Std (m) along the largest axis of a position covariance's horizontal block
    (``cov`` (2, 2) or (3, 3)): how well a fit places a node."""
    return math.sqrt(max(np.linalg.eigvalsh(cov[:2, :2])[-1], 0.0))


@dataclass
class _DeadReckoning:
    """The rover's dead-reckoned path since the start (the motion model from the start
    pose, no range), kept for :func:`fit_with_path`: at each time a range to a node
    without a prior arrived, the position, the odometry turn since the start and the
    position variance of the odometry noise that the path correction does not explain
    (its random walks and white noise, without a turn-rate bias or a scale error), and
    every such range."""

    pose: FloatArray
    cov: FloatArray
    turned_rad: float = 0.0
    points: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    """``(t_s, x_m, y_m, turned_rad, variance_m2)`` per time."""
    ranges: list[tuple[int, int, float]] = field(default_factory=list)
    """``(point, node, range_m)``."""

    def step(self, event: Odometry, setup: Any) -> None:
        """Move by one odometry record (its variances from the setup's noise model)."""
        var_v, var_w = setup.input_variances(event.speed_mps, event.turn_rate_radps,
                                             event.dt_s, setup.sigma_gyro_bias_radps > 0.0)
        jac_f, jac_g = motion_jacobians(self.pose, event.speed_mps, event.dt_s)
        self.cov = (jac_f @ self.cov @ jac_f.T
                    + jac_g @ np.diag([float(var_v), float(var_w)]) @ jac_g.T)
        self.pose = motion_step(self.pose, event.speed_mps, event.turn_rate_radps,
                                event.dt_s)
        self.turned_rad += event.dt_s * event.turn_rate_radps

    def record(self, t_s: float, node: int, range_m: float) -> None:
        if not self.points or self.points[-1][0] != t_s:
            self.points.append((t_s, float(self.pose[0]), float(self.pose[1]),
                                self.turned_rad, 0.5 * float(np.trace(self.cov[:2, :2]))))
        self.ranges.append((len(self.points) - 1, node, range_m))


class DelayedInitialization(Estimator):
    """Wrap ``inner`` so that nodes with no prior are initialised from their ranges.

    Parameters
    ----------
    inner : the estimator that does the work (any registered estimator).
    options : :class:`InitOptions` fields as a mapping.
    """

    name: ClassVar[str] = "init"
    summary: ClassVar[str] = "robust multilateration of unknown nodes, then any estimator"
    options_model: ClassVar[type[StrictModel]] = InitOptions
    supports_3d: ClassVar[bool] = True  # on terrain: the fit's 3-D ranges (multilaterate)

    def __init__(self, inner: Estimator, options: dict[str, Any] | None = None) -> None:
        self._fit_3d = inner.setup.heights is not None and inner.setup.terrain is None
        if self._fit_3d and getattr(inner.options, "node_height", "map") != "state":
            raise ConfigError(
                "nodes without a prior in a 3-D recording (known heights, no terrain): their "
                "heights are unknown; estimate them with the option node_height = 'state' "
                "(ekf, ekf_fej, ekf_thesis, isam2, ukf)")
        if not inner.online_estimate:
            raise ConfigError(
                f"estimator '{inner.name}' cannot place nodes without a prior (blind drops, "
                "unknown beacons): an offline smoother has no rover estimate before the end "
                "to place them from; use an online estimator (ekf, ukf, isam2, rbpf, mhekf)")
        super().__init__(inner.setup, options or {})
        self.inner = inner
        self._history: list[Any] = []
        self._replaying = False
        self._replay_priors: dict[int, NodePrior] = {}
        self._holds: dict[int, float] = {}
        setup = inner.setup
        self._dead_reckoning = (
            _DeadReckoning(np.array(setup.initial_pose, dtype=float),
                           np.array(setup.initial_cov, dtype=float))
            if (self.options.fit_path and self.options.replay
                and np.shape(setup.initial_pose) == (3,)
                and setup.terrain is None and setup.heights is None) else None)
        """Flat, one rover: the path the placed nodes are refitted with (``fit_path``)."""
        self._refit_ranges = 0
        """Ranges to placed nodes at the last :meth:`_refit_placed`; now:"""
        self._ranges_to_placed = 0
        self._track: dict[int, _Buffer] = {}
        self.n_replays = 0
        self.pending: dict[int, _Buffer] = {}
        self.initialized_at: dict[int, float] = {}
        self.init_fits: dict[int, MultilaterationFit] = {}
        self._t = 0.0
        self._sigma_range = 0.3  # replaced by the first range group's claimed sigma
        self._init_used = 0
        self._init_rejected = 0
        self._dropped = 0

    # --- helpers ----------------------------------------------------------------------
    def _calibration_prior(self) -> tuple[FloatArray, FloatArray]:
        opt = self.options
        try:
            ex = self.inner.extras()
        except Exception:  # noqa: BLE001 - a batch smoother has no extras before finalize
            ex = {}
        if "range_scale_error" in ex and "range_bias_m" in ex:
            mean = np.array([ex["range_scale_error"], ex["range_bias_m"]])
            std = np.array([
                max(ex.get("range_scale_error_std", opt.sigma_range_scale), 1e-4),
                max(ex.get("range_bias_std_m", opt.sigma_range_bias_m), 1e-3),
            ])
            return mean, std
        return np.zeros(2), np.array([opt.sigma_range_scale, opt.sigma_range_bias_m])

    def _known(self, member: int) -> tuple[FloatArray, FloatArray] | None:
        """Estimate (2,) and covariance (2, 2) of an initialised member (any rover of a
        team: its own current estimate), else None."""
        if member < 0:
            pose, cov = self.rover_estimate(member_rover(member))
            return np.array(pose[:2]), np.array(cov[:2, :2])
        if member in self.pending:
            return None
        snap = self.inner.estimate()
        try:
            i = snap.node_ids.index(member)
        except ValueError:
            return None
        return snap.node_xy[i].copy(), snap.node_cov(i)

    def _known_height(self, member: int) -> float:
        """The antenna height of an initialised member for a 3-D fit: the rover's known
        height at the current step, a node's estimated one (0 when not fitting in 3-D)."""
        if not self._fit_3d:
            return 0.0
        if member < 0:
            return float(self.setup.heights.of(  # type: ignore[union-attr]
                np.array([member]), np.array([self.inner.steps_seen]))[0])
        snap = self.inner.estimate()
        i = snap.node_ids.index(member)
        return 0.0 if snap.node_z_m is None else float(snap.node_z_m[i])

    def _fit_pending(self, node: int) -> bool:
        """Fit pending ``node`` from its buffer; on acceptance register it (its replay prior,
        or its prior handed to the wrapped estimator without replay) and return True."""
        buf = self.pending[node]
        opt = self.options
        if len(buf.ranges) < opt.min_ranges or buf.since_try < opt.retry_every:
            return False
        buf.since_try = 0
        anchors = np.array(buf.anchors)
        if anchor_spread_m(anchors) < opt.min_spread_m:
            return False
        covs = np.array(buf.anchor_cov)
        z = np.array(buf.ranges)
        sigma_r = self._sigma_range
        sigma = np.sqrt(sigma_r**2 + 0.5 * np.trace(covs, axis1=1, axis2=2))
        cal_mean, cal_std = self._calibration_prior()
        position, fit_cov = None, None
        if self._fit_3d:
            fit3 = multilaterate_3d(anchors, np.array(buf.heights), z, sigma, cal_mean,
                                    cal_std, opt)
            fit = None if fit3 is None else fit3[0]
            if fit3 is not None:
                position, fit_cov = fit3[1], fit3[2]
        else:
            fit = multilaterate(anchors, z, sigma, cal_mean, cal_std, options=opt,
                                terrain=self.setup.terrain)
        if fit is None or fit.inliers.sum() < 0.6 * opt.min_ranges:
            return False
        if fit.ambiguous_margin < opt.flip_margin:
            return False
        if position is None or fit_cov is None:
            position, fit_cov = fit.position_m.copy(), fit.covariance_m2
        std = largest_std_m(fit_cov)
        if std > opt.max_std_m:
            return False
        dim = position.shape[0]
        anchor_cov = np.zeros((dim, dim))
        anchor_cov[:2, :2] = covs[fit.inliers].mean(axis=0)
        cov = (fit_cov + anchor_cov) * opt.covariance_inflation
        cov = 0.5 * (cov + cov.T)
        del self.pending[node]
        self.initialized_at[node] = self._t
        self.init_fits[node] = fit
        if opt.replay:
            weak = cov + opt.replay_prior_std_m**2 * np.eye(dim)
            self._replay_priors[node] = NodePrior(self._t, node, position, weak)
            self._holds[node] = std  # the hold's release: the fit's own std
        else:
            self.inner.add_node_prior(NodePrior(self._t, node, position, cov))
            self._init_used += int(fit.inliers.sum())
            self._init_rejected += int((~fit.inliers).sum())
        return True

    def _try_initialize(self, node: int) -> None:
        """Fit ``node``; once it is placed, every other pending node that its own buffer
        places too joins it, from the same estimates, before the one replay. A replay with
        the first node alone would re-buffer the others against rover estimates that one
        range-only node and the still unknown odometry parameters determine poorly
        (docs/datasets.md, "Nodes placed together")."""
        if not self._fit_pending(node):
            return
        placed = [node]
        if self.options.replay:
            for other in list(self.pending):
                self.pending[other].since_try = self.options.retry_every
                if self._fit_pending(other):
                    placed.append(other)
            self._refit_placed(force=True)
            self._replay(placed)

    def _refit_placed(self, force: bool) -> bool:
        """Refit every node placed from a fit jointly with the dead-reckoned path
        (:func:`fit_with_path`) from all their ranges so far; the fit becomes their replay
        priors' means and their holds' release stds. Without ``force`` (a refit as ranges
        grow), only when some node moved by more than its std (largest axis). The holds
        keep their release stds (the nodes' own fits: the joint fit's std leaves out the
        heading random walk, which the wrapped estimator's std of the node includes, and a
        hold released only below it would never end). Returns whether the priors
        changed."""
        dr = self._dead_reckoning
        placed = [n for n in self._replay_priors if n not in self.pending]
        if dr is None or not placed:
            return False
        rows = [r for r in dr.ranges if r[1] in self._replay_priors and r[1] not in self.pending]
        self._refit_ranges = self._ranges_to_placed = len(rows)
        if not rows:
            return False
        on_path = np.array([r[0] for r in rows])
        node = np.array([placed.index(r[1]) for r in rows])
        z = np.array([r[2] for r in rows])
        points = np.array(dr.points)
        setup, opt = self.setup, self.options
        cov0 = np.asarray(setup.initial_cov, dtype=float)
        prior_std = np.sqrt(np.maximum(np.r_[
            opt.sigma_range_scale**2, opt.sigma_range_bias_m**2, cov0[0, 0], cov0[1, 1],
            cov0[2, 2], setup.sigma_gyro_bias_radps**2, setup.sigma_turn_scale**2,
            setup.sigma_odometry_scale**2 if setup.odometry_scale == "state" else 0.0],
            0.0))
        start = np.array([self._replay_priors[n].position_m for n in placed])
        fit = fit_with_path(
            start, node, on_path, z, np.sqrt(self._sigma_range**2 + points[on_path, 4]),
            points[:, 1:3], points[:, 0] - points[0, 0], points[:, 3] - points[0, 3],
            prior_std, np.zeros(2), opt.huber_k)
        if fit is None:
            return False
        stds = [largest_std_m(c) for c in fit.node_cov]
        moved = [float(np.linalg.norm(fit.node_xy[i] - start[i])) for i in range(len(placed))]
        if not force and all(m <= s for m, s in zip(moved, stds, strict=True)):
            return False
        for i, n in enumerate(placed):
            old = self._replay_priors[n]
            self._replay_priors[n] = NodePrior(old.t_s, n, fit.node_xy[i].copy(),
                                               old.covariance_m2)
        return True

    def _fresh_inner(self) -> Estimator:
        """A new wrapped estimator built as the first was: its setup with the options it
        runs with, so that options given to its constructor directly (not through
        ``setup.options``) survive the replay."""
        inner = self.inner
        given = inner.options.model_dump(exclude_unset=True)
        if given == dict(inner.setup.options):
            return type(inner)(inner.setup)
        return type(inner)(replace(inner.setup, options=given))

    def _replay_once(self) -> None:
        self.inner = self._fresh_inner()
        for node in self.pending:
            self.pending[node] = _Buffer()
        self._dropped = 0
        self._replaying = True
        try:
            for event in self._history:
                self._dispatch(event)
        finally:
            self._replaying = False
        self.n_replays += 1

    def _replay(self, nodes: list[int]) -> None:
        """Rebuild the inner estimator and feed the whole history again (see module doc).

        Pass ``p < replay_passes`` also records the replayed rover estimate at each range to
        the just placed ``nodes`` and refits each from those (better) anchors; the refit
        becomes the weak prior of the next pass.
        """
        opt = self.options
        for p in range(opt.replay_passes if nodes else 1):
            last = p == opt.replay_passes - 1
            self._track = {} if last else {node: _Buffer() for node in nodes}
            self._replay_once()
            if last:
                break
            moved = [self._refit_tracked(node) for node in nodes]
            if None in moved:
                break
            if all(m < 0.05 for m in moved):
                self._track = {}
                self._replay_once()
                break
        self._track = {}
        for other in list(self.pending):
            if other in self.pending:
                self.pending[other].since_try = opt.retry_every
                self._try_initialize(other)

    def _refit_tracked(self, node: int) -> float | None:
        """Refit ``node`` from the replayed rover estimates of its ranges; the refit becomes
        its weak replay prior. Returns how far (m) it moved (``None``: too few ranges)."""
        opt = self.options
        buf = self._track.pop(node)
        if len(buf.ranges) < 3 or self._fit_3d:  # the refit is horizontal
            return None
        anchors = np.array(buf.anchors)
        covs = np.array(buf.anchor_cov)
        sigma = np.sqrt(self._sigma_range**2 + 0.5 * np.trace(covs, axis1=1, axis2=2))
        cal_mean, cal_std = self._calibration_prior()
        old = self._replay_priors[node]
        fit = multilaterate(anchors, np.array(buf.ranges), sigma, cal_mean, cal_std,
                            old.position_m, old.covariance_m2, opt,
                            terrain=self.setup.terrain)
        if fit is None:
            return None
        weak = opt.replay_prior_std_m**2 * np.eye(2)
        cov = fit.covariance_m2 * opt.covariance_inflation + weak
        self._replay_priors[node] = NodePrior(old.t_s, node, fit.position_m.copy(), cov)
        self._holds[node] = largest_std_m(fit.covariance_m2)
        self.init_fits[node] = fit
        return float(np.linalg.norm(fit.position_m - old.position_m))

    # --- handlers ---------------------------------------------------------------------
    def predict(self, event: Odometry) -> None:
        self._t = event.t_s
        if self._dead_reckoning is not None and not self._replaying:
            if event.rover != 0:
                self._dead_reckoning = None  # a team: no one path to correct
            else:
                self._dead_reckoning.step(event, self.setup)
        self.inner.process(event)  # predicts and counts the step (3-D: the rover's height)

    def add_launched_node(self, event: NodeLaunched) -> None:
        self.inner.add_launched_node(event)

    def add_node_prior(self, event: NodePrior) -> None:
        if event.position_m is None or event.covariance_m2 is None:
            if event.node in self._replay_priors:
                prior = self._replay_priors[event.node]
                self.inner.add_node_prior(prior)
                if self.options.hold_linearization and event.node in self._holds:
                    self.inner.hold_linearization(event.node, prior.position_m,
                                                  self._holds[event.node])
            else:
                self.pending[event.node] = _Buffer()
        else:
            self.inner.add_node_prior(event)

    def _dispatch(self, event: Any) -> None:
        Estimator.process(self, event)

    def process(self, event: Any) -> None:
        """Dispatch one event, keeping it for replays."""
        if self.options.replay:
            self._history.append(event)
        self._dispatch(event)

    def rover_estimate(self, rover: int = 0) -> tuple[FloatArray, FloatArray]:
        if rover == 0:
            return self.inner.rover_estimate()
        poses, covs = self.inner.team_estimate()
        return poses[rover], covs[rover]

    def team_estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.inner.team_estimate()

    def check_team(self, stream: EventStream) -> None:
        """A team is the wrapped estimator's to accept: every rover's ranges place a node."""
        self.inner.check_team(stream)

    def _record_tracked(self, event: RangesEvent) -> None:
        """During a refit pass: the current estimate of the other end of each range to a
        tracked node, taken before the range is applied."""
        for i, other in enumerate(np.asarray(event.others).tolist()):
            for node, known in ((event.member, other), (other, event.member)):
                if node in self._track and known not in self.pending:
                    ref = self._known(known)
                    if ref is not None:
                        self._track[node].add(ref[0], ref[1], float(event.range_m[i]),
                                              event.t_s, self.options.max_buffer,
                                              self._known_height(known))

    def update_ranges(self, event: RangesEvent) -> None:
        self._t = event.t_s
        self._sigma_range = event.sigma_m
        if self._track:
            self._record_tracked(event)
        recorded = self._record_dead_reckoned(event)
        self._apply_ranges(event)
        if (recorded and self._refit_ranges
                and self._ranges_to_placed >= self.options.refit_growth * self._refit_ranges
                and self._refit_placed(force=False)):
            self._replay([])

    def _apply_ranges(self, event: RangesEvent) -> None:
        """Buffer the ranges to pending nodes, hand the others to the wrapped estimator,
        and try to place the nodes whose buffers grew."""
        if not self.pending:
            self.inner.update_ranges(event)
            return
        member = event.member
        others = np.asarray(event.others)
        pass_through = np.ones(others.shape[0], dtype=bool)
        touched: list[int] = []
        member_pending = member in self.pending
        for i, other in enumerate(others.tolist()):
            other_pending = other in self.pending
            if not (member_pending or other_pending):
                continue
            pass_through[i] = False
            if member_pending and other_pending:
                self._dropped += 1
                continue
            node, known = (member, other) if member_pending else (other, member)
            ref = self._known(known)
            if ref is None:
                self._dropped += 1
                continue
            self.pending[node].add(ref[0], ref[1], float(event.range_m[i]), event.t_s,
                                   self.options.max_buffer, self._known_height(known))
            touched.append(node)
        if pass_through.any():
            self.inner.update_ranges(RangesEvent(
                event.t_s, member, others[pass_through],
                np.asarray(event.range_m)[pass_through], event.sigma_m,
            ))
        if self._replaying:
            return
        for node in dict.fromkeys(touched):
            if node in self.pending:
                self._try_initialize(node)

    def _record_dead_reckoned(self, event: RangesEvent) -> bool:
        """Keep the rover's ranges to nodes without a prior with its dead-reckoned
        position (not during a replay: the history is recorded once); whether any was."""
        dr = self._dead_reckoning
        if dr is None or self._replaying or event.member != ROVER:
            return False
        recorded = False
        for i, node in enumerate(np.asarray(event.others).tolist()):
            if node in self.pending or node in self._replay_priors:
                dr.record(event.t_s, node, float(event.range_m[i]))
                self._ranges_to_placed += int(node not in self.pending)
                recorded = True
        return recorded

    def anchorize(self, event: NodeAnchorized) -> None:
        if event.node in self.pending:
            # an external fix initialises the node outright
            del self.pending[event.node]
            cov = event.sigma_m**2 * np.eye(2)
            self.inner.add_node_prior(NodePrior(event.t_s, event.node, event.position_m, cov))
            self.initialized_at[event.node] = event.t_s
        self.inner.anchorize(event)

    def estimate(self) -> Estimate:
        return self.inner.estimate()

    def finalize(self) -> Estimate:
        return self.inner.finalize()

    def extras(self) -> dict[str, Any]:
        out = dict(self.inner.extras())
        out["initialized_at_s"] = dict(self.initialized_at)
        out["never_initialized"] = sorted(self.pending)
        out["init_ranges_used"] = self._init_used
        out["init_ranges_rejected"] = self._init_rejected
        out["ranges_dropped_uninitialized"] = self._dropped
        out["replays"] = self.n_replays
        return out

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Event by event through the wrapper; statistics merge the inner estimator's."""
        out = super().run(stream)
        inner = self.inner
        still_buffered = sum(len(b.ranges) for b in self.pending.values())
        return replace(
            out,
            nis=np.asarray(inner.stats.nis, dtype=float),
            nis_dof=np.asarray(inner.stats.dof, dtype=float),
            n_ranges_used=inner.stats.used + self._init_used,
            n_ranges_rejected=inner.stats.rejected + self._init_rejected + self._dropped
            + still_buffered,
            extras=self.extras(),
        )
