"""Thin a dense verified path to the waypoints an autopilot needs, staying in its corridor."""

from __future__ import annotations

import numpy as np

from .heightmap import InflatedMap


def _chord_deviation(points: np.ndarray, i: int, j: int) -> float:
    """Largest distance of points[i+1:j] from the chord points[i] -> points[j]."""
    if j - i < 2:
        return 0.0
    a, b = points[i], points[j]
    ab = b - a
    span = float(ab @ ab)
    inner = points[i + 1 : j] - a
    t = np.clip(inner @ ab / span, 0.0, 1.0) if span > 0 else np.zeros(len(inner))
    return float(np.linalg.norm(inner - t[:, None] * ab, axis=1).max())


def thin_path(points: np.ndarray, free: InflatedMap, max_deviation_m: float = 0.5) -> np.ndarray:
    """Greedy: from each kept point, jump to the farthest point whose straight chord is free
    with the clearance and stays within max_deviation_m of the dense path. Returns indices.

    The straight chords between kept indices are what an autopilot flies in mission mode,
    so they are what is verified here.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n <= 2:
        return np.arange(n)
    kept = [0]
    i = 0
    while i < n - 1:
        best = i + 1
        for j in range(i + 2, n):
            if _chord_deviation(points, i, j) > max_deviation_m:
                break
            best = j
        # The deviation test is monotone enough to stop at its first failure; the clearance
        # test is not (a chord can clip a corner and clear again), so walk back until free.
        while best > i + 1 and not free.segments_free(points[i][None], points[best][None])[0]:
            best -= 1
        kept.append(best)
        i = best
    return np.asarray(kept)
