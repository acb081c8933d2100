"""A team recording (several robots, e.g. TIERS): the joint estimate scored rover by rover,
against each rover's dead reckoning and against the same estimator run on each rover alone.

The joint run feeds the whole team's stream (every robot's odometry, robot-robot and
robot-beacon ranges) to one estimator that carries every rover in its state. A rover
*alone* (:func:`~phalanx.datasets.recording.rover_alone`) gets its own odometry and its own
beacon ranges only, with the same options and noise.

Odometry noise. The default, ``odometry_noise="matched"``, keeps the odometry sigmas the
file states (pyfg edge covariances, or the :class:`~phalanx.datasets.evaluate.RealDataNoise`
defaults) when the innovations accept them, and otherwise scales them by the factor of
:data:`NOISE_FACTORS` (``2^k``, ``k = 4 .. -8``) whose run gives a normalized innovation
squared per degree of freedom closest to 1 (covariance matching on the innovations, Mehra
1972). "Accept": the run's summed NIS inside the two-sided :data:`ACCEPT_LEVEL` chi-square
interval of its degrees of freedom (:func:`accepts`). The runs that decide are the joint
:data:`MATCHING_ESTIMATOR` (the EKF: cheap, and innovations are a filter's) with the same
options; the factor is then used by whichever estimator is evaluated, in the joint run
and, decided again the same way, for every rover alone. Only the ranges' innovations
decide, never the ground truth. Why not always the stated figure: a file's edge covariance
is often a converter's placeholder (TIERS states 1 cm and 0.29 deg for every 50 ms step,
which integrates to ~0.5 m and ~14 deg over its 122 s), and the innovations reject it: with
TIERS' stated noise the joint EKF's NIS/dof is 0.55 over 7,789 ranges where the 99 %
interval is 0.96-1.04, so the filter over-predicts its innovations and lets the ranges pull
its paths around. Why not always the closest factor: when the NIS barely changes with the
factor (a file whose stated noise is right: ``phalanx export team``), the closest is chosen
by chance and can be far off. ``"stated"`` uses the file's figure as it is.

Relinearization. A smoother's ``relinearize_position_m`` (1 m, chosen for nodes tens of
metres away) is lowered to :data:`RELINEARIZE_RANGE_FRACTION` of the recording's median
range when that is smaller (TIERS: 0.25 m), unless the options set it.

Range scale. The real-data defaults (:data:`~phalanx.datasets.evaluate.REAL_DATA_OPTIONS`)
estimate a common range bias and scale error. The scale needs a length that neither the
ranges nor the odometry measure: the distance between surveyed beacons. Without two of
them, scaling every range and every rover's odometry scale by one factor satisfies every
measurement alike (only the start poses hold against it), so the estimated range scale and
the odometry scales drift together: on TIERS (one landmark) the smoother settled at a range
scale error of +1.7 % and odometry scales 1-2 % short, and robot D's path went above its
dead reckoning. With fewer than :data:`SCALE_REFERENCE_BEACONS` surveyed beacons the range
scale is therefore pinned (prior std :data:`PINNED_RANGE_SCALE`) and only the bias is
estimated, in the joint run and in every rover alone, unless the options set
``sigma_range_scale`` themselves.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Final, Literal, TypeVar

import numpy as np
from scipy.stats import chi2

from phalanx.datasets.evaluate import (
    RealDataNoise,
    _construct,
    _rmse,
    evaluate_recording,
    with_initialization,
)
from phalanx.datasets.recording import (
    Mode,
    Recording,
    remove_standstill_biases,
    rover_alone,
    to_stream,
)
from phalanx.errors import ConfigError, DataError, SolverError, solver_errors
from phalanx.estimators import EstimatorOutput, estimator_class
from phalanx.events import EventStream, rover_member
from phalanx.types import FloatArray

SCALE_REFERENCE_BEACONS: Final[int] = 2
"""Surveyed beacons a team recording needs for the range scale error to be estimated."""
PINNED_RANGE_SCALE: Final[float] = 1e-4
"""Prior std of the range scale error without that reference (0.01 %: pinned against the
1-2 % at stake, and still a well-conditioned variable for every estimator)."""

NoiseChoice = Literal["stated", "matched"]
NOISE_FACTORS: Final[tuple[float, ...]] = tuple(2.0**k for k in range(4, -9, -1))
"""Odometry-noise factors (on the sigmas) tried by ``odometry_noise="matched"``: 16 down to
1/256, a factor 2 apart (module doc). The range spans a file that understates its noise
16-fold and a placeholder 256 times too large; a factor 2 is finer than the path error
resolves (TIERS: the joint EKF's path RMSE changes by at most 0.01 m between neighbours
around the chosen factor)."""
MATCHING_ESTIMATOR: Final[str] = "ekf"
"""The estimator whose innovations pick the odometry-noise factor for every estimator."""
ACCEPT_LEVEL: Final[float] = 0.99
"""Two-sided chi-square level at which a run's innovations accept the noise it assumed."""

