"""What differs between the PX4 and ArduPilot Copter flavors: mode numbering, parameters,
default telemetry, protocol details, and the policies where the two autopilots behave
differently. The rest of the stub asks its flavor instead of testing which autopilot it is.
"""

from __future__ import annotations

import math
import struct
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import Field, dataclass, replace
from typing import Any, ClassVar, Protocol, TypeVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .vehicle import VehicleParams, VelocityLoop, with_limits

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


class StoredItem(Protocol):
    """What a flavor reads of a mission item (mission.Item, a frozen dataclass)."""

    __dataclass_fields__: ClassVar[dict[str, Field[Any]]]  # a dataclass: `replace` takes it

    @property
    def mission_type(self) -> int: ...
    @property
    def command(self) -> int: ...
    @property
    def frame(self) -> int: ...
    @property
    def param1(self) -> float: ...
    @property
    def param2(self) -> float: ...
    @property
    def param3(self) -> float: ...
    @property
    def param4(self) -> float: ...
    @property
    def z(self) -> float: ...


Item = TypeVar("Item", bound=StoredItem)


@dataclass(frozen=True)
class FenceRule:
    """How a flavor enforces its fence now (from its parameters)."""

    action: str | None
    """hold | rtl | land; None: breaches are only reported."""
    max_altitude_m: float | None
    """Ceiling above home (None: none)."""
    polygons: bool = True
    """The fence list's zones count (ArduPilot: FENCE_TYPE bit 4)."""
    home_radius_m: float | None = None
    """A circle around home the vehicle must stay in (ArduPilot FENCE_RADIUS, type bit 2)."""
    predict: bool = False
    """Test the point where the vehicle would stop (PX4 GF_PREDICT)."""
    breach_text: str = "Fence breached"


class ParamStore(Protocol):
    """What a flavor reads of the parameters (params.ParamStore): a value by name."""

    def __getitem__(self, name: str) -> float: ...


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


_INT_TYPES = {mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
              mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT8,
              mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT32}

_CAPS_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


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


