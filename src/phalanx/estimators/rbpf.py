"""Rao-Blackwellized particle filter (``rbpf``): particles over the rover path, Gaussian nodes
per particle, and nodes of unknown position as a sum of Gaussians on the range ring.

State. Each of ``particles`` particles carries a rover pose ``x, y, heading``, its own
odometry scale ``s`` (drawn from the prior ``N(1, sigma_s^2)`` when the scale is a state;
1 with ``odometry_scale = "inflate"``), its own gyro bias with option ``gyro_bias_state``,
and for every node a small Gaussian mixture (``modes`` means, 2x2 covariances and log
weights; one mode for a node whose launch direction is known). Given the particle's path
the nodes are independent Gaussians (FastSLAM's factorisation), so a range from the rover
updates one node of one particle in O(1) (a 2-D scalar Kalman update) and weighs the
particle by its innovation likelihood.

Prediction samples the odometry noise per particle (``sigma_speed``, ``sigma_turn_rate``,
the bias random walk) and moves every particle with the unicycle model
(:func:`phalanx.models.motion.motion_step`, vectorized over particles). Launches place each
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

Resampling: low-variance (systematic) resampling with one uniform draw from the run's
generator whenever the effective sample size ``1 / sum w^2`` falls below
``resample_ess * particles``; the resampled particles' odometry scales get a small jitter
(``scale_jitter``) so the scale does not collapse to one value (regularised PF).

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
from pydantic import Field

from phalanx.core.config import StrictModel
from phalanx.estimators._gaussian_sum import arc_modes, ring_modes
from phalanx.estimators.base import Estimate, Estimator, EstimatorSetup
from phalanx.events import ROVER, NodeAnchorized, NodeLaunched, NodePrior, Odometry
from phalanx.events import Ranges as RangesEvent
from phalanx.models.angles import wrap_angle
from phalanx.models.deployment import landing_jacobians, landing_point
from phalanx.models.motion import motion_step
from phalanx.types import FloatArray

_MIN_RANGE_M = 1e-9
_NO_NODE = -2  # slot code of a member that is not (yet) in the map


class RbpfOptions(StrictModel):
    """Validated RBPF options (see the module doc)."""

    particles: int = Field(100, ge=1, le=100_000)
    resample_ess: float = Field(0.5, gt=0.0, le=1.0)
    ring_spacing_m: float = Field(2.0, gt=0.0)
    max_ring_modes: int = Field(48, ge=1, le=1024)
    split_azimuth_deg: float | None = Field(30.0, gt=0.0)
    mode_prune_ratio: float = Field(1e-3, gt=0.0, lt=1.0)
    collapse_weight: float = Field(0.999, gt=0.5, lt=1.0)
    mode_merge_chi2: float = Field(4.0, ge=0.0)
    lik_nu2_cap: float = Field(25.0, gt=0.0)
    scale_jitter: float = Field(1e-3, ge=0.0)
    gyro_bias_state: bool = False
    node_node: Literal["update", "weight"] = "update"


# --- compiled per-range work over all particles ----------------------------------------------
# Every kernel indexes the full arrays (particle i, node slot j, mode m) rather than taking
# views: numba's array views cost more than the 2-D update itself.
@njit(cache=True)
def _mode_update(mu, cov, i, j, m, px, py, extra, z, var, nu2_cap, move=True):  # noqa: PLR0913
    """Scalar range update of mode ``(i, j, m)`` (mean ``mu[i, j, m]``, covariance entries
    ``(xx, xy, yy)``) against a point with extra variance ``extra`` along the line of sight;
    returns (loglik, nu2), or (nan, nan) when the two coincide. ``move = False``: only the
    likelihood, the mode stays."""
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
    p0 = cxx * ux + cxy * uy
    p1 = cxy * ux + cyy * uy
    s = ux * p0 + uy * p1 + extra + var
    nu = z - d
    nu2 = nu * nu / s
    if not move or nu2 > nu2_cap:  # beyond the cap the range is an outlier: no update
        return -0.5 * (min(nu2, nu2_cap) + math.log(2.0 * math.pi * s)), nu2
    mu[i, j, m, 0] += p0 / s * nu
    mu[i, j, m, 1] += p1 / s * nu
    cov[i, j, m, 0] = cxx - p0 * p0 / s
    cov[i, j, m, 1] = cxy - p0 * p1 / s
    cov[i, j, m, 2] = cyy - p1 * p1 / s
    return -0.5 * (min(nu2, nu2_cap) + math.log(2.0 * math.pi * s)), nu2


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
def _update_modes(mu, cov, mlogw, i, j, px, py, extra, z, var, nu2_cap, move=True):  # noqa: PLR0913
    """Update every active mode of node ``j`` of particle ``i`` and reweight them; returns
    the node's log-likelihood and the weighted nu2 (nan when no mode could be updated)."""
    n_modes = mlogw.shape[2]
    if n_modes == 1:
        return _mode_update(mu, cov, i, j, 0, px, py, extra, z, var, nu2_cap, move)
    best = -math.inf
    nu2_sum = 0.0
    ok = False
    for m in range(n_modes):
        if mlogw[i, j, m] == -math.inf:
            continue
        ll, nu2 = _mode_update(mu, cov, i, j, m, px, py, extra, z, var, nu2_cap, move)
        if math.isnan(ll):
            continue
        ok = True
        nu2_sum += math.exp(mlogw[i, j, m]) * nu2
        mlogw[i, j, m] += ll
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
def _node_node(mu, cov, mlogw, i, a, b, z, var, nu2_cap, move):  # noqa: PLR0913
    """A node-node range in particle ``i`` (module doc: joint, one-sided, or refused);
    ``move = False``: likelihood only (and the reweighting of a ring's modes)."""
    single_a = _active(mlogw, i, a) == 1
    single_b = _active(mlogw, i, b) == 1
    if single_a and single_b:
        return _joint_update(mu, cov, i, a, _first_active(mlogw, i, a), b,
                             _first_active(mlogw, i, b), z, var, nu2_cap, move)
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
    return _update_modes(mu, cov, mlogw, i, multi, px, py, extra, z, var, nu2_cap, move)