RELINEARIZE_RANGE_FRACTION: Final[float] = 0.05
"""A smoother (isam2) relinearizes a position once it has moved this fraction of the
recording's median range: a change that turns a range's direction by 3 deg, the rationale of
the smoother's own default of 1 m (3 deg at 20 m, outdoor nodes tens of metres away). On
TIERS (median range 4.9 m: 0.25 m) the 1 m default left the landmark's linearization where
its 1 m prior put it, and the joint isam2 paths of 4 of 5 seeds above a robot's dead
reckoning."""

_Run = TypeVar("_Run")


@dataclass(frozen=True)
class RoverScore:
    """One rover of a team run (metres).

    ``path_rmse_m``: its joint-estimate position RMSE over its own poses;
    ``dead_reckoning_rmse_m``: its raw odometry's; ``alone_path_rmse_m``: the same
    estimator on this rover alone (NaN when not run); ``n_poses``: its poses;
    ``path_rmse_3d_m``: in a 3-D recording the joint-estimate RMSE with the height the
    rover knows (its integrated 3-D odometry) against its true one (NaN: 2-D).
    """

    name: str
    n_poses: int
    path_rmse_m: float
    dead_reckoning_rmse_m: float
    alone_path_rmse_m: float = math.nan
    alone_noise_factor: float = math.nan
    path_rmse_3d_m: float = math.nan


@dataclass(frozen=True)
class TeamEvaluation:
    """A joint estimate of a team recording and its scores.

    ``rovers``: per rover; ``path_rmse_m``: pooled over every rover's poses;
    ``beacon_error_m`` (N,) and ``beacon_rmse_m``: the final map against the survey;
    ``noise_factor``: the odometry-noise factor used (1 = stated); ``noise_nis_per_dof``:
    the matching EKF's NIS/dof at each of :data:`NOISE_FACTORS` (empty with the stated
    noise; NaN where that run failed); ``stream`` what the joint estimator was fed;
    ``beacon_rmse_3d_m``: in a 3-D recording the map's 3-D error (the beacons' surveyed
    heights, or their height states with ``node_height = "state"``; NaN: 2-D).
    """

    recording: Recording
    estimator: str
    mode: str
    stream: EventStream
    output: EstimatorOutput
    rovers: tuple[RoverScore, ...]
    path_rmse_m: float
    beacon_ids: tuple[int, ...]
    beacon_xy: FloatArray
    beacon_error_m: FloatArray
    beacon_rmse_m: float
    noise_factor: float
    noise_nis_per_dof: tuple[float, ...]
    n_ranges: int
    n_ranges_used: int
    n_ranges_rejected: int
    wall_time_s: float
    time_per_range_us: float
    options: dict[str, Any]
    beacon_rmse_3d_m: float = math.nan

    def summary(self) -> dict[str, Any]:
        """Flat values for printing and JSON (NaN as None)."""

        def clean(v: float) -> float | None:
            return None if math.isnan(v) else v

        return {
            "recording": self.recording.name,
            "estimator": self.estimator,
            "mode": self.mode,
            "n_rovers": len(self.rovers),
            "path_rmse_m": clean(self.path_rmse_m),
            "beacon_rmse_m": clean(self.beacon_rmse_m),
            "rovers": {r.name: {"n_poses": r.n_poses, "path_rmse_m": clean(r.path_rmse_m),
                                "dead_reckoning_rmse_m": clean(r.dead_reckoning_rmse_m),
                                "alone_path_rmse_m": clean(r.alone_path_rmse_m),
                                "alone_noise_factor": clean(r.alone_noise_factor),
                                "path_rmse_3d_m": clean(r.path_rmse_3d_m)}
                       for r in self.rovers},
            "beacon_rmse_3d_m": clean(self.beacon_rmse_3d_m),
            "noise_factor": self.noise_factor,
            "noise_nis_per_dof": {f"{f:g}": clean(v) for f, v in zip(
                NOISE_FACTORS, self.noise_nis_per_dof, strict=False)},
            "n_ranges": self.n_ranges,
            "n_ranges_used": self.n_ranges_used,
            "n_ranges_rejected": self.n_ranges_rejected,
            "wall_time_s": self.wall_time_s,
            "time_per_range_us": self.time_per_range_us,
            "options": self.options,
        }


