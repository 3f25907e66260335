"""The command protocol (COMMAND_LONG / COMMAND_INT -> COMMAND_ACK) and the usual vehicle commands.

Each command is resent on timeout (COMMAND_LONG's confirmation field counts the resends); a
MAV_RESULT_IN_PROGRESS ack extends the wait without resending; any result but ACCEPTED raises
CommandError carrying the MAV_RESULT (and the vehicle's STATUSTEXT explaining it, if one came).
Timeouts and retry intervals are vehicle seconds, turned into loop seconds by `conn.clock`;
reply timeouts never go below REPLY_FLOOR_S of loop time, retry pauses below PERIOD_FLOOR_S.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError
from .clock import PERIOD_FLOOR_S, REPLY_FLOOR_S, VehicleSeconds
from .connection import ARDUPILOT, PX4, MavlinkConnection, Message

_FORCE_MAGIC = 21196  # param2 of ARM_DISARM that skips the autopilot's checks
# Refusals that mean "not yet" (estimator, prearm checks): arming retries on these.
_NOT_READY = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED)


class CommandError(LinkError):
    """The vehicle refused a command (`result`: the MAV_RESULT) or never acknowledged it (None)."""

    def __init__(self, message: str, command: int, result: int | None, tries: int = 1) -> None:
        super().__init__(message)
        self.command = command
        self.result = result
        self.tries = tries
        """How many times the command was sent: a refusal after a resend may mean that an
        earlier copy, whose ack was lost, took effect."""


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


async def _exchange(
    conn: MavlinkConnection,
    command: int,
    make: Callable[[int], Message],
    timeout_s: VehicleSeconds,
    retries: int,
    in_progress_timeout_s: VehicleSeconds,
) -> Message:
    started = conn.clock.now()
    reply_s = conn.clock.loop_s(timeout_s, REPLY_FLOOR_S)
    in_progress_s = conn.clock.loop_s(in_progress_timeout_s, REPLY_FLOOR_S)

    def is_ack(msg: Message) -> bool:
        return msg.command == command and conn.is_from_target(msg) and conn.is_for_us(msg)

    with conn.subscribe("COMMAND_ACK") as acks:
        for attempt in range(retries + 1):
            conn.send(make(attempt))
            ack = await acks.get(reply_s, is_ack)
            while ack is not None and ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                # The vehicle works on it: wait longer, do not resend.
                ack = await acks.get(in_progress_s, is_ack)
                if ack is None:
                    raise CommandError(
                        f"{command_name(command)}: stuck in progress for "
                        f"{in_progress_timeout_s:g} s",
                        command,
                        None,
                        attempt + 1,
                    )
            if ack is None:
                continue
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                why = conn.statustext_since(started)
                raise CommandError(
                    f"{command_name(command)} refused: {result_name(ack.result)}"
                    + (f" ({why})" if why else ""),
                    command,
                    ack.result,
                    attempt + 1,
                )
            return ack
    raise CommandError(
        f"{command_name(command)}: no COMMAND_ACK from {conn.url} after {retries + 1} tries",
        command,
        None,
        retries + 1,
    )


async def command_long(
    conn: MavlinkConnection,
    command: int,
    *params: float,
    timeout_s: float = 1.0,
    retries: int = 3,
    in_progress_timeout_s: float = 30.0,
) -> Message:
    """Send COMMAND_LONG (up to 7 params, missing ones 0) and return its ACCEPTED COMMAND_ACK."""
    if len(params) > 7:
        raise ValueError("COMMAND_LONG takes at most 7 params")
    system, component = conn.require_target()
    full = [float(p) for p in params] + [0.0] * (7 - len(params))
    return await _exchange(
        conn,
        command,
        lambda attempt: mavlink.MAVLink_command_long_message(
            system, component, command, min(attempt, 255), *full
        ),
        VehicleSeconds(timeout_s),
        retries,
        VehicleSeconds(in_progress_timeout_s),
    )


async def command_int(
    conn: MavlinkConnection,
    command: int,
    *,
    frame: int = mavlink.MAV_FRAME_GLOBAL,
    param1: float = 0.0,
    param2: float = 0.0,
    param3: float = 0.0,
    param4: float = 0.0,
    x: int = 0,
    y: int = 0,
    z: float = 0.0,
    timeout_s: float = 1.0,
    retries: int = 3,
    in_progress_timeout_s: float = 30.0,
) -> Message:
    """Send COMMAND_INT (x, y: degrees * 1e7 in global frames); return its ACCEPTED COMMAND_ACK."""
    system, component = conn.require_target()
    return await _exchange(
        conn,
        command,
        lambda _attempt: mavlink.MAVLink_command_int_message(
            system, component, frame, command, 0, 0, param1, param2, param3, param4, x, y, z
        ),
        VehicleSeconds(timeout_s),
        retries,
        VehicleSeconds(in_progress_timeout_s),
    )


def is_armed(heartbeat: Message | None) -> bool:
    return heartbeat is not None and bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


async def wait_armed(conn: MavlinkConnection, armed: bool = True, timeout_s: float = 5.0) -> None:
    """Wait for a HEARTBEAT showing the vehicle armed (or disarmed); LinkError on timeout."""
    if is_armed(conn.last_heartbeat) == armed:
        return
    await conn.recv(
        "HEARTBEAT",
        lambda m: is_armed(m) == armed,
        timeout=conn.clock.loop_s(VehicleSeconds(timeout_s), REPLY_FLOOR_S),
    )


async def _retry_not_ready(
    conn: MavlinkConnection,
    timeout_s: VehicleSeconds,
    retry_interval_s: VehicleSeconds,
    refusals: tuple[int, ...],
    command: int,
    *params: float,
) -> Message:
    clock = conn.clock
    deadline = clock.deadline(timeout_s, REPLY_FLOOR_S)
    pause_s = clock.loop_s(retry_interval_s, PERIOD_FLOOR_S)
    while True:
        try:
            return await command_long(conn, command, *params)
        except CommandError as exc:
            if exc.result not in refusals or clock.left(deadline) < pause_s:
                raise
        await clock.sleep(retry_interval_s, PERIOD_FLOOR_S)  # while the vehicle gets ready


async def arm(
    conn: MavlinkConnection,
    *,
    force: bool = False,
    timeout_s: float = 60.0,
    retry_interval_s: float = 1.0,
) -> None:
    """Arm, retrying while refused as not ready (ArduPilot's estimator, PX4's health checks) until
    timeout_s; confirmed by HEARTBEAT (which also settles it when every ack was lost)."""
    try:
        await _retry_not_ready(
            conn,
            VehicleSeconds(timeout_s),
            VehicleSeconds(retry_interval_s),
            _NOT_READY,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            1,
            _FORCE_MAGIC if force else 0,
        )
    except CommandError as exc:
        if exc.result is not None or not await _armed_within(conn, True):
            raise
    await wait_armed(conn, True)


async def disarm(conn: MavlinkConnection, *, force: bool = False) -> None:
    """Disarm (force: even in the air), confirmed by HEARTBEAT."""
    try:
        await command_long(
            conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, _FORCE_MAGIC if force else 0
        )
    except CommandError as exc:
        if exc.result is not None or not await _armed_within(conn, False):
            raise
    await wait_armed(conn, False)


async def _armed_within(conn: MavlinkConnection, armed: bool, within_s: float = 3.0) -> bool:
    try:
        await wait_armed(conn, armed, within_s)
    except LinkError:
        return False
    return True


def _here(conn: MavlinkConnection) -> float:
    # "Current position" in lat/lon params: PX4 wants NaN, ArduPilot ignores them (0).
    return math.nan if conn.flavor == PX4 else 0.0


async def takeoff(
    conn: MavlinkConnection,
    altitude_m: float,
    *,
    home_amsl_m: float | None = None,
    yaw_deg: float = math.nan,
) -> None:
    """MAV_CMD_NAV_TAKEOFF to altitude_m above home. PX4 takes param7 above mean sea level, so it
    needs home_amsl_m (HOME_POSITION altitude); ArduPilot takes it relative (arm in GUIDED
    first)."""
    if conn.flavor == PX4:
        if home_amsl_m is None:
            raise LinkError("PX4 takeoff needs the home altitude above sea level (HOME_POSITION)")
        param7 = home_amsl_m + altitude_m
    else:
        param7 = altitude_m
    here = _here(conn)
    try:
        await command_long(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, yaw_deg, here, here, param7)
    except CommandError as exc:
        # No ack at all, or a resend refused (ArduPilot refuses a takeoff while climbing): an
        # earlier copy may have worked. Believe the vehicle's state, not the ack.
        refused_first_time = exc.result is not None and exc.tries == 1
        if refused_first_time or not await _climbing(conn):
            raise


async def _climbing(conn: MavlinkConnection, within_s: float = 3.0) -> bool:
    def airborne(msg: Message) -> bool:
        if msg.get_type() == "EXTENDED_SYS_STATE":
            return msg.landed_state in (
                mavlink.MAV_LANDED_STATE_TAKEOFF,
                mavlink.MAV_LANDED_STATE_IN_AIR,
            )
        return msg.relative_alt > 500 or msg.vz < -20  # above 0.5 m or climbing at 0.2 m/s

    try:
        await conn.recv(
            ("EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT"),
            airborne,
            timeout=conn.clock.loop_s(VehicleSeconds(within_s), REPLY_FLOOR_S),
        )
    except LinkError:
        return False
    return True


async def land(conn: MavlinkConnection) -> None:
    """Land where the vehicle is."""
    here = _here(conn)
    await command_long(conn, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, here, here, 0)


async def return_to_launch(conn: MavlinkConnection) -> None:
    await command_long(conn, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)


async def start_mission(
    conn: MavlinkConnection,
    first_item: int = 0,
    last_item: int = 0,
    *,
    ready_timeout_s: float = 5.0,
    retry_interval_s: float = 0.2,
) -> None:
    """MAV_CMD_MISSION_START, retried while refused for up to ready_timeout_s (PX4 denies it until
    MISSION_CURRENT shows the newly uploaded mission, about a second after the upload's ACK)."""
    refusals = _NOT_READY + (mavlink.MAV_RESULT_DENIED,)
    await _retry_not_ready(
        conn,
        VehicleSeconds(ready_timeout_s),
        VehicleSeconds(retry_interval_s),
        refusals,
        mavlink.MAV_CMD_MISSION_START,
        first_item,
        last_item,
    )


async def change_speed(conn: MavlinkConnection, speed_m_s: float, *, ground: bool = True) -> None:
    """MAV_CMD_DO_CHANGE_SPEED: ground (or air) speed in m/s, throttle unchanged."""
    await command_long(conn, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1 if ground else 0, speed_m_s, -1, 0)


def message_id(message: str | int) -> int:
    """MAVLink message id of a name such as "GLOBAL_POSITION_INT" (ints pass through)."""
    if isinstance(message, int):
        return message
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{message.upper()}", None)
    if msg_id is None:
        raise LinkError(f"unknown MAVLink message {message!r}")
    return msg_id


async def request_message(conn: MavlinkConnection, message: str | int, *params: float) -> None:
    """MAV_CMD_REQUEST_MESSAGE: ask for one instance of a message (e.g. HOME_POSITION)."""
    await command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, message_id(message), *params)


