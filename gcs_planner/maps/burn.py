"""Vector shapes burnt into the planning grid as heights, the tallest winning (OSM, CityJSON).

rasterio's rasterize takes GeoJSON-like shapes; building them from shapely's ragged arrays
is several times faster than shapely's `__geo_interface__`, one shape at a time.
"""

from __future__ import annotations

import contextlib
import gc
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import shapely
from rasterio.enums import MergeAlg
from rasterio.errors import ShapeSkipWarning
from rasterio.features import rasterize

from .grid import LocalGrid

__all__ = ["burn_max", "many_objects", "polygon_shapes"]

Shape = tuple[dict[str, Any], float]


@contextlib.contextmanager
def many_objects() -> Iterator[None]:
    """Pause the cyclic garbage collector while millions of small lists and dicts are made
    (parsed JSON, GeoJSON shapes): it would rescan them all, again and again (a 50 MB
    CityJSON: 38 s with it, 28 s without). They hold no cycles; it resumes after."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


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
    # Python lists: rasterio reads them about twice as fast as numpy rows.
    points, ring_offsets = coords.tolist(), ring_offsets.tolist()
    rings = [points[a:b] for a, b in zip(ring_offsets[:-1], ring_offsets[1:], strict=True)]
    bounds = polygon_offsets.tolist()
    return [({"type": "Polygon", "coordinates": rings[a:b]}, value)
            for a, b, value in zip(bounds[:-1], bounds[1:],
                                   np.asarray(values, dtype=float)[index].tolist(), strict=True)]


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
