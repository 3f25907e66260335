"""Flight modes: PX4 custom_mode encoding, ArduPilot Copter mode numbers (both ways), set_mode.

PX4 packs custom_mode = main_mode << 16 | sub_mode << 24. ArduPilot Copter's custom_mode is the
mode number. Flavor-neutral aliases (lower case: offboard, mission, hold, takeoff, land, rtl,
position, manual) map to each flavor's mode, so the agent need not know which autopilot it has.
set_mode's timeout and its SET_MODE resend period are vehicle seconds (see `conn.clock`).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError
from .clock import PERIOD_FLOOR_S, REPLY_FLOOR_S, VehicleSeconds
from .commands import CommandError, command_long
from .connection import ARDUPILOT, PX4, MavlinkConnection

PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "AUTO.FOLLOW_TARGET": (4, 8),
    "AUTO.PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
"""PX4 mode name -> (main mode, sub mode)."""

ARDUPILOT_COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
}
"""ArduPilot Copter mode name -> custom_mode."""

MODE_ALIASES: dict[str, dict[str, str]] = {
    "offboard": {PX4: "OFFBOARD", ARDUPILOT: "GUIDED"},
    "mission": {PX4: "AUTO.MISSION", ARDUPILOT: "AUTO"},
    # Not ArduPilot's LOITER: it flies the pilot's sticks, and with no RC it descends and lands
    # (docs/autopilots.md#ardupilot-copter). BRAKE holds position and altitude with no pilot input.
    "hold": {PX4: "AUTO.LOITER", ARDUPILOT: "BRAKE"},
    "takeoff": {PX4: "AUTO.TAKEOFF", ARDUPILOT: "GUIDED"},
    "land": {PX4: "AUTO.LAND", ARDUPILOT: "LAND"},
    "rtl": {PX4: "AUTO.RTL", ARDUPILOT: "RTL"},
    "position": {PX4: "POSCTL", ARDUPILOT: "LOITER"},
    "manual": {PX4: "MANUAL", ARDUPILOT: "STABILIZE"},
}
_SET_MODE_RESEND_S = VehicleSeconds(0.5)
"""Vehicle seconds between SET_MODE messages when falling back to them."""
_PX4_BY_CODE = {main_sub: name for name, main_sub in PX4_MODES.items()}
_ARDUPILOT_BY_CODE = {code: name for name, code in ARDUPILOT_COPTER_MODES.items()}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def resolve_mode(flavor: str | None, name: str) -> str:
    """The flavor's own mode name for `name` (a mode of that flavor in any case, or an alias)."""
    if flavor not in (PX4, ARDUPILOT):
        raise LinkError(
            f"mode {name!r}: flight modes are known only for PX4 and ArduPilot, not {flavor}"
        )
    table = PX4_MODES if flavor == PX4 else ARDUPILOT_COPTER_MODES
    upper = name.upper()
    if upper in table:
        return upper
    alias = MODE_ALIASES.get(name.lower())
    if alias is not None:
        return alias[flavor]
    raise LinkError(
        f"unknown {flavor} mode {name!r} (known: {', '.join(table)}; aliases: "
        f"{', '.join(MODE_ALIASES)})"
    )


def custom_mode(flavor: str | None, name: str) -> int:
    """HEARTBEAT/SET_MODE custom_mode of a mode."""
    mode = resolve_mode(flavor, name)
    if flavor == PX4:
        return px4_custom_mode(*PX4_MODES[mode])
    return ARDUPILOT_COPTER_MODES[mode]


def mode_name(flavor: str | None, custom_mode_value: int) -> str:
    """Name of a HEARTBEAT's custom_mode for the flavor ("PX4_MODE_main_sub" etc. if unknown)."""
    if flavor == PX4:
        main = (custom_mode_value >> 16) & 0xFF
        sub = (custom_mode_value >> 24) & 0xFF if main == 4 else 0
        return _PX4_BY_CODE.get((main, sub), f"PX4_MODE_{main}_{sub}")
    if flavor == ARDUPILOT:
        return _ARDUPILOT_BY_CODE.get(custom_mode_value, f"MODE_{custom_mode_value}")
    return f"MODE_{custom_mode_value}"


async def set_mode(conn: MavlinkConnection, name: str, *, timeout_s: float = 3.0) -> str:
    """Switch mode with MAV_CMD_DO_SET_MODE (SET_MODE messages if the command is unsupported or
    unanswered, resent every 0.5 s) and wait for a HEARTBEAT in that mode. Returns the flavor's
    mode name; raises CommandError if refused, LinkError if no heartbeat confirms it within
    timeout_s. Durations are vehicle seconds."""
    flavor = conn.flavor
    mode = resolve_mode(flavor, name)
    value = custom_mode(flavor, mode)
    if flavor == PX4:
        params: tuple[float, ...] = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *PX4_MODES[mode])
    else:
        params = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, value)

    def in_mode(msg: mavlink.MAVLink_message) -> bool:
        return conn.is_from_target(msg) and mode_name(flavor, msg.custom_mode) == mode

    with conn.subscribe("HEARTBEAT") as beats:
        fallback = False
        try:
            await command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, *params)
        except CommandError as exc:
            if exc.result not in (None, mavlink.MAV_RESULT_UNSUPPORTED):
                raise
            fallback = True
        clock = conn.clock
        deadline = clock.deadline(VehicleSeconds(timeout_s), REPLY_FLOOR_S)
        resend_s = clock.loop_s(_SET_MODE_RESEND_S, PERIOD_FLOOR_S)
        while True:
            if fallback:
                conn.send(
                    mavlink.MAVLink_set_mode_message(
                        conn.target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, value
                    )
                )
            remaining = clock.left(deadline)
            beat = await beats.get(min(remaining, resend_s) if fallback else remaining, in_mode)
            if beat is not None:
                return mode
            if clock.left(deadline) <= 0:
                current = conn.last_heartbeat
                now = mode_name(flavor, current.custom_mode) if current is not None else "unknown"
                raise LinkError(
                    f"mode {mode} not confirmed by HEARTBEAT within {timeout_s:g} s (mode: {now})"
                )
