"""LAS / LAZ point clouds (LAS 1.0-1.4, point formats 0-10) onto the planning grid.

The header is checked against the file before any point is read; points are then read in
chunks (a big file never sits in memory whole), brought onto the grid by a cubic fitted to
PROJ's transformation (checked to a millimetre; PROJ itself where it strays) and binned by a
compiled kernel: the highest return per cell, and the lowest ground (class 2) point.
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import laspy
import numpy as np
from numba import njit
from pyproj import CRS
from scipy.spatial import cKDTree

from .grid import (
    MAX_RESOLUTION_M,
    MIN_RESOLUTION_M,
    LocalGrid,
    SourceError,
    SourceOptions,
    Survey,
    crs_label,
    grid_covering,
    horizontal_unit_m,
    source_window,
)
from .units import Heights, extent_m, heights_of, horizontal_crs, source_crs

__all__ = ["CHUNK_POINTS", "MAX_POINTS", "bin_points", "read_point_cloud", "read_points_near"]

MAX_POINTS = 200_000_000
"""Points a file may promise: 200 M is a 4 km² tile at 50 points/m² (minutes to read);
beyond it, crop or thin it first (PDAL)."""
CHUNK_POINTS = 1_000_000
"""Points read at once: 30-70 MB of records and about as much of derived arrays."""
NOISE_CLASSES = (7, 18)
"""ASPRS low noise and high noise: never the surface."""
GROUND_CLASS = 2
POINTS_PER_CELL = 2.0
"""The default resolution holds at least this many points per cell on average."""
RESOLUTION_STEPS_M = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
TRANSFORM_TOLERANCE_M = 0.001
"""The fitted polynomial's largest error against PROJ, checked, else PROJ per point."""

_GEOKEY_PROJ_LINEAR_UNITS = 3076
_GEOKEY_VERTICAL_CS = 4096
_GEOKEY_VERTICAL_UNITS = 4099
_EPSG_UNITS_M = {9001: (1.0, "metre"), 9002: (0.3048, "foot"),
                 9003: (1200 / 3937, "US survey foot")}
# The counters bin_points fills (its `counts` argument).
_BINNED, _NOISE, _WITHHELD, _OUTSIDE, _GROUND = range(5)


@dataclass(frozen=True)
class _FileCrs:
    crs: CRS | None
    problem: str
    """What is wrong when crs is None ("has no CRS record", "has an empty WKT CRS record")."""
    geokeys: dict[int, int]


def read_point_cloud(path: Path, options: SourceOptions) -> Survey:
    """A LAS/LAZ file on the grid covering it (or its map.bounds): the surface is the highest
    return per cell (noise and withheld points dropped), the ground the lowest class-2 point
    (NaN where a cell has none; None when the file has no class 2); NaN: no point."""
    name = path.name
    with _quiet_laspy(), _open(path) as reader:
        header = reader.header
        _check_header(path, header)
        found = _file_crs(header)
        crs, notes = source_crs(found.crs, found.problem, options, name)
        hcrs = horizontal_crs(crs)
        xy_unit_scale, unit_note = _coordinate_scale(found, crs)
        heights = _heights(found, crs)
        data = _header_box(header, xy_unit_scale, name)
        window = source_window(hcrs, data, options.bounds)
        resolution = options.resolution_m
        if resolution is None:
            resolution, note = _density_resolution(header.point_count, hcrs, data)
            notes += (note,)
        grid = grid_covering(hcrs, window, resolution, options.max_cells)
        cubic = _fit_cubic(grid, hcrs)
        exact = grid.from_crs(hcrs)
        to_grid = (cubic or _IDENTITY).as_array()
        surface = np.full(grid.rows * grid.cols, -np.inf, dtype=np.float32)
        ground = np.full(grid.rows * grid.cols, np.inf, dtype=np.float32)
        counts = np.zeros(5, dtype=np.int64)
        read = 0
        for points in _chunks(reader, name):
            x, y = _coordinates(points, header, xy_unit_scale)
            if cubic is None:
                x, y = (np.asarray(a) for a in exact.transform(x, y))
            z = np.asarray(points.Z, dtype=np.float64) * header.scales[2] + header.offsets[2]
            bin_points(x, y, z, np.asarray(points.classification, dtype=np.uint8),
                       np.asarray(points.withheld, dtype=np.bool_), to_grid,
                       grid.resolution_m, grid.rows, grid.cols, surface, ground, counts)
            read += len(points)
    if read < header.point_count:
        raise SourceError(f"{name} is truncated: {read:,} of the {header.point_count:,} points "
                          "its header promises")
    surface_m = _finish(surface, grid, heights, -np.inf)
    ground_m = _finish(ground, grid, heights, np.inf) if counts[_GROUND] else None
    if unit_note:
        notes += (unit_note,)
    notes += _count_notes(counts, ground_m is None, options.bounds is not None)
    if heights.note:
        notes += (heights.note,)
    return Survey(grid=grid, surface_m=surface_m, ground_m=ground_m, kind="point cloud",
                  source_crs=crs, vertical_datum=heights.datum, notes=notes,
                  counts={"points": int(header.point_count), "points_binned": int(counts[_BINNED]),
                          "noise_points": int(counts[_NOISE]),
                          "withheld_points": int(counts[_WITHHELD]),
                          "points_outside_grid": int(counts[_OUTSIDE]),
                          "ground_points": int(counts[_GROUND]), "cells": surface_m.size,
                          "cells_no_data": int(np.count_nonzero(np.isnan(surface_m)))})


