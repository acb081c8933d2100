"""The terrain: a height field over the scenario's horizontal plane, line of sight across it,
and seeded synthetic terrains (``crater``, ``ridge``, ``rough``).

Frame: the scenario frame (x, y horizontal in metres, z up, metres). The height grid is
stored with rows along +y and columns along +x: ``heights_m[i, j]`` is the ground height at
``x = origin_xy_m[0] + j * spacing_m[0]``, ``y = origin_xy_m[1] + i * spacing_m[1]`` (cell
centres; a GeoTIFF, whose rows run south, is flipped by its reader,
:mod:`phalanx.io.dem`). Between grid points the height is bilinear; outside the grid it is the
height of the nearest edge point (the grid is extended flat), so a point a little off the
map has a defined height; the simulator refuses drives that leave the map.

NumPy/SciPy only (layer 1): reading GeoTIFF files lives in :mod:`phalanx.io.dem`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phalanx.types import BoolArray, FloatArray

LOS_SAMPLES_PER_CELL = 4
"""Line-of-sight samples per grid spacing along a segment's horizontal track. Along a line
the bilinear surface is piecewise quadratic (pieces meet where the track crosses a grid
line), so a peak between two samples a quarter cell apart rises above the sampled ones by
at most the height change over an eighth of a cell; ``tests/test_terrain.py`` holds the test
to an 18 times denser brute-force sampling on random terrains."""


@dataclass(frozen=True)
class Terrain:
    """A height field on a regular grid (see the module docstring for the frame).

    Attributes
    ----------
    heights_m : (rows, cols) ground heights (m), rows along +y, columns along +x; finite.
    origin_xy_m : world ``(x, y)`` of grid point ``[0, 0]`` (m).
    spacing_m : grid spacing ``(dx, dy)`` (m), both positive (non-square cells allowed).
    name : where the terrain came from (a file, or the synthetic kind), for messages/plots.
    """

    heights_m: FloatArray
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    spacing_m: tuple[float, float] = (1.0, 1.0)
    name: str = "terrain"

    def __post_init__(self) -> None:
        h = np.asarray(self.heights_m, dtype=float)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"terrain heights must be a (rows >= 2, cols >= 2) grid, got "
                             f"shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("terrain heights must be finite (fill or crop nodata first)")
        if not all(s > 0.0 and math.isfinite(s) for s in self.spacing_m):
            raise ValueError(f"terrain spacing must be positive, got {self.spacing_m}")
        h = h.copy()
        h.flags.writeable = False
        object.__setattr__(self, "heights_m", h)
        object.__setattr__(self, "origin_xy_m", tuple(float(v) for v in self.origin_xy_m))
        object.__setattr__(self, "spacing_m", tuple(float(v) for v in self.spacing_m))

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the grid."""
        return self.heights_m.shape  # type: ignore[return-value]

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the grid points (m)."""
        rows, cols = self.shape
        x0, y0 = self.origin_xy_m
        dx, dy = self.spacing_m
        return x0, x0 + (cols - 1) * dx, y0, y0 + (rows - 1) * dy

    def contains(self, xy: FloatArray, margin_m: float = 0.0) -> BoolArray:
        """(...,) True where points (..., 2) lie on the grid, ``margin_m`` inside its edge."""
        xy = np.asarray(xy, dtype=float)
        x_min, x_max, y_min, y_max = self.extent_m
        return ((xy[..., 0] >= x_min + margin_m) & (xy[..., 0] <= x_max - margin_m)
                & (xy[..., 1] >= y_min + margin_m) & (xy[..., 1] <= y_max - margin_m))

    def _cells(self, xy: FloatArray) -> tuple:
        """Cell indices, fractions within the cell and the clamp masks of points (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        rows, cols = self.shape
        u = (xy[..., 0] - self.origin_xy_m[0]) / self.spacing_m[0]
        v = (xy[..., 1] - self.origin_xy_m[1]) / self.spacing_m[1]
        inside_u = (u >= 0.0) & (u <= cols - 1)
        inside_v = (v >= 0.0) & (v <= rows - 1)
        u = np.clip(u, 0.0, cols - 1)
        v = np.clip(v, 0.0, rows - 1)
        j = np.minimum(np.floor(u).astype(np.intp), cols - 2)
        i = np.minimum(np.floor(v).astype(np.intp), rows - 2)
        return i, j, u - j, v - i, inside_u, inside_v

    def _corners(self, i, j) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        h = self.heights_m
        return h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]

    def height(self, xy: FloatArray) -> FloatArray:
        """Ground height (...,) in metres at horizontal points ``xy`` (..., 2) (bilinear)."""
        i, j, fu, fv, _, _ = self._cells(xy)
        h00, h01, h10, h11 = self._corners(i, j)
        return (h00 * (1.0 - fu) * (1.0 - fv) + h01 * fu * (1.0 - fv)
                + h10 * (1.0 - fu) * fv + h11 * fu * fv)

    def gradient(self, xy: FloatArray) -> FloatArray:
        """``(dh/dx, dh/dy)`` (..., 2) of the bilinear surface at ``xy`` (..., 2).

        On a cell edge the cell above/right of it is used (one-sided); off the grid the
        derivative across the clamped direction is zero (the grid is extended flat).
        """
        i, j, fu, fv, inside_u, inside_v = self._cells(xy)
        h00, h01, h10, h11 = self._corners(i, j)
        dhdu = (h01 - h00) * (1.0 - fv) + (h11 - h10) * fv
        dhdv = (h10 - h00) * (1.0 - fu) + (h11 - h01) * fu
        return np.stack([np.where(inside_u, dhdu / self.spacing_m[0], 0.0),
                         np.where(inside_v, dhdv / self.spacing_m[1], 0.0)], axis=-1)

    def hessian(self, xy: FloatArray) -> FloatArray:
        """Second derivatives (..., 2, 2) of the bilinear surface: only ``d2h/dxdy`` is
        non-zero inside a cell (zero off the grid)."""
        i, j, _, _, inside_u, inside_v = self._cells(xy)
        h00, h01, h10, h11 = self._corners(i, j)
        twist = np.where(inside_u & inside_v, (h11 - h10 - h01 + h00)
                         / (self.spacing_m[0] * self.spacing_m[1]), 0.0)
        zero = np.zeros_like(twist)
        return np.stack([np.stack([zero, twist], -1), np.stack([twist, zero], -1)], -2)

    def surface_point(self, xy: FloatArray, above_m: float = 0.0) -> FloatArray:
        """3-D points (..., 3): ``xy`` (..., 2) with ``z`` = ground height + ``above_m``."""
        xy = np.asarray(xy, dtype=float)
        return np.concatenate([xy[..., :2], (self.height(xy[..., :2]) + above_m)[..., None]],
                              axis=-1)

    def line_of_sight(
        self, a_xyz: FloatArray, b_xyz: FloatArray, clearance_m: float = 0.0
    ) -> BoolArray:
        """(N,) True where the straight segment from ``a_xyz`` to ``b_xyz`` (each (N, 3))
        stays above the ground by more than ``clearance_m`` everywhere between its ends.

        Each segment is sampled evenly at :data:`LOS_SAMPLES_PER_CELL` points or more per
        (smaller) grid spacing of its horizontal track, the ends excluded (they are
        antennas, on or above the ground); a compiled loop over the pairs stops at a pair's
        first blocked sample (:mod:`phalanx.models._terrain_kernels`).
        """
        from phalanx.models._terrain_kernels import line_of_sight_kernel  # numba: on use

        a = np.ascontiguousarray(np.asarray(a_xyz, dtype=float).reshape(-1, 3))
        b = np.ascontiguousarray(np.asarray(b_xyz, dtype=float).reshape(-1, 3))
        if a.shape != b.shape:
            raise ValueError(f"line_of_sight: a {a.shape} and b {b.shape} differ")
        return line_of_sight_kernel(
            self.heights_m, *self.origin_xy_m, *self.spacing_m, a, b,
            LOS_SAMPLES_PER_CELL / min(self.spacing_m), float(clearance_m))


