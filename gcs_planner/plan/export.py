"""Write a plan to disk: plan.json (map frame), QGroundControl .plan and QGC WPL 110 (global).

The .plan and .waypoints files hold the mission `fly --mode mission` uploads, item for item:
what plan.mission_items builds for a flavor (takeoff, speed changes, waypoints, land).
Each format keeps its own conventions:

- .plan: home is `mission.plannedHomePosition` (lat, lon, alt AMSL), never an item, so
  ArduPilot's seq-0 home placeholder is left out and doJumpId counts the items from 1;
  NaN params are null; `firmwareType` is the flavor's MAV_AUTOPILOT.
- WPL 110: line 0 is home (on ArduPilot, the placeholder itself), the items follow.
- The fence `fly` uploads goes into the .plan's `geoFence`: one polygon per run of vertices
  (the map's bounds, inclusion; each keep-out zone that reaches the sky, "inclusion": false)
  and one circle per circle zone ("inclusion": false); WPL 110 holds a mission only. Neither
  holds the fence's altitude cap (a parameter).

Both store coordinates as floating-point degrees, so frames are written as QGroundControl
writes them, without the _INT variant (GLOBAL_RELATIVE_ALT_INT 6 -> GLOBAL_RELATIVE_ALT 3).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import GcsPlannerError
from ..geo import Home, map_to_global
from ..link import ARDUPILOT, PX4, MissionItem
from ..maps.grid import LocalGrid, crs_label
from .mission_items import mission_fence, plan_mission_items, planned_home
from .pipeline import PlanResult
from .place import Place
from .world import World, home_floor_m
from .zones import Zone

__all__ = ["write_mission_files", "write_plan_json", "write_qgc_plan", "write_wpl"]

_FILE_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
"""Frame of an uploaded item -> the frame a mission file says for it (others unchanged)."""

# QGroundControl's AltMode for an item with a position: 1 relative to home, 2 above sea level.
_QGC_ALTITUDE_MODE = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: 1, mavlink.MAV_FRAME_GLOBAL: 2}
_MAV_AUTOPILOT = {PX4: mavlink.MAV_AUTOPILOT_PX4, ARDUPILOT: mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}


def _write(path: str | Path, text: str) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise GcsPlannerError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def _after_home(items: Sequence[MissionItem], flavor: str) -> Sequence[MissionItem]:
    """The items after ArduPilot's seq-0 home placeholder (PX4 has none: all of them)."""
    return items[1:] if flavor == ARDUPILOT else items


def _file_frame(item: MissionItem) -> int:
    return _FILE_FRAME.get(item.frame, item.frame)