def read_points_near(path: Path, options: SourceOptions, grid: LocalGrid, xy_m: np.ndarray,
                     reach_m: float) -> np.ndarray:
    """The file's points within reach_m (horizontally) of any of the grid-metre positions
    `xy_m` (N, 2), as (K, 3) float64: grid x, y and metres AMSL; noise and withheld points
    dropped as read_point_cloud drops them. Read in chunks: only the kept points are held."""
    name = path.name
    xy_m = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    near = cKDTree(xy_m)
    kept: list[np.ndarray] = []
    with _quiet_laspy(), _open(path) as reader:
        header = reader.header
        _check_header(path, header)
        found = _file_crs(header)
        crs, _ = source_crs(found.crs, found.problem, options, name)
        hcrs = horizontal_crs(crs)
        xy_unit_scale, _ = _coordinate_scale(found, crs)
        unit_m = _heights(found, crs).unit_m
        exact = grid.from_crs(hcrs)
        lo, hi = xy_m.min(axis=0) - reach_m, xy_m.max(axis=0) + reach_m
        # The box in the file's CRS first: a cheap test that drops most points of a big tile.
        box = exact.transform_bounds(lo[0], lo[1], hi[0], hi[1], densify_pts=21,
                                     direction="INVERSE")
        for points in _chunks(reader, name):
            x, y = _coordinates(points, header, xy_unit_scale)
            keep = (x >= box[0]) & (x <= box[2]) & (y >= box[1]) & (y <= box[3])
            classes = np.asarray(points.classification, dtype=np.uint8)
            keep &= ~np.isin(classes, NOISE_CLASSES) & ~np.asarray(points.withheld, dtype=bool)
            if not keep.any():
                continue
            gx, gy = (np.asarray(a) for a in exact.transform(x[keep], y[keep]))
            z = (np.asarray(points.Z, dtype=np.float64)[keep] * header.scales[2]
                 + header.offsets[2]) * unit_m
            distance, _ = near.query(np.column_stack([gx, gy]), distance_upper_bound=reach_m)
            inside = np.isfinite(distance)
            kept.append(np.column_stack([gx[inside], gy[inside], z[inside]]))
    return np.concatenate(kept) if kept else np.zeros((0, 3))


@njit(cache=True, nogil=True)
def bin_points(x: np.ndarray, y: np.ndarray, z: np.ndarray, classes: np.ndarray,
               withheld: np.ndarray, to_grid: np.ndarray, resolution_m: float, rows: int,
               cols: int, surface: np.ndarray, ground: np.ndarray, counts: np.ndarray) -> None:
    """Points into flat (rows * cols) cells, row 0 north: surface takes the highest z of all
    but noise (classes 7, 18) and withheld points, ground the lowest class-2 z; counts +=
    binned, noise, withheld, outside, ground. (x, y) go to grid metres by the cubic of
    `to_grid` (see _Cubic.as_array): gx = sum(to_grid[0, 4 + k] * term_k(u, v)) with
    u = (x - to_grid[0, 0]) / to_grid[0, 2], v = (y - to_grid[0, 1]) / to_grid[0, 3]."""
    cx, cy, hx, hy = to_grid[0, 0], to_grid[0, 1], to_grid[0, 2], to_grid[0, 3]
    a = to_grid[0, 4:]
    b = to_grid[1, 4:]
    for i in range(x.size):
        c = classes[i]
        if c == 7 or c == 18:
            counts[1] += 1
            continue
        if withheld[i]:
            counts[2] += 1
            continue
        u = (x[i] - cx) / hx
        v = (y[i] - cy) / hy
        uu, uv, vv = u * u, u * v, v * v
        gx = (a[0] + a[1] * u + a[2] * v + a[3] * uu + a[4] * uv + a[5] * vv + a[6] * uu * u
              + a[7] * uu * v + a[8] * u * vv + a[9] * vv * v)
        gy = (b[0] + b[1] * u + b[2] * v + b[3] * uu + b[4] * uv + b[5] * vv + b[6] * uu * u
              + b[7] * uu * v + b[8] * u * vv + b[9] * vv * v)
        col = math.floor(gx / resolution_m + 0.5)
        row = rows - 1 - math.floor(gy / resolution_m + 0.5)
        if col < 0 or col >= cols or row < 0 or row >= rows:
            counts[3] += 1
            continue
        cell = row * cols + col
        height = z[i]
        if height > surface[cell]:
            surface[cell] = height
        counts[0] += 1
        if c == 2:
            counts[4] += 1
            if height < ground[cell]:
                ground[cell] = height


