"""Global guidance: the connectivity proof is exact at map resolution (a gap of 2 x clearance +
one cell is open, one cell less is closed), the any-angle route is free, deterministic and
threads passages one cell wider than the clearance needs, and alternatives are other routes."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.plan_maps import WALL_M, enclosed, path_length, wall_with_gap, world_of

from gcs_planner.core.guidance import alternative_routes, connected, guidance_route
from gcs_planner.core.objective import cost_model
from gcs_planner.plan.pipeline import plan_path

LENGTH = cost_model("length", 8.0, 3.0, 2.0)


def _zigzag_corridor(rows: int = 60, cols: int = 90) -> np.ndarray:
    """Full-height matter with a corridor 5 cells wide (one free cell at 2 m clearance) that
    zigzags west to east through three bends."""
    h = np.full((rows, cols), WALL_M, np.float32)
    h[8:13, 2:70] = 0.0      # west to east along the north
    h[8:50, 65:70] = 0.0     # south
    h[45:50, 20:70] = 0.0    # back west
    h[45:58, 20:25] = 0.0    # south to the goal's room
    h[52:58, 20:88] = 0.0    # east again
    return h


def test_a_sealed_room_beside_the_way_does_not_stop_the_stride_refining() -> None:
    # The lattice reaches the room's nodes (Lazy Theta* pushes neighbours unchecked) but the
    # goal field marks them unreachable; once only they are left, this stride has no route
    # and a finer one is tried (it used to stop there as "too dear").
    h = _zigzag_corridor()
    h[14:44, 30:60] = 0.0  # between the corridor's first two legs, walled off from both
    start, goal = np.array([4.0, 49.0, 10.0]), np.array([85.0, 5.0, 10.0])
    world = world_of(h, start, goal)
    for stride in (8, 16):
        found = guidance_route(world.free, start, goal, LENGTH, stride=stride)
        assert found.path is not None and world.free.path_free(found.path), stride
        assert found.stride < stride


@pytest.mark.parametrize("gap, expected", [(5, True), (4, False)])
def test_connectivity_is_exact_at_the_narrowest_gap(gap, expected) -> None:
    world = world_of(wall_with_gap(gap), (5, 3, 10), (65, 37, 10))
    assert connected(world.free, np.array([5, 3, 10.0]), np.array([65, 37, 10.0])) is expected


def test_an_enclosed_goal_is_not_connected() -> None:
    world = world_of(enclosed(), (5, 20, 10), (45, 20, 10))
    assert not connected(world.free, np.array([5, 20, 10.0]), np.array([45, 20, 10.0]))


def test_route_threads_a_zigzag_one_cell_wider_than_needed_at_any_stride() -> None:
    h = _zigzag_corridor()
    start, goal = np.array([4.0, 49.0, 10.0]), np.array([85.0, 5.0, 10.0])
    world = world_of(h, start, goal)
    assert connected(world.free, start, goal)
    for stride in (1, 3, 8):
        found = guidance_route(world.free, start, goal, LENGTH, stride=stride)
        assert found.path is not None and world.free.path_free(found.path), stride
        again = guidance_route(world.free, start, goal, LENGTH, stride=stride)
        np.testing.assert_array_equal(found.path, again.path)


def test_plan_threads_the_zigzag_starting_from_the_guidance() -> None:
    h = _zigzag_corridor()
    world = world_of(h, (4, 49, 10), (85, 5, 10))
    result = plan_path(world, np.array([4, 49, 10.0]), np.array([85, 5, 10.0]))
    assert world.free.path_free(result.waypoints)
    assert result.rrt.stats.first_solution_iteration == 0  # started from the guidance


def test_alternatives_go_the_other_way_round_a_tower() -> None:
    h = np.zeros((60, 90), np.float32)
    h[15:45, 40:50] = WALL_M  # nothing flies over it
    start, goal = np.array([5.0, 30.0, 10.0]), np.array([85.0, 30.0, 10.0])
    world = world_of(h, start, goal)
    first = guidance_route(world.free, start, goal, LENGTH, stride=2).path
    others = alternative_routes(world.free, start, goal, LENGTH, first, 1, stride=2,
                                tube_m=6.0, keep_m=12.0)
    assert len(others) == 1 and world.free.path_free(others[0])
    side = [np.sign(np.mean(route[:, 1][np.abs(route[:, 0] - 45) < 20]) - 30.0)
            for route in (first, others[0])]
    assert side[0] == -side[1] != 0
    result = plan_path(world, start, goal)
    assert len(result.candidates) == 2  # north and south of the tower: nothing else
    assert abs(result.candidates[0].length_m - result.candidates[1].length_m) < 2.0
    assert path_length(result.candidates[0].path) == pytest.approx(result.candidates[0].length_m)


def _courtyard() -> np.ndarray:
    """A full-height courtyard round the goal, its one gate on the far (east) side: the way in
    is a detour round the wall that a straight-line heuristic does not see."""
    h = np.zeros((60, 120), np.float32)
    h[10:50, 60:100] = WALL_M
    h[13:47, 63:97] = 0.0
    h[27:33, 97:100] = 0.0  # the gate, 6 cells (2 m clearance needs 5)
    return h


COURTYARD_START, COURTYARD_GOAL = np.array([5.0, 30.0, 10.0]), np.array([80.0, 29.0, 10.0])


def test_goal_field_saves_expansions_round_a_detour_and_layers_merge() -> None:
    world = world_of(_courtyard(), COURTYARD_START, COURTYARD_GOAL)
    args = (world.free, COURTYARD_START, COURTYARD_GOAL, LENGTH)
    with_field = guidance_route(*args, stride=1)
    straight_only = guidance_route(*args, stride=1, field=np.zeros(0, np.float32))
    assert world.free.path_free(with_field.path)
    assert with_field.cost <= 1.0275 * straight_only.cost  # the field's bound at stride 1
    assert with_field.expansions < 0.7 * straight_only.expansions
    # Walls above the ceiling, flat ground: every layer has the same free cells, so one is
    # left (start and goal share its altitude).
    assert with_field.layers == 1


def test_weighted_and_cost_capped_searches() -> None:
    world = world_of(_courtyard(), COURTYARD_START, COURTYARD_GOAL)
    args = (world.free, COURTYARD_START, COURTYARD_GOAL, LENGTH)
    best = guidance_route(*args, stride=2)
    weighted = guidance_route(*args, stride=2, weight=1.5)
    assert world.free.path_free(weighted.path)
    assert best.cost <= weighted.cost <= 1.5 * best.cost
    assert weighted.expansions < best.expansions
    capped = guidance_route(*args, stride=2, max_cost=best.cost * 1.01)
    np.testing.assert_array_equal(capped.path, best.path)
    # Nothing cheaper than the best exists: no route, no budget hit, the stride kept.
    too_dear = guidance_route(*args, stride=2, max_cost=best.cost * 0.95)
    assert too_dear.path is None and not too_dear.budget_hit and too_dear.stride == 2
    # Nodes no route through which can be cheap enough are never queued: a search that
    # cannot succeed ends almost at once.
    assert too_dear.expansions < best.expansions / 4
