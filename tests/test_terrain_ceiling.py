"""A per-cell ceiling and a floor below zero (issue 20 item 4): on real maps the ceiling is a
height above the ground below, so the checker, the planner and the return altitude judge each
cell against its own top, and heights relative to the start's ground go below zero.

The ramp: flat ground at 0 m for x < 300 m, rising to 150 m at x = 800 m, flat beyond; the
ceiling 40 m above the ground; a 20 m block on the ramp and a 60 m one (above the ceiling)
that must be flown around."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import REPO
from helpers.plan_maps import FAST

from gcs_planner.core.guidance import connected
from gcs_planner.core.heightmap import HeightMap, InflatedMap
from gcs_planner.errors import MissionError, UnreachableGoalError
from gcs_planner.mission import load_mission
from gcs_planner.mission.model import Mission
from gcs_planner.plan.pipeline import plan_path
from gcs_planner.plan.return_altitude import return_altitude
from gcs_planner.plan.world import World, home_floor_m, load_world, require_free

RES = 5.0
CLEARANCE = 2.0
ABOVE_GROUND_M = 40.0
ROWS, COLS = 40, 200
START, GOAL = (50.0, 100.0, 10.0), (950.0, 100.0, 160.0)


def ramp_ground() -> np.ndarray:
    """Ground height per cell, north-up [y, x]."""
    x = np.arange(COLS) * RES
    rise = np.clip((x - 300.0) / 500.0, 0.0, 1.0) * 150.0
    return np.repeat(rise[None, :], ROWS, axis=0).astype(np.float32)


def ramp_map(offset_m: float = 0.0) -> HeightMap:
    """The ramp with its blocks, every height shifted by offset_m (a datum above the
    valley makes it negative), as the real-map loader builds it."""
    ground = ramp_ground()
    surface = ground.copy()
    surface[12:25, 80:89] += 20.0    # x 400..440, y 60..120: flown over, under the ceiling
    surface[0:29, 120:131] += 60.0   # x 600..650, y 0..140: above the ceiling, flown around
    ceiling = ground + offset_m + ABOVE_GROUND_M
    return HeightMap(heights=(surface + offset_m)[::-1], resolution_m=RES,
                     ceiling_m=float(ceiling.max()), ceiling=ceiling[::-1],
                     floor_m=float(ground.min()) + offset_m)


def world_over(height_map: HeightMap, start, goal, **sections) -> World:
    data = {"name": "ramp", "map": {"image": "unused.png", "resolution_m": height_map.resolution_m,
                                    "ceiling_m": ABOVE_GROUND_M},
            "vehicle": {"clearance_m": CLEARANCE}, "start": list(start), "goal": list(goal)}
    for key, fields in FAST.items():
        data[key] = {**fields, **sections.pop(key, {})}
    data.update(sections)
    return World(Mission.model_validate(data), height_map, height_map.inflate(CLEARANCE))


def test_the_loader_call_builds_a_consistent_map_without_copies() -> None:
    hm = ramp_map(-30.0)
    assert hm.ceiling is not None and hm.ceiling.dtype == np.float32
    assert hm.ceiling_m == pytest.approx(150.0 - 30.0 + ABOVE_GROUND_M)
    assert hm.floor_m == -30.0 and float(hm.heights.min()) == -30.0
    north_up = np.ascontiguousarray(ramp_ground() + ABOVE_GROUND_M)
    left_out = HeightMap(np.zeros_like(north_up)[::-1], RES, ceiling=north_up[::-1])
    assert left_out.ceiling_m == 190.0 and np.shares_memory(left_out.ceiling, north_up)
    with pytest.raises(ValueError, match="not the maximum of the ceiling array"):
        HeightMap(np.zeros_like(north_up), RES, 120.0, ceiling=north_up)
    with pytest.raises(ValueError, match="ceiling is 3 x 2 cells"):
        HeightMap(np.zeros((4, 4), np.float32), RES, ceiling=np.ones((2, 3), np.float32))
    with pytest.raises(ValueError, match="floor_m"):
        HeightMap(np.zeros((4, 4), np.float32), RES, 10.0, floor_m=10.0)


def test_a_segment_above_a_cells_top_is_refused_and_one_just_under_is_free() -> None:
    free = ramp_map().inflate(CLEARANCE)
    top = ABOVE_GROUND_M - CLEARANCE  # over the valley, the ramp beyond the footprint's reach
    assert free.hi[2] == 190.0 - CLEARANCE and free.top_at(np.array([[150.0, 170.0]]))[0] == top
    for z, expected in ((top - 0.01, True), (top, True), (top + 0.01, False)):
        a, b = np.array([[100.0, 170.0, z]]), np.array([[250.0, 170.0, z]])
        assert free.segments_free(a, b)[0] == expected, z
    # Down from the plateau to the valley: both ends free, but the straight line passes 20 m
    # above the valley's top; the box's flat top would let it through.
    high, low = np.array([850.0, 170.0, 175.0]), np.array([100.0, 170.0, 20.0])
    assert free.points_free(np.stack([high, low])).all()
    assert not free.segments_free(high[None], low[None])[0]
    flat = HeightMap(ramp_map().heights, RES, 190.0).inflate(CLEARANCE)
    assert flat.segments_free(high[None], low[None])[0]
    # Following the terrain down (a corner at the foot of the ramp) is free.
    assert free.path_free(np.stack([high, [300.0, 170.0, 30.0], low]))


def brute_force_top(ceiling: np.ndarray, res: float, r: float) -> np.ndarray:
    """Per-cell loop: min ceiling over cells whose footprint comes closer than r, less r."""
    rows, cols = ceiling.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    out = np.empty_like(ceiling)
    for i in range(rows):
        for j in range(cols):
            gap = np.hypot(np.maximum(np.abs(rr - i) - 1, 0),
                           np.maximum(np.abs(cc - j) - 1, 0)) * res
            near = (gap < r) | ((rr == i) & (cc == j))
            out[i, j] = ceiling[near].min() - np.float32(r)
    return out


@pytest.mark.parametrize("seed", range(3))
def test_the_inflated_top_is_the_ceiling_eroded(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ceiling = rng.uniform(20.0, 60.0, (14, 17)).astype(np.float32)
    for r in (0.0, 0.7, 2.0, 3.3):
        free = HeightMap(np.zeros_like(ceiling), 1.0, ceiling=ceiling).inflate(r)
        np.testing.assert_array_equal(free.top, brute_force_top(ceiling, 1.0, r))
        assert free.hi[2] == pytest.approx(float(ceiling.max()) - r)
    # One low cell (a 20 m ceiling at x = 8, y = 6): a point 1 m from its edge, under its own
    # cell's 50 m ceiling, is not free at 25 m; three cells away it is.
    ceiling = np.full((14, 17), 50.0, np.float32)
    ceiling[14 - 1 - 6, 8] = 20.0
    free = HeightMap(np.zeros_like(ceiling), 1.0, ceiling=ceiling).inflate(2.0)
    near, far = [8.0 + 0.5 + 1.0, 6.0, 25.0], [11.0, 6.0, 25.0]
    assert free.points_free(np.array([near, far])).tolist() == [False, True]


def exact_reference(free: InflatedMap, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-cell slab intersection: each cell's parameter interval, its lowest z above the
    height and its highest z at or under the top."""
    h, top = free.heights[::-1], free.top[::-1]  # [north, east]
    res = free.resolution_m
    out = np.empty(len(a), bool)
    for k, (p, q) in enumerate(zip(a, b, strict=True)):
        if not (np.all((p >= free.lo) & (p <= free.hi))
                and np.all((q >= free.lo) & (q <= free.hi))):
            out[k] = False
            continue
        u0, du = p[:2] / res + 0.5, (q[:2] - p[:2]) / res
        lo_c = np.floor(np.minimum(u0, u0 + du)).astype(int) - 1
        hi_c = np.floor(np.maximum(u0, u0 + du)).astype(int) + 1
        ii, jj = np.meshgrid(np.arange(max(lo_c[0], 0), min(hi_c[0], h.shape[1] - 1) + 1),
                             np.arange(max(lo_c[1], 0), min(hi_c[1], h.shape[0] - 1) + 1))
        t_lo, t_hi = np.zeros(ii.shape), np.ones(ii.shape)
        for cell, start, delta in ((ii, u0[0], du[0]), (jj, u0[1], du[1])):
            if delta == 0:
                t_hi = np.where((cell <= start) & (start < cell + 1), t_hi, -1.0)
            else:
                t1, t2 = (cell - start) / delta, (cell + 1 - start) / delta
                t_lo = np.maximum(t_lo, np.minimum(t1, t2))
                t_hi = np.minimum(t_hi, np.maximum(t1, t2))
        hit = t_lo <= t_hi
        z_lo, z_hi = p[2] + (q[2] - p[2]) * t_lo, p[2] + (q[2] - p[2]) * t_hi
        blocked = (np.minimum(z_lo, z_hi) <= h[jj, ii]) | (np.maximum(z_lo, z_hi) > top[jj, ii])
        out[k] = not np.any(hit & blocked)
    return out


