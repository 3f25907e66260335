"""The planning grid of a real place, and what every source kind reads into (`Survey`).

The grid is a local transverse Mercator whose origin is the centre of its south-west cell:
its axes point true east and north and its scale is 1 at the origin, so within the grid it
is the vehicle's local ENU frame to well under a centimetre (the map frame of geo.py, with
`origin` as its anchor). A UTM grid would not be: its north turns from true north by the
grid convergence (0.8 deg west of Fort Worth, 14 m at 1 km) and its scale is 0.9996.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from affine import Affine
from pyproj import CRS, Transformer

__all__ = [
    "Bounds",
    "LocalGrid",
    "MAX_RESOLUTION_M",
    "MIN_RESOLUTION_M",
    "SourceError",
    "SourceOptions",
    "Survey",
    "WGS84",
    "clamp_resolution",
    "crs_label",
    "grid_covering",
    "horizontal_unit_m",
    "source_window",
]

WGS84 = CRS.from_epsg(4326)
MAX_SOURCE_CELLS = 100_000_000
"""Cells of the planning grid (10000 x 10000 at the chosen resolution), checked before any
array of that size is made: each float32 layer stays under 0.5 GB."""
MIN_RESOLUTION_M = 0.25
"""The finest default cell: finer than any UAV's position error, and 16 cells per m² already."""
MAX_RESOLUTION_M = 100.0
"""The coarsest default cell: a coarser map would hide whole buildings."""


class SourceError(ValueError):
    """A survey file that cannot become a map; one line, without the file's key (the caller
    names it: `mission.yaml: map.source: ...`)."""


@dataclass(frozen=True)
class Bounds:
    """A crop: in WGS84 degrees (`wgs84`, x = lon, y = lat) or in the source's CRS."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float
    wgs84: bool


@dataclass(frozen=True)
class SourceOptions:
    """What the mission's `map:` section says about reading a source."""

    crs: CRS | None = None
    """map.crs: the source's CRS where the file has none, and over the file's where given."""
    bounds: Bounds | None = None
    resolution_m: float | None = None
    """Grid cell size; None: the source's own (clamped to MIN/MAX_RESOLUTION_M)."""
    nodata: Literal["fill", "matter"] = "fill"
    level_height_m: float = 3.0
    default_building_height_m: float = 20.0
    ground_alt_m: float = 0.0
    """Flat ground AMSL for sources with no terrain of their own (OSM) and no map.ground."""
    max_cells: int = MAX_SOURCE_CELLS


