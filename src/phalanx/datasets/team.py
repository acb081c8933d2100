"""A team recording (several robots, e.g. TIERS): the joint estimate scored rover by rover,
against each rover's dead reckoning and against the same estimator run on each rover alone.

The joint run feeds the whole team's stream (every robot's odometry, robot-robot and
robot-beacon ranges) to one estimator that carries every rover in its state. A rover
*alone* (:func:`~phalanx.datasets.recording.rover_alone`) gets its own odometry and its own
beacon ranges only, with the same options and noise.

Odometry noise. ``odometry_noise="stated"`` uses the sigmas the file states (pyfg edge
covariances) or the :class:`~phalanx.datasets.evaluate.RealDataNoise` defaults.
``"matched"`` scales them by the factor ``2^-k`` (``k = 0..7``) whose run gives a
normalized innovation squared per degree of freedom closest to 1 (covariance matching on
the innovations, Mehra 1972): it uses the ranges only, never the ground truth, and is
applied to the joint run and to every rover alone in the same way. Converted files often
state one placeholder covariance for every edge (TIERS: 1 cm and 0.29 deg per step, whereas
the dead reckoning drifts ten times less), and a filter that trusts such a figure lets the
ranges pull its paths around.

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
from dataclasses import dataclass, replace
from typing import Any, Final, Literal

import numpy as np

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
from phalanx.errors import ConfigError, DataError, solver_errors
from phalanx.estimators import EstimatorOutput, estimator_class
from phalanx.events import EventStream
from phalanx.types import FloatArray

SCALE_REFERENCE_BEACONS: Final[int] = 2
"""Surveyed beacons a team recording needs for the range scale error to be estimated."""
PINNED_RANGE_SCALE: Final[float] = 1e-4
"""Prior std of the range scale error without that reference (0.01 %: pinned against the
1-2 % at stake, and still a well-conditioned variable for every estimator)."""

NoiseChoice = Literal["stated", "matched"]
NOISE_FACTORS: Final[tuple[float, ...]] = tuple(2.0**-k for k in range(8))
"""Odometry-noise factors tried by ``odometry_noise="matched"``."""


@dataclass(frozen=True)
class RoverScore:
    """One rover of a team run (metres).

    ``path_rmse_m``: its joint-estimate position RMSE over its own poses;
    ``dead_reckoning_rmse_m``: its raw odometry's; ``alone_path_rmse_m``: the same
    estimator on this rover alone (NaN when not run); ``n_poses``: its poses.
    """

    name: str
    n_poses: int
    path_rmse_m: float
    dead_reckoning_rmse_m: float
    alone_path_rmse_m: float = math.nan
    alone_noise_factor: float = math.nan


@dataclass(frozen=True)
class TeamEvaluation:
    """A joint estimate of a team recording and its scores.

    ``rovers``: per rover; ``path_rmse_m``: pooled over every rover's poses;
    ``beacon_error_m`` (N,) and ``beacon_rmse_m``: the final map against the survey;
    ``noise_factor``: the odometry-noise factor used (1 = stated); ``stream`` what the
    joint estimator was fed.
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
    n_ranges: int
    n_ranges_used: int
    n_ranges_rejected: int
    wall_time_s: float
    time_per_range_us: float
    options: dict[str, Any]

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
                                "alone_noise_factor": clean(r.alone_noise_factor)}
                       for r in self.rovers},
            "noise_factor": self.noise_factor,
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


def _closest_to_one(nis: list[float]) -> int:
    """Index of the NIS/dof closest to 1 on a log scale (NaN never wins)."""
    score = [abs(math.log(v)) if v > 0 and math.isfinite(v) else math.inf for v in nis]
    return int(np.argmin(score))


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


def _alone(
    recording: Recording, rover: int, estimator: str, sigma_prior_m: float, seed: int,
    options: dict[str, Any], noise: RealDataNoise | None, robust: bool, odometry_scale: str,
    factors: tuple[float, ...], mode: Mode = "deployed",
    init_options: dict[str, Any] | None = None,
) -> tuple[float, float]:
    """Path RMSE and noise factor of rover ``rover`` alone (the factor its NIS picks)."""
    runs = []
    for f in factors:
        rec, nz = scaled_noise(rover_alone(recording, rover), noise, f)
        runs.append(evaluate_recording(rec, estimator, mode, sigma_prior_m, seed,
                                       options, nz, robust, init_options,
                                       standstill_bias=robust, odometry_scale=odometry_scale))
    best = _closest_to_one([nis_per_dof(r.output) for r in runs])
    return runs[best].path_rmse_m, factors[best]


def evaluate_team(
    recording: Recording,
    estimator: str = "ekf",
    sigma_prior_m: float = 1.0,
    seed: int = 0,
    options: dict[str, Any] | None = None,
    noise: RealDataNoise | None = None,
    robust: bool = True,
    odometry_scale: str = "state",
    odometry_noise: NoiseChoice = "stated",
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
                          "a team estimator (ekf, ukf, isam2, batch)")
    if mode not in ("deployed", "unknown"):
        raise ConfigError(f"mode: expected deployed or unknown, got '{mode}'")
    if mode == "deployed" and np.isnan(recording.beacon_xy).any():
        raise ConfigError(f"{recording.source}: deployed mode needs the surveyed position of "
                          "every beacon (mode 'unknown' places them from the ranges)")
    user = _scale_reference(recording, estimator, dict(options or {}), robust, mode)
    used = remove_standstill_biases(recording) if robust else recording
    factors = NOISE_FACTORS if odometry_noise == "matched" else (1.0,)
    runs = [_joint_run(used, estimator, sigma_prior_m, seed, user, noise, robust,
                       odometry_scale, f, mode, init_options) for f in factors]
    best = _closest_to_one([nis_per_dof(r[0]) for r in runs])
    output, opts, wall, stream = runs[best]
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
        scores.append(RoverScore(name, int(steps.size), _rmse(err), _rmse(dr), alone_rmse,
                                 alone_factor))
        est_all.append(est[:, :2])
        true_all.append(truth[:, :2])
    ids = tuple(int(b) for b in recording.beacon_ids)
    slot = {node: i for i, node in enumerate(output.final.node_ids)}
    xy = np.array([output.final.node_xy[slot[b]] if b in slot else [np.nan, np.nan]
                   for b in ids]).reshape(-1, 2)
    beacon_err = np.linalg.norm(xy - recording.beacon_xy, axis=1)
    pooled = np.linalg.norm(np.concatenate(est_all) - np.concatenate(true_all), axis=1)
    return TeamEvaluation(
        recording=recording, estimator=estimator, mode=mode, stream=stream,
        output=output,
        rovers=tuple(scores), path_rmse_m=_rmse(pooled), beacon_ids=ids, beacon_xy=xy,
        beacon_error_m=beacon_err, beacon_rmse_m=_rmse(beacon_err),
        noise_factor=factors[best], n_ranges=n_ranges, n_ranges_used=output.n_ranges_used,
        n_ranges_rejected=output.n_ranges_rejected, wall_time_s=wall,
        time_per_range_us=1e6 * wall / max(n_ranges, 1), options=opts,
    )
