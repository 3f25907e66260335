"""RRT*: reaches the goal on free edges, keeps a consistent tree, is seed-deterministic,
reports an enclosed goal as a status, and follows the settings it is given."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.plan_maps import CEILING_M, blocks, dense_clearance, enclosed, wall_with_gap, world_of

from gcs_planner.core.heightmap import HeightMap
from gcs_planner.core.rrt_star import alternative_routes, rrt_star, rrt_star_gamma
from gcs_planner.core.shortcut import path_length


def _run(free, start, goal, seed=0, **kw):
    settings = {"max_iterations": 1500, "step_m": 15.0} | kw
    return rrt_star(free, np.array(start, float), np.array(goal, float),
                    np.random.default_rng(seed), **settings)


def test_open_space_is_the_straight_line() -> None:
    free = HeightMap(np.zeros((30, 50), np.float32), 1.0, CEILING_M).inflate(2.0)
    result = _run(free, (3, 3, 5), (45, 25, 20))
    assert result.success
    np.testing.assert_array_equal(result.path, [[3, 3, 5], [45, 25, 20]])
    assert result.length_m == pytest.approx(np.linalg.norm([42, 22, 15]))
    assert result.stats.first_solution_iteration == 0 and result.stats.iterations == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_path_through_a_wall_gap_is_free_and_the_tree_is_consistent(seed: int) -> None:
    world = world_of(wall_with_gap(8), (5, 5, 10), (65, 5, 10))
    result = _run(world.free, (5, 5, 10), (65, 5, 10), seed=seed)
    assert result.success
    assert world.free.path_free(result.path)
    assert dense_clearance(world, result.path) >= world.free.clearance_m - 1e-6
    np.testing.assert_array_equal(result.path[0], [5, 5, 10])
    np.testing.assert_array_equal(result.path[-1], [65, 5, 10])
    assert len(result.path) > 2
    assert result.length_m == pytest.approx(path_length(result.path))
    # Every node's cost is its parent's plus the edge (rewiring kept costs in step), and
    # every parent chain ends at the start.
    nodes, parents, costs = result.nodes, result.parents, result.costs
    child = np.flatnonzero(parents >= 0)
    edge = np.linalg.norm(nodes[child] - nodes[parents[child]], axis=1)
    np.testing.assert_allclose(costs[child], costs[parents[child]] + edge, rtol=1e-9, atol=1e-9)
    assert set(np.flatnonzero(parents < 0)) == {0}
    assert world.free.segments_free(nodes[parents[child]], nodes[child]).all()
    assert np.all(np.linalg.norm(nodes[child] - nodes[parents[child]], axis=1) <= 15.0 + 1e-9)


def test_same_seed_same_tree_other_seed_other_tree() -> None:
    world = world_of(blocks(4), (3, 45, 8), (136, 45, 8))
    a = _run(world.free, (3, 45, 8), (136, 45, 8), seed=7)
    b = _run(world.free, (3, 45, 8), (136, 45, 8), seed=7)
    c = _run(world.free, (3, 45, 8), (136, 45, 8), seed=8)
    np.testing.assert_array_equal(a.nodes, b.nodes)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.stats.nodes == b.stats.nodes and a.stats.first_solution_iteration is not None
    assert not np.array_equal(a.nodes[: c.stats.nodes], c.nodes[: a.stats.nodes])


def test_more_iterations_never_lengthen_the_path() -> None:
    world = world_of(blocks(5), (3, 45, 8), (136, 45, 8))
    short = _run(world.free, (3, 45, 8), (136, 45, 8), seed=3, max_iterations=512)
    long = _run(world.free, (3, 45, 8), (136, 45, 8), seed=3, max_iterations=3000)
    assert long.success and short.success
    # The first 512 iterations are the same draws, and RRT* only ever lowers the goal's cost.
    assert long.length_m <= short.length_m + 1e-9
    np.testing.assert_array_equal(long.nodes[:2], short.nodes[:2])


def test_enclosed_goal_is_a_failure_status() -> None:
    world = world_of(enclosed(), (5, 20, 10), (45, 20, 10))
    result = _run(world.free, (5, 20, 10), (45, 20, 10), max_iterations=800)
    assert not result.success
    assert result.path is None and result.length_m == np.inf
    assert result.stats.iterations == 800 and result.stats.first_solution_iteration is None
    assert result.parents[1] == -1


def test_time_budget_is_a_cap_reported_in_the_stats() -> None:
    world = world_of(enclosed(), (5, 20, 10), (45, 20, 10))
    result = _run(world.free, (5, 20, 10), (45, 20, 10), max_iterations=200_000,
                  time_budget_s=0.05)
    assert result.stats.budget_hit
    assert 0 < result.stats.iterations < 200_000


def test_until_solution_runs_past_max_iterations_and_grows_the_tree() -> None:
    world = world_of(wall_with_gap(6), (5, 5, 10), (65, 5, 10))
    strict = _run(world.free, (5, 5, 10), (65, 5, 10), max_iterations=8)
    assert not strict.success and strict.stats.iterations == 8
    extended = _run(world.free, (5, 5, 10), (65, 5, 10), max_iterations=8,
                    until_solution=True, time_budget_s=10.0)
    assert extended.success and not extended.stats.budget_hit
    assert extended.stats.first_solution_iteration >= 8
    assert extended.stats.nodes > 10  # past the 8 + 2 nodes planned for
    assert world.free.path_free(extended.path)
    enclosed_world = world_of(enclosed(), (5, 20, 10), (45, 20, 10))
    capped = _run(enclosed_world.free, (5, 20, 10), (45, 20, 10), max_iterations=8,
                  until_solution=True, time_budget_s=0.2)
    assert not capped.success and capped.stats.budget_hit and capped.stats.iterations > 8


def test_fixed_radius_and_theory_radius() -> None:
    world = world_of(blocks(6), (3, 45, 8), (136, 45, 8))
    fixed = _run(world.free, (3, 45, 8), (136, 45, 8), radius_m=6.0)
    assert fixed.stats.radius_m == 6.0
    theory = _run(world.free, (3, 45, 8), (136, 45, 8), step_m=200.0, max_iterations=3000)
    n = theory.stats.nodes - 1
    expected = rrt_star_gamma(world.free) * (np.log(n) / n) ** (1 / 3)
    assert theory.stats.radius_m == pytest.approx(expected, rel=0.02)
    assert theory.stats.radius_m < 200.0


def test_alternative_routes_are_separate_free_tree_routes() -> None:
    world = world_of(blocks(4), (3, 45, 8), (136, 45, 8))
    tree = _run(world.free, (3, 45, 8), (136, 45, 8), max_iterations=3000)
    routes = alternative_routes(tree, world.free, 4, 15.0, 6.0)
    assert routes
    for route in routes:
        assert world.free.path_free(route)
        np.testing.assert_array_equal(route[[0, -1]], tree.path[[0, -1]])
        assert path_length(route) >= tree.length_m - 1e-9
