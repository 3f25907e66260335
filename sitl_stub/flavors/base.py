"""The `Flavor` interface: what differs between the PX4 and ArduPilot Copter flavors (mode
numbering, parameters, default telemetry, protocol details, and the policies where the two
autopilots behave differently), and what both share (behaviours, telemetry, ParamSpec). The
flavors themselves: `px4`, `ardupilot`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import Field, dataclass
from typing import Any, ClassVar, Protocol, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..vehicle import VehicleParams, WindField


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
        mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_WIND),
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


def int_param(name: str, default: int, lo: float, hi: float, mav_type: int) -> ParamSpec:
    return ParamSpec(name, float(default), True, lo, hi, mav_type)


INT_PARAM_TYPES = {mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
              mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT8,
              mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT32}

CAPS_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)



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
    acks_on_every_link: ClassVar[bool]
    """True: a COMMAND_ACK goes out on every link (PX4: each MAVLink instance sends the
    vehicle_command_ack it sees, addressed to the command's sender); False: only back to the
    sender (ArduPilot answers on the channel the command came in on)."""
    home_at_seq0: ClassVar[bool]
    float_frames_on_readback: ClassVar[bool]  # GLOBAL_RELATIVE_ALT = 3 even in ITEM_INT
    legacy_requests_only: ClassVar[bool]
    """True: always MISSION_REQUEST; False: MISSION_REQUEST_INT after the first ITEM_INT."""
    mission_activation_s: ClassVar[float]
    """Delay between a mission's ACK and MISSION_CURRENT (and MISSION_START) knowing it."""
    keeps_seq_on_upload: ClassVar[bool] = False
    """A mission uploaded while it is being flown keeps the current seq, its leg restarted from
    where the vehicle is (ArduPilot: AP_Mission keeps its index; Copter's waypoint controller
    re-initialises, measured slowing 8 -> 2.5 m/s); otherwise it starts over at the first."""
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

    wind_message_id: ClassVar[int]
    """The message its wind estimate goes out in (ArduPilot WIND, PX4 WIND_COV)."""

    @abstractmethod
    def wind(self, p: ParamStore, turbulence_m_s: float) -> WindField:
        """The wind its simulator parameters set (turbulence_m_s: the stub's own, where the
        autopilot's simulator has none)."""

    def estimates_wind(self, p: ParamStore) -> bool:
        """Its EKF estimates the wind (none does on a multicopter as shipped: without drag
        fusion or an airspeed sensor)."""
        return False

    @abstractmethod
    def wind_params(self, speed_m_s: float, from_deg: float,
                    turbulence_m_s: float) -> dict[str, float]:
        """The simulator parameters of this wind (sitl --wind)."""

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
    def return_altitude_m(self, p: ParamStore, distance_m: float, height_m: float) -> float:
        """The altitude above home a return (RTL) entered `distance_m` from home at `height_m`
        above it climbs to (or keeps) before flying home straight."""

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

