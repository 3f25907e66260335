"""Whole flights on virtual time: the flight sequencer and the pymavlink backend against the
stub's autopilot in this process, over an in-memory MAVLink link, on a VirtualTimeLoop.

Every byte goes through the real codec and the real link and stub code; only the sockets and
the wall clock are gone, so a 90 s flight takes a few seconds of CPU and is deterministic.
The same flights over real sockets and processes are the e2e tier (test_fly*.py).

Targets (issue 5): offboard reaches the goal within 1 m with no collision, cross-track at
most 1.0 m and traverse time at most 1.15 x the plan's duration; mission mode reaches the
goal with no collision, within 3 m of the planned path.
"""

from __future__ import annotations

import asyncio
import csv
import json
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS
from helpers.virtual_flight import flown, fly_virtual, position, until_status, world_and_plan

from gcs_planner.errors import FlightError
from gcs_planner.flight import FlyOptions, fly
from gcs_planner.flight.channel import LocalChannel
from gcs_planner.flight.offboard import START_SETTLE_M
from gcs_planner.link.clock import run_virtual
from gcs_planner.mission import load_mission
from gcs_planner.mqtt import Abort, Goto, Pause, Resume
from gcs_planner.plan.world import load_world
from sitl_stub import SitlSettings

FLAVOR = {"env1": "px4", "env2": "ardupilot", "env3": "px4", "env4": "ardupilot"}


@pytest.mark.parametrize("env", ["env1", "env2", "env3", "env4"])
def test_offboard_meets_tracking_targets(env: str) -> None:
    outcome, lines, channel = flown(env, "offboard")
    r = outcome.report
    assert outcome.flavor == FLAVOR[env]
    assert r.reached_goal and r.collisions == 0, lines[-3:]
    assert r.goal_error_m <= 1.0
    assert r.max_cross_track_m <= 1.0, r
    assert r.traverse_time_s <= 1.15 * r.planned_duration_s, r
    assert r.flown_length_m >= 0.95 * r.planned_length_m
    assert r.energy_wh > 0
    assert {"OFFBOARD", "GUIDED"} & set(outcome.samples.mode)
    phases = [s["phase"] for s in channel.statuses]
    for phase in ("connect", "preflight", "fence", "takeoff", "fly", "land", "done"):
        assert phase in phases, phases
    assert channel.telemetry_count > 100 and channel.telemetry["mode"]


@pytest.mark.parametrize("env", ["env1", "env2", "env3", "env4"])
def test_mission_mode_reaches_goal(env: str) -> None:
    outcome, lines, _ = flown(env, "mission")
    r = outcome.report
    assert r.reached_goal and r.collisions == 0, lines[-3:]
    assert r.max_cross_track_m <= 3.0, r
    assert any("mission uploaded and verified" in line for line in lines)
    assert {"AUTO.MISSION", "AUTO"} & set(outcome.samples.mode)


def test_a_flight_on_virtual_time_is_deterministic() -> None:
    """The same plan flown again, here after whatever else this process has flown since the
    session's first flight of it, gives the same samples."""
    world, plan = world_and_plan("env3", "offboard")
    first, _, _ = flown("env3", "offboard")
    second, _, _ = fly_virtual(world, plan)
    assert len(first.samples.t_s) > 1000
    np.testing.assert_array_equal(first.samples.t_s, second.samples.t_s)
    np.testing.assert_array_equal(first.samples.position, second.samples.position)


def test_offboard_brings_a_vehicle_off_the_start_to_it_before_following() -> None:
    """The real PX4 drifted 0.9 m sideways in a take-off climb; here the vehicle stands 1.5 m
    from the start (within link.start_tolerance_m) and climbs there. Offboard holds at the
    path's first point until the vehicle is on it, so the path is followed from its start."""
    world, plan = world_and_plan("env3", "offboard")
    start = np.asarray(world.mission.start, dtype=float)
    outcome, _, _ = fly_virtual(world, plan,
                                sitl=SitlSettings(spawn=(float(start[0]) + 1.5, float(start[1]))))
    report = outcome.report
    assert report.reached_goal and report.collisions == 0
    assert np.linalg.norm(outcome.samples.position[0] - start) <= START_SETTLE_M + 0.05
    assert report.max_cross_track_m < 0.5, report.max_cross_track_m


ROOFS = {"env3": (468.0, 324.0), "env2": (332.0, 156.0)}
"""A flat roof of each map, 53 m up, clear to climb from."""


