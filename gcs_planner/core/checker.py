"""The inflated map's validity checker as plain arrays, for numba kernels of the planner.

`segment_free(h, top, res, lo, hi, ax, ay, az, bx, by, bz)` is heightmap's exact cell-traversal
kernel (the same code InflatedMap.segments_free runs), so every planner stage checks edges
exactly as the final verifier does. The arrays are cached on the InflatedMap itself.
"""

from __future__ import annotations

import numpy as np

from .heightmap import InflatedMap
from .heightmap import segment_free_kernel as segment_free

__all__ = ["checker_arrays", "free_volume_m3", "segment_free"]


def checker_arrays(
        free: InflatedMap) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """(heights [north, east] float32, top [north, east] float32 ((1, 1): a flat ceiling at
    hi[2]), resolution_m, lo (3,), hi (3,)) for `segment_free`."""
    return free.checker_arrays


def free_volume_m3(free: InflatedMap) -> float:
    """Volume of free space: the flyable box times its free fraction."""
    return free.free_volume_m3