def flat_terrain(extent_m: tuple[float, float, float, float], height_m: float = 0.0,
                 name: str = "flat") -> Terrain:
    """A level plane at ``height_m`` over ``(x_min, x_max, y_min, y_max)``."""
    x_min, x_max, y_min, y_max = extent_m
    return Terrain(np.full((2, 2), float(height_m)), (x_min, y_min),
                   (x_max - x_min, y_max - y_min), name)


def _grid(extent_m: tuple[float, float, float, float], resolution_m: float
          ) -> tuple[FloatArray, FloatArray]:
    """Grid-point coordinates ``(X, Y)`` (rows, cols) covering ``extent_m``."""
    x_min, x_max, y_min, y_max = extent_m
    if not (x_max > x_min and y_max > y_min and resolution_m > 0.0):
        raise ValueError(f"terrain extent {extent_m} / resolution {resolution_m} invalid")
    cols = int(math.ceil((x_max - x_min) / resolution_m)) + 1
    rows = int(math.ceil((y_max - y_min) / resolution_m)) + 1
    x = x_min + resolution_m * np.arange(cols)
    y = y_min + resolution_m * np.arange(rows)
    return np.meshgrid(x, y)


def random_field(
    rng: np.random.Generator, shape: tuple[int, int], rms_m: float, correlation_px: float
) -> FloatArray:
    """A smooth Gaussian random field (rows, cols): white noise low-passed by a Gaussian
    kernel of ``correlation_px`` grid spacings (std), scaled to RMS ``rms_m`` (zero mean)."""
    from scipy.ndimage import gaussian_filter

    if rms_m == 0.0:
        return np.zeros(shape)
    field = gaussian_filter(rng.standard_normal(shape), max(correlation_px, 1e-9),
                            mode="reflect")
    field -= field.mean()
    std = field.std()
    return field * (rms_m / std) if std > 0.0 else field


