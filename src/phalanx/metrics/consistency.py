"""Estimator consistency: NEES and NIS against chi-square bounds."""

from __future__ import annotations

import numpy as np

from phalanx.models.angles import wrap_angle
from phalanx.types import FloatArray


def pose_error(true_pose: FloatArray, est_pose: FloatArray) -> FloatArray:
    """``est - true`` for poses (..., 3), heading difference wrapped to [-pi, pi)."""
    err = np.asarray(est_pose, dtype=float) - np.asarray(true_pose, dtype=float)
    err[..., 2] = wrap_angle(err[..., 2])
    return err


def nees(error: FloatArray, cov: FloatArray) -> FloatArray:
    """``e^T P^-1 e`` for errors (..., d) and covariances (..., d, d).

    Uses a least-squares solve, so a singular covariance (an exactly known start pose) counts
    only the directions it spans, instead of producing inf or NaN.
    """
    err = np.asarray(error, dtype=float)
    cov = np.asarray(cov, dtype=float)
    flat_e = err.reshape(-1, err.shape[-1])
    flat_p = cov.reshape(-1, cov.shape[-1], cov.shape[-1])
    inv = np.linalg.pinv(flat_p, hermitian=True)  # batched over the stack
    out = np.einsum("ni,nij,nj->n", flat_e, inv, flat_e)
    return out.reshape(err.shape[:-1])


def chi2_mean_interval(dof: int, n_runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Interval for the mean of ``n_runs`` independent chi-square(``dof``) values.

    ``n_runs`` times that mean is chi-square with ``n_runs * dof`` degrees of freedom.
    """
    total = n_runs * dof
    tail = (1.0 - confidence) / 2.0
    from scipy import stats  # 0.5-2 s to import; only the interval needs it

    lo = stats.chi2.ppf(tail, total) / n_runs
    hi = stats.chi2.ppf(1.0 - tail, total) / n_runs
    return float(lo), float(hi)
