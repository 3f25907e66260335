"""The inflated map's validity checker as plain arrays, for numba kernels of the planner.

`segment_free(h, res, lo, hi, ax, ay, az, bx, by, bz)` is heightmap's exact cell-traversal
kernel (the same code InflatedMap.segments_free runs), so every planner stage checks edges
exactly as the final verifier does.
"""

from __future__ import annotations

import weakref

import numpy as np

from .heightmap import InflatedMap
from .heightmap import _segment_free as segment_free

__all__ = ["checker_arrays", "segment_free"]

_cache: "weakref.WeakKeyDictionary[InflatedMap, tuple]" = weakref.WeakKeyDictionary()


def checker_arrays(free: InflatedMap) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """(heights [north, east] float32, resolution_m, lo (3,), hi (3,)) for `segment_free`."""
    arrays = _cache.get(free)
    if arrays is None:
        heights = np.ascontiguousarray(free.heights[::-1], dtype=np.float32)
        arrays = (heights, float(free.resolution_m), free.lo.astype(np.float64),
                  free.hi.astype(np.float64))
        _cache[free] = arrays
    return arrays
