"""Incoming MAVLink: every message a ground station sends, and COMMAND_LONG / COMMAND_INT with
an ACK for each (unknown commands: UNSUPPORTED)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import COMPONENT_ID, AutopilotCore
from .failsafes import Failsafes
from .flavors import DATA_STREAM_GROUPS, MISSION, STREAMABLE
from .mission import GLOBAL_FRAMES, Item, MissionServer, int_scale
from .modes import Modes
from .navigation import Guidance, MissionExecutor
from .telemetry import Telemetry
from .vehicle import wrap_angle

FORCE_MAGIC = 21196.0
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the checks."""
MAX_SETPOINT_M = 1e5
"""Largest |coordinate| of a local position setpoint (100 km), or |altitude| of a global one."""
MAX_SETPOINT_SPEED_M_S = 100.0
"""Largest velocity setpoint component: no multirotor flies faster."""


def _sane(values: tuple[float, ...], bound: float) -> bool:
    return all(math.isfinite(v) and abs(v) <= bound for v in values)


def _valid_global(lat: float, lon: float, alt: float) -> bool:
    """A position on Earth, at most MAX_SETPOINT_M from sea level."""
    return _sane((alt,), MAX_SETPOINT_M) and _sane((lat,), 90.0) and _sane((lon,), 180.0)


def _used(mask: int, first_bit: int, values: tuple[float, float, float]) -> tuple[float, ...]:
    """The components of a setpoint vector that `mask` does not tell us to ignore."""
    return tuple(v for i, v in enumerate(values) if not mask & (first_bit << i))


