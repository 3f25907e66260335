"""Exports round-trip: the .plan and .waypoints files hold exactly the items `fly --mode
mission` uploads (parsed back: through JSON, and through pymavlink's mavwp for WPL); geo
through pymap3d both ways."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers.plan_maps import blocks, world_of
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.geo import global_to_map, map_to_global
from gcs_planner.link import ARDUPILOT, PX4, MissionItem
from gcs_planner.mission.model import HomeSettings
from gcs_planner.plan.export import write_plan_json, write_qgc_plan, write_wpl
from gcs_planner.plan.mission_items import mission_items, planned_home
from gcs_planner.plan.pipeline import plan_path

HOMES = [HomeSettings(), HomeSettings(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0),
         HomeSettings(lat_deg=-35.363261, lon_deg=149.16523, alt_m=584.0)]
# Frames as QGroundControl and MAVProxy write files: no _INT variant (floats in the file).
AS_WRITTEN = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
              mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
              mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL,
              mavlink.MAV_FRAME_MISSION: mavlink.MAV_FRAME_MISSION}


@pytest.fixture(scope="module")
def planned():
    # Five legs around buildings, climbing: several speed changes.
    world = world_of(blocks(7), (3, 45, 8), (136, 80, 12))
    return world, plan_path(world, np.array([3, 45, 8.0]), np.array([136, 80, 12.0]), seed=1)


@pytest.fixture(scope="module")
def result(planned):
    return planned[1]


def uploaded(planned, home: HomeSettings, flavor: str) -> list[MissionItem]:
    """What `fly --mode mission` uploads for this plan: the builder call the flight makes."""
    world, plan = planned
    v = world.mission.vehicle
    return mission_items(plan.mission_waypoints, plan.timed, home, flavor,
                         max_climb_m_s=v.max_climb_m_s, max_descent_m_s=v.max_descent_m_s)


def same_param(written: float | None, sent: float) -> bool:
    """A param as a file holds it (null or NaN for NaN) against the uploaded one, exactly."""
    if math.isnan(sent):
        return written is None or math.isnan(written)
    return written == sent


@pytest.mark.parametrize("home", HOMES, ids=["espe", "zurich", "canberra"])
def test_geo_round_trip_and_scale(home) -> None:
    points = np.array([[0, 0, 0], [700, 450, 60], [-3000, 4000, 5], [10, -20, 118]], float)
    lat, lon, alt = map_to_global(points, home)
    assert lat[0] == pytest.approx(home.lat_deg, abs=1e-12)
    assert lon[0] == pytest.approx(home.lon_deg, abs=1e-12)
    np.testing.assert_array_equal(alt, points[:, 2])
    np.testing.assert_allclose(global_to_map(lat, lon, alt, home), points, atol=1e-6)
    # 450 m north is 450 / 111_1xx m per degree of latitude: a sanity check on the axis order.
    assert (lat[1] - lat[0]) * 111_000 == pytest.approx(450, rel=0.01)
    east_scale = 111_320 * math.cos(math.radians(home.lat_deg))
    assert (lon[1] - lon[0]) * east_scale == pytest.approx(700, rel=0.01)


@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT])
@pytest.mark.parametrize("home", HOMES[:2], ids=["espe", "zurich"])
def test_wpl_holds_home_then_exactly_the_uploaded_items(tmp_path, planned, home, flavor) -> None:
    items = uploaded(planned, home, flavor)
    plan = planned[1]
    home_item = planned_home(plan.mission_waypoints[0], home)
    path = write_wpl(tmp_path / "plan.waypoints", items, home_item, flavor)
    assert path.read_text().startswith("QGC WPL 110\n")
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(path))
    # Line 0 is home; on ArduPilot that is the seq-0 placeholder fly uploads.
    expected = items if flavor == ARDUPILOT else [home_item, *items]
    assert (items[0] == home_item) == (flavor == ARDUPILOT)
    assert count == len(expected)
    line0 = loader.wp(0)
    assert (line0.command, line0.frame) == (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL)
    assert line0.z == home.alt_m
    lat, lon, _ = map_to_global(plan.mission_waypoints[0], home)
    assert abs(line0.x - lat) < 1e-7 and abs(line0.y - lon) < 1e-7
    for seq, item in enumerate(expected):
        w = loader.wp(seq)
        assert (w.seq, w.command, w.frame, w.current, w.autocontinue) == (
            seq, item.command, AS_WRITTEN[item.frame], item.current, item.autocontinue)
        assert all(map(same_param, (w.param1, w.param2, w.param3, w.param4),
                       (item.param1, item.param2, item.param3, item.param4))), (w, item)
        assert (round(w.x * 1e7), round(w.y * 1e7), w.z) == (item.x, item.y, item.z)
    # The mission fly flies: takeoff, speed changes, one waypoint per leg, land at the goal.
    commands = [loader.wp(i).command for i in range(1, count)]
    assert commands[0] == mavlink.MAV_CMD_NAV_TAKEOFF and commands[-1] == mavlink.MAV_CMD_NAV_LAND
    assert mavlink.MAV_CMD_DO_CHANGE_SPEED in commands
    assert commands.count(mavlink.MAV_CMD_NAV_WAYPOINT) == len(plan.mission_waypoints) - 1
    nav = [loader.wp(i) for i in range(1, count)
           if loader.wp(i).command in (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT)]
    # PX4's altitudes are above sea level (home's + z), ArduPilot's above home.
    above_home = np.array([w.z for w in nav]) - (home.alt_m if flavor == PX4 else 0.0)
    back = global_to_map(np.array([w.x for w in nav]), np.array([w.y for w in nav]), above_home,
                         home)
    np.testing.assert_allclose(back, plan.mission_waypoints, atol=0.01)


@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT])
def test_qgc_plan_holds_exactly_the_uploaded_items_after_home(tmp_path, planned, flavor) -> None:
    home = HOMES[1]
    items = uploaded(planned, home, flavor)
    home_item = planned_home(planned[1].mission_waypoints[0], home)
    path = write_qgc_plan(tmp_path / "plan.plan", items, home_item, flavor, cruise_speed_m_s=6.0)
    plan = json.loads(path.read_text())
    assert plan["fileType"] == "Plan" and plan["mission"]["version"] == 2
    assert plan["mission"]["firmwareType"] == {PX4: 12, ARDUPILOT: 3}[flavor]
    assert plan["mission"]["cruiseSpeed"] == 6.0
    assert plan["geoFence"]["polygons"] == [] and plan["rallyPoints"]["points"] == []
    assert plan["mission"]["plannedHomePosition"] == [home_item.lat_deg, home_item.lon_deg,
                                                      home.alt_m]
    # Home is never an item: ArduPilot's seq-0 placeholder stays out, doJumpId counts from 1.
    expected = items[1:] if flavor == ARDUPILOT else items
    written = plan["mission"]["items"]
    assert [i["doJumpId"] for i in written] == list(range(1, len(expected) + 1))
    for entry, item in zip(written, expected, strict=True):
        assert entry["type"] == "SimpleItem" and entry["autoContinue"] is True
        assert (entry["command"], entry["frame"]) == (item.command, AS_WRITTEN[item.frame])
        params = entry["params"]
        assert all(map(same_param, params[:4],
                       (item.param1, item.param2, item.param3, item.param4))), (entry, item)
        assert (round(params[4] * 1e7), round(params[5] * 1e7), params[6]) == (
            item.x, item.y, item.z)
        if item.frame == mavlink.MAV_FRAME_MISSION:  # no position: no altitude fields
            assert "Altitude" not in entry
        else:
            # QGroundControl's AltitudeMode: 1 relative to home (ArduPilot), 2 above sea level (PX4)
            assert (entry["Altitude"], entry["AltitudeMode"]) == (item.z, {PX4: 2,
                                                                           ARDUPILOT: 1}[flavor])
    commands = [i["command"] for i in written]
    assert commands[0] == mavlink.MAV_CMD_NAV_TAKEOFF and commands[-1] == mavlink.MAV_CMD_NAV_LAND
    assert mavlink.MAV_CMD_DO_CHANGE_SPEED in commands
    assert "NaN" not in path.read_text()


def test_plan_json_has_the_documented_keys(tmp_path, result) -> None:
    home = HOMES[0]
    data = json.loads(write_plan_json(tmp_path / "out" / "plan.json", result, home).read_text())
    for key in ("waypoints", "mission_waypoints", "mission_waypoints_global", "length_m",
                "min_clearance_m", "duration_s", "candidates", "chosen", "rrt", "timings_s",
                "seed", "home", "timed"):
        assert key in data, key
    np.testing.assert_allclose(data["waypoints"], result.waypoints, atol=5e-4)
    assert data["length_m"] == pytest.approx(result.length_m, abs=1e-3)
    assert {c["name"]: c["length_m"] for c in data["candidates"]} == pytest.approx(
        {c.name: c.length_m for c in result.candidates}, abs=1e-3)
    assert data["rrt"]["length_m"] == pytest.approx(result.rrt.length_m, abs=1e-3)
    assert {"iterations", "nodes", "first_solution_iteration", "time_s"} <= set(
        data["rrt"]["stats"])
    lat, lon, _ = map_to_global(result.mission_waypoints, home)
    glob = np.array(data["mission_waypoints_global"])
    assert np.abs(glob[:, 0] - lat).max() < 1e-7 and np.abs(glob[:, 1] - lon).max() < 1e-7


def test_unwritable_path_is_a_one_line_error(tmp_path, planned) -> None:
    from gcs_planner.errors import GcsPlannerError

    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(GcsPlannerError, match="cannot write"):
        write_wpl(blocker / "plan.waypoints", uploaded(planned, HOMES[0], PX4),
                  planned_home(planned[1].mission_waypoints[0], HOMES[0]), PX4)
