"""A verified plan as MAVLink mission and fence items (pure: no I/O).

Mission mode flies straight legs between `PlanResult.mission_waypoints`, each leg already
verified with the clearance (and, where the map allows, the clearance plus
AUTOPILOT_TRACK_MARGIN_M for the autopilots' deviation from them: `mission_legs_note` says
which). Items: [home placeholder (ArduPilot)], NAV_TAKEOFF to the
start's altitude, DO_CHANGE_SPEED wherever the leg's planned speed changes, NAV_WAYPOINT per
kept point, NAV_LAND at the goal. Frames: GLOBAL_RELATIVE_ALT_INT (map z = height above home's
ground) on ArduPilot, GLOBAL_INT (above sea level: home's altitude + z) on PX4, whose relative
waypoints move with its in-flight home corrections. `mission_items` is the one builder:
`fly --mode mission` uploads its items and `plan --qgc / --wpl` writes them
(gcs_planner.plan.export).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..core.geometry import closest_point_on_polyline
from ..core.thinning import AUTOPILOT_TRACK_MARGIN_M
from ..core.timing import TimedPath
from ..geo import Home, map_to_global
from ..link.connection import ARDUPILOT
from ..link.mission import FENCE, MissionItem, fence_circle, fence_polygon

if TYPE_CHECKING:
    from ..mission import Mission
    from .pipeline import PlanResult
    from .zones import Zone

_SPEED_STEP_M_S = 0.5
"""A new speed item only when a leg's speed differs by more than this from the last one."""
ACCEPTANCE_RADIUS_M = 2.0
"""Waypoint acceptance radius (param2; ArduPilot reads WPNAV_RADIUS instead). Not less: PX4
(FlightTaskAuto) treats a vehicle farther than it from the leg as off track and first flies to
the closest point of the leg (see docs/autopilots.md#px4-mission-mode)."""


def leg_speeds(waypoints: np.ndarray, timed: TimedPath, max_climb_m_s: float,
               max_descent_m_s: float) -> np.ndarray:
    """Horizontal speed for each leg waypoints[i] -> waypoints[i + 1] (what DO_CHANGE_SPEED
    sets): the median planned speed along the leg, projected on the ground, and slow enough
    that the leg's climb or descent stays within the vertical limit. An autopilot that
    saturates horizontal and vertical speed separately then still flies the straight leg
    (too fast horizontally and it would fly level first and cut the verified corridor)."""
    s = closest_point_on_polyline(timed.points, waypoints).s_m
    legs = np.diff(waypoints, axis=0)
    run = np.hypot(legs[:, 0], legs[:, 1])
    rise = legs[:, 2]
    speeds = np.empty(len(legs))
    for k, (a, b) in enumerate(zip(s[:-1], s[1:], strict=True)):
        inside = (timed.s_m >= a) & (timed.s_m <= b)
        along = np.median(timed.speed_m_s[inside]) if inside.any() else np.interp(
            0.5 * (a + b), timed.s_m, timed.speed_m_s)
        length = float(np.hypot(run[k], rise[k]))
        horizontal = along * run[k] / length if length > 0 else 0.0
        vertical_limit = max_climb_m_s if rise[k] > 0 else max_descent_m_s
        if abs(rise[k]) > 1e-9:
            horizontal = min(horizontal, vertical_limit * run[k] / abs(rise[k]))
        speeds[k] = horizontal
    return speeds


def planned_home(start: np.ndarray, home: Home, floor_m: float = 0.0) -> MissionItem:
    """Home as a mission item (seq 0, MAV_FRAME_GLOBAL, altitude above mean sea level): the
    start's latitude and longitude, on what the vehicle stands on there (floor_m above the
    ground, which is at home's altitude: map z = 0). ArduPilot's seq 0, a QGroundControl
    plan's planned home, WPL 110's line 0."""
    lat, lon, _ = map_to_global(np.asarray(start, dtype=np.float64), home)
    return MissionItem.at(0, mavlink.MAV_CMD_NAV_WAYPOINT, float(lat), float(lon),
                          float(home.alt_m + floor_m), frame=mavlink.MAV_FRAME_GLOBAL)


