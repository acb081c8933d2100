"""Rao-Blackwellized particle filter (``rbpf``), two representations of the rover pose
(option ``pose``):

* ``"gaussian"`` (default, :class:`GaussianPoseRbpf`): particles over the modes of the
  range rings and launch arcs; given them, path and map are one Gaussian per particle (the
  EKF's state and kernels, on :class:`~phalanx.estimators.mhekf.MultiHypothesisEkf`'s
  bank), so the mixture's spread is carried by covariances, not by the particles alone:
  its map NEES is the EKF's where the EKF is consistent (docs/estimators.md).
* ``"sampled"`` (:class:`RaoBlackwellizedParticleFilter`, FastSLAM): particles over the
  rover path, Gaussian nodes per particle, and nodes of unknown position as a sum of
  Gaussians on the range ring; described below.

State (sampled paths). Each of ``particles`` particles carries a rover pose ``x, y,
heading``, its own odometry scale ``s`` (drawn from the prior ``N(1, sigma_s^2)`` when the
scale is a state; 1 with ``odometry_scale = "inflate"``), its own gyro bias with option
``gyro_bias_state``, and for every node a small Gaussian mixture (``modes`` means, 2x2
covariances and log weights; one mode for a node whose launch direction is known). Given the
particle's path the nodes are independent Gaussians (FastSLAM's factorisation), so a range
from the rover updates one node of one particle in O(1) (a 2-D scalar Kalman update) and
weighs the particle by its innovation likelihood.

Prediction samples the odometry noise per particle (the setup's input variances, as the
EKF's, and the bias random walk) and moves every particle with the unicycle model
(:func:`phalanx.models.motion.motion_step`, inlined in the compiled step; a test holds it to
the model). Launches place each
particle's node by the launch model (:func:`phalanx.models.deployment.landing_point` and
:func:`~phalanx.models.deployment.landing_jacobians`) from that particle's pose, so a node
moves with its particle's path, never the other way round.

Ambiguous nodes (:mod:`phalanx.estimators._gaussian_sum`): a node without a position prior
becomes a ring of modes around each particle's rover position, of the launch range
(``range_only`` blind drop) or of the first rover range to it (``unknown``; that range is
the initialisation), radial variance ``sigma^2``, tangential std ``dtheta R / 3``; a launch
whose azimuth std exceeds ``split_azimuth_deg`` becomes an arc of modes. Each range updates
every mode (an EKF update per mode) and reweights them by their likelihoods; modes below
``mode_prune_ratio`` of the best are dropped, and once the best holds ``collapse_weight`` of
the node's weight, or every mode left lies within ``mode_merge_chi2`` of the best, the
node becomes that single (moment-matched) Gaussian. Ranges to a node that has no ring
yet are refused and counted (``ranges_before_init``); nothing is silently ignored.

Node-node ranges: with both nodes single Gaussians, a joint update of both means with
``S = u^T (C_a + C_b) u + sigma^2`` (the cross-covariance it would create is dropped: the
price of O(1) per range, documented as slightly overconfident); with one multi-modal end,
that end's modes are updated against the other's mixture mean and covariance; with both
multi-modal the range is refused and counted.

Resampling: low-variance (systematic) resampling whenever the effective sample size
``1 / sum w^2`` falls below ``resample_ess * particles``; the resampled particles' odometry
scales get a small jitter (``scale_jitter``) so the scale does not collapse to one value
(regularised PF). Randomness: every odometry step draws one fixed block of standard normals
from the run's generator (speed, turn, jitter, bias walk per particle, and one whose normal
CDF is the resampling uniform), so the draws do not depend on when it resamples.

Speed: :meth:`RaoBlackwellizedParticleFilter.run` executes the steps between deployments,
anchorizations and ring initialisations in one compiled loop (the noise drawn in blocks of
steps: the same numbers as step by step), and the handlers of the event-by-event path call
the same kernels; a test holds the two to each other. With every node a single Gaussian a
range costs O(1) per particle (no mode bookkeeping; one logarithm per particle and range
group).

Likelihoods are capped per range (``lik_nu2_cap``, squared normalized innovation) so a
single outlier cannot wipe out the particles near the truth, and a range beyond the cap
does not move that mode (it is treated as clutter; it still counts as used).

Output: the weighted mean and covariance over particles of the rover pose (heading averaged
around the best particle's), the node mixture's mean and joint covariance (the spread of
the particles' node means plus their mode covariances). The NIS recorded is the
particle-weighted mean. ``extras`` per step (K+1,): ``particles``, ``ess`` (before
resampling), ``node_modes`` (weighted mean over particles of the total mode count), and
``resamples``, ``ranges_before_init``, ``never_initialized``, ``odometry_scale``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import numpy as np
from numba import njit
from pydantic import Field, model_validator

from phalanx.core.config import StrictModel
from phalanx.errors import ConfigError
from phalanx.estimators._gaussian_sum import ModeSet, arc_modes, normalize_log_weights, ring_modes
from phalanx.estimators.base import Estimate, Estimator, EstimatorOutput, EstimatorSetup
from phalanx.estimators.mhekf import MultiHypothesisEkf
from phalanx.events import ROVER, EventStream, NodeAnchorized, NodeLaunched, NodePrior, Odometry
from phalanx.events import Ranges as RangesEvent
from phalanx.models.deployment import landing_jacobians, landing_point
from phalanx.types import FloatArray

_MIN_RANGE_M = 1e-9
_NO_NODE = -2  # slot code of a member that is not (yet) in the map
_PENDING = -3  # slot code of a node waiting for its ring (its first rover range)
# why the compiled loop returned: the end, a step for Python, more noise, shrink the modes
_STOP_END, _STOP_PYTHON, _STOP_NOISE, _STOP_SHRINK = 0, 1, 2, 3
# a particle's pose row: x, y, heading, odometry scale, then the static parameters each
# particle samples (turn scale, range bias, range scale error; 1, 0, 0 when not estimated)
_COL_SCALE, _COL_TURN_SCALE, _COL_RANGE_BIAS, _COL_RANGE_SCALE = 3, 4, 5, 6
_POSE_COLUMNS = 7
_PARAMETER_COLUMNS = (_COL_TURN_SCALE, _COL_RANGE_BIAS, _COL_RANGE_SCALE)


class RbpfOptions(StrictModel):
    """Validated RBPF options (see the module doc). ``pose = "gaussian"`` (default): each
    particle a Kalman filter over rover and map (:class:`GaussianPoseRbpf`; ``gate_sigma``,
    ``huber_k``: the EKF's robust ranging in every particle); ``"sampled"``: FastSLAM's
    sampled path (:class:`RaoBlackwellizedParticleFilter`; refuses those two). ``gyro_bias_state``
    unset: a state in the Gaussian particles (as the EKF's), off in the sampled ones;
    ``max_ring_modes`` unset: 24 and 48. ``tukey_c``: the EKF's Tukey biweight, Gaussian
    particles only, as ``gate_sigma`` and ``huber_k``."""

    pose: Literal["gaussian", "sampled"] = "gaussian"
    particles: int = Field(100, ge=1, le=100_000)
    resample_ess: float = Field(0.5, gt=0.0, le=1.0)
    ring_spacing_m: float = Field(2.0, gt=0.0)
    max_ring_modes: int = Field(48, ge=1, le=1024)  # pose-dependent (_pose_defaults)
    split_azimuth_deg: float | None = Field(30.0, gt=0.0)
    mode_prune_ratio: float = Field(1e-3, gt=0.0, lt=1.0)
    collapse_weight: float = Field(0.999, gt=0.5, lt=1.0)
    mode_merge_chi2: float = Field(4.0, ge=0.0)
    lik_nu2_cap: float = Field(25.0, gt=0.0)
    scale_jitter: float = Field(1e-3, ge=0.0)
    gyro_bias_state: bool = False
    node_node: Literal["update", "weight"] = "update"
    calibrate_range: bool = False
    sigma_range_bias_m: float = Field(0.5, gt=0.0)
    sigma_range_scale: float = Field(0.01, gt=0.0)
    parameter_jitter: float = Field(0.02, ge=0.0)
    # the EKF's robust ranging (Gaussian particles only: each particle is that EKF)
    gate_sigma: float | None = Field(None, gt=0.0)
    huber_k: float | None = Field(None, gt=0.0)
    tukey_c: float | None = Field(None, gt=0.0)
    # the EKF's first-estimate Jacobians (Gaussian particles only); unset: on with a
    # terrain map, as mhekf's
    first_estimate_jacobians: bool | None = None
    # the EKF's node heights as states (Gaussian particles only)
    node_height: Literal["map", "state"] = "map"
    sigma_node_height_m: float = Field(0.2, gt=0.0)

    @model_validator(mode="before")
    @classmethod
    def _pose_defaults(cls, data: Any) -> Any:
        """Defaults that depend on ``pose``: the gyro bias (above), and the ring's modes:
        48 in every sampled particle, 24 for the Gaussian particles, where each mode is a
        share of the particles (about four each of the default 100, so that resampling
        does not drop a ring's true mode by chance; mhekf's 24)."""
        if not isinstance(data, dict):
            return data
        gaussian = data.get("pose", "gaussian") == "gaussian"
        return {"gyro_bias_state": gaussian, "max_ring_modes": 24 if gaussian else 48, **data}

    # the names the hypothesis bank (:class:`~phalanx.estimators.mhekf.MultiHypothesisEkf`)
    # reads, for the Gaussian particles
    @property
    def max_hypotheses(self) -> int:
        return self.particles

    @property
    def merge_chi2(self) -> float:
        return self.mode_merge_chi2

    @property
    def report(self) -> str:
        return "mixture"


# --- compiled per-range work over all particles ----------------------------------------------
# Every kernel indexes the full arrays (particle i, node slot j, mode m) rather than taking
# views: numba's array views cost more than the 2-D update itself.
@njit(cache=True)
def _mode_update(mu, cov, i, j, m, px, py, extra, z, var, nu2_cap, gain_r, bias_r,  # noqa: PLR0913
                 move=True):
    """Scalar range update of mode ``(i, j, m)`` (mean ``mu[i, j, m]``, covariance entries
    ``(xx, xy, yy)``) against a point with extra variance ``extra`` along the line of sight,
    for the calibrated range model ``z = gain_r d + bias_r``
    (:func:`phalanx.models.ranging.calibrated_range`, ``gain_r = 1 + e``; 1 and 0 without
    calibration); returns (nu2, S): the squared normalized innovation and its variance, or
    (nan, nan) when the two coincide (:func:`_loglik` makes the likelihood).
    ``move = False``: the mode stays."""
    dx = mu[i, j, m, 0] - px
    dy = mu[i, j, m, 1] - py
    d = math.sqrt(dx * dx + dy * dy)
    if d < _MIN_RANGE_M:
        return math.nan, math.nan
    ux = dx / d
    uy = dy / d
    cxx = cov[i, j, m, 0]
    cxy = cov[i, j, m, 1]
    cyy = cov[i, j, m, 2]
    p0 = gain_r * (cxx * ux + cxy * uy)
    p1 = gain_r * (cxy * ux + cyy * uy)
    s = gain_r * (ux * p0 + uy * p1) + gain_r * gain_r * extra + var
    nu = z - (gain_r * d + bias_r)
    inv = 1.0 / s
    nu2 = nu * nu * inv
    if not move or nu2 > nu2_cap:  # beyond the cap the range is an outlier: no update
        return nu2, s
    gain = nu * inv
    mu[i, j, m, 0] += p0 * gain
    mu[i, j, m, 1] += p1 * gain
    cov[i, j, m, 0] = cxx - p0 * p0 * inv
    cov[i, j, m, 1] = cxy - p0 * p1 * inv
    cov[i, j, m, 2] = cyy - p1 * p1 * inv
    return nu2, s


@njit(cache=True)
def _loglik(nu2, s, nu2_cap):
    """Gaussian log-likelihood of an innovation of variance ``s`` with squared normalized
    value ``nu2``, capped at ``nu2_cap`` (a single outlier cannot wipe out a particle)."""
    return -0.5 * (min(nu2, nu2_cap) + math.log(2.0 * math.pi * s))


@njit(cache=True)
def _active(mlogw, i, j):
    count = 0
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] > -math.inf:
            count += 1
    return count


@njit(cache=True)
def _first_active(mlogw, i, j):
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] > -math.inf:
            return m
    return -1


@njit(cache=True)
def _best_mode(mlogw, i, j):
    best = 0
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] > mlogw[i, j, best]:
            best = m
    return best


@njit(cache=True)
def _mixture_point(mu, cov, mlogw, i, j):
    """Mean (x, y) and covariance (xx, xy, yy) of particle ``i``'s mixture of node ``j``."""
    mx = 0.0
    my = 0.0
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] > -math.inf:
            w = math.exp(mlogw[i, j, m])
            mx += w * mu[i, j, m, 0]
            my += w * mu[i, j, m, 1]
    cxx = 0.0
    cxy = 0.0
    cyy = 0.0
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] > -math.inf:
            w = math.exp(mlogw[i, j, m])
            ex = mu[i, j, m, 0] - mx
            ey = mu[i, j, m, 1] - my
            cxx += w * (cov[i, j, m, 0] + ex * ex)
            cxy += w * (cov[i, j, m, 1] + ex * ey)
            cyy += w * (cov[i, j, m, 2] + ey * ey)
    return mx, my, cxx, cxy, cyy


