"""Exported == flown: `plan --qgc / --wpl` files, parsed back, hold exactly the mission and the
fence that `fly` uploaded to the built-in SITL (read from the stub's own storage), in both modes
and for both flavors; and `plan --mode` plans for the mode it is told."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Callable

import numpy as np
import pytest
from helpers.plan_maps import blocks, mission_file
from helpers.virtual_flight import fly_virtual, until_status
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import sitl_stub.server
from gcs_planner.link import ARDUPILOT, PX4
from gcs_planner.mission import load_mission
from gcs_planner.plan.export import write_mission_files
from gcs_planner.plan.pipeline import plan_path
from gcs_planner.plan.world import load_world
from sitl_stub.mission import Item

MISSION, FENCE = mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE
FILE_FRAME = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
              mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL}
DEG_TOL = 2e-7  # the uploads' 1e-7 degree integers
ALT_TOL_M = 0.01  # PX4's AMSL items count from the home altitude the stub reports (in mm)


def _world(folder, flavor: str, mode: str):
    path = mission_file(folder, blocks(7), "[3, 45, 8]", "[136, 80, 12]",
                        f"link: {{flavor: {flavor}, mode: {mode}}}")
    return load_world(load_mission(path))


def _uploaded(world, plan, monkeypatch) -> tuple[list, list, Callable[[Item], Item]]:
    """Fly the plan on the in-process stub: the mission and the fence it stored, read as the
    vehicle starts, and what its flavor keeps of an item."""
    stubs: list[sitl_stub.server.Sitl] = []

    class Recorded(sitl_stub.server.Sitl):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            stubs.append(self)

    monkeypatch.setattr(sitl_stub.server, "Sitl", Recorded)
    stored: dict[int, list] = {}

    async def read_at_takeoff(channel) -> None:
        await until_status(channel, "takeoff")
        for kind in (MISSION, FENCE):
            stored[kind] = list(stubs[0].autopilot.missions.items(kind))
        await asyncio.sleep(1e9)  # let the flight go on to its end

    outcome, lines, _ = fly_virtual(world, plan, during=read_at_takeoff)
    assert outcome.report.reached_goal, lines[-5:]
    return stored[MISSION], stored[FENCE], stubs[0].autopilot.missions.flavor.stored_item


def _same(stored: Item, kept: Item) -> bool:
    """An item the autopilot stored from fly's upload against one it would keep of a file's
    item: same command, frame (as files write it) and params, positions to the upload's
    precision."""
    pairs = zip((stored.param1, stored.param2, stored.param3, stored.param4),
                (kept.param1, kept.param2, kept.param3, kept.param4), strict=True)
    return (stored.command == kept.command
            and FILE_FRAME.get(stored.frame, stored.frame) == FILE_FRAME.get(kept.frame, kept.frame)
            and all((math.isnan(a) and math.isnan(b)) or math.isclose(a, b, abs_tol=1e-6)
                    for a, b in pairs)
            and abs(stored.x - kept.x) < DEG_TOL and abs(stored.y - kept.y) < DEG_TOL
            and abs(stored.z - kept.z) < ALT_TOL_M)


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


@pytest.mark.parametrize("mode", ["mission", "offboard"])
@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT])
def test_mission_files_hold_what_fly_uploaded(tmp_path, monkeypatch, flavor, mode) -> None:
    world = _world(tmp_path, flavor, mode)
    plan = plan_path(world, np.array([3, 45, 8.0]), np.array([136, 80, 12.0]), seed=1)
    qgc, wpl = tmp_path / "out.plan", tmp_path / "out.waypoints"
    write_mission_files(world, plan, flavor, qgc=qgc, wpl=wpl)
    mission, fence, kept_by = _uploaded(world, plan, monkeypatch)

    assert fence, "fly uploads a fence in every mode"
    polygons = json.loads(qgc.read_text())["geoFence"]["polygons"]
    assert [p["inclusion"] for p in polygons] == [True]
    assert len(polygons[0]["polygon"]) == len(fence)
    for (lat, lon), item in zip(polygons[0]["polygon"], fence, strict=True):
        assert abs(lat - item.x) < DEG_TOL and abs(lon - item.y) < DEG_TOL

    after_home = mission[1:] if flavor == ARDUPILOT else mission  # ArduPilot's seq 0: home
    if mode == "offboard":
        assert after_home == [], "an offboard flight uploads no mission"
        # The plan flown is the plan written: the files hold its legs, one waypoint each.
        mission_items = json.loads(qgc.read_text())["mission"]["items"]
        waypoints = [i for i in mission_items if i["command"] == mavlink.MAV_CMD_NAV_WAYPOINT]
        assert len(waypoints) == len(plan.mission_waypoints) - 1
        return
    # The files' items, kept as the autopilot keeps an upload (ArduPilot drops the params
    # its commands do not use), are the items it kept of fly's upload.
    first_seq = after_home[0].seq
    written = json.loads(qgc.read_text())["mission"]["items"]
    from_qgc = [Item(first_seq + k, e["frame"], e["command"], 0, 1,
                     *(_nan(p) for p in e["params"][:4]), *e["params"][4:7])
                for k, e in enumerate(written)]
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(wpl))
    from_wpl = [Item(first_seq + k - 1, w.frame, w.command, 0, 1, w.param1, w.param2, w.param3,
                     w.param4, w.x, w.y, w.z) for k, w in ((k, loader.wp(k))
                                                          for k in range(1, count))]
    for parsed in (from_qgc, from_wpl):
        assert len(parsed) == len(after_home)
        for item, stored in zip(parsed, after_home, strict=True):
            assert _same(stored, kept_by(item)), (item, stored)
