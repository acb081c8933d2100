"""Run an estimator on a recording and score it against the recording's ground truth.

Real-data defaults (documented, not fitted to any one file) live in
:class:`RealDataNoise`: a wheeled ground robot with wheel odometry, whose distance and
heading errors grow as random walks, plus an odometry scale error estimated as a state; UWB
ranges with non-line-of-sight outliers, handled by Huber weights and innovation gating
(``huber_k``, ``gate_sigma``) for every estimator that accepts them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from phalanx.datasets.recording import (
    MODES,
    STANDSTILL_SPEED_MPS,
    Mode,
    Recording,
    driving_range_spread,
    remove_turn_rate_bias,
    standstill_range_spread,
    standstill_turn_rate_bias,
    standstill_turn_rate_noise,
    to_stream,
)
from phalanx.errors import ConfigError, DataError, solver_errors
from phalanx.estimators import EstimatorOutput, EstimatorSetup, estimator_class
from phalanx.events import EventStream
from phalanx.models.motion import MotionNoise
from phalanx.types import FloatArray

REAL_DATA_OPTIONS: dict[str, Any] = {
    "huber_k": 2.0,
    "gate_sigma": 5.0,
    "calibrate_range": True,
    "sigma_range_scale": 0.1,
    "sigma_range_bias_m": 1.0,
}
"""Estimator options used on real data when the estimator accepts them: Huber weights
beyond 2 sigma and a 5-sigma innovation gate against non-line-of-sight outliers; a common
range scale error and bias as states with priors of 10 % and 1 m (uncalibrated UWB radios:
clock-rate and antenna-delay errors of that order are common; Plaza 2's ranges are about
7 % long)."""


@dataclass(frozen=True)
class RealDataNoise:
    """Process noise a filter assumes on real ground-robot data with wheel odometry.

    The odometry errors grow with the motion, not with time
    (:class:`~phalanx.models.motion.MotionNoise`): per metre driven and per radian turned,
    and not at all while the odometry says the rover stands still. A small white speed
    noise (a density, per-step sigma ``q / sqrt(dt)`` with the median period) keeps a
    smoother's odometry factors full rank; there is no white heading noise (no gyro).

    Attributes
    ----------
    q_distance_m_per_sqrt_m : distance random walk, 0.03 m/sqrt(m): 0.3 m after 100 m
        (wheel slip of about 1 % over 10 m).
    q_heading_rad_per_sqrt_m : heading random walk per distance, 0.003 rad/sqrt(m): 1.7 deg
        after 100 m straight (wheel-radius mismatch and uneven ground).
    q_turn_rad_per_sqrt_rad : heading random walk per angle turned, 0.02 rad/sqrt(rad):
        2.9 deg after a full turn, 0.8 % (skid-steer slip while turning).
    q_speed_white_m_per_sqrt_s : white speed noise density, 0.005 m/sqrt(s) (a floor).
    q_heading_white_rad_per_sqrt_s : white heading (turn-rate) noise density; default
        ``None``: the spread of the turn rates the recording reports during its initial
        standstill (:func:`~phalanx.datasets.recording.standstill_turn_rate_noise`: a heading
        sensor with a noisy rate at a standstill is a gyro, and that is its white noise;
        Plaza 2: 0.00027 rad/sqrt(s)), 0 without a standstill (wheel odometry has no heading
        error while it stands). The time-based model phalanx used before the motion-scaled
        one is :meth:`time_based` (``bench_plaza_variants.py --time-based`` compares them).
    standstill_speed_mps, standstill_turn_rate_radps : odometry at or below both is a
        standstill: :data:`~phalanx.datasets.recording.STANDSTILL_SPEED_MPS` (5 cm/s, the
        one standstill speed of the real-data code, chosen there) and 0.02 rad/s (1.1 deg/s,
        twice the prior std of an uncalibrated turn-rate bias: a biased gyro at rest still
        counts as standing).
    sigma_odometry_scale : prior std of the odometry scale state (SPEC.md: 5 %).
    sigma_turn_scale : prior std of the turn-scale state, 3 % (skid-steer and differential
        drives misjudge turns by a few per cent: track width, tyre slip).
    sigma_start_xy_m, sigma_start_heading_rad : start pose uncertainty (the ground truth's
        first fix, RTK grade: 0.05 m; heading from it: 2 deg).
    sigma_turn_rate_bias_rad_s : prior std of a turn-rate bias state, carried only where the
        recording has no initial standstill to measure the bias on
        (:func:`~phalanx.datasets.recording.standstill_turn_rate_bias`): 0.01 rad/s
        (0.6 deg/s), the order of an uncalibrated yaw-rate bias; a constant (no walk).
    """

    q_distance_m_per_sqrt_m: float = 0.03
    q_heading_rad_per_sqrt_m: float = 0.003
    q_turn_rad_per_sqrt_rad: float = 0.02
    q_speed_white_m_per_sqrt_s: float = 0.005
    q_heading_white_rad_per_sqrt_s: float | None = None
    standstill_speed_mps: float = STANDSTILL_SPEED_MPS
    standstill_turn_rate_radps: float = 0.02
    sigma_odometry_scale: float = 0.05
    sigma_turn_scale: float = 0.03
    sigma_start_xy_m: float = 0.05
    sigma_start_heading_rad: float = math.radians(2.0)
    sigma_turn_rate_bias_rad_s: float = 0.01

    def scaled(self, factor: float) -> RealDataNoise:
        """The same defaults with every odometry noise density times ``factor``."""
        return replace(
            self,
            q_distance_m_per_sqrt_m=factor * self.q_distance_m_per_sqrt_m,
            q_heading_rad_per_sqrt_m=factor * self.q_heading_rad_per_sqrt_m,
            q_turn_rad_per_sqrt_rad=factor * self.q_turn_rad_per_sqrt_rad,
            q_speed_white_m_per_sqrt_s=factor * self.q_speed_white_m_per_sqrt_s,
            q_heading_white_rad_per_sqrt_s=None if self.q_heading_white_rad_per_sqrt_s is None
            else factor * self.q_heading_white_rad_per_sqrt_s,
        )

    @classmethod
    def time_based(cls) -> RealDataNoise:
        """The model before the motion-scaled one (until commit 0eb121c): white speed and
        heading noise of 0.03 m/sqrt(s) and 0.015 rad/sqrt(s) whether the rover moves or
        not, no turn-scale state. Kept for comparison, not as a default."""
        return cls(q_distance_m_per_sqrt_m=0.0, q_heading_rad_per_sqrt_m=0.0,
                   q_turn_rad_per_sqrt_rad=0.0, q_speed_white_m_per_sqrt_s=0.03,
                   q_heading_white_rad_per_sqrt_s=0.015, sigma_turn_scale=0.0)

    @property
    def start_cov(self) -> FloatArray:
        """(3, 3) start pose covariance."""
        return np.diag([self.sigma_start_xy_m**2, self.sigma_start_xy_m**2,
                        self.sigma_start_heading_rad**2])

    @property
    def motion(self) -> MotionNoise:
        """The motion-scaled part as the model's :class:`MotionNoise`."""
        return MotionNoise(
            q_distance_m_per_sqrt_m=self.q_distance_m_per_sqrt_m,
            q_heading_rad_per_sqrt_m=self.q_heading_rad_per_sqrt_m,
            q_turn_rad_per_sqrt_rad=self.q_turn_rad_per_sqrt_rad,
            standstill_speed_mps=self.standstill_speed_mps,
            standstill_turn_rate_radps=self.standstill_turn_rate_radps,
        )