class Handlers:
    """Dispatches each message to the part of the autopilot it concerns."""

    def __init__(self, core: AutopilotCore, guidance: Guidance, mission: MissionExecutor,
                 missions: MissionServer, telemetry: Telemetry, modes: Modes,
                 failsafes: Failsafes) -> None:
        self.core = core
        self.guidance = guidance
        self.mission = mission
        self.missions = missions
        self.telemetry = telemetry
        self.modes = modes
        self.failsafes = failsafes
        self._after_ack: list[Any] = []
        """Messages a command answers with, sent after its ACK."""
        self.refused_setpoints = 0
        """Setpoints ignored for a NaN, infinite or absurd value in a field they use."""

    def handle(self, msg: Any, origin: Any) -> None:
        """Process one message from a ground station (origin: the peer it came from)."""
        core = self.core
        kind = msg.get_type()
        if kind in ("BAD_DATA", "UNKNOWN") or kind.startswith("UNKNOWN"):
            return
        if msg.get_srcSystem() == core.sysid and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own echo
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, core.sysid) or target_component not in (0, COMPONENT_ID):
            return
        link = getattr(origin, "link", origin)
        self.telemetry.add_link(link)
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                core.links[link].gcs_heartbeat_t = core.gcs_now()
                self.failsafes.gcs_heartbeat()
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, origin)
        elif kind == "SET_MODE":
            result = mavlink.MAV_RESULT_DENIED
            if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = self.modes.set_mode(core.flavor.mode_from_custom(msg.custom_mode))
            self._ack(core.flavor.set_mode_ack_command, result, msg, origin)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_local_setpoint(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._on_global_setpoint(msg)
        elif kind.startswith("PARAM_"):
            if core.params.handle(msg, origin, core.mav, core.send):
                core.update_limits()
        elif kind == "MISSION_SET_CURRENT":
            self.mission.set_current(msg.seq)
        elif kind.startswith("MISSION_"):
            self.missions.handle(msg, origin, core.t)
        elif kind == "REQUEST_DATA_STREAM":
            self._on_request_data_stream(msg, link)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            core.send(core.mav.timesync_encode(int(core.t * 1e9), msg.ts1), origin)

    def _ack(self, command: int, result: int, msg: Any, origin: Any) -> None:
        """Addressed to the sender: back to it, or on every link (flavor.acks_on_every_link)."""
        self.core.send(self.core.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
            None if self.core.flavor.acks_on_every_link else origin)

    def _on_command(self, msg: Any, origin: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            scale = int_scale(msg.frame)
            p += [msg.x / scale, msg.y / scale, msg.z]
            frame = msg.frame
        else:
            p += [msg.param5, msg.param6, msg.param7]
            frame = mavlink.MAV_FRAME_GLOBAL
        handler = self._COMMANDS.get(msg.command)
        self._after_ack = []
        result = mavlink.MAV_RESULT_UNSUPPORTED if handler is None else handler(
            self, p, frame, origin)
        self._ack(msg.command, result, msg, origin)
        for follow_up in self._after_ack:
            self.core.send(follow_up, origin)
        self._after_ack = []

    # -- command handlers: (self, params[7], frame, origin) -> MAV_RESULT ---------------
    def _cmd_arm(self, p: list[float], frame: int, origin: Any) -> int:
        force = p[1] == FORCE_MAGIC
        if p[0] == 1.0:
            result = self.modes.arm(force)
            if result == mavlink.MAV_RESULT_ACCEPTED and self.core.behaviour == MISSION:
                self.mission.restart_if_done()
            return result
        if p[0] == 0.0:
            return self.modes.disarm("external command", force=force)
        return mavlink.MAV_RESULT_DENIED

    def _cmd_takeoff(self, p: list[float], frame: int, origin: Any) -> int:
        core = self.core
        if not core.estimator_ready:
            return core.flavor.mode_rejected_result
        z = core.flavor.takeoff_z(p[6], core.home_z(),
                                  lambda amsl: core.geo.to_enu(*core.global_now()[:2], amsl)[2],
                                  core.params)
        if core.flavor.takeoff_mode is None:  # a climb within GUIDED, armed, from the ground
            if core.mode != core.flavor.offboard_mode or not core.armed or \
                    not core.vehicle.on_ground or z is None:
                return mavlink.MAV_RESULT_FAILED
            self.guidance.hold_here()
        else:
            self.modes.enter_mode(core.flavor.takeoff_mode)
        self.guidance.takeoff_z = z
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_land(self, p: list[float], frame: int, origin: Any) -> int:
        return self.modes.set_mode(self.core.flavor.land_mode)

    def _cmd_rtl(self, p: list[float], frame: int, origin: Any) -> int:
        return self.modes.set_mode(self.core.flavor.rtl_mode)

    def _cmd_set_mode(self, p: list[float], frame: int, origin: Any) -> int:
        if not math.isfinite(p[0]) or not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        return self.modes.set_mode(self.core.flavor.mode_from_command(p[1], p[2]))

    def _cmd_mission_start(self, p: list[float], frame: int, origin: Any) -> int:
        core, flavor = self.core, self.core.flavor
        if not self.mission.has_mission() or core.t < self.mission.ready_t:  # or not active yet
            return flavor.command_denied_result
        if not core.armed and not flavor.mission_start_arms:
            return mavlink.MAV_RESULT_FAILED
        first = p[0]
        if math.isfinite(first) and first > 0 and first < len(self.mission.items()):
            self.mission.set_current(int(first))
        if not core.armed:
            why = self.modes.allowed(flavor.mission_mode)
            if why is not None:
                return flavor.mode_rejected_result
            previous = core.mode
            core.mode = flavor.mission_mode  # armed as if in the mission mode
            result = self.modes.arm(force=False)
            core.mode = previous
            if result != mavlink.MAV_RESULT_ACCEPTED:
                return result
        result = self.modes.set_mode(flavor.mission_mode)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self.mission.restart_if_done()
        return result

    def _cmd_change_speed(self, p: list[float], frame: int, origin: Any) -> int:
        self.guidance.change_speed(p[0], p[1])
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_message_interval(self, p: list[float], frame: int, origin: Any) -> int:
        if not math.isfinite(p[0]) or not math.isfinite(p[1]):
            return mavlink.MAV_RESULT_DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return mavlink.MAV_RESULT_ACCEPTED
        if not self._streamable(msg_id):
            return mavlink.MAV_RESULT_DENIED
        link = getattr(origin, "link", origin)
        if interval_us < 0:
            self.telemetry.stop_stream(link, msg_id)
        elif interval_us == 0:  # the flavor's default rate
            self.telemetry.stream(
                link, msg_id, 1.0 / self.core.flavor.default_streams_hz.get(msg_id, 4.0))
        else:
            self.telemetry.stream(link, msg_id, max(interval_us / 1e6, self.core.dt))
        return mavlink.MAV_RESULT_ACCEPTED

    def _streamable(self, msg_id: int) -> bool:
        """A message it produces: the common telemetry, and its own wind estimate's."""
        return msg_id in STREAMABLE or msg_id == self.core.flavor.wind_message_id

    def _cmd_get_message_interval(self, p: list[float], frame: int, origin: Any) -> int:
        if not (math.isfinite(p[0]) and 0 <= p[0] <= 0xFFFF):  # MESSAGE_INTERVAL's uint16
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(p[0])
        link = self.core.links[getattr(origin, "link", origin)]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval = 1_000_000
        elif self._streamable(msg_id):
            interval = int(link.intervals[msg_id] * 1e6) if msg_id in link.intervals else -1
        else:
            interval = 0
        self._after_ack.append(self.core.mav.message_interval_encode(msg_id, interval))
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p: list[float], frame: int, origin: Any) -> int:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._after_ack.append(self.telemetry.autopilot_version())
            return mavlink.MAV_RESULT_ACCEPTED
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION and self.core.home_enu is None:
            return mavlink.MAV_RESULT_FAILED
        if self._streamable(msg_id):
            msg = self.telemetry.build(msg_id)
            if msg is None:  # nothing to report yet (a wind estimate on the ground)
                return mavlink.MAV_RESULT_FAILED
            self._after_ack.append(msg)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED  # a message this autopilot does not produce

    def _cmd_capabilities(self, p: list[float], frame: int, origin: Any) -> int:
        self._after_ack.append(self.telemetry.autopilot_version())
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_get_home(self, p: list[float], frame: int, origin: Any) -> int:
        if self.core.home_enu is None:
            return mavlink.MAV_RESULT_FAILED
        self._after_ack.append(self.telemetry.home_position())
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_home(self, p: list[float], frame: int, origin: Any) -> int:
        if p[0] == 1.0:
            self.telemetry.set_home(self.core.here())
            return mavlink.MAV_RESULT_ACCEPTED
        if not _valid_global(p[4], p[5], p[6]):
            return mavlink.MAV_RESULT_DENIED
        self.telemetry.set_home(self.core.geo.to_enu(p[4], p[5], p[6]))
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mission_current(self, p: list[float], frame: int, origin: Any) -> int:
        ok = math.isfinite(p[0]) and self.mission.set_current(int(p[0]))
        return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED

    def _cmd_reposition(self, p: list[float], frame: int, origin: Any) -> int:
        core, flavor = self.core, self.core.flavor
        if not core.armed or core.vehicle.on_ground:
            return flavor.command_denied_result
        x, y, z = core.here()
        lat, lon, alt = p[4], p[5], p[6]
        if not _valid_global(lat if math.isfinite(lat) else 0.0,
                             lon if math.isfinite(lon) else 0.0,
                             alt if math.isfinite(alt) else 0.0):  # NaN: "keep this one"
            return mavlink.MAV_RESULT_DENIED
        if math.isfinite(lat) and math.isfinite(lon) and (lat or lon):
            x, y, _ = core.geo.to_enu(lat, lon, core.geo.alt_m)
        if math.isfinite(alt):
            relative = frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            z = core.home_z() + alt if relative else alt - core.geo.alt_m
        yaw = None if not math.isfinite(p[3]) else wrap_angle(math.pi / 2 - p[3])
        change_mode = math.isfinite(p[1]) and \
            int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if core.mode != flavor.reposition_mode:
            if not change_mode:
                return flavor.command_denied_result
            self.modes.enter_mode(flavor.reposition_mode)
        self.guidance.reposition((x, y, z), yaw)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_pause_continue(self, p: list[float], frame: int, origin: Any) -> int:
        if p[0] == 0.0:
            return self.modes.set_mode(self.core.flavor.pause_mode)
        if p[0] == 1.0:
            return self.modes.set_mode(self.core.flavor.mission_mode)
        return mavlink.MAV_RESULT_DENIED

    _COMMANDS: dict[int, Callable[..., int]] = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        mavlink.MAV_CMD_NAV_LAND: _cmd_land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        mavlink.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        mavlink.MAV_CMD_MISSION_START: _cmd_mission_start,
        mavlink.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
        mavlink.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
        mavlink.MAV_CMD_DO_SET_HOME: _cmd_set_home,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_set_mission_current,
        mavlink.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        mavlink.MAV_CMD_DO_PAUSE_CONTINUE: _cmd_pause_continue,
    }

    # -- setpoints ----------------------------------------------------------------------
    def _accepts_setpoints(self) -> bool:
        core = self.core
        if core.flavor.setpoints_in_any_mode:
            return True
        return core.mode == core.flavor.offboard_mode and core.armed and \
            not core.vehicle.on_ground

    def _sane_setpoint(self, mask: int, position: tuple[float, float, float],
                       position_bound: float, velocity: tuple[float, float, float]) -> bool:
        """Every used field finite and in bounds, else the whole setpoint is ignored (a NaN
        made "fly to 0, 0, 0" here before; PX4 ignores a setpoint it cannot use)."""
        ok = _sane(_used(mask, 1, position), position_bound) and \
            _sane(_used(mask, 8, velocity), MAX_SETPOINT_SPEED_M_S)
        if not ok:
            self.refused_setpoints += 1
        return ok

    def _on_local_setpoint(self, msg: Any) -> None:
        core = self.core
        frame = msg.coordinate_frame
        if frame not in core.flavor.offboard_frames or not self._accepts_setpoints():
            return
        mask = msg.type_mask
        if not self._sane_setpoint(mask, (msg.x, msg.y, msg.z), MAX_SETPOINT_M,
                                   (msg.vx, msg.vy, msg.vz)):
            return
        x, y, z = core.here()
        yaw_ned = wrap_angle(math.pi / 2 - core.vehicle.yaw_rad)
        c, s = math.cos(yaw_ned), math.sin(yaw_ned)
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)

        def to_enu_vector(n: float, e: float, d: float) -> tuple[float, float, float]:
            if body:  # forward, right, down rotated by the heading
                n, e = n * c - e * s, n * s + e * c
            return (e, n, -d)

        position = None
        if mask & 0b111 != 0b111:
            px, py, pz = (v if math.isfinite(v) else 0.0 for v in (msg.x, msg.y, msg.z))
            if frame == mavlink.MAV_FRAME_LOCAL_NED:
                target = [py, px, -pz]
            else:
                de, dn, du = to_enu_vector(px, py, pz)
                target = [x + de, y + dn, z + du]
            for bit, axis, current in ((1, 1, y), (2, 0, x), (4, 2, z)):
                if mask & bit:
                    target[axis] = current
            position = (target[0], target[1], target[2])
        velocity = None
        if mask & 0b111000 != 0b111000:
            vn, ve, vd = (v if math.isfinite(v) else 0.0 for v in (msg.vx, msg.vy, msg.vz))
            vn, ve, vd = (0.0 if mask & 8 else vn, 0.0 if mask & 16 else ve,
                          0.0 if mask & 32 else vd)
            velocity = to_enu_vector(vn, ve, vd)
        if position is None and velocity is None:
            velocity = (0.0, 0.0, 0.0)
        self.guidance.store_setpoint(position, velocity, mask, msg.yaw, msg.yaw_rate)

    def _on_global_setpoint(self, msg: Any) -> None:
        frame = msg.coordinate_frame
        if frame not in GLOBAL_FRAMES or not self._accepts_setpoints():
            return
        mask = msg.type_mask
        # A global position is used whole as soon as one of its axes is.
        checked = mask if mask & 0b111 == 0b111 else mask & ~0b111
        if not self._sane_setpoint(checked, (msg.lat_int / 1e7 / 90.0, msg.lon_int / 1e7 / 180.0,
                                          msg.alt / MAX_SETPOINT_M), 1.0,
                                   (msg.vx, msg.vy, msg.vz)):
            return
        position = None
        if mask & 0b111 != 0b111:
            item = Item(0, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                        msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
            position = self.core.item_position(item)
        velocity = None
        if mask & 0b111000 != 0b111000:
            velocity = (msg.vy, msg.vx, -msg.vz)
        if position is None and velocity is None:
            velocity = (0.0, 0.0, 0.0)
        self.guidance.store_setpoint(position, velocity, mask, msg.yaw, msg.yaw_rate)

    def _on_request_data_stream(self, msg: Any, link: Any) -> None:
        """ArduPilot's stream groups, for clients such as MAVProxy."""
        for msg_id in DATA_STREAM_GROUPS.get(msg.req_stream_id, ()):
            if msg.start_stop and msg.req_message_rate > 0:
                self.telemetry.stream(link, msg_id, max(1.0 / msg.req_message_rate, self.core.dt))
            else:
                self.telemetry.stop_stream(link, msg_id)