def crater(
    rng: np.random.Generator,
    extent_m: tuple[float, float, float, float],
    resolution_m: float = 1.0,
    centre_xy_m: tuple[float, float] = (0.0, 0.0),
    radius_m: float = 40.0,
    depth_m: float = 8.0,
    rim_height_m: float = 3.0,
    rim_falloff_m: float = 15.0,
    roughness_m: float = 0.2,
    roughness_length_m: float = 5.0,
) -> Terrain:
    """A simple bowl crater on a plain at height 0, plus seeded roughness.

    Profile at distance ``r`` from ``centre_xy_m``: inside the rim crest (``r <= R``) the
    paraboloid ``-depth + (depth + rim) (r/R)^2`` (floor ``depth_m`` below the plain, crest
    ``rim_height_m`` above it); outside, the rim's flank ``rim exp(-(r - R)/falloff)``.
    ``roughness_m`` is the RMS of a smooth random field of correlation length
    ``roughness_length_m`` (:func:`random_field`) drawn from ``rng``.
    """
    x, y = _grid(extent_m, resolution_m)
    r = np.hypot(x - centre_xy_m[0], y - centre_xy_m[1])
    inside = -depth_m + (depth_m + rim_height_m) * (r / radius_m) ** 2
    outside = rim_height_m * np.exp(-(r - radius_m) / rim_falloff_m)
    heights = np.where(r <= radius_m, inside, outside)
    heights += random_field(rng, heights.shape, roughness_m, roughness_length_m / resolution_m)
    return Terrain(heights, (extent_m[0], extent_m[2]), (resolution_m, resolution_m), "crater")


def ridge(
    rng: np.random.Generator,
    extent_m: tuple[float, float, float, float],
    resolution_m: float = 1.0,
    point_xy_m: tuple[float, float] = (0.0, 0.0),
    azimuth_deg: float = 90.0,
    height_m: float = 6.0,
    half_width_m: float = 10.0,
    roughness_m: float = 0.2,
    roughness_length_m: float = 5.0,
) -> Terrain:
    """A straight ridge with a Gaussian cross-section through ``point_xy_m`` along
    ``azimuth_deg`` (from +x, counter-clockwise): ``height exp(-d^2 / (2 half_width^2))``
    at distance ``d`` from its crest line, plus seeded roughness (see :func:`crater`)."""
    x, y = _grid(extent_m, resolution_m)
    az = math.radians(azimuth_deg)
    d = -(x - point_xy_m[0]) * math.sin(az) + (y - point_xy_m[1]) * math.cos(az)
    heights = height_m * np.exp(-0.5 * (d / half_width_m) ** 2)
    heights += random_field(rng, heights.shape, roughness_m, roughness_length_m / resolution_m)
    return Terrain(heights, (extent_m[0], extent_m[2]), (resolution_m, resolution_m), "ridge")


def rough(
    rng: np.random.Generator,
    extent_m: tuple[float, float, float, float],
    resolution_m: float = 1.0,
    rms_height_m: float = 1.5,
    correlation_length_m: float = 8.0,
) -> Terrain:
    """Rolling rough ground: a smooth random field (:func:`random_field`) of RMS
    ``rms_height_m`` and correlation length ``correlation_length_m`` drawn from ``rng``."""
    x, _ = _grid(extent_m, resolution_m)
    heights = random_field(rng, x.shape, rms_height_m, correlation_length_m / resolution_m)
    return Terrain(heights, (extent_m[0], extent_m[2]), (resolution_m, resolution_m), "rough")


SYNTHETIC = {"crater": crater, "ridge": ridge, "rough": rough}
"""The built-in synthetic terrain generators by ``kind``."""
