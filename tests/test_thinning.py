"""Mission waypoints from a dense path: the legs an autopilot flies, and the corners it cuts."""

from __future__ import annotations

import numpy as np
from helpers import MISSIONS

from gcs_planner.core.heightmap import HeightMap
from gcs_planner.core.thinning import AUTOPILOT_TRACK_MARGIN_M, corner_free, thin_path
from gcs_planner.mission import load_mission
from gcs_planner.plan.pipeline import plan_path
from gcs_planner.plan.world import load_world


def corner_world() -> tuple[HeightMap, np.ndarray]:
    """A 60 m block with its corner at (30, 30); a path that hugs it: east along y = 25, then
    north along x = 35 (5 m off each face, 2 m clearance: the legs are free)."""
    heights = np.zeros((80, 80), dtype=np.float32)
    heights[: 80 - 30, :30] = 60.0  # image rows count from the north: y >= 30, x < 30
    hm = HeightMap(heights, 1.0, 100.0)
    east = np.column_stack([np.arange(5.0, 36.0), np.full(31, 25.0), np.full(31, 10.0)])
    north = np.column_stack([np.full(40, 35.0), np.arange(25.0, 65.0), np.full(40, 10.0)])
    return hm, np.vstack([east, north[1:]])


def test_the_corner_an_autopilot_may_cut_is_checked_and_kept_free() -> None:
    hm, path = corner_world()
    free = hm.inflate(2.0)
    assert free.path_free(path)
    plain = path[thin_path(path, free, max_deviation_m=0.1)]
    assert [list(p[:2]) for p in plain] == [[5, 25], [35, 25], [35, 64]]  # one right angle
    corners = list(zip(plain[:-2], plain[1:-1], plain[2:], strict=True))
    # Cutting 8 m either side of the turn passes within the clearance of the block's corner,
    # 1 m does not ...
    assert all(corner_free(free, *corner, 1.0) for corner in corners)
    assert not all(corner_free(free, *corner, 8.0) for corner in corners)
    # ... so with the cut checked the turn is split into corners that can be cut.
    checked = path[thin_path(path, free, max_deviation_m=0.1, corner_cut_m=8.0)]
    assert len(checked) > len(plain) and free.path_free(checked)
    for before, at, after in zip(checked[:-2], checked[1:-1], checked[2:], strict=True):
        assert corner_free(free, before, at, after, 8.0)


def test_legs_keep_the_wider_margin_where_the_path_allows_and_the_clearance_where_not() -> None:
    # A 2 m column at (40, 40) and a path that rounds it 8 m from its centre (6.4-7 m from it).
    heights = np.zeros((80, 80), dtype=np.float32)
    heights[80 - 41 : 80 - 39, 39:41] = 60.0
    hm = HeightMap(heights, 1.0, 100.0)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 120)
    path = np.column_stack([40 + 8 * np.cos(angles), 40 + 8 * np.sin(angles), np.full(120, 10.0)])
    free, wide = hm.inflate(2.0), hm.inflate(5.25)
    assert wide.path_free(path)
    bare = path[thin_path(path, free)]  # chords 0.5 m inside the arc: within 5.25 m of it
    assert free.path_free(bare) and not wide.path_free(bare)
    kept = path[thin_path(path, free, preferred=wide)]
    assert wide.path_free(kept) and len(kept) > len(bare)
    # Wider than the path itself allows: the legs fall back to the clearance, still verified.
    fallback = path[thin_path(path, free, preferred=hm.inflate(7.0))]
    assert free.path_free(fallback)


def test_mission_mode_plans_legs_with_room_for_the_autopilots_deviation() -> None:
    """env2, whose legs verified with the bare clearance kept 2.10 m (ArduPilot flew 1.99 m
    from matter): planned for mission mode, its legs keep the clearance plus the margin."""
    mission = load_mission(MISSIONS / "env2.yaml").with_overrides(link={"mode": "mission"})
    world = load_world(mission)
    plan = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal), seed=0)
    assert plan.mission_clearance_m >= mission.vehicle.clearance_m + AUTOPILOT_TRACK_MARGIN_M
    assert world.free.path_free(plan.mission_waypoints)


def test_the_block_scan_stops_where_one_chord_at_a_time_stops() -> None:
    """_farthest_within judges chords in blocks; it must stop at the same point as judging
    each chord i -> j in turn (stop before the first that passes farther than the limit from
    a point between), on wiggly paths with repeated points and long straight runs."""
    from gcs_planner.core.thinning import _farthest_within

    def one_at_a_time(points: np.ndarray, i: int, limit: float) -> int:
        best = i + 1
        for j in range(i + 2, len(points)):
            a, ab = points[i], points[j] - points[i]
            inner = points[i + 1:j] - a
            span = float(ab @ ab)
            t = np.clip(inner @ ab / span, 0.0, 1.0) if span > 0 else np.zeros(len(inner))
            if np.linalg.norm(inner - t[:, None] * ab, axis=1).max() > limit:
                break
            best = j
        return best

    rng = np.random.default_rng(3)
    for _trial in range(60):
        n = int(rng.integers(3, 600))
        noise = rng.choice([0.01, 0.1, 1.0])
        steps = np.array([1.0, 0.2, 0.0]) + rng.normal(0.0, noise, (n, 3))
        steps[rng.integers(0, n, 3)] = 0.0  # repeated points: zero-length chords
        points = np.cumsum(steps, axis=0)
        for i in rng.integers(0, n - 2, 4):
            limit = float(rng.choice([0.1, 0.5, 2.0]))
            assert _farthest_within(points, int(i), limit) == one_at_a_time(points, int(i), limit)
