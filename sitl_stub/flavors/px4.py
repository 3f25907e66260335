"""The PX4 flavor: its modes (main / sub mode numbering), parameters, telemetry and policies
(see docs/autopilots.md for what was measured on its SITL)."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..vehicle import VehicleParams, VelocityLoop, WindField, with_limits
from .base import (
    CAPS_COMMON,
    HOLD,
    INT_PARAM_TYPES,
    LAND,
    MANUAL,
    MISSION,
    OFFBOARD,
    RTL,
    TAKEOFF,
    FenceRule,
    Flavor,
    ParamSpec,
    ParamStore,
    int_param,
)

PX4_SIH_DRAG_1_S = 1.0
"""The real PX4 SITL's (SIH) airframe drag against its velocity loop, fitted to its response
to 5 and 8 m/s offboard steps (bench/response_probe.py; velocity rms error 0.13 m/s)."""
PX4_SIH_VELOCITY_ERROR = ((0.26, 0.26, 0.17), (6.0, 6.0, 8.0), 6.0)
"""The real PX4 SITL's (SIH, EKF2) velocity estimate error, which it flies by: std and
correlation time per ENU axis, high-passed over 6 s since it has no lasting bias (std set for
0.19 / 0.14 m/s after the filter; measured: docs/autopilots.md#px4-offboard)."""
PX4_OFFBOARD_ACCEL_M_S2 = 8.0
PX4_OFFBOARD_JERK_M_S3 = 15.0
"""PX4 offboard velocity setpoints skip the trajectory generator: limited by tilt, fitted."""
PX4_SHIPPED_DESCENT_M_S = 1.5
"""MPC_Z_VEL_MAX_DN and MPC_Z_V_AUTO_DN as the real PX4 ships them (read off its SITL)."""


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


_PX4_MAIN_AUTO = 4
_PX4_LAND_DETECT_S = 1.0
"""PX4's land detector confirms ground contact about a second after arming: its SITL disarmed
11.0 s after arming without take-off with COM_DISARM_PRFLT 10."""
# PX4 NAV_DLL_ACT / COM_OBL_RC_ACT values the stub implements (PX4's numbering).
_PX4_DLL_ACTIONS = {0: None, 1: "hold", 2: "rtl", 3: "land"}
_PX4_GF_ACTIONS = {1: None, 2: "hold", 3: "rtl", 4: "land", 5: "land"}  # 4 terminate: land
_PX4_OBL_ACTIONS = {0: "hold", 1: "hold", 2: "hold", 3: "rtl", 4: "land", 5: "hold", 7: "disarm"}


class Px4(Flavor):
    name = "px4"
    autopilot = mavlink.MAV_AUTOPILOT_PX4
    modes = {
        "MANUAL": (_px4_mode(1), MANUAL),
        "ALTCTL": (_px4_mode(2), MANUAL),
        "POSCTL": (_px4_mode(3), MANUAL),
        "AUTO.TAKEOFF": (_px4_mode(4, 2), TAKEOFF),
        "AUTO.LOITER": (_px4_mode(4, 3), HOLD),
        "AUTO.MISSION": (_px4_mode(4, 4), MISSION),
        "AUTO.RTL": (_px4_mode(4, 5), RTL),
        "AUTO.LAND": (_px4_mode(4, 6), LAND),
        "OFFBOARD": (_px4_mode(6), OFFBOARD),
        "STABILIZED": (_px4_mode(7), MANUAL),
    }
    boot_mode = hold_mode = pause_mode = reposition_mode = "AUTO.LOITER"
    offboard_mode = "OFFBOARD"
    mission_mode = "AUTO.MISSION"
    rtl_mode = "AUTO.RTL"
    land_mode = "AUTO.LAND"
    takeoff_mode = "AUTO.TAKEOFF"
    not_armable_modes = frozenset({"AUTO.RTL", "AUTO.LAND", "MANUAL", "ALTCTL", "POSCTL",
                                   "STABILIZED"})
    params = (
        ParamSpec("MPC_XY_VEL_MAX", 12.0, minimum=0.5, maximum=20.0),
        ParamSpec("MPC_TILTMAX_AIR", 45.0, minimum=20.0, maximum=89.0),
        # SIH's wind (newer than the real PX4 of ../shared/autopilots, which has none): the
        # velocity the wind comes from, north and east.
        ParamSpec("SIH_WIND_N", 0.0, minimum=-100.0, maximum=100.0),
        ParamSpec("SIH_WIND_E", 0.0, minimum=-100.0, maximum=100.0),
        ParamSpec("MPC_XY_CRUISE", 5.0, minimum=0.5, maximum=20.0),
        ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, minimum=0.5, maximum=8.0),
        ParamSpec("MPC_Z_VEL_MAX_DN", PX4_SHIPPED_DESCENT_M_S, minimum=0.5, maximum=4.0),
        ParamSpec("MPC_ACC_HOR", 3.0, minimum=0.5, maximum=15.0),
        ParamSpec("MPC_JERK_AUTO", 4.0, minimum=1.0, maximum=80.0),
        ParamSpec("MPC_XY_TRAJ_P", 0.5, minimum=0.1, maximum=1.0),
        ParamSpec("MPC_XY_ERR_MAX", 2.0, minimum=0.1, maximum=10.0),
        ParamSpec("MPC_ACC_UP_MAX", 4.0, minimum=1.0, maximum=15.0),
        ParamSpec("MPC_ACC_DOWN_MAX", 3.0, minimum=1.0, maximum=15.0),
        ParamSpec("MPC_XY_P", 0.95, minimum=0.0, maximum=2.0),
        ParamSpec("MPC_XY_VEL_P_ACC", 1.8, minimum=1.2, maximum=5.0),
        ParamSpec("MPC_XY_VEL_I_ACC", 0.4, minimum=0.0, maximum=60.0),
        ParamSpec("MPC_Z_V_AUTO_DN", 1.5, minimum=0.5, maximum=4.0),
        ParamSpec("MPC_YAWRAUTO_MAX", 90.0, minimum=5.0, maximum=360.0),
        ParamSpec("MPC_LAND_SPEED", 0.7, minimum=0.2, maximum=2.0),
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, minimum=0.0, maximum=80.0),
        ParamSpec("NAV_ACC_RAD", 2.0, minimum=0.05, maximum=200.0),
        ParamSpec("RTL_RETURN_ALT", 60.0, minimum=0.0, maximum=150.0),
        ParamSpec("RTL_DESCEND_ALT", 30.0, minimum=2.0, maximum=100.0),  # stored: lands on
        ParamSpec("RTL_MIN_DIST", 10.0, minimum=0.5, maximum=100.0),
        int_param("RTL_CONE_ANG", 45, 0, 90, mavlink.MAV_PARAM_TYPE_INT32),
        int_param("RTL_TYPE", 0, 0, 0, mavlink.MAV_PARAM_TYPE_INT32),  # straight home only
        int_param("COM_OBL_RC_ACT", 5, 0, 7, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("COM_OF_LOSS_T", 1.0, minimum=0.0, maximum=60.0),
        # GCS-loss failsafe off, as PX4 ships (NAV_DLL_ACT 0 on the real SITL).
        int_param("NAV_DLL_ACT", 0, 0, 3, mavlink.MAV_PARAM_TYPE_INT32),
        int_param("COM_DL_LOSS_T", 10, 5, 300, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("COM_DISARM_LAND", 2.0, minimum=-1.0, maximum=20.0),
        ParamSpec("COM_DISARM_PRFLT", 10.0, minimum=-1.0, maximum=20.0),
        int_param("SYS_HITL", 0, 0, 2, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("GF_MAX_VER_DIST", 0.0, minimum=0.0, maximum=10000.0),
        # As its SITL ships: a breach switches to Hold (AUTO.LOITER), no prediction.
        int_param("GF_ACTION", 2, 0, 5, mavlink.MAV_PARAM_TYPE_INT32),
        int_param("GF_PREDICT", 0, 0, 1, mavlink.MAV_PARAM_TYPE_INT32),
    )
    default_streams_hz = {
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 25.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25.0,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 4.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 4.0,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    }
    estimator_delay_s = 5.0
    mode_rejected_result = arm_rejected_result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    command_denied_result = mavlink.MAV_RESULT_DENIED
    set_mode_ack_command = mavlink.MAV_CMD_DO_SET_MODE
    acks_on_every_link = True
    home_at_seq0 = float_frames_on_readback = legacy_requests_only = False
    mission_activation_s = 1.0
    no_mission_total = 65535
    reached_repeats = 9  # sent up to 10 times
    mission_finished_text = "Mission finished, loitering"
    mission_climbs_by_itself = follows_item_yaw = mission_start_arms = True
    rewinds_mission_after_landing = False
    setpoints_in_any_mode = True
    offboard_frames = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED})
    offboard_holds_on_entry = faces_travel_without_yaw = False
    sweeps_corners = False
    legs_through_velocity_loop = True
    velocity_estimate_error = PX4_SIH_VELOCITY_ERROR
    manual_refused_when_armed = True
    statustext_window_s = 2.5
    estimator_ready_text = None
    boot_state_until_ready = True
    manual_input_in_every_mode = zero_position_until_ready = False
    arm_no_estimate_text = "Arming denied: Resolve system health failures first"
    arm_mode_text = "Arming denied: not possible in this mode"
    armed_text = "Armed by external command"
    disarmed_text = "Disarmed by {}"  # "Disarmed by auto preflight disarming" on its SITL
    capabilities = CAPS_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    firmware_version = (1 << 24) | (15 << 16) | (0 << 8) | 255
    vendor_id, product_id = 0x26AC, 0x0011

    def mode_from_custom(self, custom_mode: int) -> str | None:
        return self._mode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def mode_from_command(self, param2: float, param3: float) -> str | None:
        if not math.isfinite(param2):
            return None
        return self._mode(int(param2), int(param3) if math.isfinite(param3) else 0)

    def _mode(self, main: int, sub: int) -> str | None:
        for name, (number, _) in self.modes.items():
            m, s = (number >> 16) & 0xFF, (number >> 24) & 0xFF
            if m == main and (main != _PX4_MAIN_AUTO or s == sub or (sub == 0 and s == 3)):
                return name
        return None

    def encode_param(self, spec: ParamSpec, value: float) -> float:
        """PX4 sends integers bytewise."""
        if spec.integer:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def decode_param(self, spec: ParamSpec, raw: float, raw_type: int) -> float:
        if spec.integer and raw_type in INT_PARAM_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)

    def params_from_vehicle(self, v: VehicleParams) -> dict[str, float]:
        return {"MPC_XY_VEL_MAX": v.max_speed_m_s, "MPC_XY_CRUISE": min(5.0, v.max_speed_m_s),
                "MPC_Z_VEL_MAX_UP": v.max_climb_m_s,
                # PX4 ships 1.5 m/s and the agent never raises an autopilot's limit
                # (docs/autopilots.md#the-stub-beside-the-real-ones)
                "MPC_Z_VEL_MAX_DN": min(PX4_SHIPPED_DESCENT_M_S, v.max_descent_m_s),
                "MPC_ACC_HOR": v.max_accel_m_s2,
                "MPC_Z_V_AUTO_DN": min(PX4_SHIPPED_DESCENT_M_S, v.max_descent_m_s),
                "MPC_YAWRAUTO_MAX": math.degrees(v.max_yaw_rate_rad_s)}

    def vehicle_limits(self, p: ParamStore, base: VehicleParams) -> VehicleParams:
        tilt = math.radians(p["MPC_TILTMAX_AIR"])
        # The velocity loop as fitted to the real PX4 SITL: a PI of MPC_XY_VEL_P_ACC / _I_ACC
        # against the SIH airframe's drag (docs/autopilots.md#px4-offboard); offboard
        # setpoints at its own tilt-limited acceleration.
        return with_limits(
            base, max_speed_m_s=p["MPC_XY_VEL_MAX"], max_climb_m_s=p["MPC_Z_VEL_MAX_UP"],
            max_descent_m_s=p["MPC_Z_VEL_MAX_DN"], max_accel_m_s2=p["MPC_ACC_HOR"],
            max_yaw_rate_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
            max_jerk_m_s3=p["MPC_JERK_AUTO"],
            offboard_loop=VelocityLoop(
                1.0 / p["MPC_XY_VEL_P_ACC"], PX4_SIH_DRAG_1_S, p["MPC_XY_VEL_I_ACC"],
                PX4_OFFBOARD_ACCEL_M_S2, PX4_OFFBOARD_JERK_M_S3),
            # SIH's linear drag, -SIH_KDV (v + wind) / SIH_MASS. Its velocity loop sees what the
            # wind does to the airframe in its estimate and cancels it at its P gain's rate
            # (no wind on the real PX4 here to fit against: ArduPilot's GUIDED took 0.5 s).
            drag_linear_1_s=PX4_SIH_DRAG_1_S, max_tilt_rad=tilt,
            wind_rejection_s=1.0 / p["MPC_XY_VEL_P_ACC"])

    wind_message_id = mavlink.MAVLINK_MSG_ID_WIND_COV

    def wind(self, p: ParamStore, turbulence_m_s: float) -> WindField:
        """SIH_WIND_N / _E: the velocity the wind comes from (SIH's air-relative velocity is
        v + wind); steady, so turbulence is the stub's own."""
        return WindField((-p["SIH_WIND_E"], -p["SIH_WIND_N"], 0.0), turbulence_m_s)

    def wind_params(self, speed_m_s: float, from_deg: float,
                    turbulence_m_s: float) -> dict[str, float]:
        b = math.radians(from_deg)
        return {"SIH_WIND_N": speed_m_s * math.cos(b), "SIH_WIND_E": speed_m_s * math.sin(b)}

    def cruise_m_s(self, p: ParamStore) -> float:
        return p["MPC_XY_CRUISE"]

    def leg_jerk_m_s3(self, p: ParamStore) -> float:
        return p["MPC_JERK_AUTO"]

    def vertical_accel_m_s2(self, p: ParamStore, up: bool) -> float:
        return p["MPC_ACC_UP_MAX"] if up else p["MPC_ACC_DOWN_MAX"]

    def trajectory_error_max_m(self, p: ParamStore) -> float | None:
        """PositionSmoothing's time stretch: 1 - error / MPC_XY_ERR_MAX."""
        return p["MPC_XY_ERR_MAX"]

    def trajectory_gain_1_s(self, p: ParamStore) -> float:
        return p["MPC_XY_P"]

    def corner_speed_m_s(self, p: ParamStore, turn_rad: float, cruise: float,
                         accel: float) -> float:
        """TrajMath computeMaxSpeedInWaypoint: a turn within NAV_ACC_RAD at MPC_XY_TRAJ_P of
        the acceleration (alpha, the angle between the legs, is pi - turn)."""
        alpha = min(max(math.pi - turn_rad, 0.0), math.pi - 1e-6)
        turn = math.sqrt(p["MPC_XY_TRAJ_P"] * accel * p["NAV_ACC_RAD"] * math.tan(alpha / 2))
        return min(turn, cruise)

    def brake_speed_m_s(self, p: ParamStore, distance: float, end_speed: float, accel: float,
                        speed: float, accel_now: float) -> float:
        """TrajMath computeMaxSpeedFromDistance, which its trajectory follows: constant
        deceleration after a conservative jerk-limited ramp (measured:
        docs/autopilots.md#px4-mission-mode)."""
        b = 4.0 * accel * accel / p["MPC_JERK_AUTO"]
        c = -2.0 * accel * max(distance, 0.0) - end_speed * end_speed
        return max(0.5 * (-b + math.sqrt(b * b - 4.0 * c)), end_speed)

    def default_takeoff_alt_m(self, p: ParamStore) -> float:
        return p["MIS_TAKEOFF_ALT"]

    def takeoff_z(self, requested: float, home_z: float, amsl_to_z: Callable[[float], float],
                  p: ParamStore) -> float | None:
        """param7 is AMSL; NaN or not above home: MIS_TAKEOFF_ALT above home."""
        z = home_z + p["MIS_TAKEOFF_ALT"]
        if math.isfinite(requested):
            requested_z = amsl_to_z(requested)
            if requested_z > home_z + 0.5:
                z = requested_z
        return z

    def land_speeds_m_s(self, p: ParamStore) -> tuple[float, float]:
        return p["MPC_LAND_SPEED"], p["MPC_Z_VEL_MAX_DN"]

    def return_altitude_m(self, p: ParamStore, distance_m: float, height_m: float) -> float:
        """navigator/rtl.cpp computeReturnAltitude: RTL_RETURN_ALT, but within RTL_MIN_DIST of
        home only the cone of half-angle RTL_CONE_ANG over it (at least twice NAV_ACC_RAD;
        within NAV_ACC_RAD twice the distance); never below the current height. Cone 0: no
        cone."""
        ret, cone = p["RTL_RETURN_ALT"], p["RTL_CONE_ANG"]
        if cone <= 0:
            return max(height_m, ret)
        acc, alt = p["NAV_ACC_RAD"], ret
        if distance_m <= acc:
            alt = 2.0 * distance_m
        else:
            if distance_m <= p["RTL_MIN_DIST"]:
                alt = min(distance_m / math.tan(math.radians(min(max(cone, 1.0), 89.0))), alt)
            alt = max(alt, 2.0 * acc)
        return height_m if alt < height_m else min(alt, ret)

    def acceptance_m(self, p: ParamStore) -> float:
        return p["NAV_ACC_RAD"]

    def velocity_hold_s(self, p: ParamStore) -> float | None:
        return None  # the offboard failsafe handles setpoints that stop

    def offboard_loss(self, p: ParamStore) -> tuple[float, str] | None:
        return p["COM_OF_LOSS_T"], _PX4_OBL_ACTIONS.get(int(p["COM_OBL_RC_ACT"]), "hold")

    def gcs_loss(self, p: ParamStore) -> tuple[float, str | None]:
        return p["COM_DL_LOSS_T"], _PX4_DLL_ACTIONS.get(int(p["NAV_DLL_ACT"]))

    fence_in_sys_status = False  # its SITL reported no geofence bit, fence or not

    def fence_rule(self, p: ParamStore) -> FenceRule | None:
        action = int(p["GF_ACTION"])
        if action == 0:
            return None
        return FenceRule(_PX4_GF_ACTIONS.get(action), p["GF_MAX_VER_DIST"] or None,
                         predict=p["GF_PREDICT"] == 1,
                         breach_text="Geofence: approaching or outside geofence")

    def auto_disarm_reason(self, p: ParamStore, on_ground_s: float, flew: bool, landed: bool,
                           behaviour: str) -> str | None:
        limit = p["COM_DISARM_LAND"] if flew else p["COM_DISARM_PRFLT"] + _PX4_LAND_DETECT_S
        if limit > 0 and on_ground_s >= limit:
            return "landing" if flew else "auto preflight disarming"
        return None

