"""Position error metrics (thesis §3.2.1)."""

from __future__ import annotations

import numpy as np

from phalanx.types import BoolArray, FloatArray, IntArray


def sample_steps(n_steps: int, n_samples: int) -> IntArray:
    """``n_samples`` evenly spaced step indices over ``0..n_steps`` (both ends included,
    duplicates removed for short drives)."""
    return np.unique(np.round(np.linspace(0, n_steps, n_samples)).astype(np.int64))


def rover_rmse(true_xy: FloatArray, est_xy: FloatArray, n_samples: int = 100) -> float:
    """RMSE (m) of rover position over ``n_samples`` evenly spaced times.

    ``true_xy``, ``est_xy``: (K+1, 2) positions at every step (or (K+1, 3) in 3-D).
    """
    idx = sample_steps(true_xy.shape[0] - 1, n_samples)
    err = np.linalg.norm(true_xy[idx] - est_xy[idx], axis=1)
    return float(np.sqrt(np.mean(err**2)))


def node_rmse(true_xy: FloatArray, est_xy: FloatArray, exclude: BoolArray | None = None) -> float:
    """RMSE (m) over nodes of the final position error; ``exclude`` (N,) drops anchors.

    NaN only when no node is left to measure (e.g. dead reckoning), which callers report.
    """
    keep = np.ones(true_xy.shape[0], dtype=bool) if exclude is None else ~exclude
    if not keep.any():
        return float("nan")
    err = np.linalg.norm(true_xy[keep] - est_xy[keep], axis=1)
    return float(np.sqrt(np.mean(err**2)))
