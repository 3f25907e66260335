"""Savitzky-Golay smoothing of a verified path, re-verified and repaired (thesis 4.3, plus the
collision check the thesis leaves out).

The path is resampled densely (every vertex kept, each segment split into equal pieces of at
most resample_step_m), filtered with scipy's savgol_filter at the full window and at a ladder
of smaller windows, and every point starts at the full window. Each segment of the result
is checked with the inflated map's exact segment test; the points around a failing segment
(half a window on each side) step down one rung of the ladder, and the last rung is the
unsmoothed resampled path, whose segments lie on the input's and are therefore free. The
loop ends when every segment is free, so the output is always verified; `levels` says how
far each point had to step down (0: full smoothing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from .heightmap import InflatedMap
from .timing import densify

__all__ = ["SmoothResult", "smooth_path"]


@dataclass(frozen=True, eq=False)
class SmoothResult:
    """points (N, 3): smoothed, verified; windows: the ladder of window lengths (points), the
    last being 1 (unsmoothed); levels (N,): rung used at each point; repairs: rounds needed."""

    points: np.ndarray
    windows: tuple[int, ...]
    levels: np.ndarray
    repairs: int

    @property
    def repaired_fraction(self) -> float:
        return float(np.mean(self.levels > 0)) if len(self.levels) else 0.0


def _window_ladder(window: int, polyorder: int, n: int) -> list[int]:
    """Odd windows from the requested one down to the smallest that fits polyorder, then 1."""
    window = min(window, n if n % 2 else n - 1)
    ladder = []
    while window > polyorder + 1:
        ladder.append(window)
        window = (window // 2) | 1
        if ladder[-1] == window:
            break
    return ladder + [1]


def smooth_path(
    path: np.ndarray,
    free: InflatedMap,
    resample_step_m: float = 1.0,
    window_m: float = 15.0,
    polyorder: int = 3,
) -> SmoothResult:
    """Smooth a free polyline (N, 3) with start and goal pinned; the result is free."""
    dense = densify(np.asarray(path, dtype=np.float64), resample_step_m)
    n = len(dense)
    window = int(round(window_m / resample_step_m)) | 1
    ladder = _window_ladder(window, polyorder, n)
    versions = []
    for w in ladder:
        if w == 1:
            versions.append(dense)
            continue
        smooth = savgol_filter(dense, w, min(polyorder, w - 1), axis=0, mode="interp")
        smooth[0], smooth[-1] = dense[0], dense[-1]
        versions.append(smooth)
    stack = np.stack(versions)  # (rungs, n, 3)
    last = len(ladder) - 1
    levels = np.zeros(n, dtype=np.intp)
    repairs = 0
    while True:
        points = stack[levels, np.arange(n)]
        bad = np.flatnonzero(~free.segments_free(points[:-1], points[1:]))
        if len(bad) == 0 or last == 0:
            break
        repairs += 1
        touched = np.zeros(n, dtype=bool)
        for i in bad:
            half = max(ladder[min(levels[i], levels[i + 1])] // 2, 1)
            touched[max(i - half, 0) : min(i + 2 + half, n)] = True
        if np.all(levels[touched] == last):
            raise ValueError("smooth_path: the input path is not free")
        levels[touched] = np.minimum(levels[touched] + 1, last)
    return SmoothResult(points, tuple(ladder), levels, repairs)
