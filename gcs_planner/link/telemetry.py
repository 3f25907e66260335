"""`Telemetry`: the vehicle's state as last reported, updated synchronously from each message.

Units are SI and in the names; NED as MAVLink sends it (the agent converts to its map frame).
`vehicle_time_s` follows the vehicle's own clock (time_boot_ms), so a controller can
run on vehicle time at any simulation speed. `await telemetry.next("global_position", timeout)`
waits (timeout in loop seconds) for the next update of a field and returns it.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError
from .commands import CommandError, result_name, set_message_interval
from .connection import ARDUPILOT, MavlinkConnection, Message
from .modes import mode_name


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED: metres and m/s from the vehicle's local origin (its EKF origin)."""

    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    north_m_s: float
    east_m_s: float
    down_m_s: float


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in degrees, metres (AMSL and above home) and m/s NED."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    north_m_s: float
    east_m_s: float
    down_m_s: float
    heading_deg: float | None


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True)
class Attitude:
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    """Heading, clockwise from north (NED)."""
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float


@dataclass(frozen=True)
class Battery:
    voltage_v: float | None
    current_a: float | None
    remaining_fraction: float | None
    consumed_energy_j: float | None
    """As reported in BATTERY_STATUS.energy_consumed; None if the vehicle does not report it."""


@dataclass(frozen=True)
class Gps:
    fix_type: int
    """GPS_FIX_TYPE: 3 = 3D fix and above."""
    satellites: int | None


@dataclass(frozen=True)
class MissionProgress:
    """MISSION_CURRENT: the current item, the item count and MISSION_STATE (None if not sent)."""

    seq: int
    total: int | None
    state: int | None


@dataclass(frozen=True)
class WindEstimate:
    """The autopilot's estimate of the wind: the air's velocity over the ground (east, north,
    m/s: where it blows to, as core.wind.Wind), at the vehicle time of the latest position
    (WIND carries no time; WIND_COV's may be Unix or boot time)."""

    vehicle_time_s: float
    east_m_s: float
    north_m_s: float
    message: str
    """WIND (ArduPilot) or WIND_COV (PX4, MAVLink common)."""


FIELDS = (
    "local_position",
    "global_position",
    "home",
    "attitude",
    "battery",
    "gps",
    "armed",
    "mode",
    "system_status",
    "landed_state",
    "mission",
    "reached",
    "wind",
)
"""Names `Telemetry.next` accepts."""

DEFAULT_RATES_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE": 50.0,
    "SYS_STATUS": 2.0,
    "BATTERY_STATUS": 1.0,
    "GPS_RAW_INT": 2.0,
    "EXTENDED_SYS_STATE": 2.0,
    "HOME_POSITION": 0.5,
    "MISSION_CURRENT": 2.0,
}
"""What the agent needs, in vehicle-time Hz (ArduPilot streams nothing until asked)."""

WIND_RATE_HZ = 1.0
"""Vehicle-time Hz of the wind estimate: it changes over seconds (EKF time constants)."""


def wind_message(flavor: str | None) -> str:
    """The message a flavor sends its wind estimate in: ArduPilot WIND (its dialect), else
    MAVLink common's WIND_COV (PX4; each refuses the other's interval)."""
    return "WIND" if flavor == ARDUPILOT else "WIND_COV"


_Number = TypeVar("_Number", int, float)


def _or_none(value: _Number, missing: _Number) -> _Number | None:
    return None if value == missing else value


