"""Clearance against a survey's own matter, not the resampled grid (issue 20 item 6).

The planning grid is conservative (a cell is as high as the highest matter in it), so the
clearance measured on it (PlanResult.min_clearance_m) understates the true one by up to a
cell; this measures the same path against what the source itself holds:

- vector sources (Survey.footprints: OpenStreetMap, CityJSON): each footprint is a prism from
  the ground up to its top, the ground itself the source's ground (flat at
  SourceOptions.ground_alt_m where it has none);
- point clouds: each lidar point (noise and withheld dropped) is the top of a column of matter
  down to the ground, re-read from the file near the path. Lidar points are samples of
  surfaces (about 0.5 m apart on a roof or a street): the measure is to the nearest sample,
  so it may exceed the distance to the surface between the samples by up to half their
  spacing, and where the lidar saw nothing (water) there is nothing;
- rasters: each source pixel is a column over its footprint, re-read at the source's own
  resolution near the path and measured in the source's projected CRS (where its pixels are
  axis-aligned squares), scaled to metres there. Pixels without data are no matter. A raster
  in degrees (its pixels are not metric), or rotated, or with oblong pixels, is not measured:
  None.

Map frame in, as everywhere after placing: x, y the grid's metres, z = AMSL - datum_m.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..core.heightmap import HeightMap
from ..core.timing import densify
from .grid import SourceOptions, Survey, horizontal_unit_m
from .units import horizontal_crs

__all__ = ["DENSE_STEP_M", "dense_points", "source_clearance_m"]

DENSE_STEP_M = 0.25
"""Spacing the measured path is resampled at: a thin thing between samples is missed by at
most an eighth of it in distance."""
_NEAREST = 16
"""Lidar points tried first per path point: their best distance bounds the search after."""
_CHUNK = 2048
"""Path points measured at once against a point cloud (bounds the candidate pairs held)."""
_NO_MATTER_M = -1.0e6
"""Map height of a raster pixel without data: no matter."""


def dense_points(path: np.ndarray, step_m: float = DENSE_STEP_M) -> np.ndarray:
    """A polyline (N, 3) with every vertex kept and each segment split into equal pieces at
    most step_m long (the points to measure a path's clearance at)."""
    return densify(np.asarray(path, dtype=np.float64).reshape(-1, 3), step_m)


def source_clearance_m(survey: Survey, source: Path, options: SourceOptions,
                       points_map: np.ndarray, datum_m: float,
                       cap_m: float = 20.0) -> float | None:
    """The least 3D distance from the points (N, 3, map frame) to the source's own matter,
    capped at cap_m; None where the source cannot be measured so (see the module docstring).
    `options` are those the survey was read with; the file is read again only for point
    clouds and rasters, and only near the points."""
    points = np.asarray(points_map, dtype=np.float64).reshape(-1, 3)
    if not len(points):
        raise ValueError("no points to measure the clearance of")
    if survey.footprints is not None:
        distance = _vector_distance(survey, options, points, datum_m, cap_m)
    elif survey.kind == "point cloud":
        distance = _cloud_distance(survey, source, options, points, datum_m, cap_m)
    elif survey.kind == "raster":
        found = _raster_distance(survey, source, options, points, datum_m, cap_m)
        if found is None:
            return None
        distance = found
    else:
        return None
    return float(min(distance.min(), cap_m))


def _vector_distance(survey: Survey, options: SourceOptions, points: np.ndarray,
                     datum_m: float, cap_m: float) -> np.ndarray:
    """Per point: the least distance to the footprints' prisms and to the ground."""
    import shapely

    footprints: list[tuple[object, float]] = list(survey.footprints)  # type: ignore[call-overload]
    z_amsl = points[:, 2] + datum_m
    best = np.minimum(_ground_distance(survey, options, points, datum_m, cap_m), cap_m)
    if not footprints:
        return best
    shapes = np.array([geometry for geometry, _ in footprints], dtype=object)
    tops = np.array([top for _, top in footprints], dtype=np.float64)
    tree = shapely.STRtree(shapes)
    where = shapely.points(points[:, :2])
    # Only the (point, footprint) pairs within the cap horizontally: a path's corridor.
    point_index, shape_index = tree.query(where, predicate="dwithin", distance=cap_m)
    if not len(point_index):
        return best
    horizontal = shapely.distance(where[point_index], shapes[shape_index])
    above = np.maximum(z_amsl[point_index] - tops[shape_index], 0.0)
    np.minimum.at(best, point_index, np.hypot(horizontal, above))
    return best


def _ground_distance(survey: Survey, options: SourceOptions, points: np.ndarray,
                     datum_m: float, cap_m: float) -> np.ndarray:
    """Per point: the distance to the source's ground: its ground cells (exact to their
    columns), else a flat ground at options.ground_alt_m."""
    if survey.ground_m is None:
        return np.maximum(points[:, 2] + datum_m - options.ground_alt_m, 0.0)
    ground = np.nan_to_num(survey.ground_m - np.float32(datum_m), nan=_NO_MATTER_M)
    ground_map = HeightMap(ground, survey.grid.resolution_m, float(ground.max()) + 1.0,
                           floor_m=float(ground.min()) - 1.0)
    return ground_map.distance(points, max_distance_m=cap_m)


def _cloud_distance(survey: Survey, source: Path, options: SourceOptions, points: np.ndarray,
                    datum_m: float, cap_m: float) -> np.ndarray:
    """Per point: the least distance to the columns under the lidar points."""
    from .pointcloud import read_points_near

    spacing = float(np.linalg.norm(np.diff(points, axis=0), axis=1).max()) if len(points) > 1 \
        else 0.0
    cloud = read_points_near(source, options, survey.grid, points[:, :2], cap_m + spacing)
    best = np.full(len(points), cap_m)
    if not len(cloud):
        return best
    cloud[:, 2] -= datum_m
    tree = cKDTree(cloud[:, :2])
    for first in range(0, len(points), _CHUNK):
        chunk = points[first:first + _CHUNK]
        best[first:first + _CHUNK] = _nearest_columns(tree, cloud[:, 2], chunk, cap_m)
    return best


def _nearest_columns(tree: cKDTree, tops: np.ndarray, points: np.ndarray,
                     cap_m: float) -> np.ndarray:
    """Exact least distance from each point to the columns (x, y of `tree`, up to `tops`):
    the nearest few columns bound it; then every column horizontally within that bound."""
    k = min(_NEAREST, tree.n)
    horizontal, index = tree.query(points[:, :2], k=k, distance_upper_bound=cap_m)
    horizontal, index = horizontal.reshape(len(points), k), index.reshape(len(points), k)
    found = index < tree.n
    safe = np.where(found, index, 0)
    above = np.maximum(points[:, 2:3] - tops[safe], 0.0)
    bound = np.where(found, np.hypot(horizontal, above), cap_m).min(axis=1)
    # A column nearer in 3D is nearer horizontally too: the ball of the bound holds it.
    balls = tree.query_ball_point(points[:, :2], r=bound)
    counts = np.fromiter((len(b) for b in balls), dtype=np.intp, count=len(balls))
    if not counts.sum():
        return bound
    owner = np.repeat(np.arange(len(points)), counts)
    columns = np.fromiter((i for b in balls for i in b), dtype=np.intp, count=int(counts.sum()))
    xy = tree.data[columns]
    d_h = np.hypot(points[owner, 0] - xy[:, 0], points[owner, 1] - xy[:, 1])
    d_z = np.maximum(points[owner, 2] - tops[columns], 0.0)
    best = bound.copy()
    np.minimum.at(best, owner, np.hypot(d_h, d_z))
    return best


def _raster_distance(survey: Survey, source: Path, options: SourceOptions,
                     points: np.ndarray, datum_m: float, cap_m: float) -> np.ndarray | None:
    """Per point: the exact distance to the source pixels' columns, measured in the source's
    projected CRS; None for a raster in degrees, rotated, or with oblong pixels."""
    from .raster import read_pixels_around

    if horizontal_unit_m(horizontal_crs(survey.source_crs)) is None:
        return None  # degrees: the pixels are not metric squares anywhere
    grid = survey.grid
    lo, hi = points[:, :2].min(axis=0) - cap_m, points[:, :2].max(axis=0) + cap_m
    pixels = read_pixels_around(source, options, grid, (lo[0], lo[1], hi[0], hi[1]))
    if pixels is None:
        return np.full(len(points), cap_m)
    a, b, c, d, e, f = pixels.transform[:6]
    if b != 0.0 or d != 0.0 or not math.isclose(abs(a), abs(e), rel_tol=1e-6):
        return None
    heights = pixels.heights_m
    if a < 0:  # east to the left: flipped to east-right
        heights, c, a = heights[:, ::-1], c + a * heights.shape[1], -a
    if e > 0:  # south-up: flipped to north-up
        heights, f, e = heights[::-1], f + e * heights.shape[0], -e
    heights = np.nan_to_num(heights - np.float32(datum_m), nan=_NO_MATTER_M)
    if not (heights > _NO_MATTER_M).any():
        return np.full(len(points), cap_m)
    # Source units per metre at the points (the projection's scale and the unit, e.g. feet):
    # the pixels are squares in the source CRS, so one factor makes them metres.
    to_source = grid.from_crs(pixels.crs)
    x, y = (np.asarray(v) for v in to_source.transform(points[:, 0], points[:, 1],
                                                         direction="INVERSE"))
    centre = points[:, :2].mean(axis=0)
    ends_x, ends_y = to_source.transform(centre[0] + np.array([0.0, 1.0, 0.0]),
                                         centre[1] + np.array([0.0, 0.0, 1.0]),
                                         direction="INVERSE")
    per_m = 0.5 * (math.hypot(ends_x[1] - ends_x[0], ends_y[1] - ends_y[0])
                   + math.hypot(ends_x[2] - ends_x[0], ends_y[2] - ends_y[0]))
    # HeightMap's frame: cell (row, col) centred at (col * res, (rows - 1 - row) * res).
    west_x, south_y = c + 0.5 * a, f + (heights.shape[0] - 0.5) * e
    local = np.column_stack([(x - west_x) / per_m, (y - south_y) / per_m, points[:, 2]])
    real = heights[heights > _NO_MATTER_M]
    pixel_map = HeightMap(heights, a / per_m, float(real.max()) + 1.0,
                          floor_m=float(real.min()) - 1.0)
    return pixel_map.distance(local, max_distance_m=cap_m)