@contextlib.contextmanager
def _quiet_laspy() -> Iterator[None]:
    """No laspy log lines on stderr (a stale header count, an unknown VLR): the reader says
    what matters in SourceError or Survey.notes."""
    logger = logging.getLogger("laspy")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(level)


@contextlib.contextmanager
def _open(path: Path) -> Iterator[laspy.LasReader]:
    if not path.is_file():
        raise SourceError(f"{path.name}: no such file")
    try:
        reader = laspy.open(path)
    except Exception as exc:  # a bad signature, a short header, broken VLRs
        raise SourceError(f"{path.name} is not a LAS/LAZ file laspy can read "
                          f"({_first_line(exc)})") from None
    with reader:
        yield reader


def _chunks(reader: laspy.LasReader, name: str) -> Iterator[laspy.ScaleAwarePointRecord]:
    """The points, CHUNK_POINTS at a time; a failure to read them is a SourceError."""
    chunks = iter(reader.chunk_iterator(CHUNK_POINTS))
    read = 0
    while True:
        try:
            points = next(chunks)
        except StopIteration:
            return
        except Exception as exc:  # a corrupt LAZ stream or short records: laspy / lazrs fail
            raise SourceError(f"{name}: its points cannot be read after {read:,} of "
                              f"{reader.header.point_count:,} ({_first_line(exc)})") from None
        read += len(points)
        yield points


def _check_header(path: Path, header: laspy.LasHeader) -> None:
    """Refuse, before reading a point, a file that holds none, promises more than MAX_POINTS,
    or is shorter than its header says."""
    name, count = path.name, int(header.point_count)
    if count == 0:
        raise SourceError(f"{name} holds no points")
    if count > MAX_POINTS:
        raise SourceError(f"{name} promises {count:,} points, over the limit of "
                          f"{MAX_POINTS / 1e6:g} M; crop or thin it first (e.g. with PDAL)")
    size = path.stat().st_size
    start = int(header.offset_to_point_data)
    if size < start + min(count * int(header.point_format.size), 8):
        raise SourceError(f"{name} is truncated: its points would begin at byte {start:,}, "
                          f"the file has {size:,}")
    if header.are_points_compressed:
        # A LAZ's points begin with the offset of its chunk table, written after the points.
        with path.open("rb") as f:
            f.seek(start)
            raw = f.read(8)
        table = struct.unpack("<q", raw)[0] if len(raw) == 8 else 0
        if table != -1 and not start + 8 <= table <= size - 8:
            raise SourceError(f"{name} is truncated or corrupt: its LAZ chunk table lies at "
                              f"byte {table:,} of {size:,}")
        return
    need = start + count * int(header.point_format.size)
    if size < need:
        raise SourceError(f"{name} is truncated: its header promises {count:,} points of "
                          f"{header.point_format.size} bytes ({need:,} bytes), the file has "
                          f"{size:,}")