@dataclass(frozen=True)
class LocalGrid:
    """Cell (row, col) is centred at x = col * res, y = (rows - 1 - row) * res (geo.py's
    map frame); x, y are metres of `crs`, east and north from `origin`."""

    origin_lat_deg: float
    origin_lon_deg: float
    resolution_m: float
    rows: int
    cols: int

    @cached_property
    def crs(self) -> CRS:
        return CRS.from_proj4(self.proj_string)

    @property
    def proj_string(self) -> str:
        """The grid's CRS as a PROJ string (plan.json's `crs`)."""
        # +datum, not only +ellps: without a datum PROJ joins other datums to the grid by a
        # "ballpark" null shift (RD New's Amersfoort: 110 m off).
        return (f"+proj=tmerc +lat_0={self.origin_lat_deg:.10f} "
                f"+lon_0={self.origin_lon_deg:.10f} +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m "
                "+no_defs")

    @property
    def transform(self) -> Affine:
        """rasterio's affine of the grid (row 0 north), for reproject and rasterize."""
        res = self.resolution_m
        return Affine(res, 0.0, -0.5 * res, 0.0, -res, (self.rows - 0.5) * res)

    @property
    def shape(self) -> tuple[int, int]:
        return self.rows, self.cols

    def from_crs(self, crs: CRS) -> Transformer:
        """(x, y) of `crs` -> grid metres (always x = east / lon first)."""
        return _transformer(crs, self.crs)

    def to_wgs84(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid metres -> (lat_deg, lon_deg)."""
        lon, lat = _transformer(self.crs, WGS84).transform(x, y)
        return np.asarray(lat), np.asarray(lon)

    def from_wgs84(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg) -> grid metres (x, y)."""
        x, y = _transformer(WGS84, self.crs).transform(lon_deg, lat_deg)
        return np.asarray(x), np.asarray(y)


@dataclass(frozen=True, eq=False)
class Survey:
    """A real place on its LocalGrid. Arrays are float32 (rows, cols), row 0 north, metres
    above mean sea level (`vertical_datum` says which)."""

    grid: LocalGrid
    surface_m: np.ndarray
    """Top of everything (terrain, buildings, trees); NaN: no data (counted, filled later)."""
    ground_m: np.ndarray | None
    """Bare ground, no NaN; None: the source has none (estimated from the surface later)."""
    kind: str
    """"raster", "point cloud", "OpenStreetMap", "CityJSON"."""
    source_crs: CRS
    vertical_datum: str
    """The heights' datum as read ("NAP height (EPSG:5709)") or what was assumed."""
    notes: tuple[str, ...] = ()
    """One line each: what was assumed or guessed ("289 of 433 buildings had no height;
    given 20 m"), for `check` to print."""
    footprints: object | None = None
    """Vector sources: shapely geometries in grid metres, each with its top height, for
    clearance against the source itself (a list of (geometry, top_m) pairs)."""
    counts: dict[str, int] = field(default_factory=dict)


def crs_label(crs: CRS) -> str:
    """'EPSG:28992 (Amersfoort / RD New)' or the CRS's name."""
    code = crs.to_epsg(min_confidence=70)
    return f"EPSG:{code} ({crs.name})" if code is not None else crs.name


def clamp_resolution(resolution_m: float) -> float:
    """A source's own cell size as a default grid resolution: within MIN/MAX_RESOLUTION_M."""
    return min(max(resolution_m, MIN_RESOLUTION_M), MAX_RESOLUTION_M)


def horizontal_unit_m(crs: CRS) -> float | None:
    """Metres per unit of the CRS's horizontal axes; None for a geographic CRS (degrees)."""
    horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
    if horizontal.is_geographic:
        return None
    if not horizontal.is_projected:
        raise SourceError(f"CRS {crs_label(crs)} is neither projected nor geographic")
    factor = horizontal.axis_info[0].unit_conversion_factor
    return float(factor)


def source_window(crs: CRS, data: tuple[float, float, float, float],
                  bounds: Bounds | None) -> tuple[float, float, float, float]:
    """The part of the data's extent (x_min, y_min, x_max, y_max in `crs`) to read: all of it,
    or its overlap with `bounds`; SourceError when they do not overlap."""
    if bounds is None:
        return data
    box = (bounds.x_min, bounds.y_min, bounds.x_max, bounds.y_max)
    if bounds.wgs84:
        box = _transformer(WGS84, crs).transform_bounds(*box, densify_pts=21)
    window = (max(data[0], box[0]), max(data[1], box[1]), min(data[2], box[2]),
              min(data[3], box[3]))
    if window[0] >= window[2] or window[1] >= window[3]:
        raise SourceError(
            f"map.bounds ({_box_text(box)} in {crs_label(crs)}) lie outside the data "
            f"({_box_text(data)})")
    return window


def grid_covering(crs: CRS, window: tuple[float, float, float, float], resolution_m: float,
                  max_cells: int = MAX_SOURCE_CELLS) -> LocalGrid:
    """The LocalGrid at `resolution_m` whose cells cover `window` (in `crs`); SourceError,
    before anything is allocated, when it would hold more than max_cells."""
    if not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise SourceError(f"resolution {resolution_m} m is not a positive number")
    lon_min, lat_min, lon_max, lat_max = _transformer(crs, WGS84).transform_bounds(
        *window, densify_pts=21)
    frame = LocalGrid((lat_min + lat_max) / 2, (lon_min + lon_max) / 2, resolution_m, 1, 1)
    # The extent in a frame at its centre, then in the frame at its south-west cell (whose
    # north turns from the centre's by the meridian convergence), until the two agree; the
    # extent's west and south edges end 1-3 mm inside the grid, never a hair outside.
    inside = resolution_m / 2 - 2 * _FRAME_TOLERANCE_M
    for _ in range(_FRAME_ITERATIONS):
        x0, y0, x1, y1 = _transformer(crs, frame.crs).transform_bounds(*window, densify_pts=21)
        if max(abs(x0 + inside), abs(y0 + inside)) <= _FRAME_TOLERANCE_M:
            break
        lon0, lat0 = _transformer(frame.crs, WGS84).transform(x0 + inside, y0 + inside)
        frame = LocalGrid(float(lat0), float(lon0), resolution_m, 1, 1)
    # Cells [(c - 1/2) res, (c + 1/2) res): the last one holds the extent's closed east edge.
    cols = max(math.floor(x1 / resolution_m + 0.5) + 1, 1)
    rows = max(math.floor(y1 / resolution_m + 0.5) + 1, 1)
    if rows * cols > max_cells:
        raise SourceError(
            f"{(x1 - x0) / 1000:.3g} x {(y1 - y0) / 1000:.3g} km at {resolution_m:g} m is "
            f"{cols} x {rows} cells, over the limit of {max_cells / 1e6:g} M; crop it "
            "(map.bounds) or coarsen it (map.resolution_m)")
    return LocalGrid(frame.origin_lat_deg, frame.origin_lon_deg, resolution_m, rows, cols)


_FRAME_ITERATIONS = 5
_FRAME_TOLERANCE_M = 0.001


def _transformer(src: CRS, dst: CRS) -> Transformer:
    return _cached_transformer(src.to_wkt(), dst.to_wkt())


_TRANSFORMERS: dict[tuple[str, str], Transformer] = {}


def _cached_transformer(src: str, dst: str) -> Transformer:
    key = (src, dst)
    if key not in _TRANSFORMERS:
        _TRANSFORMERS[key] = Transformer.from_crs(CRS.from_wkt(src), CRS.from_wkt(dst),
                                                  always_xy=True)
    return _TRANSFORMERS[key]


def _box_text(box: tuple[float, float, float, float]) -> str:
    return ", ".join(f"{v:.6g}" for v in box)