@njit(cache=True)
def _update_modes(mu, cov, mlogw, i, j, px, py, extra, z, var, nu2_cap, gain_r, bias_r,  # noqa: PLR0913
                  move=True):
    """Update every active mode of node ``j`` of particle ``i`` and reweight them; returns
    the node's log-likelihood and the weighted nu2 (nan when no mode could be updated)."""
    n_modes = mlogw.shape[2]
    best = -math.inf
    nu2_sum = 0.0
    ok = False
    for m in range(n_modes):
        if mlogw[i, j, m] == -math.inf:
            continue
        nu2, s = _mode_update(mu, cov, i, j, m, px, py, extra, z, var, nu2_cap, gain_r, bias_r,
                              move)
        if math.isnan(s):
            continue
        ok = True
        nu2_sum += math.exp(mlogw[i, j, m]) * nu2
        mlogw[i, j, m] += _loglik(nu2, s, nu2_cap)
        best = max(best, mlogw[i, j, m])
    if not ok:
        return math.nan, math.nan
    total = 0.0
    for m in range(n_modes):
        if mlogw[i, j, m] > -math.inf:
            total += math.exp(mlogw[i, j, m] - best)
    log_total = best + math.log(total)
    for m in range(n_modes):
        if mlogw[i, j, m] > -math.inf:
            mlogw[i, j, m] -= log_total
    return log_total, nu2_sum


@njit(cache=True)
def _collapse(mu, cov, mlogw, i, j, mx, my, cxx, cxy, cyy):  # noqa: PLR0913
    """Node ``j`` of particle ``i`` becomes the single Gaussian given, in mode slot 0."""
    for m in range(mlogw.shape[2]):
        mlogw[i, j, m] = -math.inf
    mlogw[i, j, 0] = 0.0
    mu[i, j, 0, 0] = mx
    mu[i, j, 0, 1] = my
    cov[i, j, 0, 0] = cxx
    cov[i, j, 0, 1] = cxy
    cov[i, j, 0, 2] = cyy


