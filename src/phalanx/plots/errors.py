"""Error over time with the estimator's own bound."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes

from phalanx.types import FloatArray


def plot_position_error(
    ax: Axes,
    times_s: FloatArray,
    error_m: FloatArray,
    sigma_m: FloatArray | None = None,
    reference_m: FloatArray | None = None,
    label: str = "estimate",
) -> None:
    """Position error (K,) against time, with the 2-sigma bound ``2 sigma_m`` (K,) where
    ``sigma_m`` is the root of the trace of the 2x2 position covariance, and an optional
    reference error (e.g. dead reckoning)."""
    if reference_m is not None:
        ax.plot(times_s, reference_m, color="tab:orange", ls="--", lw=1.0,
                label="dead reckoning")
    ax.plot(times_s, error_m, color="tab:blue", lw=1.2, label=f"{label} error")
    if sigma_m is not None:
        ax.fill_between(times_s, 0.0, 2.0 * sigma_m, color="tab:blue", alpha=0.15,
                        label="2-sigma bound (filter)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("rover position error [m]")
    ax.set_xlim(times_s[0], times_s[-1])
    ax.set_ylim(bottom=0.0)
    ax.grid(True, lw=0.3)
    ax.legend(loc="upper left", fontsize=8)


def position_sigma(cov: FloatArray) -> FloatArray:
    """``sqrt(trace)`` of the position block of covariances (K, >=2, >=2)."""
    return np.sqrt(np.clip(cov[:, 0, 0] + cov[:, 1, 1], 0.0, None))