def mission_items(
    waypoints: np.ndarray,
    timed: TimedPath,
    home: Home,
    flavor: str | None,
    *,
    max_climb_m_s: float,
    max_descent_m_s: float,
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M,
    min_speed_m_s: float = 0.5,
    home_amsl_m: float | None = None,
    home_floor_m: float = 0.0,
) -> list[MissionItem]:
    """Mission items for a path (M, 3) in map metres whose first point is the takeoff point.
    home_amsl_m: the vehicle's home altitude above sea level, which PX4's GLOBAL_INT altitudes
    are counted from (None: the mission's home.alt_m, the map's ground); home_floor_m: the map
    height home stands on (a roof), which ArduPilot's relative altitudes and home_amsl_m
    count from."""
    wp = np.asarray(waypoints, dtype=np.float64)
    lat, lon, _ = map_to_global(wp, home)
    items: list[MissionItem] = []
    if flavor == ARDUPILOT:
        frame, base_m = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -home_floor_m
    else:  # PX4: above sea level, fixed however PX4 corrects its home altitude in flight
        frame = mavlink.MAV_FRAME_GLOBAL_INT
        base_m = home.alt_m if home_amsl_m is None else home_amsl_m - home_floor_m

    def add(command: int, k: int, params: tuple[float, ...] = (),
            alt_m: float | None = None) -> None:
        above_home = float(wp[k, 2] if alt_m is None else alt_m)
        items.append(MissionItem.at(len(items), command, float(lat[k]), float(lon[k]),
                                    base_m + above_home, frame=frame, params=params))

    if flavor == ARDUPILOT:
        # Seq 0 is home on ArduPilot: it overwrites whatever is sent there.
        items.append(planned_home(wp[0], home, home_floor_m))
    add(mavlink.MAV_CMD_NAV_TAKEOFF, 0, (0.0, 0.0, 0.0, float("nan")))
    last_speed = None
    for k, speed in enumerate(leg_speeds(wp, timed, max_climb_m_s, max_descent_m_s), start=1):
        speed = max(float(speed), min_speed_m_s)
        if last_speed is None or abs(speed - last_speed) > _SPEED_STEP_M_S:
            items.append(MissionItem(len(items), mavlink.MAV_FRAME_MISSION,
                                     mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=speed,
                                     param3=-1.0))
            last_speed = speed
        add(mavlink.MAV_CMD_NAV_WAYPOINT, k, (0.0, acceptance_radius_m, 0.0, float("nan")))
    add(mavlink.MAV_CMD_NAV_LAND, len(wp) - 1, (0.0, 0.0, 0.0, float("nan")),
        alt_m=home_floor_m)  # at home's height, as on the ground
    return items


def plan_mission_items(plan: PlanResult, mission: Mission, flavor: str | None,
                       home_amsl_m: float | None = None,
                       home_floor_m: float = 0.0) -> list[MissionItem]:
    """The items `fly --mode mission` uploads for a verified plan (and `plan --qgc / --wpl`
    write, with the mission's home altitude): mission_items at the mission vehicle's vertical
    limits."""
    v = mission.vehicle
    return mission_items(plan.mission_waypoints, plan.timed, mission.home, flavor,
                         max_climb_m_s=v.max_climb_m_s, max_descent_m_s=v.max_descent_m_s,
                         home_amsl_m=home_amsl_m, home_floor_m=home_floor_m)


def airborne_mission_items(plan: PlanResult, mission: Mission, flavor: str | None,
                           first_waypoint: int, at_seq: int, home_amsl_m: float | None = None,
                           home_floor_m: float = 0.0) -> list[MissionItem]:
    """Items for a plan replanned in flight, uploaded while the vehicle flies its mission: no
    take-off; plan.mission_waypoints[first_waypoint] is the first NAV_WAYPOINT and sits at
    seq at_seq (padded before with the first leg's speed item), so that an autopilot that keeps
    its current seq across the upload (ArduPilot) or starts over (PX4) flies to it."""
    if not 1 <= first_waypoint < len(plan.mission_waypoints):
        raise ValueError(f"first_waypoint {first_waypoint} is not a waypoint after the start")
    v = mission.vehicle
    ahead = plan.mission_waypoints[first_waypoint - 1:]
    items = mission_items(ahead, plan.timed, mission.home, flavor,
                          max_climb_m_s=v.max_climb_m_s, max_descent_m_s=v.max_descent_m_s,
                          home_amsl_m=home_amsl_m, home_floor_m=home_floor_m)
    home = [items[0]] if flavor == ARDUPILOT else []
    body = items[len(home) + 1:]  # the take-off left out
    first = next(k for k, item in enumerate(body) if item.command == mavlink.MAV_CMD_NAV_WAYPOINT)
    speed = body[:first] or [MissionItem(0, mavlink.MAV_FRAME_MISSION,
                                         mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0,
                                         param2=float(np.median(plan.timed.speed_m_s)),
                                         param3=-1.0)]
    padding = max(at_seq - len(home) - len(speed), 0)
    ordered = home + speed[:1] * padding + speed + body[first:]
    return [dataclasses.replace(item, seq=k) for k, item in enumerate(ordered)]