@pytest.mark.parametrize("env", ["env3", "env2"])  # PX4: AMSL items; ArduPilot: relative ones
def test_a_take_off_from_a_roof_flies_at_the_plans_heights(env: str, tmp_path: Path) -> None:
    """The autopilot counts heights from home, here on a roof; the map from its ground. The
    stub's true track (its --log) keeps to the heights the agent records and planned, not the
    roof's height above them (it flew 53 m too high)."""
    x, y = ROOFS[env]
    mission = load_mission(MISSIONS / f"{env}.yaml")
    roof = float(load_world(mission).height_map.height_at(np.array([[x, y]]))[0])
    assert roof > 10.0
    world = load_world(mission.with_overrides(start=[x, y, roof + 4.0], link={"mode": "mission"}))
    log = tmp_path / "truth.csv"
    outcome, lines, _ = fly_virtual(world, sitl=SitlSettings(log=log, spawn=(x, y)))
    assert outcome.report.reached_goal and outcome.report.collisions == 0
    assert any(f"stands on matter {roof:.1f} m high" in line for line in lines), lines
    truth = np.loadtxt(log, delimiter=",", skiprows=1, usecols=(1, 2, 3))
    recorded = outcome.samples.position
    assert abs(truth[:, 2].max() - recorded[:, 2].max()) < 1.0, (truth[:, 2].max(),
                                                                  recorded[:, 2].max())
    assert recorded[0, 2] >= roof + 3.0  # the traverse starts at the start, 4 m above the roof


def test_pause_holds_then_resume_reaches_the_goal() -> None:
    """A pause brakes along the path (a hold straight ahead of a vehicle on a bend left the
    path: 1.36 m on the real PX4), then holds with a position setpoint where it stopped, about
    one braking distance and the vehicle's lag on (a zero velocity let PX4's velocity loop
    creep 2.7 m between 8 and 12 s; a hold where the pause began would pull it back), and
    stays there."""
    world, plan = world_and_plan("env3", "offboard")
    held: list[np.ndarray] = []
    paused_at: list[tuple[np.ndarray, float]] = []

    async def pause_and_resume(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.3)
        await channel.commands.put(Pause())
        v = channel.telemetry["velocity"]
        paused_at.append((position(channel), float(np.linalg.norm(
            [v["x_m_s"], v["y_m_s"], v["z_m_s"]]))))
        await asyncio.sleep(8.0)  # virtual seconds in hold
        held.append(position(channel))
        await asyncio.sleep(4.0)
        held.append(position(channel))
        await channel.commands.put(Resume())

    outcome, _, channel = fly_virtual(world, plan, during=pause_and_resume)
    assert outcome.report.reached_goal and outcome.report.collisions == 0
    assert np.linalg.norm(held[1] - held[0]) < 0.5, held  # it held still
    assert [(a["command"], a["accepted"]) for a in channel.acks] == [("pause", True),
                                                                     ("resume", True)]
    phases = [s["phase"] for s in channel.statuses]
    assert "paused" in phases and phases.index("paused") < len(phases) - 1 - phases[::-1].index(
        "fly")  # paused, then flying again
    start, speed = paused_at[0]
    braking_m = speed**2 / (2 * world.mission.vehicle.max_accel_m_s2)
    lag_m = 0.5 * speed  # the autopilot's velocity lag, and the pause's own latency
    assert speed > 3.0 and braking_m - 1.0 < np.linalg.norm(held[0] - start) < \
        braking_m + lag_m, (speed, braking_m, held[0] - start)
    assert outcome.report.max_cross_track_m < 0.5  # on the path while it stopped
    assert outcome.report.traverse_time_s > plan.timed.duration_s + 10.0


@pytest.mark.parametrize("mode", ["offboard", "mission"])
def test_abort_returns_to_launch_and_lands(mode: str) -> None:
    world, plan = world_and_plan("env3", mode)

    async def abort(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.2)
        await channel.commands.put(Abort())

    outcome, lines, channel = fly_virtual(world, plan, during=abort)
    assert outcome.aborted and not outcome.report.reached_goal
    assert any("abort" in line for line in lines)
    assert "abort" in [s["phase"] for s in channel.statuses]
    last = outcome.samples.position[-1]
    assert np.linalg.norm(last[:2] - [550.0, 10.0]) < 3.0 and last[2] < 1.0