def test_segments_agree_with_an_exact_reference_under_a_rough_ceiling() -> None:
    rng = np.random.default_rng(7)
    # A slope with rough ground under a rough ceiling 10..25 m above it.
    ground = (np.linspace(0.0, 15.0, 30)[None, :] + rng.uniform(0.0, 3.0, (24, 30)))
    ground = ground.astype(np.float32)
    ceiling = ground + rng.uniform(10.0, 25.0, ground.shape).astype(np.float32)
    free = HeightMap(ground, 1.0, ceiling=ceiling, floor_m=float(ground.min())).inflate(1.2)
    n = 3000
    a = free.lo + rng.random((n, 3)) * (free.hi - free.lo)
    direction = rng.normal(size=(n, 3))
    direction[: n // 4, 1] = 0.0                                  # along x: corner-free walks
    direction[n // 4: n // 2, 1] = direction[n // 4: n // 2, 0]   # diagonals: corner crossings
    b = a + direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.choice(
        [0.7, 3.0, 10.0], n)[:, None]
    fast = free.segments_free(a, b)
    np.testing.assert_array_equal(fast, exact_reference(free, a, b))
    # Both answers occur, and some segments are refused by the top alone.
    under_flat = HeightMap(ground, 1.0, float(ceiling.max()),
                           floor_m=float(ground.min())).inflate(1.2).segments_free(a, b)
    assert fast.sum() > n // 20 and (under_flat & ~fast).sum() > n // 20


@pytest.mark.parametrize("step_m, joined", [(10.0, True), (15.0, False)])
def test_cells_join_only_where_their_free_intervals_overlap(step_m: float, joined: bool) -> None:
    # Stairs of 2 m cells, step_m up per cell, the ceiling 40 m above each step: with the 2 m
    # clearance (the footprint reaches one cell) each cell alone stays open, its band from its
    # taller neighbour + 2 m to its lower one + 38 m, but at 15 m a step's band and the next
    # one's no longer overlap.
    ground = np.concatenate([np.zeros(10), step_m * np.arange(1, 6), np.full(15, 5 * step_m)])
    ground = np.repeat(ground[None, :], 20, axis=0).astype(np.float32)
    hm = HeightMap(ground, 2.0, ceiling=ground + ABOVE_GROUND_M)
    start, goal = (6.0, 20.0, 20.0), (54.0, 20.0, 5 * step_m + 20.0)
    world = world_over(hm, start, goal)
    assert bool(np.all(world.free.heights < world.free.top))  # every cell alone is open
    assert connected(world.free, np.array(start), np.array(goal)) == joined
    if joined:
        assert world.free.path_free(plan_path(world, np.array(start), np.array(goal)).waypoints)
    else:
        with pytest.raises(UnreachableGoalError):
            plan_path(world, np.array(start), np.array(goal))


def dense_samples(path: np.ndarray, step_m: float = 0.5) -> np.ndarray:
    pieces = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        k = max(int(np.ceil(np.linalg.norm(b - a) / step_m)), 1)
        pieces.append(a + (b - a) * (np.arange(1, k + 1)[:, None] / k))
    return np.concatenate(pieces)


@pytest.mark.parametrize("offset_m", [0.0, -75.0])
def test_the_plan_climbs_with_the_terrain_inside_the_band(offset_m: float) -> None:
    hm = ramp_map(offset_m)
    start, goal = np.add(START, (0, 0, offset_m)), np.add(GOAL, (0, 0, offset_m))
    world = world_over(hm, start, goal)
    assert world.free.lo[2] == offset_m + CLEARANCE
    result = plan_path(world, start, goal)
    dense = dense_samples(result.waypoints)
    ground, ceiling = hm.height_at(dense[:, :2]), hm.ceiling_at(dense[:, :2])
    assert np.all(dense[:, 2] >= ground + CLEARANCE - 1e-6)
    assert np.all(dense[:, 2] <= ceiling - CLEARANCE + 1e-6)
    # It climbed with the ground: low over the valley, high over the plateau.
    valley, plateau = dense[:, 0] < 290.0, dense[:, 0] > 810.0
    assert dense[valley, 2].max() <= offset_m + ABOVE_GROUND_M - CLEARANCE + 1e-6
    assert dense[plateau, 2].min() >= offset_m + 150.0 + CLEARANCE - 1e-6
    if offset_m < 0:
        assert dense[:, 2].min() < 0.0 < dense[:, 2].max()
    assert result.min_clearance_m >= CLEARANCE - 1e-3


def test_a_negative_floor_bounds_the_box_and_home() -> None:
    hm = ramp_map(-75.0)
    assert hm.in_bounds(np.array([[100.0, 100.0, -74.0], [100.0, 100.0, -76.0],
                                  [100.0, 100.0, -34.0]])).tolist() == [True, False, False]
    assert home_floor_m(hm, np.array([50.0, 100.0])) == -75.0  # not clamped to zero
    assert home_floor_m(hm, np.array([0.0, 0.0])) == -75.0     # off the map: the floor


def test_a_point_above_the_ceiling_there_is_refused_saying_so() -> None:
    world = world_over(ramp_map(), START, GOAL)
    with pytest.raises(MissionError, match=r"above the ceiling there less the 2 m clearance "
                                           r"\(38\.0 m\)"):
        require_free(world, "start", (50.0, 100.0, 60.0))  # under the box's top, not the cell's
    assert require_free(world, "goal", (950.0, 100.0, 180.0))[2] == 180.0


def test_a_return_over_a_lower_ceiling_is_refused() -> None:
    free = ramp_map().inflate(CLEARANCE)
    home = np.array([50.0, 170.0])
    in_the_valley = np.array([[50.0, 170.0, 10.0], [250.0, 170.0, 30.0]])
    r = return_altitude(free, in_the_valley, home)
    assert r.fits and r.top_m == ABOVE_GROUND_M - CLEARANCE and r.top_xy is not None
    up_the_ramp = np.array([[50.0, 170.0, 10.0], [300.0, 170.0, 30.0], [900.0, 170.0, 170.0]])
    r = return_altitude(free, up_the_ramp, home)
    assert not r.fits and r.above_top is not None and r.above_top.point[0] > 300.0
    assert "would fly at its own altitude" in r.refusal(ABOVE_GROUND_M)


def test_a_flat_ceiling_array_plans_as_the_scalar_ceiling_on_env1() -> None:
    loaded = load_world(load_mission(REPO / "missions" / "env1.yaml"))
    scalar = World(loaded.mission.with_overrides(**FAST), loaded.height_map, loaded.free)
    hm = scalar.height_map
    array = HeightMap(hm.heights, hm.resolution_m,
                      ceiling=np.full(hm.heights.shape, hm.ceiling_m, np.float32))
    as_array = World(scalar.mission, array, array.inflate(scalar.free.clearance_m))
    assert as_array.free.ceiling_varies and as_array.free.top.shape == hm.heights.shape
    assert not scalar.free.ceiling_varies and scalar.free.top.shape == (1, 1)
    rng = np.random.default_rng(3)
    a = scalar.free.lo + rng.random((20_000, 3)) * (scalar.free.hi - scalar.free.lo)
    b = a + rng.normal(0.0, 30.0, a.shape)
    np.testing.assert_array_equal(scalar.free.segments_free(a, b),
                                  as_array.free.segments_free(a, b))
    assert scalar.free.free_volume_m3 == as_array.free.free_volume_m3
    start, goal = np.array(scalar.mission.start), np.array(scalar.mission.goal)
    one, other = plan_path(scalar, start, goal), plan_path(as_array, start, goal)
    np.testing.assert_array_equal(one.waypoints, other.waypoints)