def _file_crs(header: laspy.LasHeader) -> _FileCrs:
    """The CRS of the WKT record (preferred) or the GeoTIFF keys; never guessed. An empty or
    unreadable record counts as none, saying which."""
    records = list(header.vlrs.get_by_id("LASF_Projection"))
    if header.evlrs is not None:
        records += list(header.evlrs.get_by_id("LASF_Projection"))
    wkt_records = [r for r in records if isinstance(r, laspy.vlrs.known.WktCoordinateSystemVlr)]
    key_records = [r for r in records if isinstance(r, laspy.vlrs.known.GeoKeyDirectoryVlr)]
    geokeys = {int(k.id): int(k.value_offset) for r in key_records for k in r.geo_keys
               if k.tiff_tag_location == 0}
    problems = []
    for record in wkt_records:
        text = (record.string or "").strip("\x00 \t\r\n'\"")
        if not text:
            problems.append("has an empty WKT CRS record")
            continue
        try:
            return _FileCrs(CRS.from_wkt(text), "", geokeys)
        except Exception:  # pyproj's CRSError: not WKT it can read
            problems.append("has a WKT CRS record pyproj cannot read")
    for record in key_records:
        try:
            crs = record.parse_crs()
        except Exception:  # an EPSG code unknown to PROJ
            crs = None
        if crs is not None:
            return _FileCrs(crs, "", geokeys)
        problems.append("has GeoTIFF CRS keys without an EPSG CRS code")
    return _FileCrs(None, problems[0] if problems else "has no CRS record", geokeys)


def _coordinate_scale(found: _FileCrs, crs: CRS) -> tuple[float, str | None]:
    """CRS units per file unit of x, y: 1 but where the file's GeoTIFF keys put its
    coordinates in another linear unit than their EPSG CRS's (UTM in feet)."""
    code = found.geokeys.get(_GEOKEY_PROJ_LINEAR_UNITS)
    if found.crs is None or crs is not found.crs or code not in _EPSG_UNITS_M:
        return 1.0, None
    crs_unit = horizontal_unit_m(horizontal_crs(crs))
    file_unit, unit_name = _EPSG_UNITS_M[code]
    if crs_unit is None or math.isclose(file_unit, crs_unit, rel_tol=1e-9):
        return 1.0, None
    return file_unit / crs_unit, (f"x, y in {unit_name} (the file's GeoTIFF linear-unit key), "
                                  f"not in the unit of {crs_label(crs)}")


def _heights(found: _FileCrs, crs: CRS) -> Heights:
    """The z unit and datum: the CRS's vertical part, else the file's GeoTIFF vertical keys,
    else assumed (heights_of)."""
    unit_m: float | None = None
    unit_name, datum = "", None
    if (code := found.geokeys.get(_GEOKEY_VERTICAL_UNITS)) in _EPSG_UNITS_M:
        unit_m, unit_name = _EPSG_UNITS_M[code]
    vertical = found.geokeys.get(_GEOKEY_VERTICAL_CS)
    if vertical is not None and 1024 <= vertical <= 32766:
        try:
            vertical_crs = CRS.from_epsg(vertical)
            datum = crs_label(vertical_crs)
            if unit_m is None:
                unit_m = float(vertical_crs.axis_info[0].unit_conversion_factor)
                unit_name = vertical_crs.axis_info[0].unit_name
        except Exception:  # not an EPSG vertical CRS PROJ knows: the keys say nothing usable
            datum = None
    return heights_of(crs, unit_m, unit_name, datum)


def _header_box(header: laspy.LasHeader, xy_unit_scale: float,
                name: str) -> tuple[float, float, float, float]:
    mins, maxs = np.asarray(header.mins, float), np.asarray(header.maxs, float)
    if not (np.all(np.isfinite(mins)) and np.all(np.isfinite(maxs)) and np.all(maxs >= mins)):
        raise SourceError(f"{name}: its header's bounds are invalid ({mins} .. {maxs})")
    if not np.all(np.asarray(header.scales) != 0):
        raise SourceError(f"{name}: its header's scale factors hold a zero")
    s = xy_unit_scale
    return float(mins[0] * s), float(mins[1] * s), float(maxs[0] * s), float(maxs[1] * s)


def _density_resolution(count: int, crs: CRS,
                        box: tuple[float, float, float, float]) -> tuple[float, str]:
    """The finest of RESOLUTION_STEPS_M holding POINTS_PER_CELL points per cell on average
    over the header's extent, with the note that says so."""
    width, height = extent_m(crs, box)
    area = width * height
    if not area > 0:
        return 1.0, "resolution 1 m: the points span no area to measure a density over"
    density = count / area
    wanted = math.sqrt(POINTS_PER_CELL / density)
    resolution = next((s for s in RESOLUTION_STEPS_M if s >= wanted), MAX_RESOLUTION_M)
    resolution = min(max(resolution, MIN_RESOLUTION_M), MAX_RESOLUTION_M)
    return resolution, (f"resolution {resolution:g} m from the point density ({density:.3g} "
                        f"points/m² over the header's extent: {density * resolution ** 2:.3g} "
                        "per cell)")


