"""The autopilot parameters a flight sets for its duration, and those it only reads (pure).

The plan is timed with the mission's vehicle limits, and mission mode's corner check assumes the
autopilot turns within the acceptance radius: the autopilot is made to enforce the same numbers
for the flight (the sequencer restores every value afterwards, also after a failure). On the real
PX4 the default MPC_Z_VEL_MAX_DN (1.5 m/s) under the mission's 2 m/s made the env1 descents lag
the plan by 1.4 m in offboard.
"""

from __future__ import annotations

from ..link.connection import ARDUPILOT
from ..mission import Mission
from ..missionplan import ACCEPTANCE_RADIUS_M


def flight_parameters(flavor: str, mission: Mission) -> dict[str, float]:
    """Parameter -> the value to fly with, in the autopilot's own units."""
    v = mission.vehicle
    if flavor == ARDUPILOT:  # centimetres
        limits = {"WPNAV_SPEED_UP": 100 * v.max_climb_m_s,
                  "WPNAV_SPEED_DN": 100 * v.max_descent_m_s}
        if mission.link.mode == "mission":
            # WPNAV_RADIUS: ArduPilot ignores the items' acceptance radius (reads back 0).
            limits |= {"WPNAV_ACCEL": 100 * v.max_accel_m_s2,
                       "WPNAV_RADIUS": 100 * ACCEPTANCE_RADIUS_M}
        return limits
    limits = {"MPC_Z_VEL_MAX_UP": v.max_climb_m_s, "MPC_Z_VEL_MAX_DN": v.max_descent_m_s}
    if mission.link.mode == "mission":
        # NAV_ACC_RAD: items without their own radius (take-off, land).
        limits |= {"MPC_ACC_HOR": v.max_accel_m_s2, "NAV_ACC_RAD": ACCEPTANCE_RADIUS_M}
    return limits


def reported_parameters(flavor: str, mission: Mission) -> tuple[str, ...]:
    """Parameters read and said, not set: how the autopilot shapes its corners in mission mode
    (PX4's jerk-limited trajectory, ArduPilot's S-curves)."""
    if mission.link.mode != "mission":
        return ()
    if flavor == ARDUPILOT:
        return ("WPNAV_SPEED", "WPNAV_JERK")
    return ("MPC_XY_CRUISE", "MPC_JERK_AUTO", "MPC_XY_TRAJ_P", "MPC_XY_ERR_MAX")