@njit(cache=True)
def _joint_update(mu, cov, i, a, ma, b, mb, z, var, nu2_cap, move):  # noqa: PLR0913
    """Node-node range with both ends single Gaussians: both updated by one innovation
    (their induced cross-covariance dropped); ``move = False``: the likelihood only."""
    dx = mu[i, a, ma, 0] - mu[i, b, mb, 0]
    dy = mu[i, a, ma, 1] - mu[i, b, mb, 1]
    d = math.sqrt(dx * dx + dy * dy)
    if d < _MIN_RANGE_M:
        return math.nan, math.nan
    ux = dx / d
    uy = dy / d
    pa0 = cov[i, a, ma, 0] * ux + cov[i, a, ma, 1] * uy
    pa1 = cov[i, a, ma, 1] * ux + cov[i, a, ma, 2] * uy
    pb0 = cov[i, b, mb, 0] * ux + cov[i, b, mb, 1] * uy
    pb1 = cov[i, b, mb, 1] * ux + cov[i, b, mb, 2] * uy
    s = ux * (pa0 + pb0) + uy * (pa1 + pb1) + var
    nu = z - d
    nu2 = nu * nu / s
    loglik = -0.5 * (min(nu2, nu2_cap) + math.log(2.0 * math.pi * s))
    if not move or nu2 > nu2_cap:
        return loglik, nu2
    mu[i, a, ma, 0] += pa0 / s * nu
    mu[i, a, ma, 1] += pa1 / s * nu
    mu[i, b, mb, 0] -= pb0 / s * nu
    mu[i, b, mb, 1] -= pb1 / s * nu
    cov[i, a, ma, 0] -= pa0 * pa0 / s
    cov[i, a, ma, 1] -= pa0 * pa1 / s
    cov[i, a, ma, 2] -= pa1 * pa1 / s
    cov[i, b, mb, 0] -= pb0 * pb0 / s
    cov[i, b, mb, 1] -= pb0 * pb1 / s
    cov[i, b, mb, 2] -= pb1 * pb1 / s
    return loglik, nu2


