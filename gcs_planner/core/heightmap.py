"""Mapping layer (thesis 3.1.1): top-view image -> height field -> clearance-inflated map.
The image arrives as an array (gcs_planner.plan.world reads the file).

Frames (DESIGN.md): map frame is ENU, x east = col * res, y north = (rows - 1 - row) * res,
z up. Pixel (row, col) is the cell centred there. A point collides when z is at or below
the height of its cell. The map's box spans floor_m..ceiling_m in z; a per-cell ceiling (real
maps: the ground below plus the ceiling above it) lowers the top over each cell.

Inflation is conservative for *any* point of a cell, not only its centre: cell p takes the
maximum height of every cell q whose footprint comes closer than r to p's footprint, plus r.
So a point that is free in the inflated map is at least r from all matter, which is what
lets `segments_free` on the inflated map serve as the flight verifier. The price: gaps must
be about one cell wider than 2 r to stay open. The ceiling is inflated the other way: cell p
takes the lowest ceiling of the same cells q, less r (an erosion), so a free point is at least
r below the ceiling of every cell within r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from numba import njit

__all__ = [
    "HeightMap",
    "InflatedMap",
    "block_max",
    "heights_from_image",
    "inflation_footprint",
]


def heights_from_image(image: np.ndarray, max_height_m: float, invert: bool = True) -> np.ndarray:
    """Image (grey, BGR or BGRA) -> height in metres, float32, image row order.

    invert=True is the thesis's convention: white is ground, black the tallest matter.
    """
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        grey = cv2.cvtColor(image, code)
    else:
        grey = image
    # One float32 array, filled north-up and returned as its row-flipped view: HeightMap and
    # the kernels then share it without a copy (8000 x 8000 px: 256 MB each).
    level = np.empty(grey.shape, dtype=np.float32)
    np.multiply(grey[::-1], np.float32(1.0 / 255.0), out=level, casting="unsafe")
    if invert:
        np.subtract(np.float32(1.0), level, out=level)
    level *= np.float32(max_height_m)
    return level[::-1]


def inflation_footprint(clearance_m: float, resolution_m: float) -> np.ndarray:
    """Cells q whose square footprint comes closer than r to the centre cell's footprint."""
    reach = int(np.ceil(clearance_m / resolution_m)) + 1
    d = np.maximum(np.abs(np.arange(-reach, reach + 1)) - 1, 0) * resolution_m
    gap = np.hypot(d[:, None], d[None, :])
    footprint = gap < clearance_m
    keep_rows = footprint.any(axis=1)
    kernel: np.ndarray = footprint[keep_rows][:, keep_rows].astype(np.uint8)
    return kernel


def block_max(heights: np.ndarray, factor: int) -> np.ndarray:
    """Tallest cell of each factor x factor block (the last row / column of blocks may be
    partial)."""
    # Column blocks, then row blocks, each by np.maximum.reduceat over views: no padded
    # copy of the map (the last block of each axis is just shorter).
    by_cols = np.maximum.reduceat(heights, np.arange(0, heights.shape[1], factor), axis=1)
    out = np.maximum.reduceat(by_cols, np.arange(0, heights.shape[0], factor), axis=0)
    return np.ascontiguousarray(out)


def _north_up_float32(image_order: np.ndarray) -> np.ndarray:
    """A float32 layer kept north-up and contiguous (what the kernels index), returned as its
    image-order (flipped) view: one array, not two; no copy when it is one already."""
    north_up = np.ascontiguousarray(np.asarray(image_order)[::-1], dtype=np.float32)
    image: np.ndarray = north_up[::-1]
    return image


