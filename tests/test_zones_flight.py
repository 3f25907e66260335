"""Zones pushed in flight, replanned from motion (issue 21), on virtual time: the flight
sequencer and the pymavlink backend against the stub's autopilot in this process (see
tests/test_flight_virtual.py). Judged from the recorded track, independently of the planner:
no sample within the clearance of a zone's own shape, no stop at the hand-over."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.virtual_flight import fly_virtual, until_status, world_and_plan

from gcs_planner.flight.channel import LocalChannel
from gcs_planner.mission.zones import ZoneSettings
from gcs_planner.mqtt import ClearZone, Zone
from gcs_planner.plan.world import place_zone, zone_distance


def _zone_ahead(plan, fraction: float, radius: float = 15.0, zone_id: str = "crane-3") -> Zone:
    x, y, _ = plan.waypoints[int(fraction * (len(plan.waypoints) - 1))]
    return Zone(ZoneSettings(id=zone_id, circle={"center": [x, y], "radius_m": radius}))


def _speed(channel: LocalChannel) -> float:
    v = channel.telemetry["velocity"]
    return float(np.linalg.norm([v["x_m_s"], v["y_m_s"], v["z_m_s"]]))


@pytest.mark.parametrize("env, mode", [("env1", "offboard"), ("env3", "offboard"),
                                       ("env3", "mission"), ("env2", "mission")])
def test_a_zone_across_the_path_is_flown_around_without_stopping(env: str, mode: str) -> None:
    world, plan = world_and_plan(env, mode)
    command = _zone_ahead(plan, 0.6)
    speeds: list[float] = []

    async def drop_zone(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.3)
        speeds.append(_speed(channel))
        await channel.commands.put(command)

    outcome, lines, channel = fly_virtual(world, plan, during=drop_zone)
    ack = channel.acks[-1]
    assert ack["command"] == "zone" and ack["accepted"], channel.acks
    assert "crosses the path" in ack["detail"] and "in motion" in ack["detail"], ack
    assert ("mission uploaded in flight" in ack["detail"]) == (mode == "mission"), ack
    report = outcome.report
    assert report.reached_goal and report.collisions == 0
    zone = place_zone(world, command.settings)
    flown = outcome.samples.position[:report.traverse_samples]
    assert zone_distance(world, zone, flown).min() >= world.free.clearance_m
    first, second = report.segments
    assert second["reason"] == "zone crane-3" and second["latency_s"] < 1.0
    # No stop at the hand-over: the speed around it stays above half the plans' there (the
    # speed before, or the new plan's own where its way round turns soon after).
    t = outcome.samples.t_s
    at = second["first_sample"]
    around = (t >= t[at] - 2.0) & (t <= t[at] + 5.0)
    speed = np.linalg.norm(outcome.samples.velocity[around], axis=1)
    timed = channel.plans[-1]["timed"]
    planned = np.asarray(timed["speed_m_s"])[np.asarray(timed["t_s"]) <= 5.0].min()
    if mode == "mission" and world.mission.link.flavor == "ardupilot":
        # Copter re-initialises its waypoint controller on an upload (the real one slowed
        # 8.06 -> 2.54 m/s on env2, the stub so too): slower, never stopped.
        assert 1.0 < speed.min() < 0.5 * speeds[0], (speed.min(), speeds)
    else:
        assert speed.min() > 0.5 * min(speeds[0], planned), (speed.min(), speeds, planned)
    assert len(channel.plans) == 2 and channel.plans[-1]["zones"][0]["id"] == "crane-3"


def test_a_zone_clear_of_the_path_changes_nothing_and_one_over_the_goal_is_refused() -> None:
    world, plan = world_and_plan("env3", "offboard")
    goal = plan.waypoints[-1]

    async def zones(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.2)
        await channel.commands.put(Zone(ZoneSettings(id="far", circle={"center": [5.0, 440.0],
                                                                      "radius_m": 3.0})))
        await channel.commands.put(Zone(ZoneSettings(id="goal", circle={
            "center": [goal[0], goal[1]], "radius_m": 5.0})))
        await channel.commands.put(ClearZone("nope"))
        await channel.commands.put(ClearZone("far"))

    outcome, _, channel = fly_virtual(world, plan, during=zones)
    acks = [(a["command"], a["accepted"], a["detail"]) for a in channel.acks]
    assert acks[0][:2] == ("zone", True) and "no change" in acks[0][2]
    assert acks[1][:2] == ("zone", False) and "holds the goal" in acks[1][2]
    assert acks[2][:2] == ("clear_zone", False) and "no zone 'nope'" in acks[2][2]
    assert acks[3][:2] == ("clear_zone", True)
    assert outcome.report.reached_goal and len(outcome.report.segments) == 0