@njit(cache=True)
def _update_group(  # noqa: PLR0913
    pose, mu, cov, mlogw, logw, slot_a, slots_b, z, var, nu2_cap, log_prune, log_collapse,
    merge_chi2, move_nodes,
):
    """One member's stacked ranges for every particle. Slots: -1 rover, >= 0 node slot
    (``_NO_NODE`` ranges are not passed in); ``move_nodes``: node-node ranges update the
    nodes (else they only weigh). Returns (weighted NIS, used, rejected)."""
    used = 0
    rejected = 0
    nis = 0.0
    w_sum = 0.0
    for i in range(pose.shape[0]):
        w_i = math.exp(logw[i])
        for k in range(z.shape[0]):
            a = slot_a
            b = slots_b[k]
            if a == -1 or b == -1:
                ll, nu2 = _update_modes(mu, cov, mlogw, i, b if a == -1 else a, pose[i, 0],
                                        pose[i, 1], 0.0, z[k], var, nu2_cap)
            else:
                ll, nu2 = _node_node(mu, cov, mlogw, i, a, b, z[k], var, nu2_cap, move_nodes)
            if math.isnan(ll):
                rejected += i == 0
                continue
            used += i == 0
            logw[i] += ll
            nis += w_i * nu2
        w_sum += w_i
        if mlogw.shape[2] > 1:
            for k in range(z.shape[0]):
                if slot_a >= 0:
                    _prune_modes(mu, cov, mlogw, i, slot_a, log_prune, log_collapse,
                                 merge_chi2)
                if slots_b[k] >= 0:
                    _prune_modes(mu, cov, mlogw, i, slots_b[k], log_prune, log_collapse,
                                 merge_chi2)
    return nis / max(w_sum, 1e-300), used, rejected