@dataclass(frozen=True, eq=False)
class HeightMap:
    """Height of matter per cell. `heights` is (rows, cols) float32 in image row order.

    The map's box spans floor_m..ceiling_m in z. `ceiling`, when given, is the highest z the
    vehicle may reach over each cell (before clearance), (rows, cols) float32 in image row
    order like `heights`; ceiling_m is then its maximum (computed when left out, checked when
    given). None: a flat ceiling at ceiling_m.
    """

    heights: np.ndarray
    resolution_m: float
    ceiling_m: float = math.nan
    ceiling: np.ndarray | None = None
    floor_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "heights", _north_up_float32(self.heights))
        if self.ceiling is not None:
            ceiling = _north_up_float32(self.ceiling)
            if ceiling.shape != self.heights.shape:
                raise ValueError(f"ceiling is {ceiling.shape[1]} x {ceiling.shape[0]} cells, "
                                 f"the heights {self.cols} x {self.rows}")
            if not np.isfinite(ceiling).all():
                raise ValueError("ceiling has cells that are not finite")
            highest = float(ceiling.max())
            # Given by the caller in float64 of a float32 array: equal up to the rounding.
            if not math.isnan(self.ceiling_m) and not math.isclose(
                    self.ceiling_m, highest, rel_tol=1e-6, abs_tol=1e-4):
                raise ValueError(f"ceiling_m {self.ceiling_m:g} m is not the maximum of the "
                                 f"ceiling array ({highest:g} m): leave it out or pass that")
            object.__setattr__(self, "ceiling", ceiling)
            object.__setattr__(self, "ceiling_m", highest)
        if not math.isfinite(self.ceiling_m):
            raise ValueError("ceiling_m must be a finite number (or give a ceiling array)")
        if not (math.isfinite(self.floor_m) and self.floor_m < self.ceiling_m):
            raise ValueError(f"floor_m {self.floor_m:g} m must be below ceiling_m "
                             f"{self.ceiling_m:g} m")

    @property
    def rows(self) -> int:
        return int(self.heights.shape[0])

    @property
    def cols(self) -> int:
        return int(self.heights.shape[1])

    @property
    def x_max(self) -> float:
        return (self.cols - 1) * self.resolution_m

    @property
    def y_max(self) -> float:
        return (self.rows - 1) * self.resolution_m

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame x, y (..., 2+) -> (row, col) of the cell containing them, clipped to the
        map."""
        xy = np.asarray(xy, dtype=np.float64)
        res = self.resolution_m
        col = np.clip(np.floor(xy[..., 0] / res + 0.5), 0, self.cols - 1).astype(np.intp)
        north = np.clip(np.floor(xy[..., 1] / res + 0.5), 0, self.rows - 1).astype(np.intp)
        return self.rows - 1 - north, col

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Height of matter under each map-frame (x, y)."""
        row, col = self.cell_of(xy)
        height: np.ndarray = self.heights[row, col]
        return height

    def ceiling_at(self, xy: np.ndarray) -> np.ndarray:
        """The ceiling over each map-frame (x, y): its cell's, or the flat ceiling_m."""
        xy = np.asarray(xy, dtype=np.float64)
        if self.ceiling is None:
            return np.full(xy.shape[:-1], self.ceiling_m)
        row, col = self.cell_of(xy)
        ceiling: np.ndarray = self.ceiling[row, col]
        return ceiling

    def in_bounds(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) -> (...) bool: inside the map's x, y extent and between the floor and the
        ceiling over the point's cell."""
        p = np.asarray(points, dtype=np.float64)
        return (
            (p[..., 0] >= 0.0) & (p[..., 0] <= self.x_max)
            & (p[..., 1] >= 0.0) & (p[..., 1] <= self.y_max)
            & (p[..., 2] >= self.floor_m) & (p[..., 2] <= self.ceiling_at(p[..., :2]))
        )

    def inflate(self, clearance_m: float) -> InflatedMap:
        """A new InflatedMap (see `inflated` for the one kept)."""
        return InflatedMap(self, float(clearance_m))

    def inflated(self, clearance_m: float) -> InflatedMap:
        """inflate(clearance_m), kept while the map lives (replanning reuses it). Derived
        data live on the map they derive from, as cached properties: a WeakKeyDictionary
        keyed by the map is kept alive by the inflated map's reference to its base."""
        maps = self._inflated_by_clearance
        clearance_m = float(clearance_m)
        if clearance_m not in maps:
            maps[clearance_m] = self.inflate(clearance_m)
        return maps[clearance_m]

    @cached_property
    def _inflated_by_clearance(self) -> dict[float, InflatedMap]:
        return {}

    def distance(self, points: np.ndarray, max_distance_m: float = 50.0) -> np.ndarray:
        """Exact 3D distance from each point to the nearest matter (columns and ground).

        0 inside matter; capped at max_distance_m (a window search, so the cap bounds the cost).
        """
        p = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
        return _distance_to_columns(
            self._north_up, self._block_max, _BLOCK, float(self.resolution_m), p,
            float(max_distance_m),
        )

    @property
    def _north_up(self) -> np.ndarray:
        # Kernels index [north, east]: row 0 is the southern edge (y = 0). Not a copy.
        return self.heights[::-1]

    @property
    def _ceiling_north_up(self) -> np.ndarray | None:
        return None if self.ceiling is None else self.ceiling[::-1]

    @cached_property
    def _block_max(self) -> np.ndarray:
        # Coarse layout of _north_up that prunes the distance search.
        return block_max(self._north_up, _BLOCK)


