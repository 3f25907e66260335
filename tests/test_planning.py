"""The pipeline end to end on small worlds: every path it returns keeps the clearance under
an independent dense check, it threads a gap just wider than twice the clearance, fails
cleanly on an enclosed goal or a bad start, and repeats itself for a seed."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers.plan_maps import (
    blocks,
    dense_clearance,
    enclosed,
    path_length,
    wall_with_gap,
    world_of,
)

from gcs_planner.core.objective import cost_model, profile_energy_j
from gcs_planner.errors import MissionError, PlanningBudgetError, UnreachableGoalError
from gcs_planner.plan.pipeline import STAGES, plan_path, with_candidate

START, GOAL = (3.0, 45.0, 8.0), (136.0, 45.0, 8.0)


def _plan(world, seed=0, **kw):
    m = world.mission
    return plan_path(world, np.array(m.start), np.array(m.goal), seed=seed, **kw)


def _all_paths(result):
    yield "waypoints", result.waypoints
    yield "mission_waypoints", result.mission_waypoints
    yield "timed", result.timed.points
    yield "rrt", result.rrt.path
    for c in result.candidates:
        yield c.name, c.path


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_returned_path_keeps_the_clearance(seed: int) -> None:
    world = world_of(blocks(seed + 10), START, GOAL)
    seen = []
    result = _plan(world, seed, progress=lambda stage, f: seen.append((stage, f)))
    clearance = world.free.clearance_m
    for name, path in _all_paths(result):
        np.testing.assert_array_equal(path[0], START, err_msg=name)
        np.testing.assert_array_equal(path[-1], GOAL, err_msg=name)
        assert dense_clearance(world, path) >= clearance - 1e-6, name
        assert np.all(path[:, 2] <= world.height_map.ceiling_m - clearance + 1e-9), name
    assert result.min_clearance_m >= clearance - 1e-6
    # Planned with the smoothing margin, so smoothing never had to fall back here.
    assert result.planning_clearance_m == clearance + world.mission.smoothing.margin_m
    assert result.min_clearance_m == pytest.approx(dense_clearance(world, result.waypoints),
                                                   abs=0.05)
    assert result.length_m == pytest.approx(path_length(result.waypoints))
    assert [c.name for c in result.candidates] == [f"route{k + 1}"
                                                   for k in range(len(result.candidates))]
    assert result.chosen == "route1"
    assert result.chosen_candidate.length_m == min(c.length_m for c in result.candidates)
    assert all(c.cost == pytest.approx(c.length_m) for c in result.candidates)
    # Never longer than what the GA started from, the RRT* path.
    assert result.chosen_candidate.length_m <= result.rrt.length_m + 1e-9
    assert {stage for stage, _ in seen} == set(STAGES)
    assert set(result.timings_s) == set(STAGES) | {"total"}
    np.testing.assert_allclose(result.timed.speed_m_s[[0, -1]], 0.0)
    np.testing.assert_array_equal(result.timed.points, result.waypoints)


def test_threads_a_gap_just_wider_than_twice_the_clearance() -> None:
    # 2 m clearance on 1 m cells: a 5-cell gap (4 m + one cell) leaves one free cell row.
    heights = wall_with_gap(5)
    world = world_of(heights, (5, 3, 10), (65, 37, 10),
                     planner={"max_iterations": 6000})
    assert (world.free.heights[:, 34] < 10).sum() == 1
    result = _plan(world)
    for name, path in _all_paths(result):
        assert dense_clearance(world, path) >= world.free.clearance_m - 1e-6, name
    assert result.planning_clearance_m == world.free.clearance_m  # the margin does not fit
    crossing = result.waypoints[np.abs(result.waypoints[:, 0] - 34.0) < 0.5]
    np.testing.assert_allclose(crossing[:, 1], 20.0, atol=0.5)


def test_a_gap_narrower_than_the_clearance_is_unreachable() -> None:
    world = world_of(wall_with_gap(4), (5, 3, 10), (65, 37, 10), planner={"max_iterations": 1500})
    with pytest.raises(UnreachableGoalError, match="unreachable.*exact search"):
        _plan(world)


def test_no_path_within_the_budget_is_not_called_unreachable() -> None:
    # A path exists (gap 5), but RRT* alone with a few iterations and no time finds none.
    world = world_of(wall_with_gap(5), (5, 3, 10), (65, 37, 10),
                     planner={"guidance": False, "max_iterations": 10, "time_budget_s": 1e-4})
    with pytest.raises(PlanningBudgetError, match="though one exists.*raise planner") as caught:
        _plan(world)
    assert caught.value.exit_code == 6 != UnreachableGoalError.exit_code


def test_enclosed_goal_is_unreachable() -> None:
    world = world_of(enclosed(), (5, 20, 10), (45, 20, 10))
    with pytest.raises(UnreachableGoalError, match="enclosed"):
        _plan(world)


@pytest.mark.parametrize("start, message", [
    ((5, 20, 1.0), "flyable altitudes"),
    ((200, 20, 10), "outside the map"),
    ((36, 20, 10), "inside an obstacle"),
])
def test_bad_start_is_a_mission_error(start, message) -> None:
    world = world_of(enclosed(), start, (20, 20, 10))
    with pytest.raises(MissionError, match=message):
        _plan(world)


@pytest.mark.parametrize("objective", ["time", "energy"])
def test_objective_is_what_the_candidates_cost_and_the_choice_minimises(objective) -> None:
    world = world_of(blocks(3), START, GOAL, planner={"objective": objective})
    result = _plan(world)
    v = world.mission.vehicle
    model = cost_model(objective, v.max_speed_m_s, v.max_climb_m_s, v.max_descent_m_s)
    assert result.objective == objective == result.to_json_dict()["objective"]
    # Length: the least cost; time and energy: the least by each candidate's finished plan
    # (smoothed and timed: its corners' braking included, which the segment costs leave out).
    if objective == "length":
        assert result.chosen_candidate.cost == min(c.cost for c in result.candidates)
    else:
        finished = [with_candidate(world, result, c.name) for c in result.candidates]
        if objective == "time":
            assert result.timed.duration_s == min(f.timed.duration_s for f in finished)
        else:
            energy = [profile_energy_j(f.timed.points, f.timed.t_s) for f in finished]
            tied = [f for f, e in zip(finished, energy, strict=True) if e <= 1.02 * min(energy)]
            assert result.timed.duration_s == min(f.timed.duration_s for f in tied)
    assert [c.cost for c in result.candidates] == sorted(c.cost for c in result.candidates)
    for c in result.candidates:
        assert c.cost == pytest.approx(model.path_cost(c.path))
        assert c.climb_m == pytest.approx(np.maximum(np.diff(c.path[:, 2]), 0.0).sum())


def test_climbing_over_costs_energy_so_energy_goes_around() -> None:
    # A 24 m block (ceiling 40 m) across the middle: over it is shorter, around it flatter.
    h = np.zeros((60, 90), np.float32)
    h[8:52, 40:50] = 24.0
    plans = {objective: _plan(world_of(h, (5, 30, 6), (85, 30, 6),
                                       planner={"objective": objective}))
             for objective in ("length", "energy")}
    assert plans["length"].chosen_candidate.climb_m > 15.0
    assert plans["energy"].chosen_candidate.climb_m < 1.0
    assert plans["energy"].chosen_candidate.energy_j < plans["length"].chosen_candidate.energy_j


def test_same_seed_same_plan_and_json() -> None:
    world = world_of(blocks(3), START, GOAL)
    a, b = _plan(world, 4), _plan(world, 4)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    np.testing.assert_array_equal(a.timed.t_s, b.timed.t_s)
    for key in ("timings_s",):  # wall-clock differs; everything else must not
        da, db = a.to_json_dict(), b.to_json_dict()
        da.pop(key), db.pop(key)
        da["rrt"]["stats"].pop("time_s"), db["rrt"]["stats"].pop("time_s")
        assert json.dumps(da) == json.dumps(db)
    c = _plan(world, 5)
    assert not np.array_equal(a.rrt.nodes[:50], c.rrt.nodes[:50])
    data = json.loads(json.dumps(a.to_json_dict(), allow_nan=False))
    assert data["seed"] == 4 and data["chosen"] == "route1"
    assert 1 <= len(data["candidates"]) <= world.mission.planner.routes
    assert data["rrt"]["stats"]["iterations"] == world.mission.planner.max_iterations