def scaled_noise(recording: Recording, noise: RealDataNoise | None,
                 factor: float) -> tuple[Recording, RealDataNoise]:
    """``recording`` and ``noise`` with every odometry sigma (stated or default) times
    ``factor``."""
    noise = noise or RealDataNoise()
    if factor == 1.0:
        return recording, noise

    def times(v: float | None) -> float | None:
        return None if v is None else factor * v

    rec = replace(recording, sigma_speed_mps=times(recording.sigma_speed_mps),
                  sigma_turn_rate_radps=times(recording.sigma_turn_rate_radps))
    return rec, noise.scaled(factor)


def nis_per_dof(output: EstimatorOutput) -> float:
    """Mean normalized innovation squared per degree of freedom of a run (NaN if none)."""
    dof = float(output.nis_dof.sum())
    return float(output.nis.sum()) / dof if dof > 0 else math.nan


def accepts(output: EstimatorOutput, level: float = ACCEPT_LEVEL) -> bool:
    """Whether a run's innovations are consistent with the noise it assumed: its summed NIS
    inside the two-sided ``level`` interval of the chi-square law of its degrees of
    freedom (False without ranges)."""
    dof = float(output.nis_dof.sum())
    if dof <= 0:
        return False
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], dof)
    return bool(lo <= float(output.nis.sum()) <= hi)


def _closest_to_one(nis: list[float]) -> int:
    """Index of the NIS/dof closest to 1 on a log scale (NaN never wins)."""
    score = [abs(math.log(v)) if v > 0 and math.isfinite(v) else math.inf for v in nis]
    return int(np.argmin(score))


def _pick(factors: tuple[float, ...], nis: list[float], stated_accepted: bool) -> int:
    """The stated noise (factor 1) if its innovations accept it, else the factor whose
    NIS/dof is closest to 1. (Not the accepted factor nearest 1: a run that went wrong can
    pass the chi-square test by chance, its NIS raised by its own errors.)"""
    if stated_accepted and 1.0 in factors:
        return factors.index(1.0)
    return _closest_to_one(nis)


def _relinearization(recording: Recording, estimator: str, user: dict[str, Any]
                     ) -> dict[str, Any]:
    """The user's options, with a smoother's position relinearization threshold set to
    :data:`RELINEARIZE_RANGE_FRACTION` of the recording's median range when that is below
    the smoother's default (module doc) and the user has not set it."""
    fields = estimator_class(estimator).options_model.model_fields
    if "relinearize_position_m" not in fields or "relinearize_position_m" in user:
        return user
    default = float(fields["relinearize_position_m"].default)
    if recording.n_ranges == 0:
        return user
    value = RELINEARIZE_RANGE_FRACTION * float(np.median(recording.range_m))
    return {**user, "relinearize_position_m": value} if value < default else user


