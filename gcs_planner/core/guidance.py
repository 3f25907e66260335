"""Global guidance: whether start and goal are connected at all, and a deterministic any-angle
route between them, before RRT* refines it.

Connectivity (exact, complete at map resolution). In a height map each cell's free space is
one interval (inflated height, inflated top]. Under a flat ceiling every such interval reaches
the ceiling layer, so the free space is connected exactly where the cells with inflated height
below the ceiling layer are 4-connected (the exact segment check walks cells 4-connected), and
a path exists iff start's and goal's cells share a component: `connected` is that proof, one
flood fill over the map. Under a per-cell ceiling two neighbouring cells are joined where their
intervals overlap (the larger height below the smaller top), and the flood fill follows those
joins.

Route (coarse to fine). Lazy Theta* (Nash, Koenig & Tovey 2010) over a layered lattice the
height map allows: the map is cut into stride x stride blocks, and each block has one node
per altitude layer, placed on the block's free cell nearest its centre at that altitude
(so nodes fall inside passages narrower than a block); the layers are the start's and
goal's altitudes, the ceiling layer, altitudes just above the commonest roof heights and an
even spread between. Nodes link to their 26 lattice neighbours; a node's parent is any
earlier node it sees (exact segment check), so routes are any-angle. The cost is the
objective's per-segment cost (core.objective) and the heuristic its straight-line cost or,
when larger, the goal-distance field's (`goal_field`: a Dijkstra over the cells free at some
altitude, which knows the walls and detours a straight line does not). Layers with the same
free cells (no height or top between them) are merged. A node is placed only where its
altitude is under the cell's inflated top. `guidance_route` starts coarse and halves the
stride while nothing is found; at stride 1 under a flat ceiling the ceiling layer holds every
free cell, so the search is complete there (under a per-cell ceiling it is not: RRT* then
searches on its own, and `connected` has proven a path exists). A weight > 1 makes it
weighted A*: the route costs at most that factor more than the lattice's best, for far fewer
expansions where ways nearly tie.
The search is deterministic (no random numbers, ties broken by node index) and bounded by a
count of node expansions, not by the clock.

Alternatives: `alternative_routes` raises the map under a tube around each route found
(the matter below the route plus a margin, beyond the start's and goal's surroundings) and
searches again: the next route must pass over, around or through elsewhere.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from .checker import checker_arrays, segment_free
from .heightmap import InflatedMap
from .objective import CostModel, edge_cost

__all__ = ["GuidanceResult", "alternative_routes", "connected", "goal_field", "guidance_route",
           "raise_under_route"]

_SEARCHED, _NOT_FOUND, _BUDGET, _TOO_DEAR = 0, 1, 2, 3
_FIELD_CELLS = 1_500_000  # goal_field on maps up to this many cells
_ROOF_SAMPLE = 1_000_000  # cells _layers looks at for the commonest roof heights
_FINE_STRIDE = 1  # from here down the search takes the field as it is, coarser as a bound
_GRID_STRETCH = 1.0275  # 16-neighbour grid length / Euclidean length, at most


@dataclass(frozen=True, eq=False)
class GuidanceResult:
    """path (K, 3) start..goal or None; cost under the objective; expansions over all strides
    tried; stride and layer count of the last search; budget_hit: the expansion cap ended
    the last search before it could say there is no route."""

    path: np.ndarray | None
    cost: float
    expansions: int
    stride: int
    layers: int
    budget_hit: bool


def _north_cell(free: InflatedMap, point: np.ndarray) -> tuple[int, int]:
    row, col = free.base.cell_of(np.asarray(point, dtype=np.float64)[None, :2])
    return free.base.rows - 1 - int(row[0]), int(col[0])


def connected(free: InflatedMap, start: np.ndarray, goal: np.ndarray,
              heights: np.ndarray | None = None) -> bool:
    """True iff a collision-free path joins start and goal (both free points) in `free`, or in
    `heights` (north-up, at least free's) when given. Exact at map resolution."""
    h0, top, _, lo, hi = checker_arrays(free)
    h = h0 if heights is None else np.ascontiguousarray(heights, dtype=np.float32)
    (rs, cs), (rg, cg) = _north_cell(free, start), _north_cell(free, goal)
    if free.ceiling_varies:
        return bool(_joined(h, top, float(lo[2]), rs * h.shape[1] + cs, rg * h.shape[1] + cg))
    passable = (h < hi[2]).view(np.uint8)  # bool as 0/1 bytes, no copy
    if not passable[rs, cs]:
        return False
    # A 4-connected flood fill from the start (2 where it reaches) rather than labelling
    # every component: no int32 label per cell (8000 x 8000: 256 MB less).
    cv2.floodFill(passable, None, (cs, rs), 2, 0, 0, 4)
    return bool(passable[rg, cg] == 2)


@njit(cache=True, nogil=True)
def _joined(h: np.ndarray, top: np.ndarray, floor: float, start_cell: int,
            goal_cell: int) -> bool:
    """Under a per-cell ceiling: does a 4-connected flood fill from start's cell reach goal's,
    crossing between neighbours only where their free intervals (h, top] above the floor
    overlap? Depth first, the neighbour toward the goal taken first: the same cells are
    reachable, but on an open map the goal is met after about its distance in cells instead
    of half the map's (16 M cells: 0.4 s a call). The stack grows as needed (most maps'
    fronts are far smaller than the map)."""
    ny, nx = h.shape
    seen = np.zeros(ny * nx, dtype=np.bool_)
    stack = np.empty(max(1024, 4 * (ny + nx)), dtype=np.int64)
    sj, si = start_cell // nx, start_cell % nx
    gj, gi = goal_cell // nx, goal_cell % nx
    if not (h[sj, si] < top[sj, si] and top[sj, si] >= floor):
        return False
    seen[start_cell] = True
    stack[0] = start_cell
    size = 1
    while size > 0:
        size -= 1
        c = stack[size]
        if c == goal_cell:
            return True
        j, i = c // nx, c % nx
        # Pushed last, popped first: the step toward the goal along its farther axis.
        toward_j, toward_i = (1 if gj >= j else -1), (1 if gi >= i else -1)
        rows_first = abs(gj - j) >= abs(gi - i)
        for n in range(4):
            if rows_first:
                dj, di = ((-toward_j, 0), (0, -toward_i), (0, toward_i), (toward_j, 0))[n]
            else:
                dj, di = ((0, -toward_i), (-toward_j, 0), (toward_j, 0), (0, toward_i))[n]
            b, a = j + dj, i + di
            if b < 0 or a < 0 or b >= ny or a >= nx or seen[b * nx + a]:
                continue
            lowest_top = min(top[j, i], top[b, a])
            if max(h[j, i], h[b, a]) < lowest_top and lowest_top >= floor:
                seen[b * nx + a] = True
                if size == stack.shape[0]:
                    grown = np.empty(2 * size, dtype=np.int64)
                    grown[:size] = stack
                    stack = grown
                stack[size] = b * nx + a
                size += 1
    return False


def goal_field(free: InflatedMap, goal: np.ndarray) -> np.ndarray:
    """Per map cell (north-up, flattened), the horizontal metres from the cell to the goal
    through cells free at some altitude, for the search's heuristic: a 16-neighbour Dijkstra
    over those cells (corners cut: a relaxation), less two cells for the grid's rounding; inf
    where the goal cannot be reached. Divided by _GRID_STRETCH (the grid metric's worst, half
    its 26.6-degree step off its directions) it is a strict lower bound; as it is, at most
    2.7 % above one, so a search with it ends within 2.7 % of the lattice's best route and
    expands far fewer nodes where two ways nearly tie (the local search and the other
    classes' candidates make up the rest). Empty on maps above
    _FIELD_CELLS cells (the coarse lattice suffices there, and the field would cost more
    than it saves)."""
    h, top, res, _, hi = checker_arrays(free)
    if h.size > _FIELD_CELLS:
        return np.zeros(0, dtype=np.float32)
    row, col = _north_cell(free, goal)
    return _field(h, top, float(hi[2]), row * h.shape[1] + col, res)


def _layers(h: np.ndarray, lo_z: float, hi_z: float, start_z: float, goal_z: float,
            count: int, spread_first: bool = False) -> np.ndarray:
    """count altitudes in [lo_z, hi_z]: start, goal and ceiling, just above the commonest roof
    heights, the rest evenly spread; ascending and at least a fiftieth of the span apart.
    The commonest roofs of a map above _ROOF_SAMPLE cells come from a regular subsample.
    spread_first (a per-cell ceiling): the even spread over the whole span before the roofs,
    so that no gap between layers is wider than the span over count - 3."""
    span = hi_z - lo_z
    fixed = [start_z, goal_z, hi_z]
    step = max(1, math.ceil(math.sqrt(h.size / _ROOF_SAMPLE)))
    sample = h[::step, ::step]
    roofs = sample[(sample > lo_z + 1e-3) & (sample < hi_z)]
    above: list[float] = []
    if roofs.size:
        values, counts = np.unique(np.round(roofs, 1), return_counts=True)
        order = np.argsort(-counts, kind="stable")[: max(count // 2, 1)]
        above = [min(float(values[k]) + 0.02 * span + 0.05, hi_z) for k in order]
    even = list(np.linspace(lo_z + 0.02 * span, hi_z, max(count - 2 if spread_first else count,
                                                            2)))
    chosen: list[float] = []
    for z in fixed + (even + above if spread_first else above + even):
        if len(chosen) >= count:
            break
        if all(abs(z - c) >= span / 50.0 for c in chosen):
            chosen.append(float(z))
    return np.array(sorted(chosen))


def _band_layers(h: np.ndarray, top: np.ndarray, lo_z: float, hi_z: float) -> int:
    """Under a per-cell ceiling: layers enough that an even spread over lo_z..hi_z puts them at
    most half the thin free bands apart (the 10th percentile of top - height over the open
    cells of a subsample), so that every band holds two and the lattice climbs through them."""
    step = max(1, math.ceil(math.sqrt(h.size / _ROOF_SAMPLE)))
    band = top[::step, ::step] - np.maximum(h[::step, ::step], np.float32(lo_z))
    band = band[band > 0]
    if band.size == 0:
        return 0
    spacing = 0.5 * float(np.percentile(band, 10))
    return 3 + math.ceil((hi_z - lo_z) / max(spacing, 1e-3))


def _distinct_layers(h: np.ndarray, top: np.ndarray, z: np.ndarray, start_z: float,
                     goal_z: float) -> np.ndarray:
    """z without layers that repeat a neighbour: where no cell's height (nor, under a per-cell
    ceiling, its top) lies between two layers, both have the same free cells (and nodes), and
    a route gains nothing by changing between them; of each such run keep the layers nearest
    start's and goal's altitudes (the top one holds every free cell, as the ceiling layer
    does)."""
    between = _heights_between(h, z)
    if top.size > 1:
        between |= _heights_between(top, z)
    keep: list[float] = []
    first = 0
    for k in range(len(z)):
        if k + 1 < len(z) and not between[k]:
            continue
        run = z[first:k + 1]
        for target in (start_z, goal_z):
            keep.append(float(run[np.argmin(np.abs(run - target))]))
        first = k + 1
    return np.unique(np.array(keep))


@njit(cache=True, nogil=True)
def _heights_between(h: np.ndarray, z: np.ndarray) -> np.ndarray:
    """between[k]: some cell's height lies in [z[k], z[k + 1]) (z ascending)."""
    gaps = max(z.shape[0] - 1, 0)
    between = np.zeros(gaps, dtype=np.bool_)
    left = gaps
    for v in h.ravel():
        if left == 0:
            break  # every gap has a height: nothing to merge
        if v < z[0] or v >= z[gaps]:
            continue
        k = 0
        while v >= z[k + 1]:
            k += 1
        if not between[k]:
            between[k] = True
            left -= 1
    return between


def _block_offsets(stride: int) -> np.ndarray:
    """(stride^2, 2) (col, row) offsets inside a block, nearest the block centre first."""
    c = (stride - 1) / 2.0
    cells = [(dc, dr) for dr in range(stride) for dc in range(stride)]
    cells.sort(key=lambda o: ((o[0] - c) ** 2 + (o[1] - c) ** 2, o[1], o[0]))
    return np.array(cells, dtype=np.int64)


def guidance_route(
    free: InflatedMap,
    start: np.ndarray,
    goal: np.ndarray,
    cost: CostModel,
    *,
    stride: int,
    layers: int = 12,
    max_expansions: int = 2_000_000,
    max_nodes: int = 4_000_000,
    heights: np.ndarray | None = None,
    field: np.ndarray | None = None,
    weight: float = 1.0,
    max_cost: float = math.inf,
) -> GuidanceResult:
    """The least-cost any-angle route at `stride`, halving it while nothing is found (at most
    max_nodes lattice nodes per search: the layers thin out at fine strides). heights: a
    raised copy of free's (north-up) to search in instead (alternative routes). field:
    goal_field of this goal on free or on any map with at least its free cells (computed
    when None); it sharpens the heuristic, so that detours cost few expansions. weight > 1
    inflates the heuristic (weighted A*): the route costs at most weight times the best, and
    the search expands far fewer nodes. max_cost: only a route cheaper than this is wanted;
    the search stops (path None) once none can be, and the stride is not refined then."""
    h0, top, res, lo, hi = checker_arrays(free)
    h = h0 if heights is None else np.ascontiguousarray(heights, dtype=np.float32)
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    w = cost.as_array()
    if segment_free(h, top, res, lo, hi, *start, *goal):
        return GuidanceResult(np.stack([start, goal]), cost.path_cost(np.stack([start, goal])),
                              0, 0, 0, False)
    ny, nx = h.shape
    if field is None:
        field = goal_field(free, goal)
    # The heuristic's cost per metre of the field: the objective's least per horizontal metre;
    # below the grid's stretch on coarse lattices (admissible: few nodes there anyway), as it
    # is on fine ones, where an admissible search would expand most of a map near a tie.
    per_m = cost.least_cost_per_m()
    expansions = 0
    s = max(int(stride), 1)
    terrain = free.ceiling_relief_m > 0  # else the flat ceiling's layers, as for a scalar one
    wanted = max(layers, _band_layers(h, top, lo[2], hi[2])) if terrain else layers
    while True:
        nj, ni = -(-ny // s), -(-nx // s)
        count = int(min(wanted, max(max_nodes // (nj * ni), 1)))
        z = _layers(h, lo[2], hi[2], start[2], goal[2], count, spread_first=terrain)
        if s == 1:
            z = np.unique(np.append(z, hi[2]))[-count:]  # the ceiling layer: complete
        z = _distinct_layers(h, top, z, start[2], goal[2])
        points, status, used = _lazy_theta_star(
            h, top, res, lo, hi, z, s, nj, ni, _block_offsets(s), start, goal, w,
            max(max_expansions - expansions, 1), field,
            per_m if s <= _FINE_STRIDE else per_m / _GRID_STRETCH, float(weight),
            float(max_cost))
        expansions += used
        if status == _SEARCHED:
            return GuidanceResult(points, cost.path_cost(points), expansions, s, len(z), False)
        if status in (_BUDGET, _TOO_DEAR) or s == 1 or expansions >= max_expansions:
            return GuidanceResult(None, math.inf, expansions, s, len(z), status == _BUDGET)
        s = max(s // 2, 1)


def raise_under_route(free: InflatedMap, heights: np.ndarray, route: np.ndarray,
                      tube_m: float, keep_m: float) -> np.ndarray:
    """heights (north-up) raised under a tube of radius tube_m around route: cells within
    tube_m of it (horizontally; of discs an eighth of tube_m apart along it, so within 0.998
    tube_m at least) rise to just above the route's altitude there plus tube_m, so another
    route must pass over it, around it or elsewhere; cells within keep_m of the route's
    ends are left alone."""
    res = free.resolution_m
    raised = np.ascontiguousarray(heights, dtype=np.float32).copy()
    dense = _densify(np.asarray(route, dtype=np.float64), max(0.5 * res, tube_m / 8.0))
    _raise_tube(raised, res, dense, route[0], route[-1], float(tube_m), float(keep_m))
    return raised


@njit(cache=True, nogil=True)
def _raise_tube(h: np.ndarray, res: float, dense: np.ndarray, first: np.ndarray,
                last: np.ndarray, tube: float, keep: float) -> None:
    ny, nx = h.shape
    reach = int(math.ceil(tube / res))
    for k in range(dense.shape[0]):
        x, y, top = dense[k, 0], dense[k, 1], dense[k, 2] + tube
        if min(math.hypot(x - first[0], y - first[1]), math.hypot(x - last[0], y - last[1])) < keep:
            continue
        ci, cj = int(round(x / res)), int(round(y / res))
        for j in range(max(cj - reach, 0), min(cj + reach + 1, ny)):
            for i in range(max(ci - reach, 0), min(ci + reach + 1, nx)):
                if math.hypot(i * res - x, j * res - y) <= tube and h[j, i] < top:
                    h[j, i] = top


def alternative_routes(
    free: InflatedMap,
    start: np.ndarray,
    goal: np.ndarray,
    cost: CostModel,
    first: np.ndarray,
    count: int,
    *,
    stride: int,
    tube_m: float,
    keep_m: float,
    layers: int = 12,
    max_expansions: int = 2_000_000,
    field: np.ndarray | None = None,
    weight: float = 1.0,
) -> list[np.ndarray]:
    """Up to `count` more routes, each kept out of a tube around every route before it.
    field and weight: as guidance_route's (raised maps free no cell, so free's field bounds
    them all)."""
    h = checker_arrays(free)[0]
    if field is None:
        field = goal_field(free, goal)
    routes = [np.asarray(first, dtype=np.float64)]
    for _ in range(count):
        h = raise_under_route(free, h, routes[-1], tube_m, keep_m)
        if not connected(free, start, goal, h):
            break
        found = guidance_route(free, start, goal, cost, stride=stride, layers=layers,
                               max_expansions=max_expansions, heights=h, field=field,
                               weight=weight)
        if found.path is None:
            break
        routes.append(found.path)
    return routes[1:]


def _densify(path: np.ndarray, step: float) -> np.ndarray:
    pieces = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        k = max(int(math.ceil(float(np.linalg.norm(b - a)) / step)), 1)
        pieces.append(a + (b - a) * (np.arange(1, k + 1)[:, None] / k))
    return np.concatenate(pieces)


# -- the search --------------------------------------------------------------------------------
# The kernels keep to scalar loops and one heapq tuple type (float64, int64): on a fresh clone
# numba compiles each array expression, slice assignment, np.argsort or further heapq
# specialisation for up to a second or more.

_Node = int | np.int64
"""A lattice node or map cell index: the kernels pass numba's int64 and Python ints alike."""

@njit(cache=True, nogil=True)
def _rep(v: _Node, rep: np.ndarray, h: np.ndarray, top: np.ndarray, z: np.ndarray, stride: int,
         nj: int, ni: int, offsets: np.ndarray) -> int:
    """Cell (row * cols + col) of node v, or -1 when its block has no free cell at its layer."""
    r: int = rep[v]
    if r != -2:
        return r
    ny, nx = h.shape
    varies = top.shape[0] > 1 or top.shape[1] > 1  # else top (1, 1): the layers are under it
    layer = v // (nj * ni)
    j = (v // ni) % nj
    i = v % ni
    altitude = z[layer]
    rep[v] = -1
    for k in range(offsets.shape[0]):
        col = i * stride + offsets[k, 0]
        row = j * stride + offsets[k, 1]
        if (col < nx and row < ny and h[row, col] < altitude
                and (not varies or altitude <= top[row, col])):
            rep[v] = row * nx + col
            break
    placed: int = rep[v]
    return placed


@njit(cache=True, nogil=True)
def _xyz(v: _Node, rep: np.ndarray, nx: int, res: float, z: np.ndarray,
         plane: int) -> tuple[float, float, float]:
    r = rep[v]
    return (r % nx) * res, (r // nx) * res, z[v // plane]


# goal_field's 16 neighbours: the 8 and the knight's moves (no cells in between are looked at: a
# relaxation, so still a lower bound).
_FIELD_MOVES = np.array([(0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1),
                         (1, 2), (2, 1), (-1, 2), (-2, 1), (1, -2), (2, -1), (-1, -2), (-2, -1)])
_FIELD_MOVE_LENGTHS = np.sqrt((_FIELD_MOVES ** 2).sum(axis=1).astype(np.float32))


@njit(cache=True, nogil=True)
def _cell_open(h: np.ndarray, top: np.ndarray, ceiling: float, j: int, i: int) -> bool:
    """Free at some altitude: below the cell's top (top (1, 1): the flat ceiling's)."""
    if top.shape[0] > 1 or top.shape[1] > 1:
        return bool(h[j, i] < top[j, i])
    return bool(h[j, i] < ceiling)


@njit(cache=True, nogil=True)
def _field(h: np.ndarray, top: np.ndarray, ceiling: float, goal_cell: int,
           res: float) -> np.ndarray:
    # Cells free at some altitude, each on its own (a relaxation of the joins between them
    # under a per-cell ceiling, so still a lower bound).
    ny, nx = h.shape
    dist = np.full(ny * nx, np.inf, dtype=np.float32)
    if not _cell_open(h, top, ceiling, goal_cell // nx, goal_cell % nx):
        return dist
    moves, lengths = _FIELD_MOVES, _FIELD_MOVE_LENGTHS
    dist[goal_cell] = 0.0
    # float64 keys (exact for float32 ones), as the route search's: one heapq specialisation
    heap = [(0.0, np.int64(goal_cell))]
    while len(heap) > 0:
        key, c = heapq.heappop(heap)
        d = np.float32(key)
        if d > dist[c]:
            continue
        j, i = c // nx, c % nx
        for k in range(moves.shape[0]):
            b, a = j + moves[k, 0], i + moves[k, 1]
            if b < 0 or a < 0 or b >= ny or a >= nx or not _cell_open(h, top, ceiling, b, a):
                continue
            e = d + lengths[k]
            u = b * nx + a
            if e < dist[u]:
                dist[u] = e
                heapq.heappush(heap, (np.float64(e), np.int64(u)))
    for cell in range(dist.shape[0]):
        dist[cell] = max(dist[cell] * res - 2.0 * res, 0.0)
    return dist


@njit(cache=True, nogil=True)
def _heuristic(w: np.ndarray, field: np.ndarray, per_m: float, weight: float, cell: int,
               x: float, y: float, zz: float, gx: float, gy: float, gz: float) -> float:
    """Cost-to-go: the straight line's cost, or the field's when larger, times weight (in
    wind, the least cost per metre of the straight line: the wind may favour another way)."""
    straight = edge_cost(w, x, y, zz, gx, gy, gz)
    if w[8] != 0.0 and w[11] != 0.0:
        # A wind growing with height: the straight line at this node's height overestimates
        # where a lower way is cheaper (weighted A*: the route found may cost more than the
        # best), at least the wind's gauge (CostModel.wind_facets) or its least per metre.
        facets = int(w[14])
        dx, dy = gx - x, gy - y
        floor = per_m * math.hypot(dx, dy) if facets == 0 else 0.0
        for i in range(facets):
            k = 15 + 3 * i
            floor = max(floor, (w[k] * dx + w[k + 1] * dy) / w[k + 2])
        straight = max(straight, floor)
    if field.shape[0] == 0:
        return weight * straight
    return weight * max(straight, per_m * field[cell])


@njit(cache=True, nogil=True)
def _lazy_theta_star(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray,
                     hi: np.ndarray, z: np.ndarray, stride: int, nj: int, ni: int,
                     offsets: np.ndarray, start: np.ndarray, goal: np.ndarray, w: np.ndarray,
                     max_expansions: int, field: np.ndarray, per_m: float, weight: float,
                     max_cost: float) -> tuple[np.ndarray, int, int]:
    ny, nx = h.shape
    plane = nj * ni
    nl = z.shape[0]
    n = nl * plane
    g = np.full(n, np.inf, dtype=np.float32)
    parent = np.full(n, -1, dtype=np.int32)  # -2: the start point
    closed = np.zeros(n, dtype=np.bool_)
    rep = np.full(n, -2, dtype=np.int32)  # -2: not placed yet
    sx, sy, sz = start[0], start[1], start[2]
    gx, gy, gz = goal[0], goal[1], goal[2]
    heap = [(0.0, np.int64(0))]
    heap.pop()
    # Node and lattice indices are Python ints here and int64 from the heap below.
    layer: _Node
    j: _Node
    i: _Node
    best_u: _Node

    # Seed: lattice nodes around the start that it sees.
    js = min(max(int(math.floor(sy / res + 0.5)), 0), ny - 1) // stride
    is_ = min(max(int(math.floor(sx / res + 0.5)), 0), nx - 1) // stride
    jg = min(max(int(math.floor(gy / res + 0.5)), 0), ny - 1) // stride
    ig = min(max(int(math.floor(gx / res + 0.5)), 0), nx - 1) // stride
    for layer in range(nl):
        for dj in range(-1, 2):
            for di in range(-1, 2):
                j, i = js + dj, is_ + di
                if j < 0 or i < 0 or j >= nj or i >= ni:
                    continue
                v: _Node = layer * plane + j * ni + i
                if _rep(v, rep, h, top, z, stride, nj, ni, offsets) < 0:
                    continue
                x, y, zz = _xyz(v, rep, nx, res, z, plane)
                if segment_free(h, top, res, lo, hi, sx, sy, sz, x, y, zz):
                    g[v] = edge_cost(w, sx, sy, sz, x, y, zz)
                    parent[v] = -2
                    fv = g[v] + _heuristic(w, field, per_m, weight, rep[v], x, y, zz, gx, gy, gz)
                    heapq.heappush(heap, (fv, np.int64(v)))
    best_goal = np.inf
    goal_parent: _Node = -1
    expansions = 0
    status = 1  # not found
    while len(heap) > 0:
        f, v = heapq.heappop(heap)
        if closed[v]:
            continue
        if f == np.inf:
            break  # only nodes the field cannot join to the goal are left: not found here
        if goal_parent == -1 and f >= weight * max_cost:
            status = 3  # every route left costs at least f / weight: none cheap enough
            break
        if f >= best_goal:
            status = 0
            break
        if expansions >= max_expansions:
            status = 2
            break
        vx, vy, vz = _xyz(v, rep, nx, res, z, plane)
        if f > g[v] + _heuristic(w, field, per_m, weight, rep[v], vx, vy, vz, gx, gy, gz) + 1e-3:
            continue  # stale entry
        p: _Node = np.int64(parent[v])
        if p == -2:
            px, py, pz = sx, sy, sz
        else:
            px, py, pz = _xyz(p, rep, nx, res, z, plane)
        if not segment_free(h, top, res, lo, hi, px, py, pz, vx, vy, vz):
            # Lazy Theta*: no line of sight to the parent; take the best closed neighbour.
            best, best_u = np.inf, -1
            layer, j, i = v // plane, (v // ni) % nj, v % ni
            for dl in range(-1, 2):
                for dj in range(-1, 2):
                    for di in range(-1, 2):
                        a, b, c = layer + dl, j + dj, i + di
                        if a < 0 or b < 0 or c < 0 or a >= nl or b >= nj or c >= ni:
                            continue
                        u = a * plane + b * ni + c
                        if u == v or not closed[u]:
                            continue
                        ux, uy, uz = _xyz(u, rep, nx, res, z, plane)
                        d = g[u] + edge_cost(w, ux, uy, uz, vx, vy, vz)
                        if d < best and segment_free(h, top, res, lo, hi, ux, uy, uz, vx, vy, vz):
                            best, best_u = d, u
            if best_u < 0:
                g[v] = np.inf
                parent[v] = -1
                continue
            parent[v], g[v] = best_u, best
            p = best_u
        closed[v] = True
        expansions += 1
        if p == -2:
            px, py, pz, gp = sx, sy, sz, 0.0
        else:
            px, py, pz = _xyz(p, rep, nx, res, z, plane)
            gp = g[p]
        layer, j, i = v // plane, (v // ni) % nj, v % ni
        if abs(j - jg) <= 1 and abs(i - ig) <= 1:
            # Offer the goal, from the parent first (any-angle), else from v.
            d = gp + edge_cost(w, px, py, pz, gx, gy, gz)
            if d < best_goal and segment_free(h, top, res, lo, hi, px, py, pz, gx, gy, gz):
                best_goal, goal_parent = d, p
            d = g[v] + edge_cost(w, vx, vy, vz, gx, gy, gz)
            if d < best_goal and segment_free(h, top, res, lo, hi, vx, vy, vz, gx, gy, gz):
                best_goal, goal_parent = d, v
        for dl in range(-1, 2):
            for dj in range(-1, 2):
                for di in range(-1, 2):
                    a, b, c = layer + dl, j + dj, i + di
                    if a < 0 or b < 0 or c < 0 or a >= nl or b >= nj or c >= ni:
                        continue
                    u = a * plane + b * ni + c
                    if u == v or closed[u] or _rep(u, rep, h, top, z, stride, nj, ni, offsets) < 0:
                        continue
                    ux, uy, uz = _xyz(u, rep, nx, res, z, plane)
                    d = gp + edge_cost(w, px, py, pz, ux, uy, uz)
                    if d < g[u] - 1e-6:
                        hu = _heuristic(w, field, per_m, weight, rep[u], ux, uy, uz, gx, gy, gz)
                        if d + hu / (weight * _GRID_STRETCH) >= max_cost:
                            continue  # every route through u costs more than wanted (a bound)
                        g[u], parent[u] = d, p
                        heapq.heappush(heap, (d + hu, np.int64(u)))
    if goal_parent != -1:
        status = 0 if best_goal < max_cost else 3
    if status != 0:
        return np.zeros((0, 3)), status, expansions
    chain = [np.int64(goal_parent)]
    while chain[-1] >= 0:
        chain.append(np.int64(parent[chain[-1]]))
    out = np.empty((len(chain) + 1, 3))
    out[0, 0], out[0, 1], out[0, 2] = sx, sy, sz
    for k in range(len(chain) - 1):
        x, y, zz = _xyz(chain[len(chain) - 2 - k], rep, nx, res, z, plane)
        out[k + 1, 0], out[k + 1, 1], out[k + 1, 2] = x, y, zz
    last = len(chain)
    out[last, 0], out[last, 1], out[last, 2] = gx, gy, gz
    return out, 0, expansions
