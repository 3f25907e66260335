"""The autopilot's own return (RTL) over the map (pure): the lowest return altitude from which a
straight return from every point of a path clears all matter with the clearance.

Both autopilots (PX4 Return with RTL_CONE_ANG 0, ArduPilot RTL with RTL_CONE_SLOPE 0) climb
vertically to the return altitude where they are lower, else keep their altitude, fly the
straight horizontal line to home at it, and descend vertically over home. On a 2.5D map (no
overhangs) the climb above a free point is free and so is the descent over a clear take-off
column (checked by the sequencer); what remains is the horizontal line: at altitude z it is
free when z is above the inflated height of every cell the line's x, y passes over.
The cells are walked exactly (the 4-connected traversal of core.heightmap's segment check,
corner crossings counting both cells beside them), so no matter is ever skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..core.heightmap import InflatedMap

__all__ = ["ReturnAltitude", "line_max_heights", "return_altitude"]


@dataclass(frozen=True)
class ReturnAltitude:
    """What a straight return to home from every point of a path needs (map frame, metres)."""

    needed_m: float
    """The altitude every return line must be above (the highest inflated height on the line
    of a point at or below it); 0 where no point needs a climb."""
    top_m: float
    """The flyable ceiling: map.ceiling_m less the clearance."""
    clearance_m: float
    """Of the inflated map judged against (the vehicle's, plus any margin)."""
    fraction: float
    """Where along the path (share of its length) the point that needs `needed_m` is."""
    point: tuple[float, float, float]
    """That point."""
    matter_m: float
    """Height of the matter that sets it (its inflated height less the clearance)."""
    matter_xy: tuple[float, float]
    """The cell of the return line over which the inflated height is highest."""

    @property
    def fits(self) -> bool:
        """A return altitude within the ceiling exists."""
        return self.needed_m < self.top_m

    def refusal(self, ceiling_m: float) -> str:
        """Why no return altitude fits, in one line."""
        x, y, z = self.point
        mx, my = self.matter_xy
        return (f"a return from {100 * self.fraction:.0f} % of the path ({x:.0f}, {y:.0f}, "
                f"{z:.1f} m) would cross the {self.matter_m:.0f} m matter at ({mx:.0f}, {my:.0f}): "
                f"it needs a return altitude above {self.needed_m:.1f} m, and the ceiling of "
                f"{ceiling_m:g} m less the {self.clearance_m:g} m clearance leaves no room "
                f"(top {self.top_m:.1f} m)")


def return_altitude(free: InflatedMap, path: np.ndarray, home_xy: np.ndarray,
                    step_m: float | None = None) -> ReturnAltitude:
    """The lowest altitude a straight return to `home_xy` must be above, judged for the path
    (N, 3) sampled every `step_m` (default: half a cell) against the inflated map `free`.

    A point whose own altitude is above its line's highest inflated height returns at it (or
    higher) and needs nothing; every other point needs the return altitude above its line's.
    """
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    step = free.resolution_m / 2 if step_m is None else step_m
    samples, s = _densify(path, step)
    home = np.asarray(home_xy, dtype=np.float64)[:2]
    heights, cells = line_max_heights(free, samples[:, :2], home)
    needs = samples[:, 2] <= heights
    top = float(free.hi[2])
    length = float(s[-1]) if s[-1] > 0 else 1.0
    if not needs.any():
        k = int(np.argmax(heights))
        return ReturnAltitude(0.0, top, free.clearance_m, float(s[k]) / length,
                              _point(samples[k]), float(heights[k]) - free.clearance_m,
                              _xy(free, cells[k]))
    k = int(np.flatnonzero(needs)[np.argmax(heights[needs])])
    return ReturnAltitude(float(heights[k]), top, free.clearance_m, float(s[k]) / length,
                          _point(samples[k]), float(heights[k]) - free.clearance_m,
                          _xy(free, cells[k]))


def line_max_heights(free: InflatedMap, starts_xy: np.ndarray,
                     end_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each start (N, 2): the highest inflated height over the cells of the straight x, y
    line to `end_xy`, and that cell's (north, east) index (N, 2)."""
    starts = np.ascontiguousarray(np.atleast_2d(starts_xy)[:, :2], dtype=np.float64)
    end = np.asarray(end_xy, dtype=np.float64)
    heights, cells = _lines_max(free.checker_arrays[0], float(free.resolution_m), starts,
                                float(end[0]), float(end[1]))
    return heights, cells


def _densify(path: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """The path's vertices and points between them at most `step` apart, and arc lengths."""
    if len(path) == 1:
        return path.copy(), np.zeros(1)
    pieces, lengths = [path[:1]], [np.zeros(1)]
    s0 = 0.0
    for a, b in zip(path[:-1], path[1:], strict=True):
        seg = float(np.linalg.norm(b - a))
        k = max(int(np.ceil(seg / step)), 1)
        t = np.arange(1, k + 1) / k
        pieces.append(a + (b - a) * t[:, None])
        lengths.append(s0 + seg * t)
        s0 += seg
    return np.concatenate(pieces), np.concatenate(lengths)


def _point(p: np.ndarray) -> tuple[float, float, float]:
    return float(p[0]), float(p[1]), float(p[2])


def _xy(free: InflatedMap, cell: np.ndarray) -> tuple[float, float]:
    res = free.resolution_m
    return float(cell[1]) * res, float(cell[0]) * res


@njit(cache=True, nogil=True)
def _line_max(h: np.ndarray, res: float, ax: float, ay: float, bx: float,
              by: float) -> tuple[float, int, int]:
    rows, cols = h.shape
    u0 = ax / res + 0.5
    v0 = ay / res + 0.5
    du = (bx - ax) / res
    dv = (by - ay) / res
    ci = min(max(int(np.floor(u0)), 0), cols - 1)
    cj = min(max(int(np.floor(v0)), 0), rows - 1)
    ce = min(max(int(np.floor(bx / res + 0.5)), 0), cols - 1)
    cn = min(max(int(np.floor(by / res + 0.5)), 0), rows - 1)
    step_i = 1 if ce > ci else -1
    step_j = 1 if cn > cj else -1
    inf = np.inf
    if du != 0.0:
        t_next_i = ((ci + (1 if du > 0 else 0)) - u0) / du
        t_delta_i = abs(1.0 / du)
    else:
        t_next_i = inf
        t_delta_i = inf
    if dv != 0.0:
        t_next_j = ((cj + (1 if dv > 0 else 0)) - v0) / dv
        t_delta_j = abs(1.0 / dv)
    else:
        t_next_j = inf
        t_delta_j = inf
    best = float(h[cj, ci])
    best_j, best_i = cj, ci
    for _ in range(abs(ce - ci) + abs(cn - cj)):
        step_east = cj == cn or (ci != ce and t_next_i < t_next_j)
        if ci != ce and cj != cn and abs(t_next_i - t_next_j) <= 1e-9:
            # Through a cell corner: both cells beside the diagonal count.
            oi, oj = (ci, cj + step_j) if step_east else (ci + step_i, cj)
            if h[oj, oi] > best:
                best, best_j, best_i = float(h[oj, oi]), oj, oi
        if step_east:
            ci += step_i
            t_next_i += t_delta_i
        else:
            cj += step_j
            t_next_j += t_delta_j
        if h[cj, ci] > best:
            best, best_j, best_i = float(h[cj, ci]), cj, ci
    return best, best_j, best_i


@njit(cache=True, nogil=True)
def _lines_max(h: np.ndarray, res: float, starts: np.ndarray, bx: float,
               by: float) -> tuple[np.ndarray, np.ndarray]:
    n = starts.shape[0]
    heights = np.empty(n, dtype=np.float64)
    cells = np.empty((n, 2), dtype=np.int64)
    for k in range(n):
        best, j, i = _line_max(h, res, starts[k, 0], starts[k, 1], bx, by)
        heights[k] = best
        cells[k, 0] = j
        cells[k, 1] = i
    return heights, cells
