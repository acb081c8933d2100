"""Angle helpers."""

import numpy as np

from phalanx.types import FloatArray


def wrap_angle(angle_rad: FloatArray | float) -> FloatArray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi
