"""What differs between the PX4 and ArduPilot Copter flavors: mode numbering, parameters,
default telemetry, protocol details. Data only; the behaviour lives in autopilot.py.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

# Behaviours the autopilot implements; each flavor's modes map onto one of them.
HOLD, TAKEOFF, MISSION, RTL, LAND, OFFBOARD, MANUAL = (
    "hold", "takeoff", "mission", "rtl", "land", "offboard", "manual")

# Telemetry the stub can produce (id -> name), streamed or on request.
STREAMABLE = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME",
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: "MISSION_CURRENT",
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: "GPS_GLOBAL_ORIGIN",
    mavlink.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
}

# REQUEST_DATA_STREAM groups (ArduPilot's SRx_ parameters), for clients such as MAVProxy.
DATA_STREAM_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME),
}
DATA_STREAM_GROUPS[mavlink.MAV_DATA_STREAM_ALL] = tuple(
    m for group in DATA_STREAM_GROUPS.values() for m in group)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its default, whether it is an integer, and its valid range."""

    name: str
    default: float
    integer: bool = False
    minimum: float = -math.inf
    maximum: float = math.inf
    mav_type: int = mavlink.MAV_PARAM_TYPE_REAL32


def _int(name: str, default: int, lo: float, hi: float, mav_type: int) -> ParamSpec:
    return ParamSpec(name, float(default), True, lo, hi, mav_type)


@dataclass(frozen=True)
class Flavor:
    """One autopilot's conventions."""

    name: str
    autopilot: int
    modes: dict[str, tuple[int, str]]
    """Mode name -> (custom_mode, behaviour)."""
    boot_mode: str
    hold_mode: str
    offboard_mode: str
    mission_mode: str
    rtl_mode: str
    land_mode: str
    takeoff_mode: str | None
    params: tuple[ParamSpec, ...]
    default_streams_hz: dict[int, float]
    """Sent on every link without being asked."""
    estimator_delay_s: float
    """Seconds after boot until GPS and position estimate are usable (arming possible)."""
    mode_rejected_result: int
    arm_rejected_result: int
    set_mode_ack_command: int
    """COMMAND_ACK.command answering a SET_MODE message."""
    home_at_seq0: bool
    legacy_requests_only: bool
    """True: always MISSION_REQUEST; False: MISSION_REQUEST_INT after the first ITEM_INT."""
    not_armable_modes: frozenset[str] = field(default_factory=frozenset)
    offboard_frames: frozenset[int] = field(default_factory=frozenset)
    capabilities: int = 0

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def behaviour(self, mode: str) -> str:
        return self.modes[mode][1]

    def mode_from_custom(self, custom_mode: int) -> str | None:
        """Mode name of a full custom_mode (HEARTBEAT / SET_MODE encoding)."""
        if self.name == "px4":
            return self._px4_mode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        for name, (number, _) in self.modes.items():
            if number == custom_mode:
                return name
        return None

    def mode_from_command(self, param2: float, param3: float) -> str | None:
        """Mode name of MAV_CMD_DO_SET_MODE's custom mode / sub mode parameters."""
        if not math.isfinite(param2):
            return None
        if self.name == "px4":
            sub = int(param3) if math.isfinite(param3) else 0
            return self._px4_mode(int(param2), sub)
        return self.mode_from_custom(int(param2))

    def _px4_mode(self, main: int, sub: int) -> str | None:
        for name, (number, _) in self.modes.items():
            m, s = (number >> 16) & 0xFF, (number >> 24) & 0xFF
            if m == main and (main != PX4_MAIN_AUTO or s == sub or (sub == 0 and s == 3)):
                return name
        return None

    def encode_param(self, spec: ParamSpec, value: float) -> float:
        """PARAM_VALUE.param_value: PX4 sends integers bytewise, ArduPilot casts them."""
        if spec.integer and self.name == "px4":
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def decode_param(self, spec: ParamSpec, raw: float, raw_type: int) -> float:
        if spec.integer and self.name == "px4" and raw_type in _INT_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)


_INT_TYPES = {mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
              mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT8,
              mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT32}

PX4_MAIN_AUTO = 4


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


# PX4 NAV_DLL_ACT / COM_OBL_RC_ACT values used by the stub (PX4's numbering).
PX4_DLL_ACTIONS = {0: None, 1: "hold", 2: "rtl", 3: "land"}
PX4_OBL_ACTIONS = {0: "hold", 1: "hold", 2: "hold", 3: "rtl", 4: "land", 5: "hold", 7: "disarm"}
# ArduPilot FS_GCS_ENABLE values (1 RTL, 5 land; 0 disabled).
AP_GCS_ACTIONS = {0: None, 1: "rtl", 2: "rtl", 3: "rtl", 4: "rtl", 5: "land", 6: "land"}

_CAPS_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

PX4 = Flavor(
    name="px4",
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    modes={
        "MANUAL": (_px4(1), MANUAL),
        "ALTCTL": (_px4(2), MANUAL),
        "POSCTL": (_px4(3), MANUAL),
        "AUTO.TAKEOFF": (_px4(4, 2), TAKEOFF),
        "AUTO.LOITER": (_px4(4, 3), HOLD),
        "AUTO.MISSION": (_px4(4, 4), MISSION),
        "AUTO.RTL": (_px4(4, 5), RTL),
        "AUTO.LAND": (_px4(4, 6), LAND),
        "OFFBOARD": (_px4(6), OFFBOARD),
        "STABILIZED": (_px4(7), MANUAL),
    },
    boot_mode="AUTO.LOITER",
    hold_mode="AUTO.LOITER",
    offboard_mode="OFFBOARD",
    mission_mode="AUTO.MISSION",
    rtl_mode="AUTO.RTL",
    land_mode="AUTO.LAND",
    takeoff_mode="AUTO.TAKEOFF",
    params=(
        ParamSpec("MPC_XY_VEL_MAX", 12.0, minimum=0.5, maximum=20.0),
        ParamSpec("MPC_XY_CRUISE", 5.0, minimum=0.5, maximum=20.0),
        ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, minimum=0.5, maximum=8.0),
        ParamSpec("MPC_Z_VEL_MAX_DN", 2.0, minimum=0.5, maximum=4.0),
        ParamSpec("MPC_ACC_HOR", 3.0, minimum=0.5, maximum=15.0),
        ParamSpec("MPC_YAWRAUTO_MAX", 90.0, minimum=5.0, maximum=360.0),
        ParamSpec("MPC_LAND_SPEED", 0.7, minimum=0.2, maximum=2.0),
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, minimum=0.0, maximum=80.0),
        ParamSpec("NAV_ACC_RAD", 2.0, minimum=0.05, maximum=200.0),
        ParamSpec("RTL_RETURN_ALT", 60.0, minimum=0.0, maximum=150.0),
        _int("COM_OBL_RC_ACT", 5, 0, 7, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("COM_OF_LOSS_T", 1.0, minimum=0.0, maximum=60.0),
        _int("NAV_DLL_ACT", 2, 0, 3, mavlink.MAV_PARAM_TYPE_INT32),
        _int("COM_DL_LOSS_T", 10, 5, 300, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("COM_DISARM_LAND", 2.0, minimum=-1.0, maximum=20.0),
        ParamSpec("COM_DISARM_PRFLT", 10.0, minimum=-1.0, maximum=20.0),
        _int("SYS_HITL", 0, 0, 2, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("GF_MAX_VER_DIST", 0.0, minimum=0.0, maximum=10000.0),  # stored, not enforced
    ),
    default_streams_hz={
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
    },
    estimator_delay_s=5.0,
    mode_rejected_result=mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
    arm_rejected_result=mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
    set_mode_ack_command=mavlink.MAV_CMD_DO_SET_MODE,
    home_at_seq0=False,
    legacy_requests_only=False,
    not_armable_modes=frozenset({"AUTO.RTL", "AUTO.LAND", "MANUAL", "ALTCTL", "POSCTL",
                                 "STABILIZED"}),
    offboard_frames=frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED}),
    capabilities=_CAPS_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
)

ARDUPILOT = Flavor(
    name="ardupilot",
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={
        "STABILIZE": (0, MANUAL),
        "ALT_HOLD": (2, MANUAL),
        "AUTO": (3, MISSION),
        "GUIDED": (4, OFFBOARD),
        "LOITER": (5, HOLD),
        "RTL": (6, RTL),
        "LAND": (9, LAND),
        "POSHOLD": (16, HOLD),
        "BRAKE": (17, HOLD),
    },
    boot_mode="STABILIZE",
    hold_mode="LOITER",
    offboard_mode="GUIDED",
    mission_mode="AUTO",
    rtl_mode="RTL",
    land_mode="LAND",
    takeoff_mode=None,
    params=(
        ParamSpec("WPNAV_SPEED", 500.0, minimum=20.0, maximum=2000.0),
        ParamSpec("WPNAV_SPEED_UP", 250.0, minimum=10.0, maximum=1000.0),
        ParamSpec("WPNAV_SPEED_DN", 150.0, minimum=10.0, maximum=500.0),
        ParamSpec("WPNAV_ACCEL", 250.0, minimum=50.0, maximum=500.0),
        ParamSpec("WPNAV_RADIUS", 200.0, minimum=5.0, maximum=1000.0),
        ParamSpec("RTL_ALT", 1500.0, minimum=200.0, maximum=300000.0),
        ParamSpec("LAND_SPEED", 50.0, minimum=30.0, maximum=200.0),
        _int("FS_GCS_ENABLE", 1, 0, 7, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("FS_GCS_TIMEOUT", 5.0, minimum=2.0, maximum=120.0),
        ParamSpec("GUID_TIMEOUT", 3.0, minimum=0.1, maximum=5.0),
        _int("DISARM_DELAY", 10, 0, 127, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("ATC_RATE_Y_MAX", 90.0, minimum=1.0, maximum=1080.0),
        # Geofence: stored (a ground station sets them with the fence), not enforced.
        ParamSpec("FENCE_ALT_MAX", 100.0, minimum=10.0, maximum=1000.0),
        _int("FENCE_TYPE", 7, 0, 15, mavlink.MAV_PARAM_TYPE_INT8),
        _int("FENCE_ENABLE", 0, 0, 1, mavlink.MAV_PARAM_TYPE_INT8),
    ),
    default_streams_hz={},
    estimator_delay_s=10.0,
    mode_rejected_result=mavlink.MAV_RESULT_FAILED,
    arm_rejected_result=mavlink.MAV_RESULT_FAILED,
    set_mode_ack_command=mavlink.MAVLINK_MSG_ID_SET_MODE,
    home_at_seq0=True,
    legacy_requests_only=True,
    not_armable_modes=frozenset({"AUTO", "RTL", "LAND"}),
    offboard_frames=frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                               mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED}),
    capabilities=_CAPS_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
)

FLAVORS = {"px4": PX4, "ardupilot": ARDUPILOT}