class InflatedMap:
    """The validity checker every planner stage and the verifier share.

    Free space: inside the map's x/y bounds, floor + r <= z <= ceiling_m - r, above the
    inflated height of the cell and at or below its inflated top (the per-cell ceiling eroded
    by the footprint, less r). `top` is (1, 1) for a flat ceiling: the box's hi[2] everywhere,
    with no full-size array (the kernels test the box only then).
    """

    def __init__(self, base: HeightMap, clearance_m: float) -> None:
        if clearance_m < 0:
            raise ValueError("clearance must be >= 0")
        self.base = base
        self.clearance_m = clearance_m
        self.resolution_m = base.resolution_m
        # Dilated (the ceiling eroded) north-up: the footprint is symmetric, so flipping
        # commutes with it; one array each, `heights` and `top` their image-order views.
        kernel = inflation_footprint(clearance_m, base.resolution_m) if clearance_m > 0 else None
        if kernel is not None:
            north_up: np.ndarray = cv2.dilate(base._north_up, kernel,
                                              borderType=cv2.BORDER_REPLICATE)
            north_up += np.float32(clearance_m)
        else:
            north_up = base._north_up.copy()
        self._north_up = north_up
        self.heights = north_up[::-1]
        self.lo = np.array([0.0, 0.0, base.floor_m + clearance_m])
        self.hi = np.array([base.x_max, base.y_max, base.ceiling_m - clearance_m])
        ceiling = base._ceiling_north_up
        self.ceiling_varies = ceiling is not None
        if ceiling is None:
            top = np.full((1, 1), self.hi[2], dtype=np.float32)  # no full-size array
        elif kernel is not None:
            eroded: np.ndarray = cv2.erode(ceiling, kernel, borderType=cv2.BORDER_REPLICATE)
            eroded -= np.float32(clearance_m)
            top = eroded
        else:
            top = ceiling.copy()
        self._top_north_up = top
        self.top = top[::-1]

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        row, col = self.base.cell_of(xy)
        height: np.ndarray = self.heights[row, col]
        return height

    def top_at(self, xy: np.ndarray) -> np.ndarray:
        """The highest free z over each map-frame (x, y): its cell's inflated top (hi[2] for a
        flat ceiling)."""
        xy = np.asarray(xy, dtype=np.float64)
        if not self.ceiling_varies:
            return np.full(xy.shape[:-1], self.hi[2])
        row, col = self.base.cell_of(xy)
        top: np.ndarray = self.top[row, col]
        return top

    @cached_property
    def checker_arrays(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """(heights [north, east] float32, top [north, east] float32 or (1, 1) for a flat
        ceiling, resolution_m, lo (3,), hi (3,)): the arguments of `segment_free_kernel` for the
        planner's compiled loops."""
        return (np.ascontiguousarray(self._north_up, dtype=np.float32),
                np.ascontiguousarray(self._top_north_up, dtype=np.float32),
                float(self.resolution_m), self.lo.astype(np.float64), self.hi.astype(np.float64))

    @cached_property
    def ceiling_relief_m(self) -> float:
        """How far the inflated top varies over the map: 0 under a flat ceiling (also one given
        as a constant array)."""
        return float(self._top_north_up.max() - self._top_north_up.min())

    @cached_property
    def free_volume_m3(self) -> float:
        """Volume of free space: the flyable box times its free fraction."""
        return float(np.prod(np.maximum(self.hi - self.lo, 0.0))) * self.free_fraction()

    def points_free(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) bool."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        inside = np.all((p >= self.lo) & (p <= self.hi), axis=-1)
        free: np.ndarray = inside & (p[:, 2] > self.height_at(p))
        if self.ceiling_varies:
            free &= p[:, 2] <= self.top_at(p[:, :2])
        return free

    def segments_free(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N, 3), (N, 3) -> (N,) bool, by exact cell traversal: no obstacle is ever skipped."""
        a = np.ascontiguousarray(np.atleast_2d(a), dtype=np.float64)
        b = np.ascontiguousarray(np.atleast_2d(b), dtype=np.float64)
        return _segments_free(self._north_up, self._top_north_up, float(self.resolution_m),
                              self.lo, self.hi, a, b)

    def path_free(self, path: np.ndarray) -> bool:
        """A polyline (N, 3) is free when every one of its segments is."""
        path = np.asarray(path, dtype=np.float64)
        if len(path) == 1:
            return bool(self.points_free(path)[0])
        return bool(self.segments_free(path[:-1], path[1:]).all())

    def sample_free(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n points drawn uniformly from free space (rejection sampling, batched)."""
        out: list[np.ndarray] = []
        have = 0
        batch = max(64, 2 * n)
        for _ in range(1000):
            cand = rng.uniform(self.lo, self.hi, size=(batch, 3))
            cand = cand[self.points_free(cand)]
            out.append(cand)
            have += len(cand)
            if have >= n:
                return np.concatenate(out)[:n]
        raise ValueError("free space is empty or vanishingly small")

    def free_fraction(self) -> float:
        """Fraction of the bounding box volume that is free (for RRT* radius theory)."""
        span = self.hi[2] - self.lo[2]
        if span <= 0:
            return 0.0
        # In float32 row blocks: a float64 temporary of a big map would be twice its size.
        lo, hi = np.float32(self.lo[2]), np.float32(self.hi[2])
        total = 0.0
        for block in range(0, self.heights.shape[0], 1024):
            rows = np.maximum(self._north_up[block:block + 1024], lo)
            top = self._top_north_up[block:block + 1024] if self.ceiling_varies else hi
            np.subtract(top, rows, out=rows)
            total += float(np.clip(rows, 0.0, span, out=rows).sum(dtype=np.float64))
        return total / float(self.heights.size * span)


@njit(cache=True, nogil=True)
def _segment_free(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray, hi: np.ndarray,
                  ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> bool:
    for v, low, high in ((ax, lo[0], hi[0]), (ay, lo[1], hi[1]), (az, lo[2], hi[2]),
                         (bx, lo[0], hi[0]), (by, lo[1], hi[1]), (bz, lo[2], hi[2])):
        if not (low <= v <= high):
            return False
    rows, cols = h.shape
    # A flat ceiling's top is the box's: z is linear, so the ends' test above covers it.
    varies = top.shape[0] > 1 or top.shape[1] > 1
    # Cell coordinates: cell i spans [i, i + 1), so floor() is the cell index as in cell_of.
    u0 = ax / res + 0.5
    v0 = ay / res + 0.5
    du = (bx - ax) / res
    dv = (by - ay) / res
    dz = bz - az
    ci = min(max(int(np.floor(u0)), 0), cols - 1)
    cj = min(max(int(np.floor(v0)), 0), rows - 1)
    # The end cell comes from b itself, not from u0 + du: the walk then ends exactly in the
    # cell points_free(b) looks at, whatever the rounding of the crossing times.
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
    t = 0.0
    if not varies:
        # The walk against the heights alone: the flat ceiling's (two copies of the loop, as
        # one loop with the top's test behind a flag made this case ~8 % slower).
        # 4-connected walk: one axis step per crossing, |ce - ci| + |cn - cj| crossings in all.
        for _ in range(abs(ce - ci) + abs(cn - cj)):
            step_east = cj == cn or (ci != ce and t_next_i < t_next_j)
            t_exit = min(max(t_next_i if step_east else t_next_j, t), 1.0)
            if min(az + dz * t, az + dz * t_exit) <= h[cj, ci]:
                return False
            if ci != ce and cj != cn and abs(t_next_i - t_next_j) <= 1e-9:
                # Through a cell corner: it touches both cells beside the diagonal, and the
                # walk visits one of them only; so whatever the rounding, a piece of this
                # segment is never judged freer than the whole.
                other_i, other_j = (ci, cj + step_j) if step_east else (ci + step_i, cj)
                if az + dz * t_exit <= h[other_j, other_i]:
                    return False
            t = t_exit
            if step_east:
                ci += step_i
                t_next_i += t_delta_i
            else:
                cj += step_j
                t_next_j += t_delta_j
        above: bool = min(az + dz * t, bz) > h[cn, ce]
        return above
    # The same walk, each cell also holding the segment's highest z there at or under its top.
    for _ in range(abs(ce - ci) + abs(cn - cj)):
        step_east = cj == cn or (ci != ce and t_next_i < t_next_j)
        t_exit = min(max(t_next_i if step_east else t_next_j, t), 1.0)
        z_in, z_out = az + dz * t, az + dz * t_exit
        if min(z_in, z_out) <= h[cj, ci] or max(z_in, z_out) > top[cj, ci]:
            return False
        if ci != ce and cj != cn and abs(t_next_i - t_next_j) <= 1e-9:
            other_i, other_j = (ci, cj + step_j) if step_east else (ci + step_i, cj)
            if z_out <= h[other_j, other_i] or z_out > top[other_j, other_i]:
                return False
        t = t_exit
        if step_east:
            ci += step_i
            t_next_i += t_delta_i
        else:
            cj += step_j
            t_next_j += t_delta_j
    z_in = az + dz * t
    free: bool = min(z_in, bz) > h[cn, ce] and max(z_in, bz) <= top[cn, ce]
    return free


segment_free_kernel = _segment_free
"""The exact cell-traversal test of one segment, for other numba kernels (the planner's):
(h, top, res, lo, hi, ax, ay, az, bx, by, bz) -> bool, h the inflated heights and top the
inflated ceiling north-up (top (1, 1): a flat ceiling, hi[2])."""


@njit(cache=True, nogil=True)
def _segments_free(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray, hi: np.ndarray,
                   a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = a.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for k in range(n):
        out[k] = _segment_free(h, top, res, lo, hi, a[k, 0], a[k, 1], a[k, 2], b[k, 0], b[k, 1],
                               b[k, 2])
    return out


_BLOCK = 8  # cells per side of the distance search's pruning blocks


@njit(cache=True, nogil=True)
def _distance_to_columns(h: np.ndarray, bmax: np.ndarray, block: int, res: float,
                         p: np.ndarray, cap: float) -> np.ndarray:
    # Blocks of cells are visited in rings outward from the point's block; a block is scanned
    # cell by cell only when its box (footprint x [0, tallest cell]) is nearer than the best
    # distance so far. Ring k is at least (k - 1) block widths away horizontally, also for a
    # point beyond the map's edge, so the rings stop once that exceeds the best distance.
    rows, cols = h.shape
    brows, bcols = bmax.shape
    n = p.shape[0]
    out = np.empty(n)
    half = 0.5 * res
    span = block * res
    reach = int(np.ceil(cap / span)) + 1
    for k in range(n):
        x, y, z = p[k, 0], p[k, 1], p[k, 2]
        bi = min(max(int(np.floor(x / res + 0.5)), 0), cols - 1) // block
        bj = min(max(int(np.floor(y / res + 0.5)), 0), rows - 1) // block
        best2 = cap * cap
        for dj in range(reach + 1):
            gap_j = max(dj - 1, 0) * span
            if gap_j * gap_j >= best2:
                break
            for side_j in range(2 if dj else 1):
                jb = bj + dj if side_j else bj - dj
                if jb < 0 or jb >= brows:
                    continue
                j0, j1 = jb * block, min(jb * block + block, rows)
                dyb = max(j0 * res - half - y, y - ((j1 - 1) * res + half), 0.0)
                for di in range(reach + 1):
                    gap_i = max(di - 1, 0) * span
                    if gap_i * gap_i + dyb * dyb >= best2:
                        break
                    for side_i in range(2 if di else 1):
                        ib = bi + di if side_i else bi - di
                        if ib < 0 or ib >= bcols:
                            continue
                        i0, i1 = ib * block, min(ib * block + block, cols)
                        dxb = max(i0 * res - half - x, x - ((i1 - 1) * res + half), 0.0)
                        dzb = max(z - bmax[jb, ib], 0.0)
                        if dxb * dxb + dyb * dyb + dzb * dzb >= best2:
                            continue
                        for j in range(j0, j1):
                            dy = max(abs(y - j * res) - half, 0.0)
                            dy2 = dy * dy
                            if dy2 >= best2:
                                continue
                            for i in range(i0, i1):
                                dx = max(abs(x - i * res) - half, 0.0)
                                dzz = max(z - h[j, i], 0.0)
                                d2 = dx * dx + dy2 + dzz * dzz
                                if d2 < best2:
                                    best2 = d2
        out[k] = np.sqrt(best2)
    return out

