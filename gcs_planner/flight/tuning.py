"""Autopilot parameters around a flight (pure): those set for its duration, those that cap the
vehicle's limits (and the plan re-timed within them: `within_limits`), and those only read
and said. What was measured on the real autopilots to choose each one:
docs/autopilots.md#parameters-and-timing.

- Set (the sequencer restores every value afterwards, also after a failure): mission mode's
  corner check assumes the autopilot turns within the acceptance radius, at the mission's
  acceleration (a slower one widens the turns). ArduPilot ignores the items' own radius (reads
  it back 0): WPNAV_RADIUS.
- Limits: the plan is timed with the mission's vehicle limits; where the autopilot is set
  slower, the plan is re-timed with the autopilot's, never the autopilot raised (raising PX4's
  descent limit made its descents lag more, not less).
- Timing only: a plan that descends at PX4's hard limit MPC_Z_VEL_MAX_DN leaves the follower
  no room to correct PX4's velocity lags; the plan descends at two thirds of it (or PX4's own
  automatic descent speed MPC_Z_V_AUTO_DN, if slower), and the follower may still command up
  to MPC_Z_VEL_MAX_DN.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..core.timing import time_parameterize
from ..link.connection import ARDUPILOT
from ..mission import Mission
from ..plan.mission_items import ACCEPTANCE_RADIUS_M
from ..plan.pipeline import PlanResult

LIMIT_PARAMETERS = {
    "px4": {"MPC_XY_VEL_MAX": ("max_speed_m_s", 1.0), "MPC_Z_VEL_MAX_UP": ("max_climb_m_s", 1.0),
            "MPC_Z_VEL_MAX_DN": ("max_descent_m_s", 1.0)},
    ARDUPILOT: {"WPNAV_SPEED_UP": ("max_climb_m_s", 0.01),
                "WPNAV_SPEED_DN": ("max_descent_m_s", 0.01),
                "WPNAV_ACCEL": ("max_accel_m_s2", 0.01)},
}
"""Flavor -> parameter -> (the mission.vehicle field it caps, SI units per parameter unit).
WPNAV_ACCEL caps GUIDED's velocity steps (offboard); a parameter flight_parameters sets for
the flight (WPNAV_ACCEL in mission mode) caps nothing."""
PX4_DESCENT_SHARE = 2.0 / 3.0
"""Share of MPC_Z_VEL_MAX_DN the plan descends at on PX4: PX4 descends slower than asked, and
this leaves the follower room to catch up (docs/autopilots.md#parameters-and-timing)."""
TIMING_PARAMETERS = {"px4": {"MPC_Z_V_AUTO_DN": ("max_descent_m_s", 1.0),
                             "MPC_Z_VEL_MAX_DN": ("max_descent_m_s", PX4_DESCENT_SHARE)}}
"""Flavor -> parameter -> (the mission.vehicle field the plan is timed with, not capped to, SI
units per parameter unit): the least of them."""
PX4_OFFBOARD_ACCEL_M_S2 = 1.5
"""Acceleration a PX4 offboard plan is timed with: its velocity loop is a PI against drag whose
integral unwinds over seconds; a brake that lasts as long as that unwinding lets PX4 follow it
(docs/autopilots.md#parameters-and-timing)."""
PX4_OFFBOARD_SPEED_SHARE = 0.9
"""Share of the vehicle's top speed a PX4 offboard plan cruises at: the same slow integral
lags a speed-up, and a command already at the top speed leaves the follower's velocity boost
nothing to add (docs/autopilots.md#parameters-and-timing)."""


def flight_parameters(flavor: str, mission: Mission) -> dict[str, float]:
    """Parameter -> the value to fly with, in the autopilot's own units."""
    if mission.link.mode != "mission":
        return {}
    accel = mission.vehicle.max_accel_m_s2
    if flavor == ARDUPILOT:  # centimetres
        return {"WPNAV_ACCEL": 100 * accel, "WPNAV_RADIUS": 100 * ACCEPTANCE_RADIUS_M}
    # NAV_ACC_RAD: the items without their own radius (take-off, land).
    return {"MPC_ACC_HOR": accel, "NAV_ACC_RAD": ACCEPTANCE_RADIUS_M}


def capped_limits(flavor: str, mission: Mission, values: dict[str, float]) -> dict[str, float]:
    """mission.vehicle fields -> the autopilot's lower value, from the LIMIT_PARAMETERS read."""
    vehicle = mission.vehicle
    capped: dict[str, float] = {}
    set_for_the_flight = flight_parameters(flavor, mission)  # read before they are set
    for name, (field, scale) in LIMIT_PARAMETERS.get(flavor, LIMIT_PARAMETERS["px4"]).items():
        if name in set_for_the_flight:
            continue
        if name in values and 0 < values[name] * scale < getattr(vehicle, field):
            capped[field] = values[name] * scale
    return capped


def timing_limits(flavor: str, mission: Mission, values: dict[str, float]) -> dict[str, float]:
    """mission.vehicle fields -> the lower value the plan is timed with (the follower keeps
    the vehicle's limit as its command limit), from the TIMING_PARAMETERS read, and PX4's
    offboard speed and acceleration (PX4_OFFBOARD_SPEED_SHARE, PX4_OFFBOARD_ACCEL_M_S2)."""
    vehicle = mission.vehicle
    slower: dict[str, float] = {}
    if flavor != ARDUPILOT and mission.link.mode == "offboard":
        slower["max_speed_m_s"] = PX4_OFFBOARD_SPEED_SHARE * vehicle.max_speed_m_s
        if vehicle.max_accel_m_s2 > PX4_OFFBOARD_ACCEL_M_S2:
            slower["max_accel_m_s2"] = PX4_OFFBOARD_ACCEL_M_S2
    for name, (field, scale) in TIMING_PARAMETERS.get(flavor, {}).items():
        limit = min(slower.get(field, math.inf), getattr(vehicle, field))
        if name in values and 0 < values[name] * scale < limit:
            slower[field] = values[name] * scale
    return slower


def reported_parameters(flavor: str, mission: Mission) -> tuple[str, ...]:
    """Parameters read and said, not set: how the autopilot shapes its corners in mission mode
    (PX4's jerk-limited trajectory, ArduPilot's S-curves)."""
    if mission.link.mode != "mission":
        return ()
    if flavor == ARDUPILOT:
        return ("WPNAV_SPEED", "WPNAV_JERK")
    return ("MPC_XY_CRUISE", "MPC_JERK_AUTO", "MPC_XY_TRAJ_P", "MPC_XY_ERR_MAX")


PX4_VELOCITY_GAIN = 1.0
"""The follower's boost on PX4's velocity error in offboard (FollowerSettings.velocity_gain):
after a brake its PI velocity loop keeps pushing for seconds; doubling the error it sees
unwinds that faster (docs/autopilots.md#parameters-and-timing)."""


def offboard_velocity_gain(flavor: str) -> float:
    """The follower's velocity_gain for this autopilot (ArduPilot's jerk-limited P loop
    follows its setpoint: none)."""
    return 0.0 if flavor == ARDUPILOT else PX4_VELOCITY_GAIN


def limit_parameters(flavor: str) -> tuple[str, ...]:
    """The parameters `within_limits` reads: those that cap, then those that time."""
    return (tuple(LIMIT_PARAMETERS.get(flavor, LIMIT_PARAMETERS["px4"]))
            + tuple(TIMING_PARAMETERS.get(flavor, {})))


@dataclass(frozen=True)
class LimitedFlight:
    """A mission and its plan within an autopilot's limits, and what to say about it."""

    mission: Mission
    plan: PlanResult
    note: str | None
    """A progress line, None where nothing a user would notice changed."""
    timing: dict[str, float] = dataclasses.field(default_factory=dict)
    """timing_limits': the mission.vehicle fields the plan is timed with, not capped to (a
    replan in flight is timed with them too)."""


def within_limits(plan: PlanResult, mission: Mission, flavor: str,
                  values: dict[str, float]) -> LimitedFlight:
    """Where the autopilot (its parameter `values`) is set slower than the mission's vehicle,
    the mission with the autopilot's limits and the plan re-timed with them (and with
    `timing_limits`): the autopilot would cap the setpoints there anyway."""
    capped = capped_limits(flavor, mission, values)
    mission = mission.with_overrides(vehicle=capped) if capped else mission
    slower = timing_limits(flavor, mission, values)
    if not capped and not slower:
        return LimitedFlight(mission, plan, None, slower)
    v = mission.vehicle.model_copy(update=slower)
    spacing = float(np.linalg.norm(np.diff(plan.waypoints, axis=0), axis=1).max())
    timed = time_parameterize(plan.waypoints, v.max_speed_m_s, v.max_climb_m_s,
                              v.max_descent_m_s, v.max_accel_m_s2,
                              max_step_m=max(spacing, mission.smoothing.resample_step_m),
                              max_airspeed_m_s=v.max_airspeed_m_s, wind=plan.wind)
    retimed = dataclasses.replace(plan, timed=timed)
    if not capped and abs(timed.duration_s - plan.timed.duration_s) < 0.05:
        return LimitedFlight(mission, retimed, None, slower)  # the limit does not bind here
    said = []
    if capped:
        said.append("its limits: " + ", ".join(f"{k} {v:g}" for k, v in capped.items()))
    if slower:
        said.append("timed with room for the follower: "
                    + ", ".join(f"{k} {v:g}" for k, v in slower.items()))
    before, after = f"{plan.timed.duration_s:.1f}", f"{timed.duration_s:.1f}"
    if before == after:  # capped where the path never reaches the limit
        note = (f"flying within the {flavor} autopilot's limits; the plan's {after} s is "
                f"unchanged ({'; '.join(said)})")
    else:
        note = f"plan re-timed for the {flavor} autopilot {before} -> {after} s ({'; '.join(said)})"
    return LimitedFlight(mission, retimed, note, slower)


RETURN_MARGIN_M = 1.0
"""Added to the clearance for the autopilot's own return, every way: a return that starts up to
this far off the path (cross-track error, ArduPilot's braking to its stopping point, mission
mode's straight legs within 0.5 m of the smoothed path) or flies up to this much below its
return altitude (PX4's altitude jumps of about 1.5 m peak to peak) still keeps the clearance."""
RETURN_ALT_PARAMETER = {"px4": ("RTL_RETURN_ALT", 1.0), ARDUPILOT: ("RTL_ALT", 100.0)}
"""Flavor -> (the return altitude parameter, its units per metre)."""
RETURN_SHAPE_PARAMETERS = {"px4": ("RTL_CONE_ANG", "RTL_TYPE", "RTL_DESCEND_ALT"),
                           ARDUPILOT: ("RTL_CONE_SLOPE", "RTL_CLIMB_MIN")}
"""Flavor -> the parameters that change where the return flies, read and set where they would
take it off the straight line at the return altitude."""


@dataclass(frozen=True)
class ReturnSettings:
    """The autopilot's return parameters for the flight and what to say about them."""

    values: dict[str, float]
    """Parameter -> the value to fly with (autopilot units): only those that change."""
    altitude_m: float
    """The return altitude above home the autopilot will use."""
    reasons: dict[str, str]
    """Parameter -> why it is set (or kept)."""


def return_parameter_names(flavor: str) -> tuple[str, ...]:
    """The return altitude parameter, then those that shape the return."""
    name, _ = RETURN_ALT_PARAMETER.get(flavor, RETURN_ALT_PARAMETER["px4"])
    return (name, *RETURN_SHAPE_PARAMETERS.get(flavor, RETURN_SHAPE_PARAMETERS["px4"]))


def return_settings(flavor: str, needed_m: float, top_m: float, path_top_m: float,
                    read: dict[str, float | None]) -> ReturnSettings:
    """The return parameters so that a straight return from every point of the path is above
    `needed_m` (metres above home, 0: no point needs a climb) and below `top_m` (the flyable
    ceiling above home), from the values `read` (None: the autopilot has no such parameter).

    The return altitude: the lowest above `needed_m` (rounded up to 0.1 m); one already set
    higher is kept while within `top_m` (higher is as free of matter on a 2.5D map and it is the
    owner's choice), lowered to `top_m` above it (the fence and the map's airspace end there).
    The cone that lowers the return near home (PX4 RTL_CONE_ANG within RTL_MIN_DIST, ArduPilot
    RTL_CONE_SLOPE) is switched off: the lines to home are verified at the return altitude,
    not below it. PX4: RTL_TYPE 0 (straight to home; the mission-path types fly elsewhere),
    RTL_DESCEND_ALT not above the return altitude (the descent is over home's clear column
    either way). ArduPilot: RTL_CLIMB_MIN (a climb of at least that much from wherever the
    return starts) 0 where it would climb from the path's top above `top_m`."""
    alt_name, scale = RETURN_ALT_PARAMETER.get(flavor, RETURN_ALT_PARAMETER["px4"])
    lowest = (math.floor(needed_m * 10.0 + 1e-9) + 1) / 10.0 if needed_m > 0 else 0.0
    top = math.floor(top_m * 10.0 + 1e-9) / 10.0
    current = read.get(alt_name)
    values: dict[str, float] = {}
    reasons: dict[str, str] = {}
    if current is not None and lowest <= current / scale <= top:
        altitude = current / scale
        reasons[alt_name] = ("kept: higher than needed, within the ceiling"
                             if current / scale > lowest + 0.05 else "kept")
    elif current is not None and current / scale > top:
        altitude = top
        reasons[alt_name] = "lowered to the ceiling less the clearance"
    else:
        altitude = max(lowest, 2.0 if flavor == ARDUPILOT else 0.0)  # RTL_ALT's least: 2 m
        reasons[alt_name] = "raised to clear the matter on the way home"
    if current is None or not math.isclose(current, round(altitude * scale, 6), abs_tol=1e-6):
        values[alt_name] = round(altitude * scale, 6)
    if flavor == ARDUPILOT:
        slope, climb = read.get("RTL_CONE_SLOPE"), read.get("RTL_CLIMB_MIN")
        if slope is not None and slope >= 0.5:  # below 0.5 ArduPilot ignores the cone
            values["RTL_CONE_SLOPE"] = 0.0
            reasons["RTL_CONE_SLOPE"] = "no cone: the full return altitude near home too"
        if climb is not None and climb > 0 and path_top_m + climb / 100.0 > top:
            values["RTL_CLIMB_MIN"] = 0.0
            reasons["RTL_CLIMB_MIN"] = "its climb from the path's top would pass the ceiling"
    else:
        cone, rtl_type = read.get("RTL_CONE_ANG"), read.get("RTL_TYPE")
        descend = read.get("RTL_DESCEND_ALT")
        if cone is not None and cone != 0:
            values["RTL_CONE_ANG"] = 0.0
            reasons["RTL_CONE_ANG"] = "no cone: the full return altitude near home too"
        if rtl_type is not None and rtl_type != 0:
            values["RTL_TYPE"] = 0.0
            reasons["RTL_TYPE"] = "straight to home"
        if descend is not None and descend > altitude:
            values["RTL_DESCEND_ALT"] = round(altitude, 6)
            reasons["RTL_DESCEND_ALT"] = "not above the return altitude"
    return ReturnSettings(values, altitude, reasons)