class Flavor(ABC):
    """One autopilot's conventions and policies (class attributes, shared by all vehicles)."""

    name: ClassVar[str]
    autopilot: ClassVar[int]
    modes: ClassVar[dict[str, tuple[int, str]]]  # mode name -> (custom_mode, behaviour)
    boot_mode: ClassVar[str]
    hold_mode: ClassVar[str]
    offboard_mode: ClassVar[str]
    mission_mode: ClassVar[str]
    rtl_mode: ClassVar[str]
    land_mode: ClassVar[str]
    takeoff_mode: ClassVar[str | None]
    """None: MAV_CMD_NAV_TAKEOFF climbs within the offboard (GUIDED) mode, armed and on the
    ground, until a setpoint comes."""
    pause_mode: ClassVar[str]  # where MAV_CMD_DO_PAUSE_CONTINUE 0 goes
    sticks_low_modes: ClassVar[frozenset[str]] = frozenset()
    """Modes that fly the pilot's sticks; with no RC the throttle stick reads low, and the
    vehicle descends at sticks_low_descent_m_s until it lands."""
    sticks_low_descent_m_s: ClassVar[float] = 2.5
    reposition_mode: ClassVar[str]  # where DO_REPOSITION flies (entered with CHANGE_MODE)
    not_armable_modes: ClassVar[frozenset[str]]
    params: ClassVar[tuple[ParamSpec, ...]]
    default_streams_hz: ClassVar[dict[int, float]]  # sent on every link without being asked
    estimator_delay_s: ClassVar[float]
    """Seconds after boot until GPS and position estimate are usable (arming possible)."""
    mode_rejected_result: ClassVar[int]
    arm_rejected_result: ClassVar[int]
    command_denied_result: ClassVar[int]  # MISSION_START without a mission and the like
    set_mode_ack_command: ClassVar[int]  # COMMAND_ACK.command answering a SET_MODE message
    home_at_seq0: ClassVar[bool]
    float_frames_on_readback: ClassVar[bool]  # GLOBAL_RELATIVE_ALT = 3 even in ITEM_INT
    legacy_requests_only: ClassVar[bool]
    """True: always MISSION_REQUEST; False: MISSION_REQUEST_INT after the first ITEM_INT."""
    mission_activation_s: ClassVar[float]
    """Delay between a mission's ACK and MISSION_CURRENT (and MISSION_START) knowing it."""
    no_mission_total: ClassVar[int]  # MISSION_CURRENT.total without a mission
    reached_repeats: ClassVar[int]  # MISSION_ITEM_REACHED sent again, once a second
    mission_finished_text: ClassVar[str | None]
    """Said when a mission ends in the air, then it holds in hold_mode; None: it hovers on in
    the mission mode."""
    mission_climbs_by_itself: ClassVar[bool]
    """A mission started on the ground climbs to the takeoff altitude before its first leg;
    False: it stays on the ground without a takeoff item."""
    follows_item_yaw: ClassVar[bool]  # NAV_WAYPOINT param4; False: faces the next waypoint
    rewinds_mission_after_landing: ClassVar[bool]
    mission_start_arms: ClassVar[bool]  # MISSION_START while disarmed; False: it fails
    setpoints_in_any_mode: ClassVar[bool]
    """Setpoints are stored in any mode (OFFBOARD needs them before the switch); False: only in
    the offboard mode, armed and in the air."""
    offboard_frames: ClassVar[frozenset[int]]
    offboard_holds_on_entry: ClassVar[bool]  # holds position until a setpoint comes
    legs_through_velocity_loop: ClassVar[bool]
    """Mission legs meet the offboard velocity loop too (PX4: its trajectory waits for a
    vehicle that lags, MPC_XY_ERR_MAX; see docs/autopilots.md#px4-mission-mode)."""
    sweeps_corners: ClassVar[bool]
    """Leaves the legs for an arc before a corner (ArduPilot, 1.6-1.7 m inside a 90 degree
    one); False: it turns once within the acceptance radius (PX4)."""
    velocity_estimate_error: ClassVar[tuple[tuple[float, float, float],
                                            tuple[float, float, float], float] | None]
    """(std m/s, correlation s) per ENU axis of the error of the velocity it estimates, flies
    by and reports, and the time over which it has no bias (None: exact)."""
    faces_travel_without_yaw: ClassVar[bool]  # setpoints that ignore yaw turn it to travel
    manual_refused_when_armed: ClassVar[bool]  # no RC: position control modes refused
    statustext_window_s: ClassVar[float | None]
    """STATUSTEXT only to links that sent a GCS HEARTBEAT within this time; None: to all."""
    estimator_ready_text: ClassVar[str | None]
    boot_state_until_ready: ClassVar[bool]  # HEARTBEAT system_status BOOT, not STANDBY
    manual_input_in_every_mode: ClassVar[bool]  # HEARTBEAT MANUAL_INPUT_ENABLED
    zero_position_until_ready: ClassVar[bool]  # GLOBAL_POSITION_INT lat = lon = 0
    arm_no_estimate_text: ClassVar[str]
    arm_mode_text: ClassVar[str]
    armed_text: ClassVar[str]
    disarmed_text: ClassVar[str]  # a format with the reason
    capabilities: ClassVar[int]
    firmware_version: ClassVar[int]
    vendor_id: ClassVar[int]
    product_id: ClassVar[int]

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def behaviour(self, mode: str) -> str:
        return self.modes[mode][1]

    def mode_from_custom(self, custom_mode: int) -> str | None:
        """Mode name of a full custom_mode (HEARTBEAT / SET_MODE encoding)."""
        for name, (number, _) in self.modes.items():
            if number == custom_mode:
                return name
        return None

    def mode_from_command(self, param2: float, param3: float) -> str | None:
        """Mode name of MAV_CMD_DO_SET_MODE's custom mode / sub mode parameters."""
        if not math.isfinite(param2):
            return None
        return self.mode_from_custom(int(param2))

    def encode_param(self, spec: ParamSpec, value: float) -> float:
        """PARAM_VALUE.param_value of a value."""
        return float(value)

    def stored_item(self, item: Item) -> Item:
        """What the autopilot keeps of an uploaded mission or fence item (and reads back)."""
        return item

    def decode_param(self, spec: ParamSpec, raw: float, raw_type: int) -> float:
        return float(raw)

    @abstractmethod
    def params_from_vehicle(self, v: VehicleParams) -> dict[str, float]:
        """Boot values of the parameters that set the vehicle's limits."""

    @abstractmethod
    def vehicle_limits(self, p: ParamStore, base: VehicleParams) -> VehicleParams:
        """The vehicle's limits as the parameters set them."""

    @abstractmethod
    def cruise_m_s(self, p: ParamStore) -> float:
        """Horizontal speed of missions and goto legs."""

    @abstractmethod
    def leg_jerk_m_s3(self, p: ParamStore) -> float:
        """Jerk limit of the speed along a mission leg (its S-curve)."""

    def trajectory_error_max_m(self, p: ParamStore) -> float | None:
        """How far a mission's trajectory may lead the vehicle before it waits (None: no
        limit)."""
        return None

    def trajectory_gain_1_s(self, p: ParamStore) -> float:
        """Velocity added per metre the vehicle trails its mission trajectory (its position
        loop, where the legs meet the velocity loop)."""
        return 0.0

    def leg_speed_cap_m_s(self, p: ParamStore, length: float, accel: float) -> float:
        """The fastest a mission flies along (and into, and out of) a leg this long."""
        return math.inf

    @abstractmethod
    def vertical_accel_m_s2(self, p: ParamStore, up: bool) -> float:
        """A mission's vertical acceleration limit (climbing or descending)."""

    @abstractmethod
    def corner_speed_m_s(self, p: ParamStore, turn_rad: float, cruise: float,
                         accel: float) -> float:
        """Speed a mission keeps through a waypoint where the track turns by turn_rad."""

    @abstractmethod
    def brake_speed_m_s(self, p: ParamStore, distance: float, end_speed: float, accel: float,
                        speed: float, accel_now: float) -> float:
        """The speed to aim at along a leg `distance` metres before a point to pass at
        end_speed, flying at `speed` with `accel_now` along it (jerk- and accel-limited
        braking as the autopilot plans it; inf: no need to brake yet)."""

    def default_takeoff_alt_m(self, p: ParamStore) -> float:
        """Climb of a takeoff mode entered without an altitude, and of a mission's own climb."""
        return 2.5

    @abstractmethod
    def takeoff_z(self, requested: float, home_z: float, amsl_to_z: Callable[[float], float],
                  p: ParamStore) -> float | None:
        """Target z of MAV_CMD_NAV_TAKEOFF with param7 `requested`; None: refused."""

    @abstractmethod
    def land_speeds_m_s(self, p: ParamStore) -> tuple[float, float]:
        """Descent speed (below 10 m, above) of a landing."""

    @abstractmethod
    def rtl_alt_m(self, p: ParamStore) -> float:
        """Return altitude above home."""

    @abstractmethod
    def acceptance_m(self, p: ParamStore) -> float:
        """Waypoint acceptance radius unless the item gives one."""

    @abstractmethod
    def velocity_hold_s(self, p: ParamStore) -> float | None:
        """How long a velocity setpoint holds before it stops; None: until the next one."""

    @abstractmethod
    def offboard_loss(self, p: ParamStore) -> tuple[float, str] | None:
        """(timeout, action) of the offboard failsafe when setpoints stop; None: none."""

    @abstractmethod
    def gcs_loss(self, p: ParamStore) -> tuple[float, str | None]:
        """(timeout, action or None) of the ground-station heartbeat failsafe."""

    @abstractmethod
    def fence_rule(self, p: ParamStore) -> FenceRule | None:
        """How the fence is enforced now; None: it is not."""

    fence_in_sys_status: ClassVar[bool]
    """SYS_STATUS reports the geofence (present; enabled; healthy unless breached)."""

    @abstractmethod
    def auto_disarm_reason(self, p: ParamStore, on_ground_s: float, flew: bool, landed: bool,
                           behaviour: str) -> str | None:
        """Why it disarms by itself after `on_ground_s` on the ground (None: not yet).
        flew: it left the ground since arming; landed: that flight ended in a landing."""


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
        _int("COM_OBL_RC_ACT", 5, 0, 7, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("COM_OF_LOSS_T", 1.0, minimum=0.0, maximum=60.0),
        # GCS-loss failsafe off, as PX4 ships (NAV_DLL_ACT 0 on the real SITL).
        _int("NAV_DLL_ACT", 0, 0, 3, mavlink.MAV_PARAM_TYPE_INT32),
        _int("COM_DL_LOSS_T", 10, 5, 300, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("COM_DISARM_LAND", 2.0, minimum=-1.0, maximum=20.0),
        ParamSpec("COM_DISARM_PRFLT", 10.0, minimum=-1.0, maximum=20.0),
        _int("SYS_HITL", 0, 0, 2, mavlink.MAV_PARAM_TYPE_INT32),
        ParamSpec("GF_MAX_VER_DIST", 0.0, minimum=0.0, maximum=10000.0),
        # As its SITL ships: a breach switches to Hold (AUTO.LOITER), no prediction.
        _int("GF_ACTION", 2, 0, 5, mavlink.MAV_PARAM_TYPE_INT32),
        _int("GF_PREDICT", 0, 0, 1, mavlink.MAV_PARAM_TYPE_INT32),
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
    capabilities = _CAPS_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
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
        if spec.integer and raw_type in _INT_TYPES:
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
                PX4_OFFBOARD_ACCEL_M_S2, PX4_OFFBOARD_JERK_M_S3))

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

    def rtl_alt_m(self, p: ParamStore) -> float:
        return p["RTL_RETURN_ALT"]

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
        ParamSpec("RTL_ALT", 1500.0, minimum=200.0, maximum=300000.0),
        ParamSpec("LAND_SPEED", 50.0, minimum=30.0, maximum=200.0),
        _int("FS_GCS_ENABLE", 0, 0, 7, mavlink.MAV_PARAM_TYPE_INT8),  # off, as it ships
        ParamSpec("FS_GCS_TIMEOUT", 5.0, minimum=2.0, maximum=120.0),
        ParamSpec("GUID_TIMEOUT", 3.0, minimum=0.1, maximum=5.0),
        _int("DISARM_DELAY", 10, 0, 127, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("ATC_RATE_Y_MAX", 90.0, minimum=1.0, maximum=1080.0),
        # Geofence as its SITL ships: off; once enabled, a breach returns (RTL).
        ParamSpec("FENCE_ALT_MAX", 100.0, minimum=10.0, maximum=1000.0),
        _int("FENCE_TYPE", 7, 0, 15, mavlink.MAV_PARAM_TYPE_INT8),
        _int("FENCE_ENABLE", 0, 0, 1, mavlink.MAV_PARAM_TYPE_INT8),
        _int("FENCE_ACTION", 1, 0, 5, mavlink.MAV_PARAM_TYPE_INT8),
        ParamSpec("FENCE_RADIUS", 150.0, minimum=30.0, maximum=10000.0),
        ParamSpec("FENCE_MARGIN", 2.0, minimum=1.0, maximum=10.0),  # avoidance only: stored
    )
    default_streams_hz = {}
    estimator_delay_s = 10.0
    mode_rejected_result = arm_rejected_result = mavlink.MAV_RESULT_FAILED
    command_denied_result = mavlink.MAV_RESULT_FAILED
    set_mode_ack_command = mavlink.MAVLINK_MSG_ID_SET_MODE
    home_at_seq0 = float_frames_on_readback = legacy_requests_only = True
    mission_activation_s = 0.0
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
    capabilities = _CAPS_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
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
        return with_limits(
            base, max_climb_m_s=p["WPNAV_SPEED_UP"] / 100,
            max_descent_m_s=p["WPNAV_SPEED_DN"] / 100, max_accel_m_s2=p["WPNAV_ACCEL"] / 100,
            max_yaw_rate_rad_s=math.radians(p["ATC_RATE_Y_MAX"]),
            # Measured on the real ArduCopter SITL: a P loop of PSC_VELXY_P, jerk-limited.
            offboard_loop=VelocityLoop(1.0 / p["PSC_VELXY_P"], accel_m_s2=p["WPNAV_ACCEL"] / 100,
                                       jerk_m_s3=ARDUPILOT_JERK_M_S3))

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

    def rtl_alt_m(self, p: ParamStore) -> float:
        return p["RTL_ALT"] / 100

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


FLAVORS: dict[str, Flavor] = {flavor.name: flavor for flavor in (Px4(), ArduPilot())}