@njit(cache=True)
def _prune_modes(mu, cov, mlogw, i, j, log_prune, log_collapse, merge_chi2):  # noqa: PLR0913
    """Drop weak modes; collapse to the best one when it has won, or to the moment-matched
    mixture when every mode left lies within ``merge_chi2`` (squared Mahalanobis distance in
    the best mode's covariance) of the best: the ring has resolved to one place."""
    if mlogw.shape[2] == 1 or _active(mlogw, i, j) <= 1:
        return
    best = _best_mode(mlogw, i, j)
    top = mlogw[i, j, best]
    if top >= log_collapse:
        _collapse(mu, cov, mlogw, i, j, mu[i, j, best, 0], mu[i, j, best, 1],
                  cov[i, j, best, 0], cov[i, j, best, 1], cov[i, j, best, 2])
        return
    total = 0.0
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] - top < log_prune:
            mlogw[i, j, m] = -math.inf
        elif mlogw[i, j, m] > -math.inf:
            total += math.exp(mlogw[i, j, m])
    log_total = math.log(total)
    cxx = cov[i, j, best, 0]
    cxy = cov[i, j, best, 1]
    cyy = cov[i, j, best, 2]
    det = max(cxx * cyy - cxy * cxy, 1e-300)
    far = False
    for m in range(mlogw.shape[2]):
        if mlogw[i, j, m] > -math.inf:
            mlogw[i, j, m] -= log_total
            ex = mu[i, j, m, 0] - mu[i, j, best, 0]
            ey = mu[i, j, m, 1] - mu[i, j, best, 1]
            far |= (cyy * ex * ex - 2.0 * cxy * ex * ey + cxx * ey * ey) / det > merge_chi2
    if not far:
        mx, my, mxx, mxy, myy = _mixture_point(mu, cov, mlogw, i, j)
        _collapse(mu, cov, mlogw, i, j, mx, my, mxx, mxy, myy)


@njit(cache=True)
def _node_node(mu, cov, mlogw, i, a, b, z, var, nu2_cap, gain_r, bias_r, move):  # noqa: PLR0913
    """A node-node range in particle ``i`` (module doc: joint, one-sided, or refused);
    ``move = False``: likelihood only (and the reweighting of a ring's modes)."""
    single_a = _active(mlogw, i, a) == 1
    single_b = _active(mlogw, i, b) == 1
    if single_a and single_b:
        nu2, s = _joint_update(mu, cov, i, a, _first_active(mlogw, i, a), b,
                               _first_active(mlogw, i, b), z, var, nu2_cap, gain_r, bias_r,
                               move)
        return _loglik(nu2, s, nu2_cap), nu2
    if not (single_a or single_b):
        return math.nan, math.nan
    multi, point = (a, b) if single_b else (b, a)
    px, py, cxx, cxy, cyy = _mixture_point(mu, cov, mlogw, i, point)
    best = _best_mode(mlogw, i, multi)
    dx = mu[i, multi, best, 0] - px
    dy = mu[i, multi, best, 1] - py
    d = max(math.sqrt(dx * dx + dy * dy), _MIN_RANGE_M)
    ux = dx / d
    uy = dy / d
    extra = ux * (cxx * ux + cxy * uy) + uy * (cxy * ux + cyy * uy)
    return _update_modes(mu, cov, mlogw, i, multi, px, py, extra, z, var, nu2_cap, gain_r,
                         bias_r, move)


@njit(cache=True)
def _joint_update(mu, cov, i, a, ma, b, mb, z, var, nu2_cap, gain_r, bias_r, move):  # noqa: PLR0913
    """Node-node range with both ends single Gaussians: both updated by one innovation
    (their induced cross-covariance dropped); ``move = False``: they stay. The range model
    and the returns as :func:`_mode_update`."""
    dx = mu[i, a, ma, 0] - mu[i, b, mb, 0]
    dy = mu[i, a, ma, 1] - mu[i, b, mb, 1]
    d = math.sqrt(dx * dx + dy * dy)
    if d < _MIN_RANGE_M:
        return math.nan, math.nan
    ux = dx / d
    uy = dy / d
    pa0 = gain_r * (cov[i, a, ma, 0] * ux + cov[i, a, ma, 1] * uy)
    pa1 = gain_r * (cov[i, a, ma, 1] * ux + cov[i, a, ma, 2] * uy)
    pb0 = gain_r * (cov[i, b, mb, 0] * ux + cov[i, b, mb, 1] * uy)
    pb1 = gain_r * (cov[i, b, mb, 1] * ux + cov[i, b, mb, 2] * uy)
    s = gain_r * (ux * (pa0 + pb0) + uy * (pa1 + pb1)) + var
    nu = z - (gain_r * d + bias_r)
    inv = 1.0 / s
    nu2 = nu * nu * inv
    if not move or nu2 > nu2_cap:
        return nu2, s
    gain = nu * inv
    mu[i, a, ma, 0] += pa0 * gain
    mu[i, a, ma, 1] += pa1 * gain
    mu[i, b, mb, 0] -= pb0 * gain
    mu[i, b, mb, 1] -= pb1 * gain
    cov[i, a, ma, 0] -= pa0 * pa0 * inv
    cov[i, a, ma, 1] -= pa0 * pa1 * inv
    cov[i, a, ma, 2] -= pa1 * pa1 * inv
    cov[i, b, mb, 0] -= pb0 * pb0 * inv
    cov[i, b, mb, 1] -= pb0 * pb1 * inv
    cov[i, b, mb, 2] -= pb1 * pb1 * inv
    return nu2, s


@njit(cache=True)
def _update_group(  # noqa: PLR0913
    pose, mu, cov, mlogw, logw, slot_a, slots_b, z, lo, hi, var, nu2_cap, log_prune,
    log_collapse, merge_chi2, move_nodes,
):
    """One member's stacked ranges ``lo:hi`` of ``slots_b``/``z`` for every particle.
    Slots: -1 rover, >= 0 node slot, ``_NO_NODE`` (not in the map: refused and counted);
    ``move_nodes``: node-node ranges update the nodes (else they only weigh). The log
    weights end shifted to a maximum of 0. Returns (weighted NIS, used, rejected)."""
    if slot_a == _NO_NODE:
        return 0.0, 0, hi - lo
    unknown = 0
    for k in range(lo, hi):
        unknown += slots_b[k] == _NO_NODE
    single = mlogw.shape[2] == 1  # every node one Gaussian: no mode bookkeeping
    used = 0
    rejected = 0
    nis = 0.0
    w_sum = 0.0
    for i in range(pose.shape[0]):
        loglik = 0.0  # the group's log-likelihood: capped nu2 and log(2 pi S) summed as
        s_prod = 1.0  # one product (a log per particle and group, not per range)
        nis_i = 0.0
        gain_r = 1.0 + pose[i, _COL_RANGE_SCALE]
        bias_r = pose[i, _COL_RANGE_BIAS]
        for k in range(lo, hi):
            a = slot_a
            b = slots_b[k]
            if b == _NO_NODE:
                continue
            if single:
                if a == -1 or b == -1:
                    nu2, s = _mode_update(mu, cov, i, b if a == -1 else a, 0, pose[i, 0],
                                          pose[i, 1], 0.0, z[k], var, nu2_cap, gain_r, bias_r)
                else:
                    nu2, s = _joint_update(mu, cov, i, a, 0, b, 0, z[k], var, nu2_cap,
                                           gain_r, bias_r, move_nodes)
                if math.isnan(s):
                    rejected += i == 0
                    continue
                loglik -= 0.5 * min(nu2, nu2_cap)
                s_prod *= 2.0 * math.pi * s
                if not 1e-150 < s_prod < 1e150:
                    loglik -= 0.5 * math.log(s_prod)
                    s_prod = 1.0
            else:
                if a == -1 or b == -1:
                    ll, nu2 = _update_modes(mu, cov, mlogw, i, b if a == -1 else a,
                                            pose[i, 0], pose[i, 1], 0.0, z[k], var, nu2_cap,
                                            gain_r, bias_r)
                else:
                    ll, nu2 = _node_node(mu, cov, mlogw, i, a, b, z[k], var, nu2_cap,
                                         gain_r, bias_r, move_nodes)
                if math.isnan(ll):
                    rejected += i == 0
                    continue
                loglik += ll
            used += i == 0
            nis_i += nu2
        w_i = math.exp(logw[i])
        logw[i] += loglik - 0.5 * math.log(s_prod)
        nis += w_i * nis_i
        w_sum += w_i
        if not single:
            for k in range(lo, hi):
                if slots_b[k] == _NO_NODE:
                    continue
                if slot_a >= 0:
                    _prune_modes(mu, cov, mlogw, i, slot_a, log_prune, log_collapse,
                                 merge_chi2)
                if slots_b[k] >= 0:
                    _prune_modes(mu, cov, mlogw, i, slots_b[k], log_prune, log_collapse,
                                 merge_chi2)
    top = logw.max()
    for i in range(pose.shape[0]):
        logw[i] -= top
    return nis / max(w_sum, 1e-300), used, rejected + unknown


