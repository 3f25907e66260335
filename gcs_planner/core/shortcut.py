"""Path shortening under the clearance constraint: greedy shortcut and local search.

Both only ever replace a path by one that is no longer and whose every segment passed the
inflated map's exact segment check, so a free path stays free.

`local_search` is the thesis's gradient-descent refinement (eq. 12): the length of the two
edges at a via point p, f(p) = |p - a| + |p - b|, has gradient u_a + u_b (unit vectors from
a and b to p), and -grad f is p's inner angle bisector, which meets the chord ab at
q = a + (b - a) |pa| / (|pa| + |pb|); f is convex along that ray with its minimum at q, so
q is the exact line-search step. A move that would collide is halved (backtracking) up to
five times, then skipped. Sweeps alternate with pruning (drop p when the chord a-b is free)
and densification, coarse to fine, so the string can wrap obstacles tightly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .checker import checker_arrays, segment_free
from .heightmap import InflatedMap
from .timing import densify

__all__ = ["local_search", "path_length", "prune", "shortcut"]

# A round ends when a sweep shortens the path by less than this fraction of its length (the
# last sweeps of a long path crawl: 1e-5 of 2 km is 2 cm).
_SETTLED = 1e-5


def path_length(path: np.ndarray) -> float:
    """Sum of Euclidean segment lengths of an (N, 3) polyline."""
    p = np.asarray(path, dtype=np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def shortcut(path: np.ndarray, free: InflatedMap) -> np.ndarray:
    """Greedy visibility shortcut: from each kept vertex jump to the farthest visible vertex.

    O(N^2) segment checks in the worst case: meant for sparse paths (RRT* output).
    """
    p = np.ascontiguousarray(path, dtype=np.float64)
    if len(p) <= 2:
        return p.copy()
    kept: np.ndarray = p[_shortcut_indices(*checker_arrays(free), p)]
    return kept


def prune(path: np.ndarray, free: InflatedMap) -> np.ndarray:
    """Drop every interior vertex whose neighbours see each other (one left-to-right pass)."""
    p = np.ascontiguousarray(path, dtype=np.float64)
    if len(p) <= 2:
        return p.copy()
    kept: np.ndarray = p[_prune_indices(*checker_arrays(free), p)]
    return kept


def local_search(
    path: np.ndarray,
    free: InflatedMap,
    sweeps: int = 100,
    spacing_m: float | None = None,
    rounds: int = 3,
) -> np.ndarray:
    """Shorten a free path by gradient descent on its length under the clearance constraint.

    `sweeps` are spread over `rounds` coarse-to-fine rounds; round k densifies to
    spacing_m * 2^(rounds - 1 - k) (default spacing: 2 map cells). Never returns a longer path.
    """
    p = np.ascontiguousarray(path, dtype=np.float64)
    if len(p) <= 2 or sweeps <= 0:
        return p.copy()
    arrays = checker_arrays(free)
    spacing = 2.0 * free.resolution_m if spacing_m is None else float(spacing_m)
    per_round = max(1, sweeps // rounds)
    for k in range(rounds):
        p = np.ascontiguousarray(densify(p, spacing * 2.0 ** (rounds - 1 - k)))
        _descend(*arrays, p, per_round, _SETTLED * path_length(p))
        p = p[_prune_indices(*arrays, p)]
    return p


@njit(cache=True, nogil=True)
def _free(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray,
          hi: np.ndarray, a: np.ndarray,
          b: np.ndarray) -> bool:
    return segment_free(h, top, res, lo, hi, a[0], a[1], a[2], b[0], b[1], b[2])


@njit(cache=True, nogil=True)
def _shortcut_indices(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray,
          hi: np.ndarray,
                      p: np.ndarray) -> np.ndarray:
    n = p.shape[0]
    keep = np.empty(n, dtype=np.int64)
    keep[0] = 0
    count = 1
    i = 0
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not _free(h, top, res, lo, hi, p[i], p[j]):
            j -= 1
        keep[count] = j
        count += 1
        i = j
    return keep[:count]


@njit(cache=True, nogil=True)
def _prune_indices(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray,
          hi: np.ndarray,
                   p: np.ndarray) -> np.ndarray:
    n = p.shape[0]
    keep = np.empty(n, dtype=np.int64)
    keep[0] = 0
    count = 1
    for i in range(1, n - 1):
        # keep[count - 1] is the last kept vertex; drop i when it sees i + 1 directly.
        if not _free(h, top, res, lo, hi, p[keep[count - 1]], p[i + 1]):
            keep[count] = i
            count += 1
    keep[count] = n - 1
    return keep[: count + 1]


@njit(cache=True, nogil=True)
def _descend(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray,
          hi: np.ndarray, p: np.ndarray,
             sweeps: int, settled: float) -> None:
    n = p.shape[0]
    trial = np.empty(3)
    for _ in range(sweeps):
        gain = 0.0
        for i in range(1, n - 1):
            la = math.sqrt((p[i, 0] - p[i - 1, 0]) ** 2 + (p[i, 1] - p[i - 1, 1]) ** 2
                           + (p[i, 2] - p[i - 1, 2]) ** 2)
            lb = math.sqrt((p[i, 0] - p[i + 1, 0]) ** 2 + (p[i, 1] - p[i + 1, 1]) ** 2
                           + (p[i, 2] - p[i + 1, 2]) ** 2)
            if la + lb < 1e-12:
                continue
            w = la / (la + lb)
            before = la + lb
            step = 1.0
            for _try in range(6):
                for d in range(3):
                    target = p[i - 1, d] + (p[i + 1, d] - p[i - 1, d]) * w
                    trial[d] = p[i, d] + step * (target - p[i, d])
                after = (math.sqrt((trial[0] - p[i - 1, 0]) ** 2 + (trial[1] - p[i - 1, 1]) ** 2
                                   + (trial[2] - p[i - 1, 2]) ** 2)
                         + math.sqrt((trial[0] - p[i + 1, 0]) ** 2 + (trial[1] - p[i + 1, 1]) ** 2
                                     + (trial[2] - p[i + 1, 2]) ** 2))
                if after >= before - 1e-9:
                    break  # already (numerically) on the chord
                if (_free(h, top, res, lo, hi, p[i - 1], trial)
                        and _free(h, top, res, lo, hi, trial, p[i + 1])):
                    gain += before - after
                    p[i, 0] = trial[0]
                    p[i, 1] = trial[1]
                    p[i, 2] = trial[2]
                    break
                step *= 0.5
        if gain < settled:
            break
