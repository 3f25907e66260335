"""GA and its local search: never longer than the best input, candidates collision-free,
costs count collisions, the operators keep start and goal, and gradient descent wraps
obstacles as tightly as geometry allows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers.plan_maps import CEILING_M, blocks, dense_clearance, world_of

from gcs_planner.core.genetic import OPERATORS, GaParams, evolve, path_costs
from gcs_planner.core.heightmap import HeightMap
from gcs_planner.core.objective import cost_model
from gcs_planner.core.rrt_star import rrt_star
from gcs_planner.core.shortcut import local_search, path_length, prune, shortcut

START, GOAL = (3.0, 45.0, 8.0), (136.0, 45.0, 8.0)


def _seeds(world, seed: int) -> list[np.ndarray]:
    tree = rrt_star(world.free, np.array(START), np.array(GOAL), np.random.default_rng(seed),
                    max_iterations=1500, step_m=15.0)
    assert tree.success
    return [tree.path, shortcut(tree.path, world.free)]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("selection", ["roulette", "tournament"])
def test_ga_never_longer_than_its_best_input_and_candidates_are_free(seed, selection) -> None:
    world = world_of(blocks(seed), START, GOAL)
    seeds = _seeds(world, seed)
    params = GaParams(population=16, generations=20, selection=selection)
    result = evolve(world.free, seeds, np.random.default_rng(seed), params)
    best_input = min(path_length(s) for s in seeds)
    assert set(result.candidates) == set(OPERATORS)
    for path, cost in result.candidates.values():
        assert world.free.path_free(path)
        assert cost == pytest.approx(path_length(path))
        np.testing.assert_array_equal(path[[0, -1]], [START, GOAL])
    assert result.candidates["reproduction"][1] <= best_input + 1e-9
    refined = {name: local_search(path, world.free, 60)
               for name, (path, _) in result.candidates.items()}
    chosen = min(path_length(p) for p in refined.values())
    assert chosen <= best_input + 1e-9
    for name, path in refined.items():
        assert path_length(path) <= result.candidates[name][1] + 1e-9
        assert world.free.path_free(path)
        assert dense_clearance(world, path) >= world.free.clearance_m - 1e-6
    # The best cost per generation never rises: elitism.
    assert np.all(np.diff(result.best_cost) <= 1e-9)
    assert result.evaluations == params.population * (params.generations + 1)


def test_costs_count_collisions_and_weights() -> None:
    h = np.zeros((20, 40), np.float32)
    h[:, 20:22] = 100.0  # a wall no path can cross
    free = HeightMap(h, 1.0, CEILING_M).inflate(2.0)
    through = np.array([[5, 10, 10], [15, 10, 10], [30, 10, 10], [35, 10, 20]], float)
    clear = np.array([[5, 10, 10], [15, 10, 10]], float)
    params = GaParams(collision_penalty=500.0)
    cost, collisions = path_costs([through, clear], free, params)
    np.testing.assert_array_equal(collisions, [1, 0])
    assert cost[0] == pytest.approx(path_length(through) + 500.0)
    assert cost[1] == pytest.approx(10.0)
    timed = GaParams(cost=cost_model("time", 5.0, 1.0, 2.0))
    climb = np.array([[5, 10, 10], [8, 14, 30]], float)  # 5 m across at 5 m/s, 20 m up at 1 m/s
    assert path_costs([climb], free, timed)[0][0] == pytest.approx(20.0)


def test_hall_of_fame_is_distinct_collision_free_and_sorted() -> None:
    world = world_of(blocks(2), START, GOAL)
    result = evolve(world.free, _seeds(world, 2), np.random.default_rng(1),
                    GaParams(population=12, generations=8, hall_of_fame=6))
    costs = [cost for _, cost, _ in result.hall_of_fame]
    assert len(costs) == 6 and costs == sorted(costs)
    assert len({path.tobytes() for path, _, _ in result.hall_of_fame}) == 6
    assert all(world.free.path_free(path) for path, _, _ in result.hall_of_fame)
    assert {name for _, _, name in result.hall_of_fame} <= set(OPERATORS)


def test_same_seed_same_candidates() -> None:
    world = world_of(blocks(2), START, GOAL)
    seeds = _seeds(world, 2)
    a = evolve(world.free, seeds, np.random.default_rng(5), GaParams(population=12, generations=8))
    b = evolve(world.free, seeds, np.random.default_rng(5), GaParams(population=12, generations=8))
    for name in OPERATORS:
        np.testing.assert_array_equal(a.candidates[name][0], b.candidates[name][0])


def test_local_search_straightens_a_zigzag_in_open_space() -> None:
    free = HeightMap(np.zeros((30, 100), np.float32), 1.0, CEILING_M).inflate(2.0)
    zigzag = np.array([[2, 15, 10], [20, 25, 30], [40, 5, 5], [60, 25, 30], [97, 15, 10]], float)
    out = local_search(zigzag, free, 60)
    assert path_length(out) == pytest.approx(95.0, abs=1e-6)
    assert len(prune(zigzag, free)) == 2


def test_local_search_wraps_a_tower_tightly() -> None:
    """Around one full-height square tower the shortest path is known in closed form: it
    follows the inflated tower's outline between the tangent points."""
    h = np.zeros((61, 101), np.float32)
    h[25:36, 45:56] = 100.0  # 11 x 11 cells, centred on x = 50, y = 30
    world = world_of(h, (5, 30, 10), (95, 30, 10))
    detour = np.array([[5, 30, 10], [30, 5, 10], [70, 5, 10], [95, 30, 10]], float)
    out = local_search(detour, world.free, 200)
    assert world.free.path_free(out)
    # Inflated outline: the 5 x 5 footprint grows the tower by 2 cells each way, plus the
    # cell's half-width: y from 30 - 5.5 - 2 = 22.5. Taut path: straight to the corner
    # (x 50 - 7.5, y 22.5), along the face, straight to the goal.
    corner_dx, corner_dy = 50 - 7.5 - 5, 30 - 22.5
    taut = 2 * math.hypot(corner_dx, corner_dy) + 15.0
    assert taut - 1e-6 <= path_length(out) <= taut * 1.002
