"""Surface and ground rasters (GeoTIFF or any single-band GDAL raster) onto the planning grid.

Only the window of pixels the grid needs is read; the reprojection is GDAL's warp.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from affine import Affine
from pyproj import CRS, Transformer
from rasterio.enums import ColorInterp, MaskFlags, Resampling
from rasterio.io import DatasetReader
from rasterio.warp import reproject
from rasterio.windows import Window

from .grid import (
    WGS84,
    LocalGrid,
    SourceError,
    SourceOptions,
    Survey,
    clamp_resolution,
    crs_label,
    grid_covering,
    source_window,
)
from .units import Heights, heights_of, horizontal_crs, source_crs, unit_m_named

__all__ = ["MAX_HEIGHT_M", "MAX_WINDOW_PIXELS", "MIN_HEIGHT_M", "SourcePixels",
           "read_ground_raster", "read_pixels_around", "read_raster"]

MAX_WINDOW_PIXELS = 200_000_000
"""Source pixels read at once (0.8 GB as float32), checked before reading: crop beyond it."""
MIN_HEIGHT_M = -1000.0
MAX_HEIGHT_M = 9000.0
"""Heights outside these are no height on Earth's land (the Dead Sea shore: -430 m, Everest:
8849 m) but an undeclared nodata value (-9999, -3.4e38, 32767): taken as no data."""
_BOX = tuple[float, float, float, float]


def read_raster(path: Path, options: SourceOptions) -> Survey:
    """A single-band surface model on the grid covering it (or its map.bounds) at
    map.resolution_m, else at its own cell size in metres (clamped); NaN where it has none."""
    name = path.name
    with _quiet_gdal(), _open(path) as ds:
        band = _height_band(ds, name)
        _check_georeferenced(ds, name)
        crs, notes = source_crs(*_file_crs(ds), options, name)
        heights = _heights(ds, band, crs)
        hcrs = horizontal_crs(crs)
        window = source_window(hcrs, _extent(ds.transform, ds.width, ds.height), options.bounds)
        resolution = options.resolution_m
        if resolution is None:
            width_m, height_m = _pixel_size_m(ds.transform, hcrs, window)
            native_m = float(f"{math.sqrt(width_m * height_m):.3g}")  # a square of its area
            resolution = clamp_resolution(native_m)
            size = (f"{width_m:.3g} m" if math.isclose(width_m, height_m, rel_tol=0.01)
                    else f"{width_m:.3g} x {height_m:.3g} m")
            clamped = ", clamped" if resolution != native_m else ""
            notes += (f"resolution {resolution:g} m: the source's cell size ({size}{clamped})",)
        grid = grid_covering(hcrs, window, resolution, options.max_cells)
        pixels = _pixels_for(ds, grid, hcrs, name)
        values, implausible = _read_heights(ds, band, pixels, heights, name)
        # Resampling.max: a cell is as high as the highest pixel in it, so a wall thinner than
        # a cell is never lost.
        surface = _warp(values, ds.window_transform(pixels), hcrs, grid, Resampling.max)
    del values
    if implausible:
        notes += (f"{implausible:,} pixels with heights outside {MIN_HEIGHT_M:g}..{MAX_HEIGHT_M:g} "
                  "m taken as no data (an undeclared nodata value?)",)
    if heights.note:
        notes += (heights.note,)
    no_data = int(np.count_nonzero(np.isnan(surface)))
    return Survey(grid=grid, surface_m=surface, ground_m=None, kind="raster", source_crs=crs,
                  vertical_datum=heights.datum, notes=notes,
                  counts={"source_pixels": int(pixels.width * pixels.height),
                          "implausible_pixels": implausible, "cells": surface.size,
                          "cells_no_data": no_data})


def read_ground_raster(path: Path, grid: LocalGrid, options: SourceOptions) -> np.ndarray:
    """map.ground: a bare-terrain raster on an existing grid (float32, NaN where it has no
    data). Its own CRS is used; map.crs only where it has none (a DTM beside a DSM of the same
    survey, both without a CRS record): map.crs never overrides a ground file's own CRS.
    SourceError when it has no CRS and no map.crs, cannot be brought onto the grid, or does not
    cover the grid (all but its outermost ring of cells, which may lie past the data)."""
    name = path.name
    with _quiet_gdal(), _open(path) as ds:
        band = _height_band(ds, name)
        _check_georeferenced(ds, name)
        crs, problem = _file_crs(ds)
        if crs is None:
            if options.crs is None:
                raise SourceError(f"{name} {problem}; give map.crs: EPSG:N (used for "
                                  "map.ground too where that file has none)")
            crs = options.crs
        hcrs = horizontal_crs(crs)
        _check_covers(ds, grid, hcrs, name)
        heights = _heights(ds, band, crs)
        pixels = _pixels_for(ds, grid, hcrs, name)
        values, _ = _read_heights(ds, band, pixels, heights, name)
        # Resampling.min: a cell's ground is its lowest, so heights above ground (of objects,
        # of the vehicle under an AGL ceiling) are never understated.
        return _warp(values, ds.window_transform(pixels), hcrs, grid, Resampling.min)


@dataclass(frozen=True, eq=False)
class SourcePixels:
    """A window of a raster's own pixels, as read (not resampled)."""

    heights_m: np.ndarray
    """float32 (rows, cols) metres AMSL, NaN where the file has no height."""
    transform: Affine
    """Pixel (col, row) of the window -> x, y of `crs` (north-up, south-up or rotated)."""
    crs: CRS
    """The horizontal CRS the pixels lie in."""