def _scale_reference(recording: Recording, estimator: str, user: dict[str, Any],
                     robust: bool, mode: Mode = "deployed") -> dict[str, Any]:
    """The user's options, with the range scale pinned when the estimator is given fewer
    than :data:`SCALE_REFERENCE_BEACONS` surveyed beacons (module doc; none in unknown mode)
    and takes the real-data range calibration."""
    surveyed = 0 if mode == "unknown" else int(np.sum(~np.isnan(recording.beacon_xy).any(
        axis=1)))
    fields = estimator_class(estimator).options_model.model_fields
    if (robust and surveyed < SCALE_REFERENCE_BEACONS and "sigma_range_scale" in fields
            and "sigma_range_scale" not in user):
        return {**user, "sigma_range_scale": PINNED_RANGE_SCALE}
    return user


def _joint_run(
    recording: Recording, estimator: str, sigma_prior_m: float, seed: int,
    user: dict[str, Any], noise: RealDataNoise | None, robust: bool, odometry_scale: str,
    factor: float, mode: Mode = "deployed", init_options: dict[str, Any] | None = None,
) -> tuple[EstimatorOutput, dict[str, Any], float, EventStream]:
    rng = np.random.default_rng(seed)
    stream = to_stream(recording, mode, sigma_prior_m, rng)
    rec, nz = scaled_noise(recording, noise, factor)
    cls = estimator_class(estimator)
    est, opts = _construct(cls, estimator, rec, nz, user, robust, odometry_scale,
                           int(rng.integers(0, 2**63 - 1)))
    # in unknown mode every rover's ranges, against its own current estimate, place a beacon
    est = with_initialization(est, cls, estimator, mode, init_options)
    start = time.perf_counter()
    with solver_errors(f"{recording.source}: estimator '{estimator}'"):
        output = est.run(stream)
    return output, opts, time.perf_counter() - start, stream


def _matched(
    run: Callable[[str, dict[str, Any], float], _Run],
    output_of: Callable[[_Run], EstimatorOutput], recording: Recording, estimator: str,
    options: dict[str, Any], robust: bool, mode: Mode, factors: tuple[float, ...],
) -> tuple[_Run, float, tuple[float, ...]]:
    """``run(estimator, options, factor)`` at the odometry-noise factor that the
    :data:`MATCHING_ESTIMATOR`'s innovations pick (module doc), that factor and the NIS/dof
    of every trial. ``options``: the user's (the range-scale pin is added for each estimator
    as it accepts it). One factor: that run, no trials."""
    user = _relinearization(recording, estimator, _scale_reference(
        recording, estimator, options, robust, mode))
    if len(factors) == 1:
        return run(estimator, user, factors[0]), factors[0], ()
    fields = estimator_class(MATCHING_ESTIMATOR).options_model.model_fields
    # the estimator's own options that the EKF also takes (the robust weights, the range
    # calibration); the rest (a smoother's lag, a filter's particles) do not concern it
    shared = options if estimator == MATCHING_ESTIMATOR else {
        k: v for k, v in options.items() if k in fields}
    matching = _scale_reference(recording, MATCHING_ESTIMATOR, shared, robust, mode)
    trials: list[_Run | None] = []
    for f in factors:
        try:
            trials.append(run(MATCHING_ESTIMATOR, matching, f))
        except SolverError:  # a factor the filter cannot run with is not a candidate
            trials.append(None)
    outputs = [None if t is None else output_of(t) for t in trials]
    nis = [math.nan if o is None else nis_per_dof(o) for o in outputs]
    stated = outputs[factors.index(1.0)] if 1.0 in factors else None
    best = _pick(factors, nis, stated is not None and accepts(stated))
    chosen = trials[best]
    if estimator == MATCHING_ESTIMATOR and chosen is not None:
        return chosen, factors[best], tuple(nis)
    return run(estimator, user, factors[best]), factors[best], tuple(nis)