@njit(cache=True)
def _normalized(logw):
    w = np.exp(logw - logw.max())
    return w / w.sum()


@njit(cache=True)
def _systematic(w, u):
    """Low-variance resampling indices (N,) of normalized weights ``w`` from one uniform
    ``u`` in [0, 1): particle ``i`` is kept ``floor(N w_i)`` or ``ceil(N w_i)`` times."""
    n = w.shape[0]
    positions = (u + np.arange(n)) / n
    cumulative = np.cumsum(w)
    cumulative[-1] = 1.0
    return np.searchsorted(cumulative, positions, side="right")


@njit(cache=True)
def _predict_step(  # noqa: PLR0913
    pose, bias, mu, cov, mlogw, logw, n_slots, noise, v, w, dt, sd_v, sd_w, sd_walk,
    resample_ess, jitter, with_bias, param_jitter,
):
    """One odometry step of every particle: low-variance resampling first when the ESS
    fell below ``resample_ess * N`` (the resampled scales jittered by ``jitter``), then the
    unicycle move (:func:`phalanx.models.motion.motion_step`, inlined; a test holds it to
    the model) with the sampled input noise. ``noise`` is the step's standard normals
    (:func:`_noise_size`): speed, turn, jitter, [bias walk] rows of N, [the jitter of the
    three static parameters, 3 N, when ``param_jitter`` (3,) (their stds) is not all
    zero], then one more for the resampling uniform (``Phi(z)``). Returns (ESS, mean node
    modes) before resampling and whether it resampled."""
    n = pose.shape[0]
    wts = _normalized(logw)
    ess = 1.0 / np.sum(wts * wts)
    modes = 0.0
    for i in range(n):
        count = 0
        for j in range(n_slots):
            for m in range(mlogw.shape[2]):
                count += mlogw[i, j, m] > -math.inf
        modes += wts[i] * count
    resampled = ess < resample_ess * n
    if resampled:
        u = 0.5 * math.erfc(-noise[noise.shape[0] - 1] / math.sqrt(2.0))
        idx = _systematic(wts, min(u, np.nextafter(1.0, 0.0)))
        pose[:] = pose[idx]
        bias[:] = bias[idx]
        mu[:] = mu[idx]
        cov[:] = cov[idx]
        mlogw[:] = mlogw[idx]
        logw[:] = -math.log(n)
        if jitter > 0.0:
            for i in range(n):
                pose[i, 3] += jitter * noise[2 * n + i]
        if param_jitter.any():
            row = (4 if with_bias else 3) * n
            for c in range(3):
                for i in range(n):
                    pose[i, _PARAMETER_COLUMNS[c]] += param_jitter[c] * noise[row + c * n + i]
    for i in range(n):
        speed = v + sd_v * noise[i]
        turn = pose[i, _COL_TURN_SCALE] * w + bias[i] + sd_w * noise[n + i]
        dist = dt * speed * pose[i, 3]
        heading = pose[i, 2]
        pose[i, 0] += dist * math.cos(heading)
        pose[i, 1] += dist * math.sin(heading)
        pose[i, 2] = (heading + dt * turn + math.pi) % (2.0 * math.pi) - math.pi
        if with_bias:
            bias[i] += sd_walk * noise[3 * n + i]
    return ess, modes, resampled


@njit(cache=True)
def _rover_moments(pose, logw, mean, cov):
    """Weighted mean (3,) and covariance (3, 3) of the particles' poses, the heading
    averaged around the best particle's (written into ``mean``, ``cov``)."""
    wts = _normalized(logw)
    ref = np.argmax(wts)
    d = pose[:, :3] - pose[ref, :3]
    for i in range(d.shape[0]):
        d[i, 2] = (d[i, 2] + math.pi) % (2.0 * math.pi) - math.pi
    md = wts @ d
    for c in range(3):
        mean[c] = pose[ref, c] + md[c]
    mean[2] = (mean[2] + math.pi) % (2.0 * math.pi) - math.pi
    e = d - md
    for r in range(3):
        for c in range(r, 3):
            acc = 0.0
            for i in range(d.shape[0]):
                acc += wts[i] * e[i, r] * e[i, c]
            cov[r, c] = acc
            cov[c, r] = acc


@njit(cache=True)
def _run_steps(  # noqa: PLR0913
    k, g, special, odo, sd, noise, noise_step0, grp_step, grp_start, grp_stop, grp_var,
    code_a, code_b, z, pose, bias, mu, cov, mlogw, logw, n_slots, params, flags,
    param_jitter, out_pose, out_cov, out_hist, out_nis, out_dof, counts,
):
    """The compiled whole-stream loop from step ``k``, range group ``g``: per step the
    prediction (:func:`_predict_step`) and the step's range groups (:func:`_update_group`),
    then the rover moments into ``out_pose[k]``, ``out_cov[k]``. Stops before a step that
    Python must run (``special[k]``: deployments, anchorizations; or a range to a node
    waiting for its ring, code ``_PENDING``), when the noise block (rows from step
    ``noise_step0``) runs out, or after a step that left every node with one mode while
    mode slots are allocated (Python shrinks them). Returns (next step, next group, why it
    stopped: ``_STOP_*``)."""
    n_steps = odo.shape[0]
    resample_ess, jitter, nu2_cap, log_prune, log_collapse, merge_chi2 = params
    with_bias, move_nodes = flags[0], flags[1]
    while k <= n_steps:
        if special[k]:
            return k, g, _STOP_PYTHON
        h = g
        while h < grp_step.shape[0] and grp_step[h] == k:
            for r in range(grp_start[h], grp_stop[h]):
                if code_a[r] == _PENDING or code_b[r] == _PENDING:
                    return k, g, _STOP_PYTHON
            h += 1
        if k > 0:
            row = k - noise_step0
            if row >= noise.shape[0]:
                return k, g, _STOP_NOISE
            ess, modes, resampled = _predict_step(
                pose, bias, mu, cov, mlogw, logw, n_slots, noise[row], odo[k - 1, 2],
                odo[k - 1, 3], odo[k - 1, 1], sd[k - 1, 0], sd[k - 1, 1], sd[k - 1, 2],
                resample_ess, jitter, with_bias, param_jitter)
            out_hist[k - 1, 0] = ess
            out_hist[k - 1, 1] = modes
            counts[2] += resampled
        while g < h:
            lo, hi = grp_start[g], grp_stop[g]
            nis, used, rejected = _update_group(
                pose, mu, cov, mlogw, logw, code_a[lo], code_b, z, lo, hi, grp_var[g],
                nu2_cap, log_prune, log_collapse, merge_chi2, move_nodes)
            out_nis[g] = nis
            out_dof[g] = used
            counts[0] += used
            counts[1] += rejected
            g += 1
        _rover_moments(pose, logw, out_pose[k], out_cov[k])
        k += 1
        if mlogw.shape[2] > 1 and not np.isfinite(mlogw[:, :, 1:]).any():
            return k, g, _STOP_SHRINK
    return k, g, _STOP_END