def read_pixels_around(path: Path, options: SourceOptions, grid: LocalGrid,
                       box_m: tuple[float, float, float, float]) -> SourcePixels | None:
    """The source's pixels under a box of the grid's metres (x_min, y_min, x_max, y_max), at
    the source's own resolution, one pixel of margin; None where the box misses the raster."""
    name = path.name
    with _quiet_gdal(), _open(path) as ds:
        band = _height_band(ds, name)
        _check_georeferenced(ds, name)
        crs, _ = source_crs(*_file_crs(ds), options, name)
        hcrs = horizontal_crs(crs)
        box = tuple(grid.from_crs(hcrs).transform_bounds(*box_m, densify_pts=21,
                                                         direction="INVERSE"))
        extent = _extent(ds.transform, ds.width, ds.height)
        if box[0] > extent[2] or box[2] < extent[0] or box[1] > extent[3] or box[3] < extent[1]:
            return None
        pixels = _pixels_in(ds, box, name)  # type: ignore[arg-type]
        values, _ = _read_heights(ds, band, pixels, _heights(ds, band, crs), name)
        return SourcePixels(values, ds.window_transform(pixels), hcrs)


@contextlib.contextmanager
def _quiet_gdal() -> Iterator[None]:
    """No GDAL warning or error on stderr (rasterio logs them): failures become SourceError."""
    logger = logging.getLogger("rasterio")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        with warnings.catch_warnings(), rasterio.Env(GTIFF_REPORT_COMPD_CS=True,
                                                     CPL_DEBUG=False):
            # GTIFF_REPORT_COMPD_CS: a GeoTIFF's vertical keys make a compound CRS (its units).
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


@contextlib.contextmanager
def _open(path: Path) -> Iterator[DatasetReader]:
    if not path.is_file():
        raise SourceError(f"{path.name}: no such file")
    try:
        ds = rasterio.open(path)
    except Exception as exc:  # GDAL's many failures to open: not a raster it knows
        raise SourceError(f"{path.name} is not a raster GDAL can read "
                          f"({_reason(exc, path)})") from None
    with ds:
        yield ds


def _height_band(ds: DatasetReader, name: str) -> int:
    """The one band of heights (an alpha band beside it is a mask, not data)."""
    bands = [i + 1 for i, ci in enumerate(ds.colorinterp) if ci != ColorInterp.alpha]
    if len(bands) != 1:
        kinds = ", ".join(ci.name for ci in ds.colorinterp)
        raise SourceError(f"{name} has {ds.count} bands ({kinds}); a surface model has one "
                          "band of heights (extract it: gdal_translate -b N)")
    dtype = np.dtype(ds.dtypes[bands[0] - 1])
    if dtype.kind not in "iuf":
        raise SourceError(f"{name} holds {dtype.name} pixels, not heights")
    return bands[0]


def _check_georeferenced(ds: DatasetReader, name: str) -> None:
    if not ds.transform.is_identity:
        return
    if ds.gcps[0]:
        raise SourceError(f"{name} is georeferenced by control points only; warp it onto a "
                          "grid first (gdalwarp)")
    raise SourceError(f"{name} has no georeferencing (no geotransform): it is an image, not "
                      "a map")


