"""Signs, in what the vehicle sends, that another ground station commands it.

Without MAVLink signing anyone on the link may command the vehicle; we cannot stop that, but
we can notice, refuse to take off, and in flight say so and hold. What MAVLink shows us:

- the HEARTBEAT of another agent flying the vehicle (custom_mode CLAIM_CUSTOM_MODE: we send
  it from the end of our listening before the take-off on, see `MavlinkConnection.claim`);
- the HEARTBEAT of another ground station (MAV_TYPE_GCS, a system/component not the
  autopilot's): PX4 forwards it from its other links (MAVLink forwarding), ArduPilot routes it
  to every other channel. One from our own ids is another station using them: no autopilot
  sends a message back to the link it came from. A heartbeat alone is a station watching
  (QGroundControl): reported once, not a reason to refuse;
- a COMMAND_ACK the vehicle addresses to another system (an autopilot acknowledging on every
  link, as PX4 does, or a link we share), or to our own ids for a command we did not send in
  the last REPLY_WINDOW_S (a station with our ids: two agents both system 255);
- mission-protocol messages (MISSION_REQUEST[_INT], MISSION_ACK, MISSION_COUNT, MISSION_ITEM
  [_INT]) addressed to another system, or to us outside our own transfers: someone uploads or
  downloads mission items;
- the vehicle arming, or changing mode while disarmed before its first arming, without a flight
  command from us in the last COMMAND_GRACE_S; or, while armed and with no command of ours in
  the last COMMAND_GRACE_S, leaving the mode we set (or the mission mode after MISSION_START)
  for another (after a land, RTL or PX4 take-off the autopilot picks its modes itself: not a
  sign). A failsafe that switches mode in flight looks the same: warned, never taken for
  another station.

*Commanding* signs (`commander`): another agent's claim, an acknowledged flight command
(arming, take-off, land, return, a mode, a mission start, a reposition ...) or a mission
transfer not ours, the vehicle arming or changing mode on the ground without us.
Acknowledgements of other commands (message intervals, parameter and message requests: what any
ground station sends on connecting) and heartbeats are reported only. Another station's
setpoints are not forwarded by autopilots (they are addressed to the vehicle): only their effect
shows.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .clock import REPLY_FLOOR_S, LoopSeconds, VehicleSeconds
from .connection import CLAIM_CUSTOM_MODE, MavlinkConnection, Message
from .modes import mode_name

Warn = Callable[[str], None]

COMMAND_GRACE_S = VehicleSeconds(3.0)
"""Vehicle seconds after a command of ours during which mode and arming changes are ours."""
REPEAT_S = VehicleSeconds(5.0)
"""Vehicle seconds before the same sign is reported again."""
REPLY_WINDOW_S = VehicleSeconds(15.0)
"""Vehicle seconds after a command or mission message of ours in which the vehicle's replies
to our ids are ours (retries, duplicates and reordering of a lossy link included)."""

FLIGHT_COMMANDS = frozenset({
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_CMD_MISSION_START,
    mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_PAUSE_CONTINUE,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
    mavlink.MAV_CMD_NAV_GUIDED_ENABLE, mavlink.MAV_CMD_DO_FLIGHTTERMINATION,
    mavlink.MAV_CMD_DO_FENCE_ENABLE, mavlink.MAV_CMD_DO_SET_HOME,
    mavlink.MAV_CMD_DO_MOTOR_TEST, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_CMD_CONDITION_YAW})
"""Commands that take control of the vehicle: acknowledged for another, a commanding sign."""
MISSION_PROTOCOL = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT",
                    "MISSION_ITEM", "MISSION_ITEM_INT")
"""What a vehicle sends during a mission transfer, addressed to the station running it."""


def _command_name(command: int) -> str:
    if command == mavlink.MAVLINK_MSG_ID_SET_MODE:
        return "SET_MODE"
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


def refusal_line(system: int | None, why: str) -> str:
    """The one line a flight refuses (or warns and holds) with."""
    who = "another ground station" if system is None else \
        f"another ground station, system {system},"
    return f"{who} commands this vehicle: {why}"


class ForeignCommandWatch:
    """Listens on `conn` and calls `warn(one line)` for each sign, `on_commander(one line)`
    for each commanding one (see the module docstring); `close()` stops it."""

    def __init__(self, conn: MavlinkConnection, warn: Warn,
                 on_commander: Warn | None = None) -> None:
        self.conn = conn
        self.warn = warn
        self.on_commander = on_commander
        self.signs = 0
        """Signs seen (each reported at most every REPEAT_S)."""
        self.started = conn.clock.now()
        """Loop time the watch began: the listening before a take-off counts from here."""
        self.commander: str | None = None
        """The refusal line of the first commanding sign (None: none yet)."""
        self.stations: dict[tuple[int, int], LoopSeconds] = {}
        """(system, component) of the other ground stations heard, and when first heard."""
        self._commanders: list[int] = []
        self._has_armed = False
        self._armed: bool | None = None
        self._mode: int | None = None
        self._told: dict[str, LoopSeconds] = {}
        self._removers = [conn.add_listener(self._on_ack, "COMMAND_ACK"),
                          conn.add_listener(self._on_heartbeat, "HEARTBEAT"),
                          conn.add_listener(self._on_mission, *MISSION_PROTOCOL)]

    def close(self) -> None:
        for remove in self._removers:
            remove()
        self._removers = []

    @property
    def ours(self) -> tuple[int, int]:
        return self.conn.system_id, self.conn.component_id

    def _quiet(self) -> bool:
        """No command of ours recently: a change now is not our doing."""
        return self._since(self.conn.last_command_t, COMMAND_GRACE_S)

    def _quiet_in_flight_commands(self) -> bool:
        """No flight command of ours (FLIGHT_COMMANDS) recently: an arming or a mode change on
        the ground now is not ours (message intervals and the like change neither)."""
        sent = self.conn.sent_commands
        last = max((sent[c] for c in FLIGHT_COMMANDS if c in sent), default=None)
        return self._since(last, COMMAND_GRACE_S)

    def _since(self, t: LoopSeconds | None, window: VehicleSeconds) -> bool:
        """True if `t` (loop time; None: never) lies longer than `window` ago."""
        clock = self.conn.clock
        return t is None or clock.now() - t > clock.loop_s(window, REPLY_FLOOR_S)

    def _sign(self, key: str, text: str) -> None:
        self.signs += 1
        clock = self.conn.clock
        last = self._told.get(key)
        if last is not None and clock.now() - last < clock.loop_s(REPEAT_S, REPLY_FLOOR_S):
            return
        self._told[key] = clock.now()
        self.warn(text)

    def _commanding(self, key: str, system: int | None, why: str) -> None:
        if system is not None and system not in self._commanders:
            self._commanders.append(system)
        line = refusal_line(self._guess(system), why)
        if self.commander is None:
            self.commander = line
        self.signs += 1
        clock = self.conn.clock
        last = self._told.get(key)
        if last is not None and clock.now() - last < clock.loop_s(REPEAT_S, REPLY_FLOOR_S):
            return
        self._told[key] = clock.now()
        if self.on_commander is not None:
            self.on_commander(line)
        else:
            self.warn(line)

    def _guess(self, system: int | None) -> int | None:
        """The system to name: given, else the first seen commanding, else the first other
        ground station heard, if any."""
        if system is not None:
            return system
        if self._commanders:
            return self._commanders[0]
        return next(iter(self.stations), (None, 0))[0]

    def _on_ack(self, msg: Message) -> None:
        conn = self.conn
        system, component = msg.target_system, msg.target_component
        if not conn.is_from_target(msg) or conn.target_system is None or system == 0:
            return
        command, name = msg.command, _command_name(msg.command)
        if (system, component) != self.ours and not (system == conn.system_id
                                                     and component == 0):
            if command in FLIGHT_COMMANDS:
                self._commanding(f"ack {system} {command}", system,
                                 f"the vehicle acknowledged its {name} (result {msg.result})")
            else:
                self._sign(f"ack {system} {command}",
                           f"another system ({system}) commands the vehicle: it acknowledged "
                           f"its {name} (result {msg.result})")
        elif self._since(conn.sent_commands.get(command), REPLY_WINDOW_S):
            if command in FLIGHT_COMMANDS:
                self._commanding(f"ack ours {command}", system,
                                 f"the vehicle acknowledged a {name} we did not send (a "
                                 "station with our ids)")
            else:
                self._sign(f"ack ours {command}",
                           f"the vehicle acknowledged a {name} we did not send: another "
                           f"ground station uses our ids ({system}/{component})")

    def _on_mission(self, msg: Message) -> None:
        conn = self.conn
        system = getattr(msg, "target_system", 0)
        if not conn.is_from_target(msg) or conn.target_system is None or system == 0:
            return
        if system != conn.system_id:
            self._commanding(f"mission {system}", system,
                             f"the vehicle sent its {msg.get_type()} (a mission transfer)")
        elif self._since(conn.last_mission_t, REPLY_WINDOW_S):
            self._commanding("mission ours", system,
                             f"the vehicle sent us a {msg.get_type()} outside our mission "
                             "transfers (a station with our ids)")

    def _on_heartbeat(self, msg: Message) -> None:
        conn = self.conn
        if conn.target_system is None:
            return
        if not conn.is_from_target(msg):
            self._on_station(msg)
            return
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        mode, was_armed, was_mode = msg.custom_mode, self._armed, self._mode
        self._armed, self._mode = armed, mode
        before_flight = not self._has_armed
        self._has_armed = self._has_armed or armed
        if not self._quiet_in_flight_commands():
            return
        if was_armed is False and armed:
            self._commanding("armed", None, "the vehicle armed without a command from us")
        elif before_flight and not armed and was_armed is False and was_mode is not None and \
                mode != was_mode:  # after a landing the autopilot picks its modes itself
            self._commanding(f"ground mode {mode}", None,
                             f"on the ground the vehicle left {mode_name(conn.flavor, was_mode)}"
                             f" for {mode_name(conn.flavor, mode)} without a command from us")
        elif armed and was_mode is not None and mode != was_mode and \
                was_mode == conn.requested_mode and self._quiet():
            self._sign(f"mode {mode}", f"the vehicle left {mode_name(conn.flavor, was_mode)} "
                       f"for {mode_name(conn.flavor, mode)} without a command from us "
                       "(another system, or a failsafe)")

    def _on_station(self, msg: Message) -> None:
        """A heartbeat from another system or component: a ground station's is noted; one
        claiming the vehicle (another agent flying it) is a commanding sign."""
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.custom_mode == CLAIM_CUSTOM_MODE:
            self._commanding(f"claim {key}", key[0], "another agent flies it (its heartbeat "
                             "claims the vehicle)")
        if key in self.stations:
            return
        self.stations[key] = self.conn.clock.now()
        if key == self.ours:
            self._sign(f"station {key}", f"another ground station uses our ids (system "
                       f"{key[0]}, component {key[1]}): its heartbeat reached us")
        else:
            self._sign(f"station {key}", f"another ground station is on the link (system "
                       f"{key[0]}, component {key[1]})")
