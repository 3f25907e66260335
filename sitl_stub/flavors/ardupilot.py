"""The ArduPilot Copter flavor: its modes, parameters, what it stores of a mission item, and
its policies (see docs/autopilots.md for what was measured on its SITL)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..vehicle import (
    VehicleParams,
    VelocityLoop,
    WindField,
    WindProfile,
    wind_towards_enu,
    with_limits,
)
from .base import (
    CAPS_COMMON,
    HOLD,
    LAND,
    MANUAL,
    MISSION,
    OFFBOARD,
    RTL,
    FenceRule,
    Flavor,
    Item,
    ParamSpec,
    ParamStore,
    int_param,
)

ARDUPILOT_SHIPPED_SPEEDS_M_S = (10.0, 2.5, 1.5)
"""WPNAV_SPEED, WPNAV_SPEED_UP, WPNAV_SPEED_DN as its Copter SITL ships them (read off it)."""
ARDUPILOT_SHIPPED_ACCEL_M_S2 = 2.5
"""WPNAV_ACCEL as its SITL ships it (GUIDED's velocity steps too; a mission sets its own)."""
ARDUPILOT_CORNER_RADIUS_M = 4.0
"""The arc ArduPilot's missions sweep their corners on (fitted to the real one's corners:
docs/autopilots.md#ardupilot-copter)."""
ARDUPILOT_JERK_M_S3 = 3.0
"""ArduCopter's guided velocity steps start jerk-limited (fitted to its 5 m/s steps:
docs/autopilots.md#ardupilot-copter)."""
ARDUPILOT_DRAG = (0.303, 0.024)
"""Its SITL quad's drag (1/s, 1/m: an acceleration of 0.303 v + 0.024 v^2 against the
airspeed), fitted to the real one in 8 m/s of SIM_WIND: hovering it leant 22.0 degrees, and
into the wind at ANGLE_MAX (30) it made 2.29 m/s over the ground (10.3 m/s airspeed)."""
ARDUPILOT_WIND_REJECTION_S = 0.5
"""How fast GUIDED (its position controller under the velocity target) cancels the wind:
fitted to env2 offboard into 8 m/s of SIM_WIND with 2 m/s of SIM_WIND_TURB (the real one
1.014 x its plan, 0.17 m cross-track; the stub 1.031 x, 0.29 m; at 2 s, 1.058 x, 0.54 m)."""


# ArduPilot FENCE_ACTION values (0 report only, 1 RTL or land, 2 land, 3 SmartRTL, 4 brake).
_AP_FENCE_ACTIONS = {0: None, 1: "rtl", 2: "land", 3: "rtl", 4: "hold", 5: "rtl"}
# ArduPilot FS_GCS_ENABLE values (1 RTL, 5 land; 0 disabled).
_AP_GCS_ACTIONS = {0: None, 1: "rtl", 2: "rtl", 3: "rtl", 4: "rtl", 5: "land", 6: "land"}

# What ArduPilot Copter stores of a mission item (AP_Mission's mavlink_int_to_mission_cmd and
# back): per command, the params it keeps, each a function of the uploaded (p1, p2, p3, p4);
# every other param reads back 0. Seen on its SITL (4.7-dev): NAV_WAYPOINT's acceptance radius
# and yaw read back 0 and its hold time in whole seconds, NAV_TAKEOFF's NaN yaw 0, NAV_LAND's
# NaN yaw 1.0.
_Params = tuple[float, float, float, float]


def _whole(value: float) -> float:
    """An integer field (uint16 and the like): the fraction is cut, NaN and negatives are 0."""
    return float(int(value)) if math.isfinite(value) and value > 0 else 0.0


_AP_KEPT_PARAMS: dict[int, Callable[[_Params], _Params]] = {
    mavlink.MAV_CMD_NAV_WAYPOINT: lambda p: (_whole(p[0]), 0.0, 0.0, 0.0),
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: lambda p: (0.0, 0.0, p[2], 0.0),
    mavlink.MAV_CMD_NAV_LOITER_TIME: lambda p: (_whole(p[0]), 0.0, -1.0 if p[2] < 0 else 1.0,
                                                _whole(p[3])),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p: (0.0, 0.0, 0.0, 0.0),
    mavlink.MAV_CMD_NAV_LAND: lambda p: (_whole(p[0]), 0.0, 0.0,
                                         -1.0 if p[3] < 0 else 1.0),  # NaN < 0 is False: 1
    mavlink.MAV_CMD_NAV_TAKEOFF: lambda p: (_whole(p[0]), 0.0, 0.0, 0.0),
    mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT: lambda p: (_whole(p[0]), 0.0, 0.0, 0.0),
    mavlink.MAV_CMD_NAV_DELAY: lambda p: p,
    mavlink.MAV_CMD_DO_JUMP: lambda p: (_whole(p[0]), float(int(p[1])) if math.isfinite(p[1])
                                        else 0.0, 0.0, 0.0),
    mavlink.MAV_CMD_DO_CHANGE_SPEED: lambda p: (_whole(p[0]), p[1], p[2], 0.0),
}
# Commands ArduPilot stores with a location (AP_Mission::stored_in_location).
_AP_LOCATION_COMMANDS = frozenset({
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LOITER_TO_ALT, mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT,
    mavlink.MAV_CMD_DO_SET_HOME, mavlink.MAV_CMD_DO_LAND_START, mavlink.MAV_CMD_DO_SET_ROI})
_RELATIVE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                              mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_TERRAIN_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                             mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


def _altitude_cm_cut(z: float) -> float:
    """ArduPilot keeps altitudes as whole centimetres (int32(z * 100) in float32: cut, not
    rounded; 12.3456 reads back 12.34, -0.0049 reads back 0.0), read back as float32 / 100."""
    cm = np.float32(z) * np.float32(100.0)
    return float(np.float32(int(cm)) / np.float32(100.0)) if math.isfinite(cm) else 0.0


class ArduPilot(Flavor):
    name = "ardupilot"
    autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    modes = {
        "STABILIZE": (0, MANUAL),
        "ALT_HOLD": (2, MANUAL),
        "AUTO": (3, MISSION),
        "GUIDED": (4, OFFBOARD),
        "LOITER": (5, HOLD),
        "RTL": (6, RTL),
        "LAND": (9, LAND),
        "POSHOLD": (16, HOLD),
        "BRAKE": (17, HOLD),
    }
    boot_mode = "STABILIZE"
    hold_mode = "BRAKE"  # not LOITER: see sticks_low_modes
    pause_mode = "BRAKE"
    # With no RC the real Copter SITL descends in these and lands
    # (docs/autopilots.md#ardupilot-copter).
    sticks_low_modes = frozenset({"LOITER", "POSHOLD", "ALT_HOLD"})
    offboard_mode = reposition_mode = "GUIDED"
    mission_mode = "AUTO"
    rtl_mode = "RTL"
    land_mode = "LAND"
    takeoff_mode = None
    not_armable_modes = frozenset({"AUTO", "RTL", "LAND"})
    params = (
        ParamSpec("WPNAV_SPEED", 1000.0, minimum=20.0, maximum=2000.0),
        ParamSpec("WPNAV_SPEED_UP", 250.0, minimum=10.0, maximum=1000.0),
        ParamSpec("WPNAV_SPEED_DN", 150.0, minimum=10.0, maximum=500.0),
        ParamSpec("WPNAV_ACCEL", 250.0, minimum=50.0, maximum=500.0),
        ParamSpec("WPNAV_RADIUS", 200.0, minimum=5.0, maximum=1000.0),
        ParamSpec("WPNAV_JERK", 1.0, minimum=1.0, maximum=20.0),  # m/s^3, as it ships
        ParamSpec("WPNAV_ACCEL_Z", 100.0, minimum=50.0, maximum=500.0),
        ParamSpec("PSC_VELXY_P", 2.0, minimum=0.1, maximum=6.0),
        int_param("RTL_ALT", 1500, 200, 300000, mavlink.MAV_PARAM_TYPE_INT32),
        int_param("RTL_CLIMB_MIN", 0, 0, 3000, mavlink.MAV_PARAM_TYPE_INT16),
        ParamSpec("RTL_CONE_SLOPE", 3.0, minimum=0.0, maximum=10.0),
        int_param("RTL_ALT_FINAL", 0, 0, 1000, mavlink.MAV_PARAM_TYPE_INT16),  # stored: lands
        ParamSpec("LAND_SPEED", 50.0, minimum=30.0, maximum=200.0),
        int_param("FS_GCS_ENABLE", 0, 0, 7, mavlink.MAV_PARAM_TYPE_INT8),  # off, as it ships
        ParamSpec("FS_GCS_TIMEOUT", 5.0, minimum=2.0, maximum=120.0),
        ParamSpec("GUID_TIMEOUT", 3.0, minimum=0.1, maximum=5.0),
        int_param("DISARM_DELAY", 10, 0, 127, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("ATC_RATE_Y_MAX", 90.0, minimum=1.0, maximum=1080.0),
        # Geofence as its SITL ships: off; once enabled, a breach returns (RTL).
        ParamSpec("FENCE_ALT_MAX", 100.0, minimum=10.0, maximum=1000.0),
        int_param("FENCE_TYPE", 7, 0, 15, mavlink.MAV_PARAM_TYPE_INT8),
        int_param("FENCE_ENABLE", 0, 0, 1, mavlink.MAV_PARAM_TYPE_INT8),
        int_param("FENCE_ACTION", 1, 0, 5, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("FENCE_RADIUS", 150.0, minimum=30.0, maximum=10000.0),
        ParamSpec("FENCE_MARGIN", 2.0, minimum=1.0, maximum=10.0),  # avoidance only: stored
        ParamSpec("ANGLE_MAX", 3000.0, minimum=1000.0, maximum=8000.0),
        # Its simulator's wind (libraries/SITL), as the real SITL reads them back.
        ParamSpec("SIM_WIND_SPD", 0.0, minimum=0.0, maximum=100.0),
        ParamSpec("SIM_WIND_DIR", 180.0, minimum=-360.0, maximum=360.0),
        ParamSpec("SIM_WIND_TURB", 0.0, minimum=0.0, maximum=50.0),
        ParamSpec("SIM_WIND_TC", 5.0, minimum=0.0, maximum=1000.0),
        ParamSpec("SIM_WIND_DIR_Z", 0.0, minimum=-90.0, maximum=90.0),
        int_param("SIM_WIND_T", 0, 0, 2, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("SIM_WIND_T_ALT", 60.0, minimum=0.1, maximum=10000.0),
        ParamSpec("SIM_WIND_T_COEF", 0.01, minimum=-10.0, maximum=10.0),
        # EKF3's drag fusion, off as it ships: with it, it estimates the wind (WIND).
        ParamSpec("EK3_DRAG_BCOEF_X", 0.0, minimum=0.0, maximum=1000.0),
        ParamSpec("EK3_DRAG_BCOEF_Y", 0.0, minimum=0.0, maximum=1000.0),
        ParamSpec("EK3_DRAG_MCOEF", 0.0, minimum=0.0, maximum=1.0),
    )
    wind_message_id = mavlink.MAVLINK_MSG_ID_WIND
    default_streams_hz = {}
    estimator_delay_s = 10.0
    mode_rejected_result = arm_rejected_result = mavlink.MAV_RESULT_FAILED
    command_denied_result = mavlink.MAV_RESULT_FAILED
    set_mode_ack_command = mavlink.MAVLINK_MSG_ID_SET_MODE
    acks_on_every_link = False
    home_at_seq0 = float_frames_on_readback = legacy_requests_only = True
    mission_activation_s = 0.0
    keeps_seq_on_upload = True
    no_mission_total = 0
    reached_repeats = 0
    mission_finished_text = None
    mission_climbs_by_itself = follows_item_yaw = mission_start_arms = False
    rewinds_mission_after_landing = True  # to item 1
    setpoints_in_any_mode = False
    offboard_frames = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                                 mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED})
    offboard_holds_on_entry = faces_travel_without_yaw = True
    sweeps_corners = True
    legs_through_velocity_loop = False
    velocity_estimate_error = None  # its SITL's velocity and position agree within 0.02 m/s
    manual_refused_when_armed = False
    statustext_window_s = None
    estimator_ready_text = "EKF3 IMU0 is using GPS"
    boot_state_until_ready = False
    manual_input_in_every_mode = zero_position_until_ready = True
    arm_no_estimate_text = "PreArm: Need Position Estimate"
    arm_mode_text = "Arm: Mode not armable"
    armed_text = "Arming motors"
    disarmed_text = "Disarming motors ({})"
    capabilities = CAPS_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    firmware_version = (4 << 24) | (6 << 16) | (0 << 8) | 255
    vendor_id, product_id = 0x1209, 0x5740

    def stored_item(self, item: Item) -> Item:
        """As AP_Mission stores it: the params its command keeps, frame 3 (relative), 0
        (absolute, and every command without a location: DO_CHANGE_SPEED's frame 2 reads back
        0) or 10 (terrain), the altitude cut to whole centimetres. Fence vertices keep their
        count (param1) and lat/lon, in frame 0 at altitude 0."""
        if item.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            return replace(item, frame=mavlink.MAV_FRAME_GLOBAL, param2=0.0, param3=0.0,
                           param4=0.0, z=0.0)
        if item.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return item
        keep = _AP_KEPT_PARAMS.get(item.command)
        params = (item.param1, item.param2, item.param3, item.param4)
        p1, p2, p3, p4 = keep(params) if keep is not None else params
        frame, z = mavlink.MAV_FRAME_GLOBAL, 0.0
        if item.command in _AP_LOCATION_COMMANDS:
            frame = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if item.frame in _RELATIVE_FRAMES
                     else mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT if item.frame in _TERRAIN_FRAMES
                     else mavlink.MAV_FRAME_GLOBAL)
            z = _altitude_cm_cut(item.z)
        return replace(item, frame=frame, param1=p1, param2=p2, param3=p3, param4=p4, z=z,
                       autocontinue=1)

    def params_from_vehicle(self, v: VehicleParams) -> dict[str, float]:
        # As its SITL ships them, within the vehicle's limits: the agent never raises an
        # autopilot's limit (docs/autopilots.md#ardupilot-copter)
        return {"WPNAV_SPEED": 100 * min(ARDUPILOT_SHIPPED_SPEEDS_M_S[0], v.max_speed_m_s),
                "WPNAV_SPEED_UP": 100 * min(ARDUPILOT_SHIPPED_SPEEDS_M_S[1], v.max_climb_m_s),
                "WPNAV_SPEED_DN": 100 * min(ARDUPILOT_SHIPPED_SPEEDS_M_S[2], v.max_descent_m_s),
                "WPNAV_ACCEL": 100 * min(ARDUPILOT_SHIPPED_ACCEL_M_S2, v.max_accel_m_s2),
                "ATC_RATE_Y_MAX": math.degrees(v.max_yaw_rate_rad_s)}

    def vehicle_limits(self, p: ParamStore, base: VehicleParams) -> VehicleParams:
        tilt = math.radians(p["ANGLE_MAX"] / 100.0)
        return with_limits(
            base, max_climb_m_s=p["WPNAV_SPEED_UP"] / 100,
            max_descent_m_s=p["WPNAV_SPEED_DN"] / 100, max_accel_m_s2=p["WPNAV_ACCEL"] / 100,
            max_yaw_rate_rad_s=math.radians(p["ATC_RATE_Y_MAX"]),
            # Measured on the real ArduCopter SITL: a P loop of PSC_VELXY_P, jerk-limited.
            offboard_loop=VelocityLoop(1.0 / p["PSC_VELXY_P"], accel_m_s2=p["WPNAV_ACCEL"] / 100,
                                       jerk_m_s3=ARDUPILOT_JERK_M_S3),
            drag_linear_1_s=ARDUPILOT_DRAG[0], drag_quadratic_1_m=ARDUPILOT_DRAG[1],
            max_tilt_rad=tilt, wind_rejection_s=ARDUPILOT_WIND_REJECTION_S)

    def wind(self, p: ParamStore, turbulence_m_s: float) -> WindField:
        """SIM_WIND_*: SPD from DIR (compass, where it comes from), DIR_Z above the horizon,
        TURB (its own turbulence), TC (how fast changes take effect, at least 0.1 s), the
        height profile T (0 sqrt below T_ALT, 1 none, 2 linear by T_COEF)."""
        kind = {0: "sqrt", 1: "none", 2: "linear"}[int(p["SIM_WIND_T"])]
        return WindField(
            wind_towards_enu(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"], p["SIM_WIND_DIR_Z"]),
            p["SIM_WIND_TURB"], max(p["SIM_WIND_TC"], 0.1),
            WindProfile(kind, p["SIM_WIND_T_ALT"], p["SIM_WIND_T_COEF"]))

    def estimates_wind(self, p: ParamStore) -> bool:
        """With EKF3's drag fusion configured (measured with EK3_DRAG_BCOEF_X/Y 20 and
        EK3_DRAG_MCOEF 0.2: WIND from 90-91.5 degrees at 8.6-9.1 m/s in 8 m/s from 90)."""
        return (p["EK3_DRAG_BCOEF_X"] > 0 and p["EK3_DRAG_BCOEF_Y"] > 0) or \
            p["EK3_DRAG_MCOEF"] > 0

    def wind_params(self, speed_m_s: float, from_deg: float,
                    turbulence_m_s: float) -> dict[str, float]:
        return {"SIM_WIND_SPD": speed_m_s, "SIM_WIND_DIR": from_deg % 360.0,
                "SIM_WIND_TURB": turbulence_m_s}

    def cruise_m_s(self, p: ParamStore) -> float:
        return p["WPNAV_SPEED"] / 100.0

    def leg_jerk_m_s3(self, p: ParamStore) -> float:
        return p["WPNAV_JERK"]

    def vertical_accel_m_s2(self, p: ParamStore, up: bool) -> float:
        return p["WPNAV_ACCEL_Z"] / 100.0

    def leg_speed_cap_m_s(self, p: ParamStore, length: float, accel: float) -> float:
        """The peak of the leg's own S-curve from rest to rest: AC_WPNav blends a leg into the
        next by overlapping their S-curves, so a short leg is flown slowly (fitted:
        docs/autopilots.md#ardupilot-copter)."""
        jerk = p["WPNAV_JERK"]
        if length <= 0.0:
            return 0.0
        speed = (length * math.sqrt(jerk) / 2.0) ** (2.0 / 3.0)  # L = 2 v sqrt(v / j)
        if speed > accel * accel / jerk:  # reaching accel: L = v (v / a + a / j)
            b = accel / jerk
            speed = (-b + math.sqrt(b * b + 4.0 * length / accel)) * accel / 2.0
        return speed

    def corner_speed_m_s(self, p: ParamStore, turn_rad: float, cruise: float,
                         accel: float) -> float:
        """Straight on: cruise; 90 degrees: half of it, no faster than the arc allows at
        WPNAV_ACCEL (fitted: docs/autopilots.md#ardupilot-copter); back: a stop."""
        cos_turn = math.cos(turn_rad)
        share = 0.5 * (1.0 + cos_turn) * cruise
        arc = math.sqrt(accel * ARDUPILOT_CORNER_RADIUS_M)
        return min(cruise, max(cos_turn * cruise, min(share, arc), 0.0))

    def brake_speed_m_s(self, p: ParamStore, distance: float, end_speed: float, accel: float,
                        speed: float, accel_now: float) -> float:
        """AP's SCurve plans the whole brake: end_speed once a symmetric jerk-limited
        (WPNAV_JERK) brake at up to `accel`, begun after the acceleration it has is ramped
        down, needs the distance left (fitted: docs/autopilots.md#ardupilot-copter)."""
        jerk, vf = p["WPNAV_JERK"], end_speed
        ramp = abs(accel_now) / jerk
        # Accelerating: the speed and distance once the acceleration is ramped down; braking:
        # the speed the brake began at, and the distance flown since.
        top = speed + abs(accel_now) * ramp / 2.0
        ahead = math.copysign((speed + top) / 2.0 * ramp, accel_now)
        dv = top - vf
        if dv <= 0.0:
            return math.inf
        span = dv / accel + accel / jerk if dv > accel * accel / jerk else 2 * math.sqrt(dv / jerk)
        return vf if ahead + (top + vf) / 2.0 * span >= distance else math.inf
    def takeoff_z(self, requested: float, home_z: float, amsl_to_z: Callable[[float], float],
                  p: ParamStore) -> float | None:
        """param7 is above home and required."""
        if not math.isfinite(requested) or requested <= 0:
            return None
        return home_z + requested

    def land_speeds_m_s(self, p: ParamStore) -> tuple[float, float]:
        return p["LAND_SPEED"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0

    def return_altitude_m(self, p: ParamStore, distance_m: float, height_m: float) -> float:
        """mode_rtl.cpp compute_return_target: RTL_ALT (at least RTL_ALT_MIN 0.3 m), at least
        RTL_CLIMB_MIN above the current height; within the cone RTL_CONE_SLOPE (from 0.5) over
        home only what it allows (at least 2.5 m more); under an enabled altitude fence
        (FENCE_ALT_MAX less FENCE_MARGIN); never below the current height."""
        target = max(p["RTL_ALT"] / 100.0, 0.3, height_m + max(p["RTL_CLIMB_MIN"], 0.0) / 100.0)
        slope = p["RTL_CONE_SLOPE"]
        if slope >= 0.5:
            target = max(height_m, min(target, max(distance_m * slope, height_m + 2.5)))
        if p["FENCE_ENABLE"] == 1 and int(p["FENCE_TYPE"]) & 1:
            target = min(target, p["FENCE_ALT_MAX"] - p["FENCE_MARGIN"])
        return max(target, height_m)

    def acceptance_m(self, p: ParamStore) -> float:
        return p["WPNAV_RADIUS"] / 100.0

    def velocity_hold_s(self, p: ParamStore) -> float | None:
        return p["GUID_TIMEOUT"]

    def offboard_loss(self, p: ParamStore) -> tuple[float, str] | None:
        return None  # GUIDED stops after GUID_TIMEOUT instead

    def gcs_loss(self, p: ParamStore) -> tuple[float, str | None]:
        return p["FS_GCS_TIMEOUT"], _AP_GCS_ACTIONS.get(int(p["FS_GCS_ENABLE"]))

    fence_in_sys_status = True  # its SITL: present and healthy, enabled with FENCE_ENABLE

    def fence_rule(self, p: ParamStore) -> FenceRule | None:
        if p["FENCE_ENABLE"] != 1:
            return None
        kinds = int(p["FENCE_TYPE"])
        return FenceRule(_AP_FENCE_ACTIONS.get(int(p["FENCE_ACTION"])),
                         p["FENCE_ALT_MAX"] if kinds & 1 else None, polygons=bool(kinds & 4),
                         home_radius_m=p["FENCE_RADIUS"] if kinds & 2 else None)

    def auto_disarm_reason(self, p: ParamStore, on_ground_s: float, flew: bool, landed: bool,
                           behaviour: str) -> str | None:
        if flew and landed and behaviour in (LAND, RTL, MISSION):
            return "landed" if on_ground_s >= 1.0 else None
        limit = p["DISARM_DELAY"]
        if limit > 0 and on_ground_s >= limit:
            return "auto disarm"
        return None