FRAME_PIN_STD = 1e-6
"""Start-pose std (m and rad) of an estimation whose frame is pinned at the start pose
(unknown mode, :func:`with_start_uncertainty`): zero in principle, this keeps the
covariance positive definite."""


def range_sigma(recording: Recording, standstill_speed_mps: float = STANDSTILL_SPEED_MPS
                ) -> tuple[float, str]:
    """The range std the estimators are told on ``recording`` and where it comes from.

    A file that states its range noise (a pyfg variance) is taken at its word; otherwise
    the spread of the ranges while the rover drives
    (:func:`~phalanx.datasets.recording.driving_range_spread`: most ranges are taken while
    driving, and they are noisier than at a standstill); without enough of those, the
    spread while it stands still
    (:func:`~phalanx.datasets.recording.standstill_range_spread`); without either, the
    loader's value for its radios. Both spreads need neither ground truth nor an estimator.
    """
    if recording.sigma_range_stated:
        return recording.sigma_range_m, "stated by the file"
    driving = driving_range_spread(recording, standstill_speed_mps)
    if math.isfinite(driving.sigma_m):
        return driving.sigma_m, (f"spread of {driving.n_ranges} ranges while driving "
                                 f"({driving.n_pairs} radio pairs)")
    spread = standstill_range_spread(recording, standstill_speed_mps)
    if math.isfinite(spread.sigma_m):
        return spread.sigma_m, (f"spread of {spread.n_ranges} ranges at a standstill "
                                f"({spread.n_groups} radio pairs and stretches)")
    return recording.sigma_range_m, ("the loader's value for its radios (no stretch with "
                                     "enough ranges to measure it on)")


