"""Signs, in what the vehicle sends, that another system commands it during our flight.

Without MAVLink signing anyone on the link may command the vehicle; we cannot stop that, but
we can notice and say so. Signs: a COMMAND_ACK the vehicle addresses to another system (on a
link that we share, or from an autopilot forwarding acks to every link); the vehicle arming
without a command from us; or, while armed and with no command of ours in the last
COMMAND_GRACE_S, leaving the mode we set (or the mission mode after MISSION_START) for
another (after a land, RTL or PX4 take-off the autopilot picks its modes itself: not a sign).
A failsafe that switches mode looks the same and is worth the warning too.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .clock import REPLY_FLOOR_S, LoopSeconds, VehicleSeconds
from .connection import MavlinkConnection, Message
from .modes import mode_name

Warn = Callable[[str], None]

COMMAND_GRACE_S = VehicleSeconds(3.0)
"""Vehicle seconds after a command of ours during which mode and arming changes are ours."""
REPEAT_S = VehicleSeconds(5.0)
"""Vehicle seconds before the same sign is reported again."""


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


class ForeignCommandWatch:
    """Listens on `conn` and calls `warn(one line)` for each sign; `close()` stops it."""

    def __init__(self, conn: MavlinkConnection, warn: Warn) -> None:
        self.conn = conn
        self.warn = warn
        self.signs = 0
        """Signs seen (each reported at most every REPEAT_S)."""
        self._armed: bool | None = None
        self._mode: int | None = None
        self._told: dict[str, LoopSeconds] = {}
        self._removers = [conn.add_listener(self._on_ack, "COMMAND_ACK"),
                          conn.add_listener(self._on_heartbeat, "HEARTBEAT")]

    def close(self) -> None:
        for remove in self._removers:
            remove()
        self._removers = []

    def _quiet(self) -> bool:
        """No command of ours recently: a change now is not our doing."""
        clock = self.conn.clock
        return clock.now() - self.conn.last_command_t > clock.loop_s(COMMAND_GRACE_S,
                                                                      REPLY_FLOOR_S)

    def _sign(self, key: str, text: str) -> None:
        self.signs += 1
        clock = self.conn.clock
        last = self._told.get(key)
        if last is not None and clock.now() - last < clock.loop_s(REPEAT_S, REPLY_FLOOR_S):
            return
        self._told[key] = clock.now()
        self.warn(text)

    def _on_ack(self, msg: Message) -> None:
        system = msg.target_system
        if not self.conn.is_from_target(msg) or system in (0, self.conn.system_id):
            return
        self._sign(f"ack {system} {msg.command}",
                   f"another system ({system}) commands the vehicle: it acknowledged its "
                   f"{_command_name(msg.command)} (result {msg.result})")

    def _on_heartbeat(self, msg: Message) -> None:
        conn = self.conn
        if conn.target_system is None or not conn.is_from_target(msg):
            return
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        mode, was_armed, was_mode = msg.custom_mode, self._armed, self._mode
        self._armed, self._mode = armed, mode
        if not self._quiet():
            return
        if was_armed is False and armed:
            self._sign("armed", "the vehicle armed without a command from us: another system "
                                "commands it")
        elif armed and was_mode is not None and mode != was_mode and \
                was_mode == conn.requested_mode:
            self._sign(f"mode {mode}", f"the vehicle left {mode_name(conn.flavor, was_mode)} "
                       f"for {mode_name(conn.flavor, mode)} without a command from us "
                       "(another system, or a failsafe)")
