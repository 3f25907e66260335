"""Replanning's route (plan.replan.replan_path) against the full pipeline's: the same choice of
clearance as the first plan (the bare clearance where the smoothing margin closes the short
way), a head taken as it is, and the hand-over check of the flight (slowing_to)."""

from __future__ import annotations

import numpy as np
from helpers.plan_maps import WALL_M, world_of

from gcs_planner.core.controller import PathFollower
from gcs_planner.core.geometry import arc_length
from gcs_planner.flight.replanning import slowing_to
from gcs_planner.plan.pipeline import plan_path
from gcs_planner.plan.replan import head_of, replan_path
from gcs_planner.plan.world import follower_settings

START, GOAL = np.array([5.0, 20.0, 10.0]), np.array([65.0, 20.0, 10.0])
SETTINGS = follower_settings(world_of(np.zeros((10, 10), np.float32), START, GOAL).mission)


def _narrow_gap_and_a_detour() -> np.ndarray:
    """A full-height wall with a gap of 5 cells on the straight way (open at 2 m clearance,
    closed with the 0.5 m smoothing margin) and a wide one 20 m to the north (image rows:
    row 0 is the north edge, y = 59 m)."""
    h = np.zeros((60, 70), np.float32)
    h[:, 33:36] = WALL_M
    h[37:42, 33:36] = 0.0  # y = 18-22 m
    h[6:20, 33:36] = 0.0   # y = 40-53 m
    return h


def test_a_replan_takes_the_narrow_way_as_the_first_plan_does() -> None:
    world = world_of(_narrow_gap_and_a_detour(), START, GOAL)
    fresh = plan_path(world, START, GOAL)
    replanned = replan_path(world, GOAL, START[None])
    assert world.free.path_free(replanned.waypoints)
    assert replanned.length_m <= 1.02 * fresh.length_m
    crossing = replanned.waypoints[np.argmin(np.abs(replanned.waypoints[:, 0] - 34.5))]
    assert abs(crossing[1] - 20.0) < 3.0  # through the gap, not round by the north


def test_a_head_is_kept_and_the_plan_timed_from_its_speed() -> None:
    world = world_of(_narrow_gap_and_a_detour(), START, GOAL)
    old = np.array([START, [20.0, 20.0, 10.0], [30.0, 20.0, 10.0]])
    head = head_of(old, 2.0, 10.0)
    plan = replan_path(world, GOAL, head, start_speed_m_s=4.0)
    np.testing.assert_allclose(plan.waypoints[0], head[0], atol=0.3)
    assert plan.timed.speed_m_s[0] >= 3.5


def test_a_new_plan_may_begin_as_slow_as_the_old_one_brakes_to() -> None:
    points = np.array([[0.0, 0.0, 10.0], [100.0, 0.0, 10.0]])
    s = arc_length(points)
    steady = PathFollower(points, np.interp(s, [0, 100], [6.0, 6.0]), SETTINGS)
    assert slowing_to(steady, 6.0) == 6.0
    # The old plan braking to 2 m/s from 2 m ahead (a corner).
    dense = np.linspace(0.0, 100.0, 201)
    line = np.column_stack([dense, np.zeros_like(dense), np.full_like(dense, 10.0)])
    speeds = np.where((dense > 2.0) & (dense < 5.0), 2.0, 6.0)
    braking = PathFollower(line, speeds, SETTINGS)
    assert slowing_to(braking, 6.0) == 2.0
    assert slowing_to(braking, 3.0) == 1.0  # the vehicle at half the plan's speed: half of it