def with_start_uncertainty(
    output: EstimatorOutput, start_pose: FloatArray, start_cov: FloatArray
) -> EstimatorOutput:
    """``output`` of an estimation with the frame pinned at ``start_pose`` (3,), with the
    start pose's uncertainty ``start_cov`` (3, 3) composed into every covariance.

    Without beacon priors only the start pose fixes the frame: ranges and odometry do not
    change when the whole solution moves rigidly. So the posterior factors exactly into the
    start pose's prior and the solution's shape given the start pose; estimating the shape
    with the start pose fixed keeps a linearised filter from gaining information about the
    rigid rotation that no range carries (the EKF-SLAM inconsistency along unobservable
    directions; Huang, Mourikis and Roumeliotis, 2008), and the start pose's uncertainty is
    added afterwards to first order: a point ``p`` moves by ``d + dtheta J (p - p0)`` when
    the start pose moves by ``(d, dtheta)`` (``J`` the 90-degree rotation), the heading by
    ``dtheta``.
    """

    def lever(xy: FloatArray) -> FloatArray:
        """(..., 2, 3) Jacobian of world positions ``xy`` (..., 2) on the start pose."""
        rel = xy - start_pose[:2]
        g = np.zeros((*xy.shape[:-1], 2, 3))
        g[..., 0, 0] = g[..., 1, 1] = 1.0
        g[..., 0, 2] = -rel[..., 1]
        g[..., 1, 2] = rel[..., 0]
        return g

    def pose_cov(pose: FloatArray, cov: FloatArray) -> FloatArray:
        g = np.zeros((*pose.shape[:-1], 3, 3))
        g[..., :2, :] = lever(pose[..., :2])
        g[..., 2, 2] = 1.0
        return cov + g @ start_cov @ np.swapaxes(g, -1, -2)

    final = output.final
    g_nodes = lever(final.node_xy)  # (n, 2, 3)
    g_map = g_nodes.reshape(-1, 3)  # (2n, 3)
    final = replace(final, rover_cov=pose_cov(final.rover_pose, final.rover_cov),
                    map_cov=final.map_cov + g_map @ start_cov @ g_map.T)
    if final.node_cov_3d is not None:
        # a rigid motion of the start pose in the plane leaves the node heights as they are
        g_3d = np.zeros((len(g_nodes), 3, 3))
        g_3d[:, :2, :] = g_nodes
        g_3d = g_3d.reshape(-1, 3)  # (3n, 3)
        final = replace(final, node_cov_3d=final.node_cov_3d + g_3d @ start_cov @ g_3d.T)
    return replace(output, rover_cov=pose_cov(output.rover_pose, output.rover_cov),
                   final=final)