def low_variance_resample(weights: FloatArray, rng: np.random.Generator) -> np.ndarray:
    """Systematic (low-variance) resampling: indices (N,) of the particles kept, from one
    uniform draw; a particle of weight ``w`` is kept ``floor(N w)`` or ``ceil(N w)`` times."""
    n = weights.shape[0]
    positions = (rng.random() + np.arange(n)) / n
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0
    return np.searchsorted(cumulative, positions, side="right").astype(np.int64)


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
        "Rao-Blackwellized particle filter: particle paths, Gaussian-sum nodes on range rings"
    )
    options_model: ClassVar[type[StrictModel]] = RbpfOptions
    initializes_nodes: ClassVar[bool] = True

    def __init__(self, setup: EstimatorSetup, capacity_nodes: int = 16) -> None:
        super().__init__(setup)
        self.rng = setup.generator()
        n = self.options.particles
        self.pose = np.zeros((n, 4))
        self.pose[:, :3] = self.rng.multivariate_normal(
            np.asarray(setup.initial_pose, dtype=float), setup.initial_cov, size=n,
            method="eigh")
        self.with_scale = setup.odometry_scale == "state"
        self.pose[:, 3] = (self.rng.normal(1.0, setup.sigma_odometry_scale, n)
                           if self.with_scale else 1.0)
        self.bias = (self.rng.normal(0.0, setup.sigma_gyro_bias_radps, n)
                     if self.options.gyro_bias_state else np.zeros(n))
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

    def _set_modes(self, slot: int, range_m: float, var_range: float, bearings: FloatArray,
                   log_prior: FloatArray, var_azimuth: float, relative: bool) -> None:
        """Modes at ``bearings`` (absolute, or relative to each particle's heading) and
        range ``range_m`` from every particle, placed by the launch model."""
        m = bearings.shape[0]
        poses = self.pose[:, :3].T
        for k in range(m):
            azimuth = bearings[k] if relative else bearings[k] - poses[2]
            self.mu[:, slot, k] = landing_point(poses, range_m, azimuth).T
            if relative:
                self.cov[:, slot, k] = np.array([
                    _launch_cov(p, range_m, bearings[k], var_range, var_azimuth)
                    for p in self.pose[:, :3]])
            else:
                self.cov[:, slot, k] = _launch_cov(np.zeros(3), range_m, bearings[k],
                                                   var_range, var_azimuth)
        self.mlogw[:, slot, :] = -np.inf
        self.mlogw[:, slot, :m] = log_prior

    def _add_ring(self, node: int, radius_m: float, var_radius: float) -> None:
        self.pending.pop(node, None)
        o = self.options
        ring = ring_modes(radius_m, o.ring_spacing_m, o.max_ring_modes)
        slot = self._new_slot(node, ring.size)
        self._set_modes(slot, radius_m, var_radius, ring.azimuth_rad, ring.log_weight,
                        ring.var_azimuth_rad2, relative=False)

    # --- handlers -----------------------------------------------------------------------
    def predict(self, event: Odometry) -> None:
        self._resample_if_needed()
        s = self.setup
        n = self.n_particles
        if self.options.gyro_bias_state:
            sigma_w = s.sigma_gyro_white_radps
        else:
            sigma_w = s.sigma_turn_rate_radps
        speed = event.speed_mps + self.rng.normal(0.0, s.sigma_speed_mps, n)
        turn = event.turn_rate_radps + self.bias + self.rng.normal(0.0, sigma_w, n)
        moved = motion_step(self.pose.T, speed, turn, event.dt_s)
        moved[2] = wrap_angle(moved[2])
        self.pose = np.ascontiguousarray(moved.T)
        if self.options.gyro_bias_state:
            self.bias = self.bias + self.rng.normal(0.0, s.sigma_gyro_bias_walk_radps, n)

    def _resample_if_needed(self) -> None:
        w = self.weights()
        ess = float(1.0 / np.sum(w**2))
        self._history.append((ess, self._mean_modes(w)))
        if ess >= self.options.resample_ess * self.n_particles:
            return
        idx = low_variance_resample(w, self.rng)
        self.pose = self.pose[idx]
        self.bias = self.bias[idx]
        self.mu = self.mu[idx]
        self.cov = self.cov[idx]
        self.mlogw = self.mlogw[idx]
        self.logw = np.full(self.n_particles, -math.log(self.n_particles))
        if self.with_scale and self.options.scale_jitter > 0.0:
            self.pose[:, 3] += self.rng.normal(0.0, self.options.scale_jitter, self.n_particles)
        self.resamples += 1

    def _mean_modes(self, w: FloatArray) -> float:
        k = len(self.slots)
        if k == 0:
            return 0.0
        counts = np.isfinite(self.mlogw[:, :k, :]).sum(axis=(1, 2))
        return float(w @ counts)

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
                self._add_ring(pending[0], float(event.range_m[i]), event.sigma_m**2)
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
        slot_a = self._slot_code(event.member)
        known = slots != _NO_NODE
        unknown = int((~known).sum()) if slot_a != _NO_NODE else others.shape[0]
        self.stats.rejected += unknown
        if slot_a == _NO_NODE or not known.any():
            return
        o = self.options
        nis, used, rejected = _update_group(
            self.pose, self.mu, self.cov, self.mlogw, self.logw, slot_a, slots[known],
            z[known], event.sigma_m**2, o.lik_nu2_cap, math.log(o.mode_prune_ratio),
            math.log(o.collapse_weight), o.mode_merge_chi2, o.node_node == "update",
        )
        self.logw -= self.logw.max()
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

    # --- output -------------------------------------------------------------------------
    def rover_estimate(self) -> tuple[FloatArray, FloatArray]:
        w = self.weights()
        ref = self.pose[int(np.argmax(w)), :3]
        d = self.pose[:, :3] - ref
        d[:, 2] = wrap_angle(d[:, 2])
        mean_d = w @ d
        spread = d - mean_d
        mean = ref + mean_d
        mean[2] = wrap_angle(mean[2])
        cov = (spread.T * w) @ spread
        return mean, 0.5 * (cov + cov.T)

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
        steps = [*self._history, (self.ess(), self._mean_modes(w))]
        out: dict[str, Any] = {
            "particles": np.full(len(steps), self.n_particles, dtype=np.int64),
            "ess": np.array([s[0] for s in steps]),
            "node_modes": np.array([s[1] for s in steps]),
            "resamples": self.resamples,
            "ranges_before_init": self.ranges_before_init,
            "never_initialized": sorted(self.pending),
        }
        if self.with_scale:
            out["odometry_scale"] = float(w @ self.pose[:, 3])
            out["odometry_scale_std"] = float(math.sqrt(max(
                w @ (self.pose[:, 3] - out["odometry_scale"]) ** 2, 0.0)))
        return out