def mission_legs_note(plan: PlanResult, clearance_m: float) -> str:
    """One line on how far the mission legs keep from matter, and, where the map did not allow
    the margin for the autopilots' deviation from them, that it is short."""
    wanted = clearance_m + AUTOPILOT_TRACK_MARGIN_M
    keep = plan.mission_clearance_m
    if keep >= wanted - 1e-6:
        return (f"mission legs: {keep:.2f} m from matter (clearance {clearance_m:g} m + "
                f"{AUTOPILOT_TRACK_MARGIN_M:g} m for the autopilot's deviation from them)")
    return (f"mission legs: only {keep:.2f} m from matter where {wanted:g} m was wanted "
            f"(clearance {clearance_m:g} m + {AUTOPILOT_TRACK_MARGIN_M:g} m for the autopilot's "
            f"deviation from them): the map allows no more there; an autopilot that strays "
            f"{max(keep - clearance_m, 0.0):.2f} m off a leg comes within the clearance")


FENCE_TRACK_DEVIATION_M = 3.0
"""How far an autopilot may stray from a verified track (measured: see
docs/autopilots.md#px4-mission-mode)."""
ARDUPILOT_FENCE_MARGIN_M = 2.0
"""ArduPilot's FENCE_MARGIN as it ships: its avoidance keeps that far inside the fence."""
FENCE_CEILING_MARGIN_M = 3.0
"""Above the map's ceiling: PX4's altitude above home moved by about 1.5 m in flight (its home
altitude corrections), and climbs overshoot a little."""


def fence_margin_m(max_speed_m_s: float, max_accel_m_s2: float) -> float:
    """How far outside the map's bounds the fence goes, so that no autopilot acts on a verified
    path near the edge: the braking distance at the vehicle's top speed (PX4 with GF_PREDICT
    tests the point where it would stop), plus the autopilots' track deviation, plus
    ArduPilot's FENCE_MARGIN."""
    return (max_speed_m_s ** 2 / (2.0 * max_accel_m_s2) + FENCE_TRACK_DEVIATION_M
            + ARDUPILOT_FENCE_MARGIN_M)


def fence_items(x_max_m: float, y_max_m: float, home: Home,
                margin_m: float = 0.0) -> list[MissionItem]:
    """The map's bounds, grown by margin_m on every side, as one inclusion polygon (mission
    type FENCE)."""
    lo, x_hi, y_hi = -margin_m, x_max_m + margin_m, y_max_m + margin_m
    corners = np.array([[lo, lo, 0.0], [x_hi, lo, 0.0], [x_hi, y_hi, 0.0], [lo, y_hi, 0.0]])
    lat, lon, _ = map_to_global(corners, home)
    return fence_polygon(list(zip(lat.tolist(), lon.tolist(), strict=True)), inclusion=True)


def zone_fence_items(zones: Sequence[Zone], first_seq: int = 0) -> list[MissionItem]:
    """The zones that reach the sky as exclusion fence items: a circle as one
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION (param1 its radius), a polygon as its
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION vertices, at the zone's own place on Earth. A
    zone with a floor or a ceiling is left out: an autopilot's fence is 2D, it would breach
    where the plan flies over or under the zone (zones_left_out_note says so)."""
    items: list[MissionItem] = []
    for zone in zones:
        if not zone.reaches_the_sky:
            continue
        if zone.circle is not None and zone.circle_wgs84 is not None:
            lat, lon = zone.circle_wgs84
            items += fence_circle(lat, lon, zone.circle[2], inclusion=False,
                                  first_seq=first_seq + len(items))
        else:
            vertices = [(float(lat), float(lon)) for lat, lon in zone.polygon_wgs84]
            items += fence_polygon(vertices, inclusion=False, first_seq=first_seq + len(items))
    return items


def zones_left_out_note(zones: Sequence[Zone]) -> str | None:
    """One line naming the zones not uploaded as fences (None: every zone is, or none given)."""
    left_out = [zone for zone in zones if not zone.reaches_the_sky]
    if not left_out:
        return None
    return ("fence: zones " + ", ".join(z.describe() for z in left_out) + " not uploaded: "
            "an autopilot's fence is 2D and the plan flies over or under them (kept out by the "
            "plan only)")


def mission_fence(mission: Mission, x_max_m: float, y_max_m: float,
                  zones: Sequence[Zone] = ()) -> list[MissionItem]:
    """The fence `fly` uploads for a mission on a map of these bounds (and `plan --qgc`
    writes): the map's bounds grown by the vehicle's fence_margin_m, then the zones that reach
    the sky as exclusion polygons and circles (zone_fence_items)."""
    v = mission.vehicle
    inclusion = fence_items(x_max_m, y_max_m, mission.home,
                            fence_margin_m(v.max_speed_m_s, v.max_accel_m_s2))
    return inclusion + zone_fence_items(zones, first_seq=len(inclusion))


__all__ = ["ACCEPTANCE_RADIUS_M", "FENCE", "FENCE_CEILING_MARGIN_M", "fence_items",
           "fence_margin_m", "leg_speeds", "mission_fence", "mission_items", "mission_legs_note",
           "planned_home", "zone_fence_items", "zones_left_out_note"]