async def set_message_interval(conn: MavlinkConnection, message: str | int, rate_hz: float) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL: stream `message` at rate_hz (0 stops it)."""
    interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
    await command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id(message), interval_us)


# --- parameters (PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE) ---------------------------------

_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def encode_param(flavor: str | None, value: float, param_type: int) -> float:
    """The param_value float to send: PX4 carries integers bytewise in it; ArduPilot casts."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None or flavor != PX4:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_param(flavor: str | None, value: float, param_type: int) -> float:
    """Inverse of encode_param."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None or flavor != PX4:
        return float(value)
    raw = struct.pack("<f", value)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


async def _param_exchange(
    conn: MavlinkConnection, name: str, make: Callable[[], Message], timeout_s: VehicleSeconds,
    retries: int,
) -> Message:
    reply_s = conn.clock.loop_s(timeout_s, REPLY_FLOOR_S)
    with conn.subscribe("PARAM_VALUE") as values:
        for _ in range(retries + 1):
            conn.send(make())
            reply = await values.get(
                reply_s, lambda m: m.param_id == name and conn.is_from_target(m)
            )
            if reply is not None:
                return reply
    raise LinkError(f"parameter {name}: no PARAM_VALUE from {conn.url} after {retries + 1} tries")


async def get_param(
    conn: MavlinkConnection, name: str, *, timeout_s: float = 1.0, retries: int = 3
) -> tuple[float, int]:
    """(value, MAV_PARAM_TYPE) of a parameter."""
    system, component = conn.require_target()
    reply = await _param_exchange(
        conn,
        name,
        lambda: mavlink.MAVLink_param_request_read_message(system, component, name.encode(), -1),
        VehicleSeconds(timeout_s),
        retries,
    )
    return decode_param(conn.flavor, reply.param_value, reply.param_type), reply.param_type


async def set_param(
    conn: MavlinkConnection, name: str, value: float, *, timeout_s: float = 1.0, retries: int = 3
) -> float:
    """Set a parameter (its type read first) and return the value the vehicle echoes; LinkError
    if the echo differs (the vehicle clamped or refused it)."""
    _, param_type = await get_param(conn, name, timeout_s=timeout_s, retries=retries)
    system, component = conn.require_target()
    wire = encode_param(conn.flavor, value, param_type)
    reply = await _param_exchange(
        conn,
        name,
        lambda: mavlink.MAVLink_param_set_message(
            system, component, name.encode(), wire, param_type
        ),
        VehicleSeconds(timeout_s),
        retries,
    )
    echoed = decode_param(conn.flavor, reply.param_value, reply.param_type)
    if not math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6):
        raise LinkError(f"parameter {name}: set {value:g}, vehicle kept {echoed:g}")
    return echoed


def fence_altitude_params(flavor: str | None, max_altitude_m: float) -> dict[str, float]:
    """Parameters that cap altitude above home: a fence *item* cannot (PX4 and ArduPilot store
    only the polygon from fence missions). PX4: GF_MAX_VER_DIST. ArduPilot: FENCE_ALT_MAX with
    FENCE_TYPE = max altitude | polygon (1 | 4) and FENCE_ENABLE = 1."""
    if flavor == ARDUPILOT:
        return {"FENCE_ALT_MAX": max_altitude_m, "FENCE_TYPE": 5.0, "FENCE_ENABLE": 1.0}
    return {"GF_MAX_VER_DIST": max_altitude_m}