def _alone(
    recording: Recording, rover: int, estimator: str, sigma_prior_m: float, seed: int,
    options: dict[str, Any], noise: RealDataNoise | None, robust: bool, odometry_scale: str,
    factors: tuple[float, ...], mode: Mode = "deployed",
    init_options: dict[str, Any] | None = None,
) -> tuple[float, float]:
    """Path RMSE and noise factor of rover ``rover`` alone (the factor its NIS picks)."""
    own = rover_alone(recording, rover)

    def run(name: str, opts: dict[str, Any], factor: float) -> Any:
        rec, nz = scaled_noise(own, noise, factor)
        return evaluate_recording(rec, name, mode, sigma_prior_m, seed, opts, nz, robust,
                                  init_options, standstill_bias=robust,
                                  odometry_scale=odometry_scale)

    result, factor, _ = _matched(run, lambda r: r.output, own, estimator,
                                 options, robust, mode, factors)
    return result.path_rmse_m, factor


def evaluate_team(
    recording: Recording,
    estimator: str = "ekf",
    sigma_prior_m: float = 1.0,
    seed: int = 0,
    options: dict[str, Any] | None = None,
    noise: RealDataNoise | None = None,
    robust: bool = True,
    odometry_scale: str = "state",
    odometry_noise: NoiseChoice = "matched",
    alone: bool = True,
    mode: Mode = "deployed",
    init_options: dict[str, Any] | None = None,
) -> TeamEvaluation:
    """The joint estimate of a team recording, scored per rover; with ``alone`` each rover
    also runs alone. ``mode``: ``"deployed"`` (beacons start from their survey plus seeded
    noise of ``sigma_prior_m``) or ``"unknown"`` (no beacon position is given: an online
    estimator is wrapped in :class:`~phalanx.estimators.initialization.
    DelayedInitialization`, which multilaterates each beacon from the ranges of every rover
    against that rover's own estimate, then replays the team's history; the rovers' start
    poses stay known, they fix the frame). Parameters as
    :func:`~phalanx.datasets.evaluate.evaluate_recording`, plus ``odometry_noise`` (module
    doc)."""
    if odometry_noise not in ("stated", "matched"):
        raise ConfigError(f"odometry_noise: expected stated or matched, got '{odometry_noise}'")
    if not estimator_class(estimator).supports_team:
        raise ConfigError(f"estimator '{estimator}' handles one rover; a team recording needs "
                          "a team estimator (ekf, ukf, isam2, batch, ekf_batch, mhekf, rbpf)")
    if mode not in ("deployed", "unknown"):
        raise ConfigError(f"mode: expected deployed or unknown, got '{mode}'")
    if mode == "deployed" and np.isnan(recording.beacon_xy).any():
        raise ConfigError(f"{recording.source}: deployed mode needs the surveyed position of "
                          "every beacon (mode 'unknown' places them from the ranges)")
    user = dict(options or {})
    used = remove_standstill_biases(recording) if robust else recording
    factors = NOISE_FACTORS if odometry_noise == "matched" else (1.0,)

    def run(name: str, opts: dict[str, Any], factor: float) -> tuple[
            EstimatorOutput, dict[str, Any], float, EventStream]:
        return _joint_run(used, name, sigma_prior_m, seed, opts, noise, robust,
                          odometry_scale, factor, mode, init_options)

    (output, opts, wall, stream), factor, nis = _matched(
        run, lambda r: r[0], recording, estimator, user, robust, mode, factors)
    n_ranges = int(stream.range_m.shape[0])
    scores, est_all, true_all = [], [], []
    for r in range(recording.n_rovers):
        steps = recording.rover_steps(r)
        truth = recording.rover_true_poses(r)
        if truth is None:
            raise DataError(f"{recording.source}: a team recording without ground truth "
                            "cannot be scored")
        est = output.rover_track(r)[0][steps]
        err = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
        dr = np.linalg.norm(recording.rover_dead_reckoning(r)[:, :2] - truth[:, :2], axis=1)
        alone_rmse, alone_factor = math.nan, math.nan
        if alone:
            alone_rmse, alone_factor = _alone(recording, r, estimator, sigma_prior_m, seed,
                                              user, noise, robust, odometry_scale, factors,
                                              mode, init_options)
        name = recording.robots[r] if recording.robots else str(r)
        err_3d = math.nan
        if recording.true_z_m is not None and recording.rover_z_m is not None:
            err_3d = _rmse(np.hypot(err, recording.rover_z_m[steps, r]
                                    - recording.true_z_m[steps, r]))
        scores.append(RoverScore(name, int(steps.size), _rmse(err), _rmse(dr), alone_rmse,
                                 alone_factor, err_3d))
        est_all.append(est[:, :2])
        true_all.append(truth[:, :2])
    ids = tuple(int(b) for b in recording.beacon_ids)
    slot = {node: i for i, node in enumerate(output.final.node_ids)}
    xy = np.array([output.final.node_xy[slot[b]] if b in slot else [np.nan, np.nan]
                   for b in ids]).reshape(-1, 2)
    beacon_err = np.linalg.norm(xy - recording.beacon_xy, axis=1)
    beacon_3d = math.nan
    if recording.beacon_z_m is not None and output.final.node_z_m is not None:
        z = np.array([output.final.node_z_m[slot[b]] if b in slot else np.nan for b in ids])
        beacon_3d = _rmse(np.hypot(beacon_err, z - recording.beacon_z_m))
    pooled = np.linalg.norm(np.concatenate(est_all) - np.concatenate(true_all), axis=1)
    return TeamEvaluation(
        recording=recording, estimator=estimator, mode=mode, stream=stream,
        output=output,
        rovers=tuple(scores), path_rmse_m=_rmse(pooled), beacon_ids=ids, beacon_xy=xy,
        beacon_error_m=beacon_err, beacon_rmse_m=_rmse(beacon_err),
        noise_factor=factor, noise_nis_per_dof=nis, n_ranges=n_ranges,
        n_ranges_used=output.n_ranges_used,
        n_ranges_rejected=output.n_ranges_rejected, wall_time_s=wall,
        time_per_range_us=1e6 * wall / max(n_ranges, 1), options=opts,
        beacon_rmse_3d_m=beacon_3d,
    )


