"""Mission waypoints from a dense path: the legs an autopilot flies, and the corners it cuts."""

from __future__ import annotations

import numpy as np

from gcs_planner.core.heightmap import HeightMap
from gcs_planner.core.thinning import corner_free, thin_path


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
    corners = list(zip(plain[:-2], plain[1:-1], plain[2:]))
    # Cutting 8 m either side of the turn passes within the clearance of the block's corner,
    # 1 m does not ...
    assert all(corner_free(free, *corner, 1.0) for corner in corners)
    assert not all(corner_free(free, *corner, 8.0) for corner in corners)
    # ... so with the cut checked the turn is split into corners that can be cut.
    checked = path[thin_path(path, free, max_deviation_m=0.1, corner_cut_m=8.0)]
    assert len(checked) > len(plain) and free.path_free(checked)
    for before, at, after in zip(checked[:-2], checked[1:-1], checked[2:]):
        assert corner_free(free, before, at, after, 8.0)
