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

Under a per-cell ceiling (terrain below it) the line, and the climb and descent at its ends,
must also stay at or under the inflated top of every cell it passes over: the return altitude
must be under the lowest top of every line, and a point above its own line's lowest top
would return at its own altitude, which no return altitude lowers (no return fits then).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..core.heightmap import InflatedMap

__all__ = ["AboveTop", "ReturnAltitude", "line_max_heights", "line_min_tops", "return_altitude"]


@dataclass(frozen=True)
class AboveTop:
    """A point of the path above the lowest top of its own straight return line (a per-cell
    ceiling): it would return at its own altitude and pass over the ceiling there."""

    fraction: float
    """Where along the path (share of its length) the point is."""
    point: tuple[float, float, float]
    top_m: float
    """The lowest inflated top on its line."""
    top_xy: tuple[float, float]
    """The cell of that top."""


@dataclass(frozen=True)
class ReturnAltitude:
    """What a straight return to home from every point of a path needs (map frame, metres)."""

    needed_m: float
    """The altitude every return line must be above (the highest inflated height on the line
    of a point at or below it); 0 where no point needs a climb."""
    top_m: float
    """The flyable ceiling: map.ceiling_m less the clearance; under a per-cell ceiling the
    lowest inflated top on any point's return line."""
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
    top_xy: tuple[float, float] | None = None
    """Under a per-cell ceiling: the cell of top_m (None: a flat ceiling)."""
    above_top: AboveTop | None = None
    """Under a per-cell ceiling: the point highest above its own line's top, if any is."""

    @property
    def fits(self) -> bool:
        """A return altitude within the ceiling exists."""
        return self.above_top is None and self.needed_m < self.top_m

    def refusal(self, ceiling_m: float) -> str:
        """Why no return altitude fits, in one line."""
        if self.above_top is not None:
            a = self.above_top
            (x, y, z), (tx, ty) = a.point, a.top_xy
            return (f"a return from {100 * a.fraction:.0f} % of the path ({x:.0f}, {y:.0f}, "
                    f"{z:.1f} m) would fly at its own altitude over ({tx:.0f}, {ty:.0f}), where "
                    f"the ceiling less the {self.clearance_m:g} m clearance is {a.top_m:.1f} m: "
                    f"no return altitude keeps it under the ceiling")
        x, y, z = self.point
        mx, my = self.matter_xy
        where = "" if self.top_xy is None else (
            f" over ({self.top_xy[0]:.0f}, {self.top_xy[1]:.0f})")
        return (f"a return from {100 * self.fraction:.0f} % of the path ({x:.0f}, {y:.0f}, "
                f"{z:.1f} m) would cross the {self.matter_m:.0f} m matter at ({mx:.0f}, {my:.0f}): "
                f"it needs a return altitude above {self.needed_m:.1f} m, and the ceiling of "
                f"{ceiling_m:g} m less the {self.clearance_m:g} m clearance leaves no room "
                f"(top {self.top_m:.1f} m{where})")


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
    length = float(s[-1]) if s[-1] > 0 else 1.0
    top, top_xy, above_top = float(free.hi[2]), None, None
    if free.ceiling_varies:
        tops, top_cells = line_min_tops(free, samples[:, :2], home)
        lowest = int(np.argmin(tops))
        top, top_xy = float(tops[lowest]), _xy(free, top_cells[lowest])
        over = samples[:, 2] - tops
        worst = int(np.argmax(over))
        if over[worst] > 0:
            above_top = AboveTop(float(s[worst]) / length, _point(samples[worst]),
                                 float(tops[worst]), _xy(free, top_cells[worst]))
    k = (int(np.argmax(heights)) if not needs.any()
         else int(np.flatnonzero(needs)[np.argmax(heights[needs])]))
    return ReturnAltitude(float(heights[k]) if needs.any() else 0.0, top, free.clearance_m,
                          float(s[k]) / length, _point(samples[k]),
                          float(heights[k]) - free.clearance_m, _xy(free, cells[k]), top_xy,
                          above_top)


def line_max_heights(free: InflatedMap, starts_xy: np.ndarray,
                     end_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each start (N, 2): the highest inflated height over the cells of the straight x, y
    line to `end_xy`, and that cell's (north, east) index (N, 2)."""
    starts = np.ascontiguousarray(np.atleast_2d(starts_xy)[:, :2], dtype=np.float64)
    end = np.asarray(end_xy, dtype=np.float64)
    heights, cells = _lines_extreme(free.checker_arrays[0], 1.0, float(free.resolution_m),
                                    starts, float(end[0]), float(end[1]))
    return heights, cells


def line_min_tops(free: InflatedMap, starts_xy: np.ndarray,
                  end_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each start (N, 2): the lowest inflated top over the cells of the straight x, y line
    to `end_xy` (hi[2] under a flat ceiling), and that cell's (north, east) index (N, 2)."""
    starts = np.ascontiguousarray(np.atleast_2d(starts_xy)[:, :2], dtype=np.float64)
    end = np.asarray(end_xy, dtype=np.float64)
    if not free.ceiling_varies:
        return np.full(len(starts), float(free.hi[2])), np.zeros((len(starts), 2), np.int64)
    tops, cells = _lines_extreme(free.checker_arrays[1], -1.0, float(free.resolution_m),
                                 starts, float(end[0]), float(end[1]))
    return tops, cells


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
def _line_extreme(h: np.ndarray, sign: float, res: float, ax: float, ay: float, bx: float,
                  by: float) -> tuple[float, int, int]:
    """The highest (sign 1) or lowest (sign -1) value of h over the line's cells."""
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
    best = sign * float(h[cj, ci])
    best_j, best_i = cj, ci
    for _ in range(abs(ce - ci) + abs(cn - cj)):
        step_east = cj == cn or (ci != ce and t_next_i < t_next_j)
        if ci != ce and cj != cn and abs(t_next_i - t_next_j) <= 1e-9:
            # Through a cell corner: both cells beside the diagonal count.
            oi, oj = (ci, cj + step_j) if step_east else (ci + step_i, cj)
            if sign * h[oj, oi] > best:
                best, best_j, best_i = sign * float(h[oj, oi]), oj, oi
        if step_east:
            ci += step_i
            t_next_i += t_delta_i
        else:
            cj += step_j
            t_next_j += t_delta_j
        if sign * h[cj, ci] > best:
            best, best_j, best_i = sign * float(h[cj, ci]), cj, ci
    return sign * best, best_j, best_i


@njit(cache=True, nogil=True)
def _lines_extreme(h: np.ndarray, sign: float, res: float, starts: np.ndarray, bx: float,
                   by: float) -> tuple[np.ndarray, np.ndarray]:
    n = starts.shape[0]
    heights = np.empty(n, dtype=np.float64)
    cells = np.empty((n, 2), dtype=np.int64)
    for k in range(n):
        best, j, i = _line_extreme(h, sign, res, starts[k, 0], starts[k, 1], bx, by)
        heights[k] = best
        cells[k, 0] = j
        cells[k, 1] = i
    return heights, cells