# Held-out-style variants of a team recording (as phalanx.datasets.variants for one rover):
# the same kind of data differing in what a default could have been fitted to, the start,
# the team's make-up and the range rate.

def drop_robot(recording: Recording, rover: int) -> Recording:
    """``recording`` without rover ``rover``: its steps, its ground truth and every range it
    took part in (to beacons and to the other rovers) removed; the rovers after it move up
    one. The team keeps at least two rovers."""
    n = recording.n_rovers
    if n < 3 or not 0 <= rover < n:
        raise ConfigError(f"{recording.name}: cannot drop rover {rover} from a team of {n} "
                          "(rovers 0..n-1; at least two must stay)")
    kept = recording.rovers_of_steps != rover
    # team step k (after rows 0..k-1) becomes the count of kept rows among those rows
    new_step = np.concatenate([[0], np.cumsum(kept)])
    member = rover_member(rover)
    keep = (recording.range_from != member) & (recording.range_to != member)
    steps = recording.range_steps()[keep]

    def moved_up(m: np.ndarray) -> np.ndarray:
        return np.where(m < member, m + 1, m)  # rover r > rover is member -1-r < member

    others = np.array([r for r in range(n) if r != rover])
    rows = np.concatenate([[0], np.flatnonzero(kept) + 1])
    rover_of = recording.rovers_of_steps[kept]
    assert recording.start_poses is not None and recording.team_true_poses is not None
    return replace(
        recording, name=f"{recording.name}-{recording.robots[rover]}",
        times_s=recording.times_s[rows], odometry=recording.odometry[kept],
        start_pose=recording.start_poses[others[0]].copy(),
        range_t_s=recording.range_t_s[keep], range_from=moved_up(recording.range_from[keep]),
        range_to=moved_up(recording.range_to[keep]), range_m=recording.range_m[keep],
        robots=tuple(recording.robots[r] for r in others),
        odometry_rover=np.where(rover_of > rover, rover_of - 1, rover_of),
        start_poses=recording.start_poses[others].copy(),
        team_true_poses=recording.team_true_poses[rows][:, others],
        range_steps_given=np.where(steps >= 0, new_step[np.maximum(steps, 0)], -1),
        notes=(*recording.notes, f"robot {recording.robots[rover]} dropped"),
        **_heights_at(recording, rows, others))


