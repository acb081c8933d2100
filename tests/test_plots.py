"""Figure geometry that a reader relies on."""

import numpy as np
import pytest
from scipy import stats

from phalanx.plots.maps import covariance_ellipse


def test_covariance_ellipse_axes_hold_95_percent():
    """Axes are 2 sqrt(chi2_2(0.95) * eigenvalue), the width along the major eigenvector."""
    rot = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    cov = rot @ np.diag([9.0, 1.0]) @ rot.T
    ell = covariance_ellipse(np.array([1.0, 2.0]), cov)
    k = np.sqrt(stats.chi2.ppf(0.95, 2))
    assert ell.width == pytest.approx(2 * k * 3.0)
    assert ell.height == pytest.approx(2 * k * 1.0)
    assert np.radians(ell.angle) % np.pi == pytest.approx(0.5)