def real_data_setup(
    recording: Recording,
    noise: RealDataNoise | None = None,
    options: dict[str, Any] | None = None,
    odometry_scale: str = "state",
    seed: int | None = None,
    pin_start: bool = False,
    bias_state: bool = False,
) -> EstimatorSetup:
    """The :class:`EstimatorSetup` for ``recording`` with the documented defaults; ``seed``
    seeds the estimator's generator. A team recording gives every rover its start pose with
    the same uncertainty, independent between rovers. ``pin_start``: the start pose's std
    is :data:`FRAME_PIN_STD` (the frame pinned there, see :func:`with_start_uncertainty`).
    ``bias_state``: the turn-rate bias is a state with prior std
    ``noise.sigma_turn_rate_bias_rad_s`` (no standstill calibrated it).

    A recording that states its odometry covariances (pyfg edges) is taken at its word:
    its white sigmas, without the motion-scaled defaults and the turn-scale state. A 3-D
    recording gives its heights (:meth:`Recording.member_heights`): 3-D ranges.
    """
    noise = noise or RealDataNoise()
    dt = float(np.median(recording.odometry[:, 1]))
    cov = FRAME_PIN_STD**2 * np.eye(3) if pin_start else noise.start_cov
    team = recording.start_poses is not None
    stated = recording.sigma_speed_mps is not None and recording.sigma_turn_rate_radps is not None
    gyro = (math.nan if recording.n_rovers > 1
            else standstill_turn_rate_noise(recording.odometry, noise.standstill_speed_mps))
    white_w = noise.q_heading_white_rad_per_sqrt_s
    if white_w is None:
        white_w = 0.0 if math.isnan(gyro) else gyro
    # a stated per-step heading noise is a driving figure: at a standstill the gyro's own
    still = (replace(MotionNoise(), standstill_speed_mps=noise.standstill_speed_mps,
                     standstill_turn_rate_radps=noise.standstill_turn_rate_radps,
                     q_turn_still_rad_per_sqrt_s=gyro)
             if not math.isnan(gyro) else MotionNoise())
    return EstimatorSetup(
        initial_pose=(recording.start_poses if team else recording.start_pose).copy(),
        initial_cov=np.kron(np.eye(recording.n_rovers), cov) if team else cov,
        sigma_speed_mps=recording.sigma_speed_mps if stated
        else noise.q_speed_white_m_per_sqrt_s / math.sqrt(dt),
        sigma_turn_rate_radps=recording.sigma_turn_rate_radps if stated
        else white_w / math.sqrt(dt),
        sigma_odometry_scale=noise.sigma_odometry_scale,
        sigma_turn_scale=0.0 if stated else noise.sigma_turn_scale,
        sigma_gyro_bias_radps=noise.sigma_turn_rate_bias_rad_s if bias_state else 0.0,
        odometry_scale=odometry_scale,
        options=dict(options or {}),
        rng=None if seed is None else np.random.default_rng(seed),
        motion_noise=still if stated else noise.motion,
        heights=recording.member_heights(),
    )


def _accepted_options(name: str, wanted: dict[str, Any]) -> dict[str, Any]:
    """The subset of ``wanted`` that estimator ``name`` declares in its options model."""
    cls = estimator_class(name)
    fields = cls.options_model.model_fields
    return {k: v for k, v in wanted.items() if k in fields}


def with_initialization(
    inner: Any, cls: type, estimator: str, mode: str, init_options: dict[str, Any] | None,
) -> Any:
    """``inner`` wrapped in the delayed initialization where beacons must be placed from the
    data (unknown mode, an estimator that does not place nodes itself); ``init_options``
    anywhere else is refused, since nothing would read them."""
    if mode == "unknown" and not cls.initializes_nodes:
        from phalanx.estimators.initialization import DelayedInitialization

        return DelayedInitialization(inner, init_options)
    if init_options:
        why = ("beacons start at their surveyed positions" if mode != "unknown" else
               f"'{estimator}' places beacons itself")
        raise ConfigError(f"init options {sorted(init_options)}: unused ({why}); they apply "
                          "to --mode unknown with an estimator that the delayed "
                          "initialization wraps")
    return inner