def low_variance_resample(weights: FloatArray, rng: np.random.Generator) -> np.ndarray:
    """Systematic (low-variance) resampling: indices (N,) of the particles kept, from one
    uniform draw; a particle of weight ``w`` is kept ``floor(N w)`` or ``ceil(N w)`` times."""
    return _systematic(np.asarray(weights, dtype=float), rng.random()).astype(np.int64)


def _noise_size(particles: int, with_bias: bool, with_parameters: bool = False) -> int:
    """Standard normals one odometry step draws (see :func:`_predict_step`)."""
    return ((4 if with_bias else 3) + (3 if with_parameters else 0)) * particles + 1


def _launch_cov(pose: FloatArray, range_m: float, azimuth_rad: float, var_range: float,
                var_azimuth: float) -> FloatArray:
    """``J_l diag(var_range, var_azimuth) J_l^T`` as (xx, xy, yy) from the launch model."""
    _, jac = landing_jacobians(pose, range_m, azimuth_rad)
    c = jac @ np.diag([var_range, var_azimuth]) @ jac.T
    return np.array([c[0, 0], c[0, 1], c[1, 1]])


class RaoBlackwellizedParticleFilter(Estimator):
    """Particles over the rover path with per-particle Gaussian-mixture nodes (module doc)."""

    name: ClassVar[str] = "rbpf"
    summary: ClassVar[str] = (
        "Rao-Blackwellized particle filter: particles over range-ring modes, a Kalman filter "
        "over path and map per particle (pose = 'sampled': FastSLAM's particle paths)"
    )
    options_model: ClassVar[type[StrictModel]] = RbpfOptions
    initializes_nodes: ClassVar[bool] = True
    supports_3d: ClassVar[bool] = True  # the Gaussian particles' (the sampled refuse it)
    supports_team: ClassVar[bool] = True  # likewise

    def __new__(cls, setup: EstimatorSetup, *args: Any, **kwargs: Any) -> Any:
        # one registered name, two representations of the pose (RbpfOptions.pose)
        if cls.parse_options(setup.options).pose == "gaussian":
            return GaussianPoseRbpf(setup, *args, **kwargs)
        return super().__new__(cls)

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup)
        if setup.lifted:
            raise ConfigError("estimator 'rbpf' with pose = 'sampled' has no 3-D range model; "
                              "on terrain or a 3-D recording use the default pose = 'gaussian'")
        if setup.n_rovers > 1:
            raise ConfigError(f"estimator 'rbpf' with pose = 'sampled' handles one rover; for "
                              f"a team of {setup.n_rovers} use the default pose = 'gaussian' "
                              "(a Kalman filter over every rover per particle)")
        robust = [k for k in ("gate_sigma", "huber_k", "tukey_c")
                  if getattr(self.options, k) is not None]
        if self.options.first_estimate_jacobians:
            raise ConfigError("estimator 'rbpf' option first_estimate_jacobians: the EKF's, "
                              "for pose = 'gaussian' only")
        if self.options.node_height == "state":
            raise ConfigError("estimator 'rbpf' option node_height = 'state': the EKF's, "
                              "for pose = 'gaussian' only")
        if robust:
            raise ConfigError(f"estimator 'rbpf' options {', '.join(robust)}: the EKF's robust "
                              "ranging, for pose = 'gaussian' only (the sampled paths cap "
                              "each range's likelihood instead: lik_nu2_cap)")
        self.rng = setup.generator()
        n = self.options.particles
        o = self.options
        self.pose = np.zeros((n, _POSE_COLUMNS))
        self.pose[:, :3] = self.rng.multivariate_normal(
            np.asarray(setup.initial_pose, dtype=float), setup.initial_cov, size=n,
            method="eigh")
        self.with_scale = setup.odometry_scale == "state"
        self.pose[:, 3] = (self.rng.normal(1.0, setup.sigma_odometry_scale, n)
                           if self.with_scale else 1.0)
        self.bias = (self.rng.normal(0.0, setup.sigma_gyro_bias_radps, n)
                     if self.options.gyro_bias_state else np.zeros(n))
        # the static parameters: sampled from their priors, jittered at each resampling
        # by ``parameter_jitter`` times the prior std (regularised PF); not estimated: 1, 0, 0
        priors = np.array([setup.sigma_turn_scale,
                           o.sigma_range_bias_m if o.calibrate_range else 0.0,
                           o.sigma_range_scale if o.calibrate_range else 0.0])
        self.pose[:, _COL_TURN_SCALE] = 1.0
        for col, sigma in zip(_PARAMETER_COLUMNS, priors, strict=True):
            if sigma > 0.0:
                self.pose[:, col] += self.rng.normal(0.0, sigma, n)
        self.param_jitter = o.parameter_jitter * priors
        self.with_parameters = bool(self.param_jitter.any())
        self.logw = np.full(n, -math.log(n))
        self._modes = 1
        self.mu = np.zeros((n, capacity_nodes, 1, 2))
        self.cov = np.zeros((n, capacity_nodes, 1, 3))
        self.mlogw = np.full((n, capacity_nodes, 1), -np.inf)
        self.slots: dict[int, int] = {}
        self.pending: dict[int, None] = {}
        self._history: list[tuple[float, float]] = []
        self.resamples = 0
        self.ranges_before_init = 0

    # --- storage ----------------------------------------------------------------------
    @property
    def n_particles(self) -> int:
        return int(self.pose.shape[0])

    def weights(self) -> FloatArray:
        """Normalized particle weights (N,)."""
        w = np.exp(self.logw - self.logw.max())
        return w / w.sum()

    def ess(self) -> float:
        """Effective sample size ``1 / sum w^2``."""
        return float(1.0 / np.sum(self.weights() ** 2))

    def _resize(self, nodes: int, modes: int) -> None:
        n = self.n_particles
        mu = np.zeros((n, nodes, modes, 2))
        cov = np.zeros((n, nodes, modes, 3))
        mlogw = np.full((n, nodes, modes), -np.inf)
        k = min(self.mu.shape[1], nodes)
        m = min(self._modes, modes)
        mu[:, :k, :m] = self.mu[:, :k, :m]
        cov[:, :k, :m] = self.cov[:, :k, :m]
        mlogw[:, :k, :m] = self.mlogw[:, :k, :m]
        self.mu, self.cov, self.mlogw, self._modes = mu, cov, mlogw, modes

    def _new_slot(self, node: int, modes: int = 1) -> int:
        if node in self.slots:
            raise ValueError(f"node {node} deployed twice")
        slot = len(self.slots)
        cap = self.mu.shape[1]
        if slot >= cap or modes > self._modes:
            self._resize(max(cap, 2 * cap if slot >= cap else cap), max(modes, self._modes))
        self.slots[node] = slot
        return slot

    def _shrink_modes(self) -> None:
        """Back to one mode slot once every node of every particle has a single mode (the
        prune kernel moves a winning mode to slot 0)."""
        if self._modes > 1 and not np.isfinite(self.mlogw[:, :, 1:]).any():
            self._resize(self.mu.shape[1], 1)

    def _slot_code(self, member: int) -> int:
        if member == ROVER:
            return -1
        return self.slots.get(member, _NO_NODE)

    # --- node initialisation ------------------------------------------------------------
    def _set_single(self, slot: int, xy: FloatArray, cov3: FloatArray) -> None:
        self.mu[:, slot, :, :] = 0.0
        self.mlogw[:, slot, :] = -np.inf
        self.mu[:, slot, 0] = xy
        self.cov[:, slot, 0] = cov3
        self.mlogw[:, slot, 0] = 0.0

    def _set_modes(self, slot: int, range_m: Any, var_range: Any, bearings: FloatArray,
                   log_prior: FloatArray, var_azimuth: float, relative: bool) -> None:
        """Modes at ``bearings`` (absolute, or relative to each particle's heading) and
        range ``range_m`` from every particle, placed by the launch model; ``range_m`` and
        ``var_range`` are scalars or (N,) per particle (a ring read by a calibrated
        radio)."""
        m = bearings.shape[0]
        poses = self.pose[:, :3].T
        per_particle = np.ndim(range_m) > 0
        ranges = np.broadcast_to(range_m, self.n_particles)
        var_ranges = np.broadcast_to(var_range, self.n_particles)
        for k in range(m):
            azimuth = bearings[k] if relative else bearings[k] - poses[2]
            self.mu[:, slot, k] = landing_point(poses, range_m, azimuth).T
            if relative or per_particle:
                frame = self.pose[:, :3] if relative else np.zeros((self.n_particles, 3))
                self.cov[:, slot, k] = np.array([
                    _launch_cov(p, r, bearings[k], vr, var_azimuth)
                    for p, r, vr in zip(frame, ranges, var_ranges, strict=True)])
            else:
                self.cov[:, slot, k] = _launch_cov(np.zeros(3), range_m, bearings[k],
                                                   var_range, var_azimuth)
        self.mlogw[:, slot, :] = -np.inf
        self.mlogw[:, slot, :m] = log_prior

    def _add_ring(self, node: int, radius_m: float, var_radius: float,
                  radio: bool = False) -> None:
        """A ring of modes around every particle; ``radio``: the radius is a range read by
        the radio, which each particle reads through its own calibration (radius
        ``(z - b) / (1 + e)``, variance over ``(1 + e)^2``)."""
        self.pending.pop(node, None)
        o = self.options
        ring = ring_modes(radius_m, o.ring_spacing_m, o.max_ring_modes)
        slot = self._new_slot(node, ring.size)
        if radio and o.calibrate_range:
            gain = 1.0 + self.pose[:, _COL_RANGE_SCALE]
            radius = np.maximum((radius_m - self.pose[:, _COL_RANGE_BIAS]) / gain, 0.0)
            self._set_modes(slot, radius, var_radius / gain**2, ring.azimuth_rad,
                            ring.log_weight, ring.var_azimuth_rad2, relative=False)
            return
        self._set_modes(slot, radius_m, var_radius, ring.azimuth_rad, ring.log_weight,
                        ring.var_azimuth_rad2, relative=False)

    # --- handlers -----------------------------------------------------------------------
    def _step_sigmas(self, speed_mps: Any, turn_rate_radps: Any, dt_s: Any) -> FloatArray:
        """(..., 3) speed, turn-rate and gyro-bias-walk noise stds of odometry steps (the
        setup's input variances, :meth:`EstimatorSetup.input_variances`, as the EKF's)."""
        gyro = self.options.gyro_bias_state
        var_v, var_w = self.setup.input_variances(speed_mps, turn_rate_radps, dt_s, gyro)
        walk = self.setup.sigma_gyro_bias_walk_radps if gyro else 0.0
        return np.stack(np.broadcast_arrays(np.sqrt(var_v), np.sqrt(var_w), walk), axis=-1)

    def _draw_noise(self, steps: int) -> FloatArray:
        """(steps, size) the standard normals of the next ``steps`` odometry steps: one
        block of :func:`_noise_size` per step, so drawing a block of steps at once (the
        compiled run) and step by step (:meth:`predict`) give the same numbers."""
        size = _noise_size(self.n_particles, self.options.gyro_bias_state, self.with_parameters)
        return self.rng.standard_normal((steps, size))

    def _predict_with(self, event: Odometry, noise: FloatArray) -> tuple[float, float]:
        o = self.options
        sd_v, sd_w, sd_b = self._step_sigmas(event.speed_mps, event.turn_rate_radps,
                                             event.dt_s).tolist()
        ess, modes, resampled = _predict_step(
            self.pose, self.bias, self.mu, self.cov, self.mlogw, self.logw, len(self.slots),
            noise, event.speed_mps, event.turn_rate_radps, event.dt_s, sd_v, sd_w, sd_b,
            o.resample_ess, o.scale_jitter if self.with_scale else 0.0, o.gyro_bias_state,
            self.param_jitter)
        self.resamples += int(resampled)
        return float(ess), float(modes)

    def predict(self, event: Odometry) -> None:
        self._history.append(self._predict_with(event, self._draw_noise(1)[0]))

    def _mean_modes(self) -> float:
        k = len(self.slots)
        if k == 0:
            return 0.0
        counts = np.isfinite(self.mlogw[:, :k, :]).sum(axis=(1, 2))
        return float(self.weights() @ counts)

    def add_launched_node(self, event: NodeLaunched) -> None:
        o = self.options
        if (o.split_azimuth_deg is not None and event.range_m > 0.0
                and event.sigma_azimuth_rad > math.radians(o.split_azimuth_deg)):
            arc = arc_modes(event.azimuth_rad, event.sigma_azimuth_rad, event.range_m,
                            o.ring_spacing_m, o.max_ring_modes)
            slot = self._new_slot(event.node, arc.size)
            self._set_modes(slot, event.range_m, event.sigma_range_m**2, arc.azimuth_rad,
                            arc.log_weight, arc.var_azimuth_rad2, relative=True)
            return
        slot = self._new_slot(event.node)
        self._set_modes(slot, event.range_m, event.sigma_range_m**2,
                        np.array([event.azimuth_rad]), np.zeros(1),
                        event.sigma_azimuth_rad**2, relative=True)

    def add_node_prior(self, event: NodePrior) -> None:
        if event.position_m is None or event.covariance_m2 is None:
            if event.launch_range_m is not None and event.launch_range_m > 0.0:
                self._add_ring(event.node, event.launch_range_m, event.sigma_launch_range_m**2)
            else:
                self.pending[event.node] = None
            return
        slot = self._new_slot(event.node)
        c = event.covariance_m2
        self._set_single(slot, np.asarray(event.position_m, float),
                         np.array([c[0, 0], c[0, 1], c[1, 1]]))

    def _initialize_pending(self, event: RangesEvent) -> np.ndarray:
        others = np.asarray(event.others)
        keep = np.ones(others.shape[0], dtype=bool)
        for i, other in enumerate(others.tolist()):
            ends = (event.member, other)
            pending = [e for e in ends if e in self.pending]
            if not pending:
                continue
            keep[i] = False
            if ROVER in ends:
                self._add_ring(pending[0], float(event.range_m[i]), event.sigma_m**2,
                               radio=True)
                self.stats.used += 1
            else:
                self.ranges_before_init += 1
                self.stats.rejected += 1
        return keep

    def update_ranges(self, event: RangesEvent) -> None:
        others = np.asarray(event.others)
        z = np.asarray(event.range_m, dtype=float)
        if self.pending:
            keep = self._initialize_pending(event)
            others, z = others[keep], z[keep]
        slots = np.array([self._slot_code(int(o)) for o in others], dtype=np.int64)
        o = self.options
        nis, used, rejected = _update_group(
            self.pose, self.mu, self.cov, self.mlogw, self.logw, self._slot_code(event.member),
            slots, z, 0, z.shape[0], event.sigma_m**2, o.lik_nu2_cap,
            math.log(o.mode_prune_ratio), math.log(o.collapse_weight), o.mode_merge_chi2,
            o.node_node == "update",
        )
        self._record_group(float(nis), int(used), int(used), int(rejected))
        self._shrink_modes()

    def anchorize(self, event: NodeAnchorized) -> None:
        if event.node in self.pending:
            self.pending.pop(event.node)
            self._new_slot(event.node)
        slot = self.slots.get(event.node)
        if slot is None:
            raise ValueError(f"node {event.node} anchorized before it was deployed")
        var = event.sigma_m**2
        self._set_single(slot, np.asarray(event.position_m, float), np.array([var, 0.0, var]))

    # --- the compiled whole-stream path ---------------------------------------------
    def _codes(self, members: np.ndarray, low: int) -> np.ndarray:
        """Slot codes (R,) of stream members (ids offset by ``low``): -1 rover, the slot,
        ``_PENDING`` or ``_NO_NODE``."""
        lut = np.full(int(members.max(initial=ROVER)) - low + 2, _NO_NODE, dtype=np.int64)
        lut[ROVER - low] = -1
        for node, slot in self.slots.items():
            if node - low < lut.shape[0]:
                lut[node - low] = slot
        for node in self.pending:
            if node - low < lut.shape[0]:
                lut[node - low] = _PENDING
        return lut[members - low]

    def run(self, stream: EventStream) -> EstimatorOutput:
        """Same result as the event-by-event loop (one kernel per step and range group,
        the same noise draws), with the steps between deployments, anchorizations and
        ring initialisations in one compiled call (:func:`_run_steps`)."""
        if self.steps_seen or self.slots or self.pending:
            return super().run(stream)
        self.check_team(stream)
        k_steps, od = stream.n_steps, stream.odometry
        sd = self._step_sigmas(od[:, 2], od[:, 3], od[:, 1]).reshape(k_steps, 3)
        starts, stops = stream.range_groups()
        grp_step = stream.range_step[starts]
        grp_var = stream.range_sigmas()[starts] ** 2
        special = np.zeros(k_steps + 1, dtype=bool)
        special[list(stream.deployment_steps)] = True
        special[list(stream.anchorization_steps)] = True
        members = np.concatenate([stream.range_member, stream.range_other, [ROVER]])
        low = int(members.min())
        n_ranges = stream.range_m.shape[0]
        out_pose, out_cov = np.zeros((k_steps + 1, 3)), np.zeros((k_steps + 1, 3, 3))
        hist = np.zeros((k_steps + 1, 2))
        nis, dof = np.zeros(starts.shape[0]), np.zeros(starts.shape[0])
        counts = np.zeros(3, dtype=np.int64)
        o = self.options
        params = np.array([o.resample_ess, o.scale_jitter if self.with_scale else 0.0,
                           o.lik_nu2_cap, math.log(o.mode_prune_ratio),
                           math.log(o.collapse_weight), o.mode_merge_chi2])
        flags = np.array([o.gyro_bias_state, o.node_node == "update"])
        block = max(1, 2**21 // _noise_size(self.n_particles, o.gyro_bias_state,
                                            self.with_parameters))
        noise, noise_step0 = self._draw_noise(0), 1
        k = g = 0
        while k <= k_steps:
            if k > 0 and k - noise_step0 >= noise.shape[0]:
                noise, noise_step0 = self._draw_noise(min(block, k_steps - k + 1)), k
            codes = self._codes(members[: 2 * n_ranges], low)
            k, g, why = _run_steps(
                k, g, special, od, sd, noise, noise_step0, grp_step, starts, stops, grp_var,
                codes[:n_ranges], codes[n_ranges:], stream.range_m, self.pose, self.bias,
                self.mu, self.cov, self.mlogw, self.logw, len(self.slots), params, flags,
                self.param_jitter, out_pose, out_cov, hist, nis, dof, counts)
            self._shrink_modes()
            if why == _STOP_PYTHON:
                g = self._python_step(stream, k, g, noise[k - noise_step0] if k else None,
                                      hist, nis, dof)
                self.rover_estimate_into(out_pose[k], out_cov[k])
                k += 1
        self.steps_seen = k_steps
        self.stats.used += int(counts[0])
        self.stats.rejected += int(counts[1])
        self.resamples += int(counts[2])
        keep = dof > 0
        self.stats.nis, self.stats.dof = nis[keep].tolist(), dof[keep].astype(int).tolist()
        self._history = [tuple(r) for r in hist[:k_steps].tolist()]
        return EstimatorOutput(
            times_s=stream.times_s, rover_pose=out_pose, rover_cov=out_cov,
            final=self.finalize(), nis=nis[keep], nis_dof=dof[keep],
            n_ranges_used=self.stats.used, n_ranges_rejected=self.stats.rejected,
            extras=self.extras())

    def _python_step(self, stream: EventStream, k: int, g: int, noise: FloatArray | None,
                     hist: FloatArray, nis: FloatArray, dof: FloatArray) -> int:
        """Step ``k`` through the event handlers (the same kernels); returns the next
        range group. Its NIS go to ``nis``/``dof`` at their group index."""
        if noise is not None:
            t, dt, v, w = stream.odometry[k - 1]
            hist[k - 1] = self._predict_with(Odometry(float(t), float(dt), float(v), float(w)),
                                             noise)
        for dep, step in zip(stream.deployments, stream.deployment_steps, strict=True):
            if step == k:
                self.process(dep)
        starts, stops = stream.range_groups()
        sigmas = stream.range_sigmas()
        while g < starts.shape[0] and stream.range_step[starts[g]] == k:
            lo, hi = starts[g], stops[g]
            before = len(self.stats.nis)
            self.update_ranges(RangesEvent(
                float(stream.range_t_s[lo]), int(stream.range_member[lo]),
                stream.range_other[lo:hi], stream.range_m[lo:hi], float(sigmas[lo])))
            if len(self.stats.nis) > before:
                nis[g], dof[g] = self.stats.nis.pop(), self.stats.dof.pop()
            g += 1
        for anc, step in zip(stream.anchorizations, stream.anchorization_steps, strict=True):
            if step == k:
                self.process(anc)
        return g

    def rover_estimate_into(self, mean: FloatArray, cov: FloatArray) -> None:
        """:meth:`rover_estimate` written into ``mean`` (3,) and ``cov`` (3, 3)."""
        _rover_moments(self.pose, self.logw, mean, cov)

    # --- output -------------------------------------------------------------------------
    def rover_estimate(self) -> tuple[FloatArray, FloatArray]:
        mean, cov = np.empty(3), np.empty((3, 3))
        self.rover_estimate_into(mean, cov)
        return mean, cov

    def _node_moments(self) -> tuple[FloatArray, FloatArray]:
        """Per particle and node: mixture mean (N, k, 2) and covariance (N, k, 2, 2)."""
        k = len(self.slots)
        mw = np.exp(self.mlogw[:, :k, :])  # inactive modes: exp(-inf) = 0
        mean = np.einsum("pkm,pkmc->pkc", mw, self.mu[:, :k])
        e = self.mu[:, :k] - mean[:, :, None, :]
        c = self.cov[:, :k]
        full = np.stack([np.stack([c[..., 0], c[..., 1]], -1),
                         np.stack([c[..., 1], c[..., 2]], -1)], -2)
        cov = np.einsum("pkm,pkmij->pkij", mw, full + e[..., :, None] * e[..., None, :])
        return mean, cov

    def estimate(self) -> Estimate:
        pose, pose_cov = self.rover_estimate()
        ids = tuple(sorted(self.slots, key=self.slots.__getitem__))
        k = len(ids)
        if k == 0:
            return Estimate(pose, pose_cov, ids, np.zeros((0, 2)), np.zeros((0, 0)))
        w = self.weights()
        mean, cov = self._node_moments()
        flat = mean.reshape(self.n_particles, 2 * k)
        avg = w @ flat
        spread = flat - avg
        map_cov = (spread.T * w) @ spread
        within = np.einsum("p,pkij->kij", w, cov)
        for j in range(k):
            map_cov[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] += within[j]
        return Estimate(pose, pose_cov, ids, avg.reshape(k, 2), 0.5 * (map_cov + map_cov.T))

    def extras(self) -> dict[str, Any]:
        w = self.weights()
        steps = [*self._history, (self.ess(), self._mean_modes())]
        out: dict[str, Any] = {
            "particles": np.full(len(steps), self.n_particles, dtype=np.int64),
            "ess": np.array([s[0] for s in steps]),
            "node_modes": np.array([s[1] for s in steps]),
            "resamples": self.resamples,
            "ranges_before_init": self.ranges_before_init,
            "never_initialized": sorted(self.pending),
        }
        estimated = [("odometry_scale", _COL_SCALE, self.with_scale),
                     ("turn_scale", _COL_TURN_SCALE, self.setup.sigma_turn_scale > 0.0),
                     ("range_bias_m", _COL_RANGE_BIAS, self.options.calibrate_range),
                     ("range_scale_error", _COL_RANGE_SCALE, self.options.calibrate_range)]
        for name, col, on in estimated:
            if on:
                mean = float(w @ self.pose[:, col])
                out[name] = mean
                std_name = name[:-2] + "_std_m" if name.endswith("_m") else name + "_std"
                out[std_name] = float(math.sqrt(max(w @ (self.pose[:, col] - mean) ** 2, 0.0)))
        return out


