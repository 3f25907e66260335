"""Exports round-trip: WPL through pymavlink's mavwp, .plan through JSON, geo through
pymap3d both ways; coordinates within 1e-7 deg of the plan's mission waypoints."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from plan_maps import blocks, world_of
from pymavlink import mavwp

from gcs_planner.export import (
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    write_plan_json,
    write_qgc_plan,
    write_wpl,
)
from gcs_planner.geo import global_to_map, map_to_global
from gcs_planner.mission.model import HomeSettings
from gcs_planner.planning import plan_path

HOMES = [HomeSettings(), HomeSettings(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0),
         HomeSettings(lat_deg=-35.363261, lon_deg=149.16523, alt_m=584.0)]


@pytest.fixture(scope="module")
def result():
    world = world_of(blocks(21), (3, 45, 8), (136, 45, 30))
    return plan_path(world, np.array([3, 45, 8.0]), np.array([136, 45, 30.0]), seed=1)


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


@pytest.mark.parametrize("home", HOMES[:2], ids=["espe", "zurich"])
def test_wpl_round_trips_through_mavwp(tmp_path, result, home) -> None:
    path = write_wpl(tmp_path / "plan.waypoints", result, home)
    assert path.read_text().startswith("QGC WPL 110\n")
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(path))
    points = result.mission_waypoints
    assert count == len(points) + 1  # home, takeoff at the start, then the waypoints after it
    lat, lon, alt = map_to_global(points, home)
    home_item = loader.wp(0)
    assert home_item.command == MAV_CMD_NAV_WAYPOINT and home_item.frame == 0
    assert home_item.z == pytest.approx(home.alt_m)
    assert abs(home_item.x - lat[0]) < 1e-7 and abs(home_item.y - lon[0]) < 1e-7
    commands = [loader.wp(i).command for i in range(1, count)]
    assert commands == [MAV_CMD_NAV_TAKEOFF] + [MAV_CMD_NAV_WAYPOINT] * (len(points) - 1)
    for i in range(1, count):
        item, k = loader.wp(i), i - 1
        assert item.seq == i and item.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert abs(item.x - lat[k]) < 1e-7 and abs(item.y - lon[k]) < 1e-7
        assert item.z == pytest.approx(alt[k], abs=1e-5)
    back = global_to_map(np.array([loader.wp(i).x for i in range(1, count)]),
                         np.array([loader.wp(i).y for i in range(1, count)]),
                         np.array([loader.wp(i).z for i in range(1, count)]), home)
    np.testing.assert_allclose(back, points, atol=0.01)


def test_qgc_plan_round_trips_through_json(tmp_path, result) -> None:
    home = HOMES[1]
    path = write_qgc_plan(tmp_path / "plan.plan", result, home, firmware="ardupilot",
                          cruise_speed_m_s=6.0)
    plan = json.loads(path.read_text())
    assert plan["fileType"] == "Plan" and plan["mission"]["version"] == 2
    assert plan["mission"]["firmwareType"] == 3 and plan["mission"]["cruiseSpeed"] == 6.0
    assert plan["geoFence"]["polygons"] == [] and plan["rallyPoints"]["points"] == []
    items = plan["mission"]["items"]
    points = result.mission_waypoints
    assert len(items) == len(points)
    assert [i["command"] for i in items] == [22] + [16] * (len(points) - 1)
    assert [i["doJumpId"] for i in items] == list(range(1, len(points) + 1))
    params = np.array([i["params"][4:7] for i in items], dtype=float)
    lat, lon, alt = map_to_global(points, home)
    assert np.abs(params[:, 0] - lat).max() < 1e-7 and np.abs(params[:, 1] - lon).max() < 1e-7
    np.testing.assert_allclose(params[:, 2], alt)
    assert all(i["params"][3] is None and i["frame"] == 3 for i in items)
    np.testing.assert_allclose(global_to_map(params[:, 0], params[:, 1], params[:, 2], home),
                               points, atol=1e-6)
    planned = plan["mission"]["plannedHomePosition"]
    assert planned[2] == home.alt_m and abs(planned[0] - lat[0]) < 1e-7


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
    assert {"iterations", "nodes", "first_solution_iteration", "time_s"} <= set(data["rrt"]["stats"])
    lat, lon, _ = map_to_global(result.mission_waypoints, home)
    glob = np.array(data["mission_waypoints_global"])
    assert np.abs(glob[:, 0] - lat).max() < 1e-7 and np.abs(glob[:, 1] - lon).max() < 1e-7


def test_unwritable_path_is_a_one_line_error(tmp_path, result) -> None:
    from gcs_planner.errors import GcsPlannerError

    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(GcsPlannerError, match="cannot write"):
        write_wpl(blocker / "plan.waypoints", result, HOMES[0])
