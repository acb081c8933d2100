"""Reading a digital elevation model into a :class:`~phalanx.models.terrain.Terrain`.

Two formats: a GeoTIFF (``.tif``/``.tiff``, read with rasterio, imported only here and only
when such a file is read; install the ``terrain`` extra), or a NumPy ``.npy`` height array
with its resolution given by the caller. Every way a file can fail to be a usable map is one
:class:`~phalanx.errors.DataError` line naming the file, what was found and what was
expected.

What is checked in a GeoTIFF:

- the geotransform: north-up or south-up, no rotation or shear terms (a rotated grid is
  refused: warp it north-up first, e.g. ``gdalwarp``); pixels may be non-square;
- the horizontal units: the CRS must be projected with a linear unit (metres, or a unit
  with a known factor to metres, which is applied); a geographic CRS (degrees) is refused,
  and so is a file without a CRS unless ``assume_metres`` says its pixel sizes are metres;
- nodata: pixels equal to the file's nodata value, or not finite, are refused (count and
  share named) unless ``fill_nodata`` fills each with its nearest valid pixel;
- the heights are taken to be metres (GeoTIFF rarely records vertical units).

The frame: heights land in the scenario frame, whose origin lies at map coordinates
``origin_m`` (the map's CRS units converted to metres); by default the centre of the grid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phalanx.errors import DataError
from phalanx.models.terrain import Terrain
from phalanx.types import FloatArray

GEOTIFF_SUFFIXES = (".tif", ".tiff")
MAX_DEM_CELLS = 50_000_000
"""Largest grid read (400 MB as float64): a larger map is cropped or resampled first."""


def read_dem(
    path: Path | str,
    origin_m: tuple[float, float] | None = None,
    resolution_m: float | None = None,
    assume_metres: bool = False,
    fill_nodata: bool = False,
) -> Terrain:
    """The terrain in ``path`` (GeoTIFF, or ``.npy`` with ``resolution_m``), in the scenario
    frame whose origin is ``origin_m`` on the map (``None``: the grid's centre).

    A ``.npy`` file holds a (rows, cols) float array of heights in metres, rows from north
    to south and columns from west to east (as an image or a north-up GeoTIFF), square cells
    of ``resolution_m``; its map coordinates are those of the scenario frame with the origin
    at the grid centre unless ``origin_m`` places it (x, y from the grid's south-west point).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such elevation model file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        heights, west_south, spacing = _read_npy(path, resolution_m)
    elif suffix in GEOTIFF_SUFFIXES:
        if resolution_m is not None:
            raise DataError(f"{path}: resolution_m is for .npy files; a GeoTIFF carries its "
                            "own geotransform")
        heights, west_south, spacing = _read_geotiff(path, assume_metres)
    else:
        raise DataError(f"{path}: unknown elevation model format '{path.suffix}'; expected "
                        "a GeoTIFF (.tif, .tiff) or a NumPy array (.npy)")
    heights = _checked_nodata(path, heights, fill_nodata)
    rows, cols = heights.shape
    if origin_m is None:
        origin_m = (west_south[0] + 0.5 * (cols - 1) * spacing[0],
                    west_south[1] + 0.5 * (rows - 1) * spacing[1])
    origin = (west_south[0] - origin_m[0], west_south[1] - origin_m[1])
    return Terrain(heights, origin, spacing, path.name)


def _read_npy(path: Path, resolution_m: float | None
              ) -> tuple[FloatArray, tuple[float, float], tuple[float, float]]:
    if resolution_m is None or not (resolution_m > 0.0 and np.isfinite(resolution_m)):
        raise DataError(f"{path}: a .npy elevation model needs resolution_m (metres per "
                        f"cell, positive), got {resolution_m}")
    try:
        grid = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise DataError(f"{path}: not a NumPy .npy array ({exc})") from None
    if grid.ndim != 2 or min(grid.shape) < 2 or not np.issubdtype(grid.dtype, np.number):
        raise DataError(f"{path}: expected a (rows >= 2, cols >= 2) numeric height array, got "
                        f"shape {grid.shape} of {grid.dtype}")
    _check_size(path, grid.shape)
    return np.asarray(grid[::-1], dtype=float), (0.0, 0.0), (resolution_m, resolution_m)


def _check_size(path: Path, shape: tuple[int, ...]) -> None:
    if int(np.prod(shape)) > MAX_DEM_CELLS:
        raise DataError(f"{path}: {shape[0]} x {shape[1]} cells, beyond the bound of "
                        f"{MAX_DEM_CELLS:,} (crop or resample the map first)")


def _read_geotiff(path: Path, assume_metres: bool
                  ) -> tuple[FloatArray, tuple[float, float], tuple[float, float]]:
    try:
        import rasterio
    except ImportError:
        raise DataError(f"{path}: reading GeoTIFF needs rasterio: pip install "
                        "'phalanx[terrain]'") from None
    try:
        with rasterio.open(path) as src:
            _check_size(path, (src.height, src.width))
            transform, crs, nodata = src.transform, src.crs, src.nodata
            band = src.read(1).astype(float)
    except rasterio.errors.RasterioError as exc:
        raise DataError(f"{path}: not a readable GeoTIFF ({exc})") from None
    if transform.b != 0.0 or transform.d != 0.0:
        raise DataError(f"{path}: geotransform is rotated or sheared (terms b = "
                        f"{transform.b:g}, d = {transform.d:g}); expected a north-up grid "
                        "(warp it first, e.g. gdalwarp)")
    to_metres = _metres_per_unit(path, crs, assume_metres)
    if nodata is not None:
        band[band == nodata] = np.nan
    dx, dy = transform.a * to_metres, transform.e * to_metres
    if dx <= 0.0 or dy == 0.0:
        raise DataError(f"{path}: pixel size ({transform.a:g}, {transform.e:g}) in the "
                        "geotransform; expected columns running east (positive x size)")
    # cell centres; rows run south when dy < 0 (north-up), so flip them to run along +y
    x_west = (transform.c + 0.5 * transform.a) * to_metres
    y_first = (transform.f + 0.5 * transform.e) * to_metres
    if dy < 0.0:
        band = band[::-1]
        y_south = y_first + (band.shape[0] - 1) * dy
    else:
        y_south = y_first
    return band, (x_west, y_south), (dx, abs(dy))


def _metres_per_unit(path: Path, crs, assume_metres: bool) -> float:
    """Metres per horizontal CRS unit; refuses geographic and missing CRSs (see module)."""
    if crs is None:
        if assume_metres:
            return 1.0
        raise DataError(f"{path}: no coordinate reference system; expected a projected CRS "
                        "in metres (or set assume_metres = true if the pixel sizes are metres)")
    if crs.is_geographic:
        raise DataError(f"{path}: geographic CRS ({crs.to_string()}) in degrees; expected a "
                        "projected CRS in metres (reproject it first, e.g. gdalwarp -t_srs)")
    try:
        unit, factor = crs.linear_units_factor
    except Exception:  # rasterio raises CRSError for CRSs without a linear unit
        unit, factor = "unknown", None
    if factor is None or not factor > 0.0:
        if assume_metres:
            return 1.0
        raise DataError(f"{path}: CRS {crs.to_string()} has no known linear unit ('{unit}'); "
                        "expected metres (or set assume_metres = true)")
    return float(factor)


def _checked_nodata(path: Path, heights: FloatArray, fill: bool) -> FloatArray:
    """Heights with no nodata/non-finite pixel, or a DataError naming how many there are."""
    bad = ~np.isfinite(heights)
    n_bad = int(bad.sum())
    if n_bad == 0:
        return heights
    if not fill or n_bad == bad.size:
        raise DataError(f"{path}: {n_bad} of {bad.size} pixels ({100.0 * n_bad / bad.size:.2g} %) "
                        "are nodata or not finite; expected a complete height grid (crop the "
                        "map, or set fill_nodata = true to fill each from its nearest valid "
                        "pixel)")
    from scipy.ndimage import distance_transform_edt

    nearest = distance_transform_edt(bad, return_distances=False, return_indices=True)
    return heights[tuple(nearest)]