def _construct(
    cls: type, name: str, recording: Recording, noise: RealDataNoise | None,
    user: dict[str, Any], robust: bool, odometry_scale: str = "state",
    seed: int | None = None, pin_start: bool = False, bias_state: bool = False,
) -> tuple[Any, dict[str, Any]]:
    """Build the estimator with the user's options plus the real-data defaults it accepts.

    Defaults are tried as a whole, then without the range calibration, then without the
    robust ranging (``rbpf``'s sampled paths), then not at all, so that an estimator that
    declares but refuses one of them still runs; the user's own options are never dropped
    (their errors surface).
    """
    tries: list[dict[str, Any]] = []
    if robust:
        accepted = _accepted_options(name, REAL_DATA_OPTIONS)
        robust_ranging = {k: v for k, v in accepted.items() if k in ("huber_k", "gate_sigma")}
        tries += [accepted, robust_ranging,
                  {k: v for k, v in accepted.items() if k not in robust_ranging}]
    tries.append({})
    last: ConfigError | None = None
    for extra in tries:
        opts = extra | user
        try:
            return cls(real_data_setup(recording, noise, opts, odometry_scale, seed,
                                       pin_start, bias_state)), opts
        except ConfigError as exc:
            last = exc
            if not extra:
                raise
    raise last  # pragma: no cover - the loop always returns or raises


@dataclass(frozen=True)
class EvaluationResult:
    """One estimator on one recording.

    Attributes
    ----------
    recording, mode, estimator, seed : what was run.
    stream : the event stream fed to the estimator.
    output : the estimator's output.
    beacon_ids : (N,) beacons in recording order; ``beacon_xy`` (N, 2) final estimates (NaN
        for a beacon the estimator never initialised), ``beacon_cov`` (N, 2, 2).
    beacon_error_m : (N,) final position error per beacon (NaN without a survey).
    path_error_m : (K+1,) rover position error at each step (NaN without ground truth).
    beacon_rmse_m, path_rmse_m, dead_reckoning_rmse_m : RMSE over beacons / steps.
    aligned_beacon_rmse_m, aligned_path_rmse_m, alignment_rotation_rad : the same after the
        rigid (SE(2)) transform that best fits the estimated path to the ground truth (the
        usual ATE alignment): in unknown mode only the start pose fixes the frame, and this
        separates a rotation of the whole solution from its shape.
    n_ranges, n_ranges_used, n_ranges_rejected : ranges in the stream, applied, refused.
    wall_time_s : estimator run time; ``time_per_range_us`` the same per range in the stream.
    cpu_time_s : the run's CPU time (process time, every thread): on a loaded machine the
        figure to compare runs by.
    options : the estimator options used.
    path_rmse_3d_m : a 3-D recording's path RMSE with the height error (the vehicle's known,
        integrated height against the true one); NaN for a 2-D recording. The other errors
        are horizontal.
    beacon_rmse_3d_m : a 3-D recording's beacon RMSE with the height error (the estimated
        heights with ``node_height = "state"``, else the surveyed ones); NaN for 2-D.
    sigma_range_m, sigma_range_source : the range std the estimator was told and where it
        came from (:func:`range_sigma`).
    inside_3sigma : share of the steps whose rover position error lies inside the
        estimator's own 3-sigma ellipse (chi-square, 2 dof, 99.73 % expected); NaN without
        ground truth.
    nis_median_ratio : median NIS of single-range updates over the chi-square(1) median
        (1 for honest range noise; robust to NLOS outliers); NaN without such updates.
    """

    recording: Recording
    mode: str
    estimator: str
    seed: int
    stream: EventStream
    output: EstimatorOutput
    beacon_ids: tuple[int, ...]
    beacon_xy: FloatArray
    beacon_cov: FloatArray
    beacon_error_m: FloatArray
    path_error_m: FloatArray
    dead_reckoning_error_m: FloatArray
    beacon_rmse_m: float
    path_rmse_m: float
    dead_reckoning_rmse_m: float
    aligned_beacon_rmse_m: float
    aligned_path_rmse_m: float
    alignment_rotation_rad: float
    n_ranges: int
    n_ranges_used: int
    n_ranges_rejected: int
    wall_time_s: float
    time_per_range_us: float
    options: dict[str, Any] = field(default_factory=dict)
    path_rmse_3d_m: float = math.nan
    beacon_rmse_3d_m: float = math.nan
    sigma_range_m: float = math.nan
    sigma_range_source: str = ""
    inside_3sigma: float = math.nan
    nis_median_ratio: float = math.nan
    cpu_time_s: float = math.nan

    def summary(self) -> dict[str, Any]:
        """Flat values for printing and JSON (NaN as None)."""

        def clean(v: Any) -> Any:
            return None if isinstance(v, float) and math.isnan(v) else v

        return {
            "recording": self.recording.name,
            "mode": self.mode,
            "estimator": self.estimator,
            "seed": self.seed,
            "beacon_rmse_m": clean(self.beacon_rmse_m),
            "path_rmse_m": clean(self.path_rmse_m),
            "dead_reckoning_rmse_m": clean(self.dead_reckoning_rmse_m),
            **({"path_rmse_3d_m": clean(self.path_rmse_3d_m),
                "beacon_rmse_3d_m": clean(self.beacon_rmse_3d_m)}
               if self.recording.is_3d else {}),
            "aligned_beacon_rmse_m": clean(self.aligned_beacon_rmse_m),
            "aligned_path_rmse_m": clean(self.aligned_path_rmse_m),
            "alignment_rotation_deg": clean(math.degrees(self.alignment_rotation_rad)),
            "beacon_error_m": {str(b): clean(float(e)) for b, e in
                               zip(self.beacon_ids, self.beacon_error_m, strict=True)},
            "n_ranges": self.n_ranges,
            "n_ranges_used": self.n_ranges_used,
            "n_ranges_rejected": self.n_ranges_rejected,
            "wall_time_s": self.wall_time_s,
            "time_per_range_us": self.time_per_range_us,
            "sigma_range_m": clean(self.sigma_range_m),
            "sigma_range_source": self.sigma_range_source,
            "inside_3sigma": clean(self.inside_3sigma),
            "nis_median_ratio": clean(self.nis_median_ratio),
            "options": self.options,
            "extras": {k: clean(v) for k, v in self.output.extras.items()
                       if isinstance(v, (int, float, str))},
        }