def _heights_at(recording: Recording, rows: Any, rovers: Any = slice(None)) -> dict[str, Any]:
    """A 3-D team recording's heights (K+1, R) at team steps ``rows`` of ``rovers`` (none
    for a 2-D one): what a variant keeps of them."""
    if recording.rover_z_m is None or recording.true_z_m is None:
        return {}
    return {"rover_z_m": recording.rover_z_m[rows][:, rovers],
            "true_z_m": recording.true_z_m[rows][:, rovers]}


def team_later_start(recording: Recording, start_s: float) -> Recording:
    """``recording`` from ``start_s`` seconds after its start: every rover starts at its
    true pose then (its own latest pose, as the original starts are the truth's), with the
    ranges from that step on."""
    truth = recording.team_true_poses
    if truth is None:
        raise ConfigError(f"{recording.name}: a later start needs the team's ground truth")
    k = int(np.searchsorted(recording.times_s, recording.times_s[0] + start_s))
    if not 0 < k < recording.n_steps:
        raise ConfigError(f"{recording.name}: start_s {start_s:g} is outside the recording")
    if not np.isfinite(truth[k]).all():
        raise ConfigError(f"{recording.name}: no true pose of every rover at {start_s:g} s")
    steps = recording.range_steps()
    keep = steps >= k
    return replace(
        recording, name=f"{recording.name}@{start_s:g}s", times_s=recording.times_s[k:],
        odometry=recording.odometry[k:], start_pose=truth[k, 0].copy(),
        range_t_s=recording.range_t_s[keep], range_from=recording.range_from[keep],
        range_to=recording.range_to[keep], range_m=recording.range_m[keep],
        odometry_rover=recording.rovers_of_steps[k:].copy(), start_poses=truth[k].copy(),
        team_true_poses=truth[k:], range_steps_given=steps[keep] - k,
        notes=(*recording.notes, f"started {start_s:g} s late (team step {k})"),
        **_heights_at(recording, slice(k, None)))


def thin_ranges(recording: Recording, every: int) -> Recording:
    """``recording`` with every ``every``-th range only (the first, the ``every+1``-th, ...
    in time order): a slower ranging rate."""
    if every < 1:
        raise ConfigError(f"{recording.name}: every must be 1 or more, got {every}")
    keep = np.arange(recording.n_ranges) % every == 0
    given = recording.range_steps_given
    return replace(
        recording, name=f"{recording.name}/ranges{every}",
        range_t_s=recording.range_t_s[keep], range_from=recording.range_from[keep],
        range_to=recording.range_to[keep], range_m=recording.range_m[keep],
        range_steps_given=None if given is None else given[keep],
        notes=(*recording.notes, f"every {every}th range kept"))


def team_variants(recording: Recording) -> tuple[Recording, ...]:
    """The held-out-style variants of a team recording: started 30 s and 60 s late, each
    rover dropped in turn (teams of three or more), every 2nd and every 4th range."""
    span = float(recording.times_s[-1] - recording.times_s[0])
    late = tuple(team_later_start(recording, s) for s in (30.0, 60.0) if s < span / 2)
    dropped = tuple(drop_robot(recording, r) for r in range(recording.n_rovers)) if (
        recording.n_rovers >= 3) else ()
    return (*late, *dropped, thin_ranges(recording, 2), thin_ranges(recording, 4))