class Telemetry:
    """Listens to a connection; every field is None until its message first arrives."""

    def __init__(self, conn: MavlinkConnection) -> None:
        self.conn = conn
        self.local_position: LocalPosition | None = None
        self.global_position: GlobalPosition | None = None
        self.home: Home | None = None
        self.attitude: Attitude | None = None
        self.battery: Battery | None = None
        self.gps: Gps | None = None
        self.armed: bool | None = None
        self.mode: str | None = None
        self.system_status: int | None = None
        """MAV_STATE of the autopilot's HEARTBEAT (3 standby, 4 active, 5 critical...)."""
        self.landed_state: int | None = None
        """MAV_LANDED_STATE of EXTENDED_SYS_STATE (1 on ground, 2 in air, 3 takeoff, 4 landing)."""
        self.mission: MissionProgress | None = None
        self.reached: list[int] = []
        """MISSION_ITEM_REACHED seqs in arrival order, each once (PX4 repeats them)."""
        self.wind: WindEstimate | None = None
        """The latest wind estimate (None: none yet; placeholders of no estimate are not)."""
        self.wind_estimates: list[WindEstimate] = []
        """Every wind estimate received, oldest first (at WIND_RATE_HZ: 3600 an hour)."""
        self.wind_without_estimate = 0
        """WIND / WIND_COV messages that carried no estimate: ArduPilot's speed 0 from -180
        (a copter without EKF3 drag fusion), WIND_COV's NaN."""
        self.vehicle_time_s: float | None = None
        """Latest vehicle time_boot_ms (position and attitude messages), in seconds."""
        self.integrated_energy_j = 0.0
        """Voltage x current integrated over vehicle time (used when energy is not reported)."""
        self._power_at: tuple[float, float] | None = None
        self._waiters: dict[str, list[asyncio.Future[Any]]] = {}
        self._remove = conn.add_listener(self._on_message)
        if conn.last_heartbeat is not None:
            self._heartbeat(conn.last_heartbeat)

    def close(self) -> None:
        """Stop listening."""
        self._remove()

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def statustexts(self) -> list[tuple[int, str]]:
        """(severity, text) of the vehicle's STATUSTEXT messages, newest last."""
        return [(severity, text) for _t, severity, text in self.conn.statustexts]

    @property
    def energy_used_j(self) -> float:
        """Energy used: the vehicle's own count if it reports one, else the integral of V x I."""
        if self.battery is not None and self.battery.consumed_energy_j is not None:
            return self.battery.consumed_energy_j
        return self.integrated_energy_j

    @property
    def gps_fix_ok(self) -> bool:
        return self.gps is not None and self.gps.fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX

    def clear_reached(self) -> None:
        """Forget MISSION_ITEM_REACHED history (before flying a new mission)."""
        self.reached = []

    async def next(self, field: str, timeout: float) -> Any:
        """Wait for the next update of `field` (one of FIELDS) and return its new value."""
        if field not in FIELDS:
            raise ValueError(f"unknown telemetry field {field!r}")
        future: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiters.setdefault(field, []).append(future)
        try:
            async with asyncio.timeout(timeout):  # wait_for may lose a cancellation (3.11)
                return await future
        except TimeoutError:
            raise LinkError(
                f"no {field} update from {self.conn.url} within {timeout:g} s"
            ) from None
        finally:
            waiters = self._waiters.get(field, [])
            if future in waiters:
                waiters.remove(future)

    def _publish(self, field: str, value: Any) -> None:
        setattr(self, field, value)
        for future in self._waiters.pop(field, ()):
            if not future.done():
                future.set_result(value)

    def _clock(self, time_boot_ms: int) -> None:
        self.vehicle_time_s = time_boot_ms / 1000.0

    def _on_message(self, msg: Message) -> None:
        if not self.conn.is_from_target(msg) or self.conn.target_system is None:
            return
        handler = _HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, msg)

    # --- one handler per message type --------------------------------------------------------

    def _heartbeat(self, m: Message) -> None:
        armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self.armed:
            self._publish("armed", armed)
        name = mode_name(self.conn.flavor, m.custom_mode)
        if name != self.mode:
            self._publish("mode", name)
        if m.system_status != self.system_status:
            self._publish("system_status", m.system_status)

    def _local_position(self, m: Message) -> None:
        self._clock(m.time_boot_ms)
        self._publish(
            "local_position", LocalPosition(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)
        )

    def _global_position(self, m: Message) -> None:
        self._clock(m.time_boot_ms)
        heading = None if m.hdg == 65535 else m.hdg / 100.0
        self._publish(
            "global_position",
            GlobalPosition(
                m.time_boot_ms,
                m.lat / 1e7,
                m.lon / 1e7,
                m.alt / 1000.0,
                m.relative_alt / 1000.0,
                m.vx / 100.0,
                m.vy / 100.0,
                m.vz / 100.0,
                heading,
            ),
        )

    def _attitude(self, m: Message) -> None:
        self._clock(m.time_boot_ms)
        self._publish(
            "attitude",
            Attitude(m.time_boot_ms, m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed),
        )

    def _home(self, m: Message) -> None:
        self._publish("home", Home(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0))

    def _power(self, voltage_v: float | None, current_a: float | None) -> None:
        now = self.vehicle_time_s
        if voltage_v is None or current_a is None or now is None:
            return
        if self._power_at is not None and now > self._power_at[0]:
            self.integrated_energy_j += self._power_at[1] * (now - self._power_at[0])
        self._power_at = (now, voltage_v * current_a)

    def _sys_status(self, m: Message) -> None:
        voltage = _or_none(m.voltage_battery, 65535)
        current = _or_none(m.current_battery, -1)
        remaining = _or_none(m.battery_remaining, -1)
        previous = self.battery
        battery = Battery(
            None if voltage is None else voltage / 1000.0,
            None if current is None else current / 100.0,
            None if remaining is None else remaining / 100.0,
            None if previous is None else previous.consumed_energy_j,
        )
        self._power(battery.voltage_v, battery.current_a)
        self._publish("battery", battery)

    def _battery_status(self, m: Message) -> None:
        cells = [v for v in m.voltages if v not in (65535, 0)]
        voltage = sum(cells) / 1000.0 if cells else None
        current = _or_none(m.current_battery, -1)
        remaining = _or_none(m.battery_remaining, -1)
        energy = _or_none(m.energy_consumed, -1)
        battery = Battery(
            voltage,
            None if current is None else current / 100.0,
            None if remaining is None else remaining / 100.0,
            None if energy is None else energy * 100.0,
        )
        self._power(battery.voltage_v, battery.current_a)
        self._publish("battery", battery)

    def _gps(self, m: Message) -> None:
        self._publish("gps", Gps(m.fix_type, _or_none(m.satellites_visible, 255)))

    def _extended_sys_state(self, m: Message) -> None:
        if m.landed_state != self.landed_state:
            self._publish("landed_state", m.landed_state)

    def _mission_current(self, m: Message) -> None:
        total = getattr(m, "total", None)
        state = getattr(m, "mission_state", None)
        progress = MissionProgress(
            m.seq, None if total in (None, 65535) else total, None if state in (None, 0) else state
        )
        if progress != self.mission:
            self._publish("mission", progress)

    def _wind_message(self, m: Message) -> None:
        """ArduPilot's WIND: `direction` is where the wind comes FROM (compass degrees),
        `speed` its horizontal speed. Speed 0 from -180 is what it sends without an estimate
        (atan2 of a zero vector): no estimate, not a calm wind."""
        speed, direction = float(m.speed), float(m.direction)
        if not (math.isfinite(speed) and math.isfinite(direction)) or \
                (speed == 0.0 and direction == -180.0):
            self.wind_without_estimate += 1
            return
        bearing = math.radians(direction)
        self._wind_estimate(-speed * math.sin(bearing), -speed * math.cos(bearing), "WIND")

    def _wind_cov(self, m: Message) -> None:
        """WIND_COV: wind_x, wind_y are the air's velocity north and east (NED: where it blows
        to); NaN where unknown."""
        north, east = float(m.wind_x), float(m.wind_y)
        if not (math.isfinite(north) and math.isfinite(east)):
            self.wind_without_estimate += 1
            return
        self._wind_estimate(east, north, "WIND_COV")

    def _wind_estimate(self, east_m_s: float, north_m_s: float, message: str) -> None:
        if self.vehicle_time_s is None:  # in the air there are positions: a stray message
            return
        estimate = WindEstimate(self.vehicle_time_s, east_m_s, north_m_s, message)
        self.wind_estimates.append(estimate)
        self._publish("wind", estimate)

    def _item_reached(self, m: Message) -> None:
        if m.seq not in self.reached:
            self._publish("reached", self.reached + [m.seq])