def _file_crs(ds: DatasetReader) -> tuple[CRS | None, str]:
    """The file's CRS, or None and what is wrong (for source_crs's message)."""
    if not ds.crs or not (wkt := ds.crs.to_wkt()):
        return None, "has no CRS"
    try:
        return CRS.from_wkt(wkt), ""
    except Exception:  # pyproj's CRSError: GDAL read a CRS PROJ cannot take
        return None, "has a CRS PROJ cannot read"


def _heights(ds: DatasetReader, band: int, crs: CRS) -> Heights:
    """The heights' unit: the CRS's vertical part, else the band's own unit (GeoTIFF vertical
    keys, a VRT's UnitType), else assumed."""
    unit = ds.units[band - 1] or ""
    return heights_of(crs, unit_m_named(unit) if unit else None, unit)


def _extent(transform: Affine, width: int, height: int) -> _BOX:
    """(x_min, y_min, x_max, y_max) of the pixels' corners: north-up, south-up or rotated."""
    xs, ys = zip(*(transform @ (c, r) for c in (0, width) for r in (0, height)), strict=True)
    return min(xs), min(ys), max(xs), max(ys)


def _pixel_size_m(transform: Affine, crs: CRS, window: _BOX) -> tuple[float, float]:
    """Width and height in metres of a pixel at the window's centre (in degrees, a pixel is
    narrower east-west than north-south)."""
    col, row = ~transform @ ((window[0] + window[2]) / 2, (window[1] + window[3]) / 2)
    corners = [transform @ (col + dc, row + dr) for dc, dr in ((0, 0), (1, 0), (0, 1))]
    x, y = zip(*corners, strict=True)
    lon, lat = _to_wgs84(crs, x[0], y[0])
    local = LocalGrid(lat, lon, 1.0, 1, 1)
    gx, gy = local.from_crs(crs).transform(np.array(x), np.array(y))
    dx = math.hypot(gx[1] - gx[0], gy[1] - gy[0])
    dy = math.hypot(gx[2] - gx[0], gy[2] - gy[0])
    if not (dx > 0 and dy > 0 and math.isfinite(dx * dy)):
        raise SourceError(f"cell size cannot be measured in {crs_label(crs)}")
    return dx, dy


def _to_wgs84(crs: CRS, x: float, y: float) -> tuple[float, float]:
    lon, lat = Transformer.from_crs(crs, WGS84, always_xy=True).transform(x, y)
    return float(lon), float(lat)


def _grid_box(grid: LocalGrid, crs: CRS, name: str) -> _BOX:
    """The grid's cells (their outer edges) as a box of `crs`."""
    res = grid.resolution_m
    edges = (-res / 2, -res / 2, (grid.cols - 0.5) * res, (grid.rows - 0.5) * res)
    box = tuple(grid.from_crs(crs).transform_bounds(*edges, densify_pts=21, direction="INVERSE"))
    if not all(math.isfinite(v) for v in box):
        raise SourceError(f"{name}: its CRS {crs_label(crs)} cannot be brought onto the map's "
                          "grid")
    return box  # type: ignore[return-value]


def _pixels_for(ds: DatasetReader, grid: LocalGrid, crs: CRS, name: str) -> Window:
    """The window of pixels under the grid, one pixel of margin for the resampling; SourceError
    when it holds more than MAX_WINDOW_PIXELS (before anything is read)."""
    return _pixels_in(ds, _grid_box(grid, crs, name), name)


def _pixels_in(ds: DatasetReader, box: _BOX, name: str) -> Window:
    """The window of pixels under a box of the raster's CRS, one pixel of margin; SourceError
    when it holds more than MAX_WINDOW_PIXELS or none."""
    # By hand, not windows.from_bounds: that refuses south-up and rotated transforms.
    inverse = ~ds.transform
    cols, rows = zip(*(inverse @ (x, y) for x in (box[0], box[2]) for y in (box[1], box[3])),
                     strict=True)
    col0, row0 = max(math.floor(min(cols)) - 1, 0), max(math.floor(min(rows)) - 1, 0)
    col1, row1 = min(math.ceil(max(cols)) + 1, ds.width), min(math.ceil(max(rows)) + 1, ds.height)
    if col1 <= col0 or row1 <= row0:
        raise SourceError(f"{name} does not overlap the map's grid")
    window = Window(col0, row0, col1 - col0, row1 - row0)
    if window.width * window.height > MAX_WINDOW_PIXELS:
        raise SourceError(
            f"{name}: the area asked for is {window.width} x {window.height} pixels, over the "
            f"limit of {MAX_WINDOW_PIXELS / 1e6:g} M; crop it (map.bounds)")
    return window