def test_goto_replans_and_arrives_at_the_new_goal() -> None:
    world, plan = world_and_plan("env3", "offboard")
    new_goal = (300.0, 60.0, 30.0)

    async def goto(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.1)
        await channel.commands.put(Goto(new_goal))

    outcome, lines, channel = fly_virtual(world, plan, during=goto)
    [ack] = channel.acks
    assert ack["accepted"] and "in motion" in ack["detail"], ack
    assert len(channel.plans) == 2 and np.allclose(channel.plans[-1]["waypoints"][-1], new_goal)
    assert outcome.report.reached_goal and outcome.report.collisions == 0
    # Each plan judged against itself, the flight as their sum (not all against the last).
    report = outcome.report
    first, second = report.segments
    assert first["interrupted"] and not first["reached_goal"] and second["reached_goal"]
    assert np.allclose(second["goal"], new_goal)
    for key in ("traverse_time_s", "flown_length_m", "planned_length_m"):
        assert abs(first[key] + second[key] - getattr(report, key)) < 1e-3
    assert abs(report.max_cross_track_m
               - max(first["max_cross_track_m"], second["max_cross_track_m"])) < 1e-3
    assert report.max_cross_track_m < 1.0  # every sample near its own plan: no braking
    assert second["reason"] == "goto" and second["latency_s"] is not None
    assert report.flown_length_m < 1.2 * report.planned_length_m
    cross = outcome.samples.cross_track_m  # flight.csv's column: against each sample's own plan
    assert abs(cross[:second["first_sample"]].max() - first["max_cross_track_m"]) < 1e-3


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_mode_goto_uploads_the_new_route_in_flight(flavor: str) -> None:
    world, plan = world_and_plan("env3", "mission")
    world = load_world(world.mission.with_overrides(link={"mode": "mission", "flavor": flavor}))
    new_goal = (300.0, 60.0, 30.0)

    async def goto(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.3)
        await channel.commands.put(Goto(new_goal))

    outcome, _, channel = fly_virtual(world, plan, during=goto)
    [ack] = channel.acks
    assert ack["accepted"] and "mission uploaded in flight" in ack["detail"], ack
    report = outcome.report
    assert report.reached_goal and report.collisions == 0
    assert [s["reason"] for s in report.segments] == ["start", "goto"]
    assert np.linalg.norm(outcome.samples.position[-1][:2] - new_goal[:2]) < 3.0


def test_goto_outside_the_map_or_into_matter_is_refused_and_the_flight_flies_on() -> None:
    world, plan = world_and_plan("env3", "offboard")
    tallest = np.unravel_index(np.argmax(world.height_map.heights), world.height_map.heights.shape)
    in_matter = ((tallest[1] + 0.5) * world.height_map.resolution_m,
                 (tallest[0] + 0.5) * world.height_map.resolution_m, 1.0)

    async def goto(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.1)
        for goal in ((1e9, 60.0, 30.0), (300.0, -5.0, 30.0), (300.0, 60.0, 1e6), in_matter):
            await channel.commands.put(Goto(goal))

    outcome, lines, channel = fly_virtual(world, plan, during=goto)
    refused = [a["detail"] for a in channel.acks if a["command"] == "goto" and not a["accepted"]]
    assert len(set(refused)) == 4 and len(channel.acks) == 4, channel.acks
    assert not any("replanning" in line for line in lines) and len(channel.plans) == 1
    assert outcome.report.reached_goal and outcome.report.collisions == 0


def test_vehicle_far_from_the_start_is_not_flown() -> None:
    world, plan = world_and_plan("env3", "offboard")
    with pytest.raises(FlightError, match="100.0 m from the mission's start"):
        fly_virtual(world, plan, sitl=SitlSettings(spawn=(450, 10)))


def test_start_vehicle_plans_from_where_the_vehicle_boots(tmp_path: Path) -> None:
    text = (MISSIONS / "env3.yaml").read_text()
    path = tmp_path / "from_vehicle.yaml"
    path.write_text(text.replace("image: env3.png", f"image: {MISSIONS / 'env3.png'}")
                    .replace("start: [550, 10, 5]", "start: vehicle"))
    world = load_world(load_mission(path))
    outcome, lines, _ = fly_virtual(world, None, sitl=SitlSettings(spawn=(540, 12)))
    assert outcome.report.reached_goal, lines[-3:]
    first = outcome.samples.position[0]
    assert np.linalg.norm(first[:2] - [540.0, 12.0]) < 2.0
    assert np.linalg.norm(outcome.plan.waypoints[0][:2] - [540.0, 12.0]) < 1.0


def test_report_files_agree_with_the_flight(tmp_path: Path) -> None:
    """report.json is computed from the samples written to flight.csv (no separate
    bookkeeping); flight.png is drawn."""
    world, plan = world_and_plan("env3", "offboard")
    outcome, _, _ = fly_virtual(world, plan, report_dir=tmp_path)
    r = json.loads((tmp_path / "report.json").read_text())
    assert r["reached_goal"] and r["samples"] == len(outcome.samples.t_s)
    assert r["objective"] == plan.objective == "length"
    rows = list(csv.DictReader((tmp_path / "flight.csv").open()))
    xyz = np.array([[float(row[k]) for k in "xyz"] for row in rows])
    near = np.flatnonzero(np.linalg.norm(xyz - [5.0, 250.0, 5.0], axis=1) <= 1.0)
    assert len(near), "flight.csv never comes within 1 m of the goal"
    t = np.array([float(row["t_s"]) for row in rows])
    assert abs((t[near[0]] - t[0]) - r["traverse_time_s"]) < 0.05
    cross = np.array([float(row["cross_track_m"]) for row in rows])[: near[0] + 1]
    assert abs(cross.max() - r["max_cross_track_m"]) < 0.01
    # The ground station's clock: on the virtual loop at speedup 1 it runs with the vehicle's.
    unix = np.array([float(row["time_unix_s"]) for row in rows])
    assert abs(unix[0] - time.time()) < 3600 and np.all(np.diff(unix) >= 0)
    np.testing.assert_allclose(unix - unix[0], t - t[0], atol=0.05)
    assert (tmp_path / "flight.png").stat().st_size > 10_000


