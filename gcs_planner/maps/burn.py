"""Vector shapes burnt into the planning grid as heights, the tallest winning (OSM, CityJSON).

rasterio's rasterize takes GeoJSON-like shapes; building them from shapely's ragged arrays
is several times faster than shapely's `__geo_interface__`, one shape at a time.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from rasterio.enums import MergeAlg
from rasterio.errors import ShapeSkipWarning
from rasterio.features import rasterize

from .grid import LocalGrid

__all__ = ["burn_max", "polygon_shapes"]

Shape = tuple[dict[str, Any], float]


def polygon_shapes(geoms: Sequence[Any], values: Sequence[float]) -> list[Shape]:
    """(GeoJSON polygon, value) for every polygon in `geoms` (multipolygons and collections
    are taken apart; lines and points in them are dropped)."""
    if len(geoms) == 0:
        return []
    parts, index = shapely.get_parts(np.asarray(geoms, dtype=object), return_index=True)
    polygons = shapely.get_type_id(parts) == shapely.GeometryType.POLYGON
    parts, index = parts[polygons], index[polygons]
    if len(parts) == 0:
        return []
    _, coords, (ring_offsets, polygon_offsets) = shapely.to_ragged_array(parts)
    value_of = np.asarray(values, dtype=float)[index]
    shapes = []
    for i in range(len(parts)):
        rings = [coords[ring_offsets[r]:ring_offsets[r + 1]]
                 for r in range(polygon_offsets[i], polygon_offsets[i + 1])]
        shapes.append(({"type": "Polygon", "coordinates": rings}, float(value_of[i])))
    return shapes


def burn_max(shapes: list[Shape], grid: LocalGrid, fill: float,
             all_touched: bool = True) -> tuple[np.ndarray, int]:
    """A float32 grid holding, in each cell, the largest value of the shapes over it (with
    all_touched: every cell a shape touches, conservative), `fill` where none is; and how
    many shapes rasterio could not burn (it skips them with a warning: the caller notes it)."""
    if not shapes:
        return np.full(grid.shape, fill, dtype=np.float32), 0
    # Ascending, so that with MergeAlg.replace the tallest of overlapping shapes is burnt last.
    ordered = sorted(shapes, key=lambda shape: shape[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ShapeSkipWarning)
        burnt: np.ndarray = rasterize(ordered, out_shape=grid.shape, transform=grid.transform,
                                      fill=fill, all_touched=all_touched,
                                      merge_alg=MergeAlg.replace, dtype="float32")
    skipped = sum(issubclass(w.category, ShapeSkipWarning) for w in caught)
    for w in caught:
        if not issubclass(w.category, ShapeSkipWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return burnt, skipped