def _check_covers(ds: DatasetReader, grid: LocalGrid, crs: CRS, name: str) -> None:
    """SourceError unless the centres of the grid's cells, but for its outermost ring, lie on
    the raster."""
    rows, cols = grid.rows, grid.cols
    ring_r = np.unique(np.linspace(min(1, rows - 1), max(rows - 2, 0), min(rows, 400)).round())
    ring_c = np.unique(np.linspace(min(1, cols - 1), max(cols - 2, 0), min(cols, 400)).round())
    r = np.concatenate([ring_r, ring_r, np.full(ring_c.size, ring_r[0]),
                        np.full(ring_c.size, ring_r[-1])])
    c = np.concatenate([np.full(ring_r.size, ring_c[0]), np.full(ring_r.size, ring_c[-1]),
                        ring_c, ring_c])
    res = grid.resolution_m
    x, y = grid.from_crs(crs).transform(c * res, (rows - 1 - r) * res, direction="INVERSE")
    px, py = ~ds.transform @ (np.asarray(x), np.asarray(y))
    tolerance = 0.5  # pixels: a DTM whose edge pixels' centres bound the grid still covers it
    inside = ((px >= -tolerance) & (px <= ds.width + tolerance) & (py >= -tolerance)
              & (py <= ds.height + tolerance))
    if not np.all(np.isfinite(px) & np.isfinite(py)):
        raise SourceError(f"{name}: its CRS {crs_label(crs)} cannot be brought onto the map's "
                          "grid")
    if not inside.all():
        ex = _extent(ds.transform, ds.width, ds.height)
        raise SourceError(
            f"{name} ({', '.join(f'{v:.6g}' for v in ex)} in {crs_label(crs)}) does not cover "
            "the map's area")


def _read_heights(ds: DatasetReader, band: int, pixels: Window, heights: Heights,
                  name: str) -> tuple[np.ndarray, int]:
    """The window's heights in metres as float32, NaN where the file has none; and how many
    pixels held an implausible height (made NaN)."""
    try:
        values = ds.read(band, window=pixels, out_dtype="float32")
        flags = ds.mask_flag_enums[band - 1]
        if MaskFlags.all_valid not in flags:
            if MaskFlags.nodata in flags:
                nodata = ds.nodatavals[band - 1]
                if nodata is not None and not math.isnan(nodata):
                    values[values == np.float32(nodata)] = np.nan
            else:  # an internal mask or an alpha band
                values[ds.read_masks(band, window=pixels) == 0] = np.nan
    except Exception as exc:  # a corrupt or truncated file: GDAL fails at the read
        raise SourceError(f"{name}: its pixels cannot be read (truncated or corrupt? "
                          f"{_reason(exc, Path(ds.name))})") from None
    scale, offset = ds.scales[band - 1], ds.offsets[band - 1]
    factor = heights.unit_m * scale
    if factor != 1.0:
        values *= np.float32(factor)
    if offset:
        values += np.float32(offset * heights.unit_m)
    with np.errstate(invalid="ignore"):
        implausible = (values < MIN_HEIGHT_M) | (values > MAX_HEIGHT_M)
    count = int(np.count_nonzero(implausible))
    if count:
        values[implausible] = np.nan
    return values, count


WARP_THREADS = min(os.cpu_count() or 1, 4)
"""GDAL's warp threads: each takes its own rows, so the result is the same; 16 M cells warp in
0.77 s on 2 threads instead of 1.35 s."""


def _warp(values: np.ndarray, transform: Affine, crs: CRS, grid: LocalGrid,
          resampling: Resampling) -> np.ndarray:
    out = np.full(grid.shape, np.nan, dtype=np.float32)
    reproject(source=values, destination=out, src_transform=transform, src_crs=crs.to_wkt(),
              src_nodata=np.nan, dst_transform=grid.transform, dst_crs=grid.crs.to_wkt(),
              dst_nodata=np.nan, resampling=resampling, num_threads=WARP_THREADS)
    return out


def _reason(exc: BaseException, path: Path | None = None) -> str:
    """The first line of GDAL's own message (rasterio chains it as the cause), without the
    file's path."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    text = str(exc).strip().splitlines()
    line = text[0] if text else type(exc).__name__
    if path is not None:
        line = line.replace(f"'{path}' ", "").replace(f"{path}: ", "").replace(str(path), path.name)
    return line.rstrip(".")