def _systematic_counts(weights: FloatArray, draws: int, u: float) -> np.ndarray:
    """How often each of ``weights`` (normalized, (M,)) is drawn by ``draws`` systematic
    (low-variance) draws from the one uniform ``u``: counts (M,) summing to ``draws``."""
    idx = _systematic_draws(np.asarray(weights, dtype=float), draws, u)
    return np.bincount(idx, minlength=weights.shape[0])


@njit(cache=True)
def _systematic_draws(w, draws, u):
    positions = (u + np.arange(draws)) / draws
    cumulative = np.cumsum(w)
    cumulative[-1] = 1.0
    return np.searchsorted(cumulative, positions, side="right")


class GaussianPoseRbpf(MultiHypothesisEkf):
    """``rbpf`` with ``pose = "gaussian"``: particles over the choices a Gaussian cannot
    carry (which mode of a ring or an arc a node is in), each particle a Kalman filter over
    the rover path's present pose and the map (the EKF's state and kernels: the path is
    marginalized, Rao-Blackwellized, rather than sampled).

    Identical particles stay identical (the Kalman filter is deterministic), so the
    ``particles`` are held as distinct Gaussians (hypotheses) with a count each: a ring
    draws, for each hypothesis, as many modes as it has particles (systematic draws from
    the ring's prior weights), and low-variance resampling, whenever the effective sample
    size ``1 / sum_i w_i^2`` over the particles falls below ``resample_ess * particles``,
    redistributes the counts (also when a hypothesis falls below ``mode_prune_ratio`` of the
    best). Hypotheses that come within ``mode_merge_chi2`` of a heavier
    one merge (counts added). Without ambiguity there is one hypothesis: the EKF exactly.
    Extras: ``particles``, ``ess`` (before resampling), ``hypotheses``, ``best_weight`` per
    step, ``resamples``, ``ranges_before_init``, ``never_initialized`` and the EKF's.
    """

    name: ClassVar[str] = "rbpf"
    summary: ClassVar[str] = ""
    options_model: ClassVar[type[StrictModel]] = RbpfOptions

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup, capacity_nodes)
        self.rng = setup.generator()
        self.counts = np.array([self.options.particles], dtype=np.int64)
        self.resamples = 0

    @staticmethod
    def ekf_options(options: Any, given: dict[str, Any]) -> dict[str, Any]:
        """The EKF behind every particle: calibration, gyro bias, robust ranging and node
        heights as the options say (first-estimate Jacobians: :class:`MultiHypothesisEkf`)."""
        names = ("calibrate_range", "sigma_range_bias_m", "sigma_range_scale",
                 "gyro_bias_state", "gate_sigma", "huber_k", "tukey_c", "node_height",
                 "sigma_node_height_m")
        return {name: getattr(options, name) for name in names}

    @property
    def n_particles(self) -> int:
        return self.options.particles

    def ess(self) -> float:
        """Effective sample size over the particles, ``1 / sum_h (w_h^2 / c_h)``."""
        return float(1.0 / np.sum(np.exp(2.0 * self.logw) / self.counts))

    def _keep(self, idx: np.ndarray) -> None:
        super()._keep(idx)
        self.counts = self.counts[idx]

    def _absorb(self, groups: list[np.ndarray]) -> None:
        counts = np.array([self.counts[g].sum() for g in groups], dtype=np.int64)
        super()._absorb(groups)
        self.counts = counts

    def _split(self, modes: ModeSet, range_m: float, var_range: float,
               launch: NodeLaunched | None = None, rover: int = 0) -> None:
        """Each hypothesis' particles draw their modes from the prior weights (a wide
        ``launch``'s arc lands on the map on terrain, as mhekf's; around rover ``rover``,
        the launch's when given)."""
        prior = np.exp(modes.log_weight - modes.log_weight.max())
        prior /= prior.sum()
        src, mode, counts, logw = [], [], [], []
        for h in range(self.size):
            drawn = _systematic_counts(prior, int(self.counts[h]), self.rng.random())
            for k in np.flatnonzero(drawn):
                src.append(h)
                mode.append(k)
                counts.append(drawn[k])
                logw.append(self.logw[h] + math.log(drawn[k] / self.counts[h]))
        self._append_modes(np.array(src, dtype=np.int64), np.array(mode, dtype=np.int64),
                           modes, range_m, var_range, launch, rover)
        self.counts = np.array(counts, dtype=np.int64)
        self.logw = normalize_log_weights(np.array(logw))
        self.max_seen = max(self.max_seen, self.size)

    def _prune(self) -> None:
        """Low-variance resampling of the particles when the ESS is low, or when some
        hypothesis weighs less than ``mode_prune_ratio`` of the best: its particles carry
        (almost) no weight but cost a Kalman filter each step, and the ESS can stay just
        above its threshold with them (half the particles on a lost mirror image)."""
        o = self.options
        if self.size == 1 or (
                self.ess() >= o.resample_ess * self.n_particles
                and self.logw.min() - self.logw.max() >= math.log(o.mode_prune_ratio)):
            return
        counts = _systematic_counts(np.exp(self.logw), self.n_particles, self.rng.random())
        keep = np.flatnonzero(counts)
        self._take(keep)
        self.counts = counts[keep]
        self.logw = np.log(self.counts / self.n_particles)
        self.resamples += 1

    def _step_now(self) -> tuple[int, float, float]:
        return self.size, float(np.exp(self.logw.max())), self.ess()

    def extras(self) -> dict[str, Any]:
        out = super().extras()
        out["ess"] = out.pop("effective_hypotheses")
        out["particles"] = np.full(out["ess"].shape[0], self.n_particles, dtype=np.int64)
        out["resamples"] = self.resamples
        return out