@dataclass(frozen=True)
class _Cubic:
    """(x, y) -> grid metres as cubics of u = (x - centre_x) / half_x, v = (y - ...) / half_y
    (terms 1, u, v, u², uv, v², u³, u²v, uv², v³)."""

    centre: tuple[float, float]
    half: tuple[float, float]
    coef_x: np.ndarray
    coef_y: np.ndarray

    def terms(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        u, v = (x - self.centre[0]) / self.half[0], (y - self.centre[1]) / self.half[1]
        return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v, u * u * u, u * u * v,
                         u * v * v, v * v * v], axis=1)

    def as_array(self) -> np.ndarray:
        """bin_points's `to_grid`: (2, 14) float64."""
        head = [self.centre[0], self.centre[1], self.half[0], self.half[1]]
        return np.array([head + list(self.coef_x), head + list(self.coef_y)], dtype=np.float64)


_IDENTITY = _Cubic((0.0, 0.0), (1.0, 1.0), np.eye(10)[1], np.eye(10)[2])
"""For points already in grid metres (PROJ's exact path)."""


def _fit_cubic(grid: LocalGrid, crs: CRS) -> _Cubic | None:
    """The cubic from `crs` to the grid's metres over the grid's area, or None where it strays
    from PROJ by over TRANSFORM_TOLERANCE_M (only areas of hundreds of km; a tile of a few km
    is exact to micrometres, and 10x faster than PROJ's RD New)."""
    exact = grid.from_crs(crs)
    res = grid.resolution_m
    edges = (-res, -res, grid.cols * res, grid.rows * res)
    box = exact.transform_bounds(*edges, densify_pts=21, direction="INVERSE")
    if not all(math.isfinite(v) for v in box):
        raise SourceError(f"{crs_label(crs)} cannot be brought onto the map's grid")
    centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    half = (max((box[2] - box[0]) / 2, 1e-9), max((box[3] - box[1]) / 2, 1e-9))
    shape = _Cubic(centre, half, np.zeros(10), np.zeros(10))

    def lattice(n: int, reach: float) -> tuple[np.ndarray, np.ndarray]:
        u, v = np.meshgrid(np.linspace(-reach, reach, n), np.linspace(-reach, reach, n))
        return centre[0] + u.ravel() * half[0], centre[1] + v.ravel() * half[1]

    fx, fy = lattice(12, 1.05)
    tx, ty = exact.transform(fx, fy)
    basis = shape.terms(fx, fy)
    if not (np.all(np.isfinite(tx)) and np.all(np.isfinite(ty))):
        return None
    cubic = _Cubic(centre, half, np.linalg.lstsq(basis, tx, rcond=None)[0],
                   np.linalg.lstsq(basis, ty, rcond=None)[0])
    cx, cy = lattice(17, 1.0)
    ex, ey = exact.transform(cx, cy)
    check = cubic.terms(cx, cy)
    error = np.hypot(check @ cubic.coef_x - ex, check @ cubic.coef_y - ey)
    if not np.all(np.isfinite(error)) or error.max() > TRANSFORM_TOLERANCE_M:
        return None
    return cubic


def _coordinates(points: laspy.ScaleAwarePointRecord, header: laspy.LasHeader,
                 xy_unit_scale: float) -> tuple[np.ndarray, np.ndarray]:
    sx, sy = header.scales[0] * xy_unit_scale, header.scales[1] * xy_unit_scale
    ox, oy = header.offsets[0] * xy_unit_scale, header.offsets[1] * xy_unit_scale
    x = np.asarray(points.X, dtype=np.float64) * sx + ox
    y = np.asarray(points.Y, dtype=np.float64) * sy + oy
    return x, y


def _finish(cells: np.ndarray, grid: LocalGrid, heights: Heights, empty: float) -> np.ndarray:
    """The flat binned cells as (rows, cols) metres, NaN where no point fell."""
    out = cells.reshape(grid.shape)
    out[out == empty] = np.nan
    if heights.unit_m != 1.0:
        out *= np.float32(heights.unit_m)
    return out


def _count_notes(counts: np.ndarray, no_ground: bool, cropped: bool) -> tuple[str, ...]:
    notes = []
    if counts[_NOISE]:
        notes.append(f"{counts[_NOISE]:,} noise points (classes 7, 18) dropped")
    if counts[_WITHHELD]:
        notes.append(f"{counts[_WITHHELD]:,} withheld points dropped")
    if counts[_OUTSIDE] and not cropped:
        notes.append(f"{counts[_OUTSIDE]:,} points lay outside the header's bounds (a stale "
                     "header?): dropped")
    if no_ground:
        notes.append("no ground points (class 2) in the file")
    return tuple(notes)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