@pytest.mark.parametrize("mode", ["offboard", "mission"])
def test_cancelled_flight_leaves_the_vehicle_safe_and_writes_its_report(
        tmp_path: Path, mode: str) -> None:
    """What SIGINT/SIGTERM/SIGHUP do in the CLI: offboard brakes along the verified path and
    lands there, its column below clear (issue 19); a mission flies on to its own landing (we
    stop watching); the report of what was flown is written either way."""
    world, plan = world_and_plan("env3", mode)
    lines: list[str] = []
    channel = LocalChannel()
    where: list[np.ndarray] = []

    async def main() -> None:
        flight = asyncio.create_task(fly(world, FlyOptions(plan=plan, in_process=True,
                                                           report_dir=tmp_path),
                                         lines.append, channel=channel))
        await until_status(channel, "fly", 0.3)
        where.append(position(channel))
        flight.cancel()
        with pytest.raises(asyncio.CancelledError):
            await flight

    run_virtual(main)
    report = json.loads((tmp_path / "report.json").read_text())
    assert not report["reached_goal"] and report["collisions"] == 0
    assert "interrupted" in [s["phase"] for s in channel.statuses]
    assert report["time_ratio"] is None  # a flight cut short took no comparable time
    assert report["flight"]["ending"] == "interrupted"
    assert {"mission", "mode", "autopilot", "flavor", "backend", "started_utc",
            "tool_version"} <= set(
        report["flight"])
    rows = np.loadtxt(tmp_path / "flight.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3))
    if mode == "offboard":
        assert any("the column below is clear: landing here" in line for line in lines)
        assert np.linalg.norm(rows[-1, :2] - where[0][:2]) < 15.0  # braking, then down
        stop = rows[-1]  # the landing column aside, nothing within the clearance less 0.5 m
        landing = (np.linalg.norm(rows[:, :2] - stop[:2], axis=1) < 1.5) & (
            rows[:, 2] < rows[:, 2].max() - 1.0)
        start_column = np.linalg.norm(rows[:, :2] - rows[0, :2], axis=1) < 1.5
        flown = rows[~landing & ~start_column]
        clearance = world.mission.vehicle.clearance_m
        assert world.height_map.distance(flown, max_distance_m=20.0).min() >= clearance - 0.5
        assert rows[-1, 2] < 1.0 or rows[-1, 2] < rows[:, 2].max() - 5.0
    else:
        assert any("the mission's last item lands it" in line for line in lines)


def test_mission_mode_pause_holds_once_the_straight_stop_is_clear_and_resume_flies_on() -> None:
    """In mission mode the autopilot's own hold brakes straight ahead: it is commanded only once
    that stop stays clear of matter (issue 19); it holds still; resume flies the mission on."""
    world, plan = world_and_plan("env3", "mission")
    held: list[np.ndarray] = []

    async def pause_and_resume(channel: LocalChannel) -> None:
        await until_status(channel, "fly", 0.3)
        await channel.commands.put(Pause())
        await until_status(channel, "paused")
        await asyncio.sleep(8.0)  # virtual seconds: braking, then the hold
        held.append(position(channel))
        await asyncio.sleep(4.0)
        held.append(position(channel))
        await channel.commands.put(Resume())

    outcome, _, channel = fly_virtual(world, plan, during=pause_and_resume)
    assert outcome.report.reached_goal and outcome.report.collisions == 0
    assert np.linalg.norm(held[1] - held[0]) < 0.5, held
    assert [(a["command"], a["accepted"]) for a in channel.acks] == [("pause", True),
                                                                     ("resume", True)]
    track = outcome.samples.position
    legs = np.array([plan.waypoints[0][:2], plan.waypoints[-1][:2]])
    away = np.min(np.linalg.norm(track[:, None, :2] - legs[None], axis=2), axis=1) > 2.0
    assert world.height_map.distance(track[away], max_distance_m=20.0).min() >= \
        world.mission.vehicle.clearance_m - 0.5
