"""Write a plan to disk: plan.json (map frame), QGroundControl .plan and QGC WPL 110 (global).

Global coordinates come from the mission's home via gcs_planner.geo. Missions use the
sparse `mission_waypoints` (straight legs, each verified): a takeoff item at the start,
then one MAV_CMD_NAV_WAYPOINT per waypoint after it, in MAV_FRAME_GLOBAL_RELATIVE_ALT (3),
altitude relative to home. The planned home (.plan) and WPL line 0 are the start's
latitude/longitude on the ground at home's altitude above mean sea level.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .errors import GcsPlannerError
from .geo import Home, map_to_global
from .planning import PlanResult

__all__ = ["mission_items", "write_plan_json", "write_qgc_plan", "write_wpl"]

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT = {"px4": 12, "ardupilot": 3}
MAV_TYPE_QUADROTOR = 2


def mission_items(result: PlanResult, home: Home) -> list[dict]:
    """Mission items as dicts: seq, command, frame, params (p1..p4), lat_deg, lon_deg, alt_m.

    Item 0 is a takeoff to the start's altitude above the start; the rest are the mission
    waypoints after the start.
    """
    points = result.mission_waypoints
    lat, lon, alt = map_to_global(points, home)
    items = [{"seq": 0, "command": MAV_CMD_NAV_TAKEOFF, "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
              "params": [0.0, 0.0, 0.0, math.nan], "lat_deg": float(lat[0]),
              "lon_deg": float(lon[0]), "alt_m": float(alt[0])}]
    for k in range(1, len(points)):
        items.append({"seq": k, "command": MAV_CMD_NAV_WAYPOINT,
                      "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT, "params": [0.0, 0.0, 0.0, math.nan],
                      "lat_deg": float(lat[k]), "lon_deg": float(lon[k]), "alt_m": float(alt[k])})
    return items


def _write(path: str | Path, text: str) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise GcsPlannerError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def _planned_home(result: PlanResult, home: Home) -> tuple[float, float, float]:
    lat, lon, _ = map_to_global(result.waypoints[0], home)
    return float(lat), float(lon), float(home.alt_m)


def write_plan_json(path: str | Path, result: PlanResult, home: Home) -> Path:
    """plan.json: PlanResult.to_json_dict() plus home and the mission waypoints in lat/lon."""
    lat, lon, alt = map_to_global(result.mission_waypoints, home)
    data = result.to_json_dict()
    data["home"] = {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m}
    data["mission_waypoints_global"] = [
        [round(float(a), 9), round(float(b), 9), round(float(c), 3)] for a, b, c in zip(lat, lon, alt)
    ]
    return _write(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def write_qgc_plan(
    path: str | Path,
    result: PlanResult,
    home: Home,
    *,
    firmware: str = "px4",
    cruise_speed_m_s: float = 8.0,
) -> Path:
    """QGroundControl .plan (JSON, fileType Plan, mission version 2; NaN params as null)."""
    items = []
    for item in mission_items(result, home):
        params = [None if math.isnan(p) else p for p in item["params"]]
        items.append({
            "type": "SimpleItem", "autoContinue": True, "command": item["command"],
            "doJumpId": item["seq"] + 1, "frame": item["frame"],
            "params": params + [item["lat_deg"], item["lon_deg"], item["alt_m"]],
            "AMSLAltAboveTerrain": None, "Altitude": item["alt_m"], "AltitudeMode": 1,
        })
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "gcs-planner",
        "mission": {
            "version": 2,
            "firmwareType": MAV_AUTOPILOT.get(firmware, MAV_AUTOPILOT["px4"]),
            "vehicleType": MAV_TYPE_QUADROTOR,
            "cruiseSpeed": cruise_speed_m_s,
            "hoverSpeed": cruise_speed_m_s,
            "plannedHomePosition": list(_planned_home(result, home)),
            "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": []},
        "rallyPoints": {"version": 2, "points": []},
    }
    return _write(path, json.dumps(plan, indent=2) + "\n")


def write_wpl(path: str | Path, result: PlanResult, home: Home) -> Path:
    """QGC WPL 110 text (what MAVProxy and pymavlink's mavwp read): line 0 is home (AMSL)."""
    home_lat, home_lon, home_alt = _planned_home(result, home)
    rows = [(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0,
             home_lat, home_lon, home_alt)]
    for item in mission_items(result, home):
        p = [0.0 if math.isnan(v) else v for v in item["params"]]
        rows.append((item["seq"] + 1, 0, item["frame"], item["command"], *p,
                     item["lat_deg"], item["lon_deg"], item["alt_m"]))
    lines = ["QGC WPL 110"]
    for seq, current, frame, command, p1, p2, p3, p4, lat, lon, alt in rows:
        lines.append("\t".join([
            str(seq), str(current), str(frame), str(command),
            *(f"{v:.8f}" for v in (p1, p2, p3, p4)),
            f"{lat:.10f}", f"{lon:.10f}", f"{alt:.6f}", "1",
        ]))
    return _write(path, "\n".join(lines) + "\n")