def write_plan_json(path: str | Path, result: PlanResult, home: Home,
                    place: Place | None = None, *,
                    source_clearance_m: float | None = None,
                    zones: Sequence[Zone] = ()) -> Path:
    """plan.json: PlanResult.to_json_dict() plus where it is on Earth: `home` (the vehicle's:
    a real map's start ground, a picture map's origin), `crs` (the map frame's grid),
    `path_wgs84` and `mission_waypoints_wgs84` ([lat_deg, lon_deg, alt_amsl_m]) and
    `mission_waypoints_global` (altitude relative to home, as the mission flies); for a real
    map also `source_clearance_m` (place.measure_source_clearance of the waypoints; null:
    not measurable against that source); `zones`: the keep-out zones planned around
    (Zone.to_json_dict, as the flight publishes them)."""
    data = result.to_json_dict()
    data["zones"] = [zone.to_json_dict() for zone in zones]
    if place is None:
        data["home"] = {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m}
        data["crs"] = LocalGrid(home.lat_deg, home.lon_deg, 1.0, 1, 1).proj_string
    else:
        data["home"] = {"lat_deg": round(place.home_lat_deg, 9),
                        "lon_deg": round(place.home_lon_deg, 9), "alt_m": round(place.datum_m, 3)}
        data["crs"] = place.grid.proj_string
        data["map_origin"] = {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg}
        data["source_crs"] = crs_label(place.survey.source_crs)
        data["vertical_datum"] = place.survey.vertical_datum
        data["source_clearance_m"] = None if source_clearance_m is None else \
            round(source_clearance_m, 3)
    lat, lon, alt = map_to_global(result.mission_waypoints, home)
    data["mission_waypoints_global"] = _rows(lat, lon, alt)
    data["mission_waypoints_wgs84"] = _rows(lat, lon, alt + home.alt_m)
    lat, lon, alt = map_to_global(result.waypoints, home)
    data["path_wgs84"] = _rows(lat, lon, alt + home.alt_m)
    return _write(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def _rows(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray) -> list[list[float]]:
    return [[round(float(a), 9), round(float(b), 9), round(float(c), 3)]
            for a, b, c in zip(lat, lon, alt, strict=True)]


def _qgc_item(item: MissionItem, jump_id: int) -> dict:
    frame = _file_frame(item)
    params = [item.param1, item.param2, item.param3, item.param4, item.lat_deg, item.lon_deg,
              item.z]
    entry = {
        "type": "SimpleItem", "autoContinue": bool(item.autocontinue), "command": item.command,
        "doJumpId": jump_id, "frame": frame,
        "params": [None if math.isnan(p) else p for p in params],
    }
    if frame in _QGC_ALTITUDE_MODE:  # items with a position also carry QGC's altitude fields
        entry |= {"AMSLAltAboveTerrain": None, "Altitude": item.z,
                  "AltitudeMode": _QGC_ALTITUDE_MODE[frame]}
    return entry


_FENCE_VERTEX = {mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
                 mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
_FENCE_CIRCLE = {mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
                 mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}
_QGC_FENCE_SHAPE_VERSION = 1
"""QGroundControl's QGCFencePolygon / QGCFenceCircle JSON version (the geoFence's is 2)."""


def _qgc_geofence(fence: Sequence[MissionItem]) -> dict:
    """FENCE items as QGroundControl's geoFence (version 2): polygons (param1: the vertex count
    of the polygon the vertex belongs to) and circles (param1: the radius), each with its
    inclusion flag."""
    polygons: list[dict] = []
    circles: list[dict] = []
    k = 0
    while k < len(fence):
        first = fence[k]
        if first.command in _FENCE_CIRCLE:
            circles.append({"version": _QGC_FENCE_SHAPE_VERSION,
                            "inclusion": _FENCE_CIRCLE[first.command],
                            "circle": {"center": [first.lat_deg, first.lon_deg],
                                       "radius": first.param1}})
            k += 1
            continue
        if first.command not in _FENCE_VERTEX:
            raise GcsPlannerError(f"fence item {k}: command {first.command} is not a polygon "
                                  "vertex or a circle (a .plan holds polygons and circles)")
        count = max(int(first.param1), 1)
        vertices = fence[k:k + count]
        polygons.append({"version": _QGC_FENCE_SHAPE_VERSION,
                         "inclusion": _FENCE_VERTEX[first.command],
                         "polygon": [[v.lat_deg, v.lon_deg] for v in vertices]})
        k += count
    return {"version": 2, "circles": circles, "polygons": polygons}


def write_qgc_plan(
    path: str | Path,
    items: Sequence[MissionItem],
    home: MissionItem,
    flavor: str,
    *,
    cruise_speed_m_s: float,
    fence: Sequence[MissionItem] = (),
) -> Path:
    """QGroundControl .plan (JSON, fileType Plan, mission version 2) of the items and the fence
    `fly` uploads to a `flavor` autopilot; `home` is mission_items.planned_home."""
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "gcs-planner",
        "mission": {
            "version": 2,
            "firmwareType": _MAV_AUTOPILOT[flavor],
            "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": cruise_speed_m_s,
            "hoverSpeed": cruise_speed_m_s,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.z],
            "items": [_qgc_item(item, k) for k, item in enumerate(_after_home(items, flavor), 1)],
        },
        "geoFence": _qgc_geofence(fence),
        "rallyPoints": {"version": 2, "points": []},
    }
    return _write(path, json.dumps(plan, indent=2, allow_nan=False) + "\n")


def write_wpl(path: str | Path, items: Sequence[MissionItem], home: MissionItem,
              flavor: str) -> Path:
    """QGC WPL 110 text (what MAVProxy and pymavlink's mavwp read) of the items `fly` uploads
    to a `flavor` autopilot: line 0 is `home` (mission_items.planned_home), the items follow."""
    lines = ["QGC WPL 110"]
    for seq, item in enumerate([home, *_after_home(items, flavor)]):
        # repr: the shortest text that reads back as the same float ("nan" included)
        lines.append("\t".join([
            str(seq), str(item.current), str(_file_frame(item)), str(item.command),
            *(repr(p) for p in (item.param1, item.param2, item.param3, item.param4)),
            f"{item.lat_deg:.7f}", f"{item.lon_deg:.7f}", repr(item.z), str(item.autocontinue),
        ]))
    return _write(path, "\n".join(lines) + "\n")


def write_mission_files(world: World, plan: PlanResult, flavor: str, *,
                        qgc: str | Path | None = None, wpl: str | Path | None = None) -> None:
    """The .plan (mission and fence) and WPL 110 (mission) of what `fly` uploads for this plan
    to a `flavor` autopilot standing at the plan's start, built by the calls `fly` makes; the
    home's floor is read from the map there, as `fly` reads it under the vehicle."""
    mission, hm = world.mission, world.height_map
    start = plan.mission_waypoints[0]
    floor_m = home_floor_m(hm, start[:2])
    items = plan_mission_items(plan, mission, flavor, home_floor_m=floor_m)
    home = planned_home(start, mission.home, floor_m)
    if qgc is not None:
        write_qgc_plan(qgc, items, home, flavor, cruise_speed_m_s=mission.vehicle.max_speed_m_s,
                       fence=mission_fence(mission, hm.x_max, hm.y_max, world.zones))
    if wpl is not None:
        write_wpl(wpl, items, home, flavor)