def rigid_alignment(est_xy: FloatArray, true_xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotation (2, 2) and translation (2,) moving ``est_xy`` (M, 2) onto ``true_xy`` in the
    least-squares sense (Kabsch/Umeyama without scale); rows with NaN are ignored."""
    ok = np.isfinite(est_xy).all(axis=1) & np.isfinite(true_xy).all(axis=1)
    a, b = est_xy[ok], true_xy[ok]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return rot, cb - rot @ ca


def consistency(output: EstimatorOutput, true_xy: FloatArray | None) -> tuple[float, float]:
    """Share of steps inside the own 3-sigma ellipse (``true_xy`` (K+1, 2), NaN rows and
    ``None`` skipped; so are steps whose position covariance is not finite or numerically
    singular, where the ellipse is undefined: a wild odometry record can do that) and the
    median single-range NIS over the chi-square(1) median."""
    from scipy.stats import chi2

    inside = math.nan
    if true_xy is not None:
        err = output.rover_pose[:, :2] - true_xy
        cov = output.rover_cov[:, :2, :2]
        with np.errstate(invalid="ignore", over="ignore"):
            det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
            trace = cov[:, 0, 0] + cov[:, 1, 1]
            regular = np.isfinite(cov).all(axis=(1, 2)) & (det > 1e-12 * trace**2)
        ok = np.isfinite(err).all(axis=1) & regular
        if ok.any():
            nees = np.einsum("ki,kij,kj->k", err[ok],
                             np.linalg.inv(output.rover_cov[ok, :2, :2]), err[ok])
            inside = float(np.mean(nees < chi2.ppf(0.9973, 2)))
    single = output.nis[output.nis_dof == 1]
    ratio = float(np.median(single)) / chi2.median(1) if single.size else math.nan
    return inside, ratio


def _rmse(err: FloatArray) -> float:
    ok = np.isfinite(err)
    return float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else math.nan


def evaluate_recording(
    recording: Recording,
    estimator: str = "ekf",
    mode: Mode = "deployed",
    sigma_prior_m: float = 1.0,
    seed: int = 0,
    options: dict[str, Any] | None = None,
    noise: RealDataNoise | None = None,
    robust: bool = True,
    init_options: dict[str, Any] | None = None,
    standstill_bias: bool = True,
    odometry_scale: str | None = None,
    sigma_range_m: float | None = None,
) -> EvaluationResult:
    """Run ``estimator`` on ``recording`` and score it.

    Parameters
    ----------
    recording : the drive (from :func:`phalanx.datasets.load_recording`).
    estimator : registered estimator name.
    mode : ``"deployed"`` or ``"unknown"`` (see :func:`phalanx.datasets.to_stream`). In
        ``unknown`` mode the estimator runs inside
        :class:`~phalanx.estimators.initialization.DelayedInitialization`, except ``rbpf``
        and ``mhekf``, which keep every beacon as a ring of hypotheses from its first range.
    sigma_prior_m : prior noise std (m) of the beacons in ``deployed`` mode.
    seed : seeds the prior noise.
    options : estimator options; with ``robust`` the :data:`REAL_DATA_OPTIONS` the
        estimator accepts are added unless given.
    noise : process noise defaults (:class:`RealDataNoise`).
    init_options : options of the initialisation wrapper (unknown mode).
    standstill_bias : remove the turn-rate bias seen during the initial standstill
        (:func:`~phalanx.datasets.recording.standstill_turn_rate_bias`) from the odometry
        the estimator gets, and tell the estimators the range noise the recording shows
        (:func:`range_sigma`); the dead-reckoning reference stays the raw odometry. Off:
        the raw odometry and the loader's range sigma.
    odometry_scale : ``"state"`` (estimate the odometry scale) or ``"inflate"`` (trust the
        odometry's scale). Default: ``"state"`` in deployed mode, where the beacon priors fix
        the metric scale, and ``"inflate"`` in unknown mode, where nothing but the odometry
        does: with the range scale calibrated as well, the two scales would be
        indistinguishable and the map's scale would drift between them.
    sigma_range_m : the range std to tell the estimators; default :func:`range_sigma` (with
        ``standstill_bias``) or the loader's value (without).

    In ``unknown`` mode (one rover) the estimation runs with the frame pinned at the start
    pose and the start pose's uncertainty is composed into the reported covariances
    afterwards (:func:`with_start_uncertainty`).

    Returns
    -------
    EvaluationResult
    """
    if mode not in MODES:
        raise ConfigError(f"mode: expected one of {', '.join(MODES)}, got '{mode}'")
    starts = recording.start_pose if recording.start_poses is None else recording.start_poses
    if not np.isfinite(starts).all():
        raise DataError(f"{recording.source}: the start pose is not finite ({starts.tolist()}): "
                        "no estimate can start from it")
    if mode == "deployed" and np.isnan(recording.beacon_xy).any():
        raise DataError(
            f"{recording.source}: deployed mode needs surveyed beacon positions, which this "
            "recording lacks; use --mode unknown"
        )
    if mode == "unknown" and recording.is_3d and (options or {}).get("node_height") != "state":
        raise ConfigError(
            f"{recording.source}: a 3-D recording in unknown mode: the beacons' heights are "
            "unknown; estimate them with --option node_height=state (ekf, ekf_fej, "
            "ekf_thesis, isam2, ukf), or use --mode deployed (surveyed beacons)")
    user = dict(options or {})
    rng = np.random.default_rng(seed)
    used = recording
    noise = noise or RealDataNoise()
    still_mps = noise.standstill_speed_mps
    bias = (standstill_turn_rate_bias(recording.odometry, still_mps) if standstill_bias
            else math.nan)
    if not math.isnan(bias):
        used = remove_turn_rate_bias(recording, bias)
    if sigma_range_m is not None:
        sigma_r, sigma_source = sigma_range_m, "given"
    elif standstill_bias:
        sigma_r, sigma_source = range_sigma(recording, still_mps)
    else:
        sigma_r, sigma_source = recording.sigma_range_m, "the loader's"
    used = replace(used, sigma_range_m=sigma_r)
    stream = to_stream(used, mode, sigma_prior_m, rng)
    cls = estimator_class(estimator)
    if odometry_scale is None:
        odometry_scale = "inflate" if mode == "unknown" else "state"
    est_seed = int(rng.integers(0, 2**63 - 1))  # after the prior noise: changes no other draw
    pin = mode == "unknown" and recording.n_rovers == 1
    # no standstill to measure the turn-rate bias on: estimate it (a state where supported)
    bias_state = standstill_bias and math.isnan(bias) and recording.sigma_speed_mps is None
    inner, opts = _construct(cls, estimator, used, noise, user, robust, odometry_scale,
                             est_seed, pin, bias_state)
    start, cpu_start = time.perf_counter(), time.process_time()
    est = with_initialization(inner, cls, estimator, mode, init_options)
    with solver_errors(f"{recording.source}: estimator '{estimator}'"):
        output = est.run(stream)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    if pin:
        output = with_start_uncertainty(output, recording.start_pose,
                                        noise.start_cov)

    ids = tuple(int(b) for b in recording.beacon_ids)
    final = output.final
    xy = np.full((len(ids), 2), np.nan)
    cov = np.full((len(ids), 2, 2), np.nan)
    slot = {node: i for i, node in enumerate(final.node_ids)}
    for i, b in enumerate(ids):
        if b in slot:
            j = slot[b]
            xy[i] = final.node_xy[j]
            cov[i] = final.node_cov(j)
    beacon_err = np.linalg.norm(xy - recording.beacon_xy, axis=1)
    # a beacon never initialised counts as missing: NaN error, and the RMSE says so
    if np.isnan(xy).any() and not np.isnan(recording.beacon_xy).any():
        beacon_rmse = math.inf
    else:
        beacon_rmse = _rmse(beacon_err)
    if recording.true_poses is not None:
        truth = recording.true_poses[:, :2]
        path_err = np.linalg.norm(output.rover_pose[:, :2] - truth, axis=1)
        dr_err = np.linalg.norm(recording.dead_reckoning()[:, :2] - truth, axis=1)
    else:
        path_err = np.full(stream.n_steps + 1, np.nan)
        dr_err = path_err.copy()
    aligned_beacon, aligned_path, rotation = math.nan, math.nan, math.nan
    if recording.true_poses is not None and np.isfinite(path_err).sum() >= 2:
        rot, shift = rigid_alignment(output.rover_pose[:, :2], recording.true_poses[:, :2])
        moved = output.rover_pose[:, :2] @ rot.T + shift
        aligned_path = _rmse(np.linalg.norm(moved - recording.true_poses[:, :2], axis=1))
        aligned_beacon = _rmse(np.linalg.norm(xy @ rot.T + shift - recording.beacon_xy, axis=1))
        rotation = float(math.atan2(rot[1, 0], rot[0, 0]))
    path_3d = math.nan
    if recording.true_z_m is not None and output.rover_z_m is not None:
        path_3d = _rmse(np.hypot(path_err, output.rover_z_m - recording.true_z_m))
    beacon_3d = math.nan
    if recording.beacon_z_m is not None and final.node_z_m is not None:
        z = np.full(len(ids), np.nan)
        for i, b in enumerate(ids):
            if b in slot:
                z[i] = final.node_z_m[slot[b]]
        beacon_3d = (math.inf if np.isnan(z).any() else
                     _rmse(np.hypot(beacon_err, z - recording.beacon_z_m)))
    n_ranges = int(stream.range_m.shape[0])
    inside, nis_ratio = consistency(
        output, None if recording.true_poses is None else recording.true_poses[:, :2])
    return EvaluationResult(
        recording=recording,
        mode=mode,
        estimator=estimator,
        seed=seed,
        stream=stream,
        output=output,
        beacon_ids=ids,
        beacon_xy=xy,
        beacon_cov=cov,
        beacon_error_m=beacon_err,
        path_error_m=path_err,
        dead_reckoning_error_m=dr_err,
        beacon_rmse_m=beacon_rmse,
        path_rmse_m=_rmse(path_err),
        dead_reckoning_rmse_m=_rmse(dr_err),
        aligned_beacon_rmse_m=aligned_beacon,
        aligned_path_rmse_m=aligned_path,
        alignment_rotation_rad=rotation,
        n_ranges=n_ranges,
        n_ranges_used=output.n_ranges_used,
        n_ranges_rejected=output.n_ranges_rejected,
        wall_time_s=wall,
        time_per_range_us=1e6 * wall / max(n_ranges, 1),
        options=opts,
        path_rmse_3d_m=path_3d,
        beacon_rmse_3d_m=beacon_3d,
        sigma_range_m=sigma_r,
        sigma_range_source=sigma_source,
        inside_3sigma=inside,
        nis_median_ratio=nis_ratio,
        cpu_time_s=cpu,
    )
