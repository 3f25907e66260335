"""The inflated map's validity checker as plain arrays, for numba kernels of the planner.

`segment_free(h, res, lo, hi, ax, ay, az, bx, by, bz)` is heightmap's exact cell-traversal
kernel (the same code InflatedMap.segments_free runs), so every planner stage checks edges
exactly as the final verifier does.
"""

from __future__ import annotations

import weakref

import numpy as np

from .heightmap import InflatedMap
from .heightmap import segment_free_kernel as segment_free

__all__ = ["checker_arrays", "free_volume_m3", "segment_free"]

# Derived per-map values, computed once per InflatedMap (replanning on one map reuses them).
_cache: weakref.WeakKeyDictionary[InflatedMap, dict] = weakref.WeakKeyDictionary()


def _cached(free: InflatedMap, key: str, compute):
    values = _cache.setdefault(free, {})
    if key not in values:
        values[key] = compute()
    return values[key]


def checker_arrays(free: InflatedMap) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """(heights [north, east] float32, resolution_m, lo (3,), hi (3,)) for `segment_free`."""
    return _cached(free, "arrays", lambda: (
        np.ascontiguousarray(free.heights[::-1], dtype=np.float32), float(free.resolution_m),
        free.lo.astype(np.float64), free.hi.astype(np.float64)))


def free_volume_m3(free: InflatedMap) -> float:
    """Volume of free space: the flyable box times its free fraction."""
    return _cached(free, "volume", lambda: float(np.prod(np.maximum(free.hi - free.lo, 0.0)))
                   * free.free_fraction())