_HANDLERS = {
    "HEARTBEAT": Telemetry._heartbeat,
    "LOCAL_POSITION_NED": Telemetry._local_position,
    "GLOBAL_POSITION_INT": Telemetry._global_position,
    "ATTITUDE": Telemetry._attitude,
    "HOME_POSITION": Telemetry._home,
    "SYS_STATUS": Telemetry._sys_status,
    "BATTERY_STATUS": Telemetry._battery_status,
    "GPS_RAW_INT": Telemetry._gps,
    "EXTENDED_SYS_STATE": Telemetry._extended_sys_state,
    "MISSION_CURRENT": Telemetry._mission_current,
    "MISSION_ITEM_REACHED": Telemetry._item_reached,
    "WIND": Telemetry._wind_message,
    "WIND_COV": Telemetry._wind_cov,
}


async def request_intervals(
    conn: MavlinkConnection, rates_hz: Mapping[str, float] = DEFAULT_RATES_HZ
) -> dict[str, str]:
    """Ask for each message at its rate with MAV_CMD_SET_MESSAGE_INTERVAL. A refusal of one message
    does not stop the others; returns {message: MAV_RESULT name or "no ack"} for those refused."""
    refused: dict[str, str] = {}
    for name, rate in rates_hz.items():
        try:
            await set_message_interval(conn, name, rate)
        except CommandError as exc:
            refused[name] = "no ack" if exc.result is None else result_name(exc.result)
    return refused


async def request_wind(conn: MavlinkConnection, rate_hz: float = WIND_RATE_HZ) -> str | None:
    """Ask for the flavor's wind estimate (wind_message) at rate_hz. Never fails: returns
    None if accepted, else the refusal (MAV_RESULT name, "no ack", or the link's error)."""
    name = wind_message(conn.flavor)
    try:
        return (await request_intervals(conn, {name: rate_hz})).get(name)
    except LinkError as exc:  # the flight goes on without the estimate
        return str(exc)
