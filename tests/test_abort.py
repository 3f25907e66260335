"""An abort never takes the vehicle into matter (issue 19): it stops on the verified path (in
mission mode: holds once the autopilot's straight stop is clear), plans a verified return to
the start, flies it and lands in the take-off's column. Each track is judged against the map by
HeightMap.distance, not by the planner's own checks: no sample within the clearance less
0.5 m, the take-off and landing columns aside. On virtual time; the full sweep (10 points, every
env, mode and flavor) is bench/abort_bench.py."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from helpers.aborts import COLUMN_RADIUS_M, JUDGE_SLACK_M, closest_approach_m, fly_and_abort
from helpers.plan_maps import world_of

from gcs_planner.plan.world import lifted_clear


def check_abort(env: str, mode: str, flavor: str, progress: float) -> float:
    world, plan, outcome, lines, channel = fly_and_abort(env, mode, flavor, progress)
    start = np.asarray(plan.waypoints[0])
    assert outcome.aborted and not outcome.report.reached_goal, lines[-5:]
    assert outcome.report.time_ratio is None
    assert channel.acks[0]["command"] == "abort" and channel.acks[0]["accepted"]
    assert outcome.report.collisions == 0, lines[-5:]
    closest = closest_approach_m(world, outcome.samples.position, start)
    assert closest >= world.mission.vehicle.clearance_m - JUDGE_SLACK_M, (closest, lines[-8:])
    last = outcome.samples.position[-1]
    assert last[2] < 1.0, last
    if any("the mission is landing already" in line for line in lines):  # it lands at the goal
        assert np.linalg.norm(last[:2] - plan.waypoints[-1][:2]) < COLUMN_RADIUS_M, last
        return closest
    assert np.linalg.norm(last[:2] - start[:2]) < COLUMN_RADIUS_M, last
    segments = outcome.report.segments
    if segments:  # a return along a verified path, reaching its own goal: the start
        assert segments[-1]["purpose"] == "return" and segments[-1]["reached_goal"], segments
    else:  # aborted over the start already: landed there
        assert any("back over the start: landing" in line for line in lines), lines[-5:]
    flight, landing = outcome.report.flight, outcome.report.landing
    assert flight is not None and (flight["ending"], flight["mode"], flight["flavor"]) == (
        "abort", mode, flavor)
    assert landing is not None and landing["drift_m"] < 1.0, landing
    return closest


@pytest.mark.parametrize(("mode", "progress"), [("offboard", 0.6), ("mission", 0.3)])
def test_abort_over_env2s_ridge_returns_clear_of_it(mode: str, progress: float) -> None:
    """The reported case: the autopilot's own return flew through env2's ridge."""
    check_abort("env2", mode, "ardupilot", progress)


@pytest.mark.e2e
@pytest.mark.parametrize("env", ["env1", "env2", "env3", "env4"])
@pytest.mark.parametrize("mode", ["offboard", "mission"])
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_aborts_along_every_env_keep_the_clearance(env: str, mode: str, flavor: str) -> None:
    seeded = np.random.default_rng(zlib.crc32(f"{env} {mode} {flavor}".encode()))
    for progress in seeded.uniform(0.05, 0.95, 1):  # bench/abort_bench.py: --points N
        check_abort(env, mode, flavor, float(progress))


def test_a_hold_a_hair_inside_the_clearance_is_lifted_clear_before_the_return_is_planned() -> None:
    heights = np.zeros((30, 30), np.float32)
    heights[10:20, 10:20] = 10.0  # a 10 m block; clearance 2 m: free from 12 m up over it
    world = world_of(heights, (2, 2, 5), (27, 27, 5))
    free_point = np.array([3.0, 3.0, 5.0])
    assert lifted_clear(world, free_point) is free_point or np.array_equal(
        lifted_clear(world, free_point), free_point)
    lifted = lifted_clear(world, np.array([15.0, 15.0, 11.6]))
    assert lifted is not None and lifted[:2].tolist() == [15.0, 15.0]
    assert 12.0 < lifted[2] <= 12.1 and world.free.points_free(lifted[None])[0]
    assert lifted_clear(world, np.array([15.0, 15.0, 10.5])) is None  # more than 1 m inside
