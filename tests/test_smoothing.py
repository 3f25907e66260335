"""Savitzky-Golay smoothing: corners in free space get rounded, a corner that hugs an
obstacle is repaired instead of cut, the ends stay pinned, and the output is verified."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.plan_maps import WALL_M, dense_clearance, world_of
from scipy.signal import savgol_filter

from gcs_planner.core.smoothing import smooth_path
from gcs_planner.core.timing import densify


def _corner_world():
    h = np.zeros((80, 80), np.float32)
    h[19:60, 20:42] = WALL_M  # x 19.5..41.5, y 19.5..60.5; inflated: x <= 43.5, y >= 17.5
    return world_of(h, (5, 17, 10), (75, 70, 10))


# Left turn at (44, 17) tight against the inflated block's south-east corner, then a right
# turn at (44, 70) in open air.
PATH = np.array([[5, 17, 10], [44, 17, 10], [44, 70, 10], [75, 70, 10]], float)


def test_corner_against_an_obstacle_is_repaired_and_open_corner_is_smoothed() -> None:
    world = _corner_world()
    assert world.free.path_free(PATH)
    naive = savgol_filter(densify(PATH, 1.0), 15, 3, axis=0, mode="interp")
    assert not world.free.path_free(naive), "the case must need a repair"

    result = smooth_path(PATH, world.free, resample_step_m=1.0, window_m=15.0, polyorder=3)
    points = result.points
    assert world.free.path_free(points)
    assert dense_clearance(world, points) >= world.free.clearance_m - 1e-6
    np.testing.assert_array_equal(points[0], PATH[0])
    np.testing.assert_array_equal(points[-1], PATH[-1])
    assert result.repairs >= 1

    tight = np.linalg.norm(points - [44, 17, 10], axis=1) < 4.0
    open_corner = np.linalg.norm(points - [44, 70, 10], axis=1) < 4.0
    assert np.all(result.levels[tight] > 0)
    assert np.all(result.levels[open_corner] == 0)
    # The open corner was rounded: nothing is left within 0.5 m of its vertex.
    assert np.linalg.norm(points - [44, 70, 10], axis=1).min() > 0.5
    # Away from both corners the legs stay straight lines.
    leg = (points[:, 0] < 30) & (result.levels == 0)
    np.testing.assert_allclose(points[leg, 1], 17.0, atol=1e-9)


def test_straight_path_is_unchanged_and_sampled_at_the_step() -> None:
    world = world_of(np.zeros((40, 60), np.float32), (2, 2, 5), (55, 35, 20))
    line = np.array([[2, 2, 5], [55, 35, 20]], float)
    result = smooth_path(line, world.free, resample_step_m=0.5, window_m=9.0)
    steps = np.linalg.norm(np.diff(result.points, axis=0), axis=1)
    assert steps.max() <= 0.5 + 1e-9
    direction = (line[1] - line[0]) / np.linalg.norm(line[1] - line[0])
    offsets = result.points - line[0]
    off_line = offsets - np.outer(offsets @ direction, direction)
    assert np.abs(off_line).max() < 1e-9
    assert result.repairs == 0 and result.repaired_fraction == 0.0


def test_window_ladder_goes_down_to_unsmoothed() -> None:
    world = _corner_world()
    result = smooth_path(PATH, world.free, window_m=31.0, polyorder=2)
    assert result.windows[0] == 31 and result.windows[-1] == 1
    assert list(result.windows) == sorted(result.windows, reverse=True)
    assert world.free.path_free(result.points)


def test_a_colliding_input_is_refused() -> None:
    world = _corner_world()
    through = np.array([[5, 17, 10], [30, 40, 10], [75, 70, 10]], float)
    with pytest.raises(ValueError, match="not free"):
        smooth_path(through, world.free)
