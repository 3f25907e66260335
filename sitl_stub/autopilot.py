"""The autopilot: modes, arming, commands, mission execution, offboard / guided following,
failsafes, telemetry, per flavor. No sockets and no asyncio: it is driven by
`handle(message, origin)` and `advance(until_s)` and emits messages through `send`.

Times are simulated seconds since boot (`self.t`). Physics runs at a fixed step; telemetry,
timeouts and failsafes are all scheduled on the same clock, so `--speedup` scales everything.

Frames: the map's ENU (x east, y north, z up) is the local frame; LOCAL_POSITION_NED reports it
as NED (north = y, east = x, down = -z) with the geodetic origin (GPS_GLOBAL_ORIGIN) at the map
origin. HOME_POSITION is where the vehicle was when its estimator became ready or it last armed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .flavors import (
    DATA_STREAM_GROUPS, FLAVORS, LAND, MANUAL, MISSION, OFFBOARD, RTL, STREAMABLE, TAKEOFF)
from .mission import GLOBAL_FRAMES, Item, MissionServer, int_scale
from .params import ParamStore
from .vehicle import (
    HOLD as HOLD_COMMAND, MOTORS_OFF, Command, VehicleParams, VehicleState, WindModel,
    battery_remaining, battery_voltage_v, step, wrap_angle)
from .world import DEFAULT_HOME, FLAT, GeoFrame, HeightGrid

Send = Callable[[Any, Any], None]
"""send(message, destination): destination None = every link, a link, or an origin (a peer)."""

FORCE_MAGIC = 21196.0
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_LEG_CROSS_TRACK_GAIN_1_S = 1.5
"""How hard the waypoint follower pulls back onto the line between waypoints."""
NAV_WITH_POSITION = {mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                     mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME,
                     mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TO_ALT}


@dataclass(frozen=True)
class AutopilotSettings:
    """Everything the autopilot needs to boot."""

    flavor: str = "px4"
    system_id: int = 1
    origin: tuple[float, float, float] = DEFAULT_HOME
    """Map origin (lat_deg, lon_deg, alt_m AMSL): anchors local frame and geodesy."""
    grid: HeightGrid = FLAT
    spawn_enu: tuple[float, float, float | None] = (0.0, 0.0, None)
    """Where the vehicle boots (z None: on whatever is below)."""
    vehicle: VehicleParams = VehicleParams()
    physics_hz: float = 100.0
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    seed: int = 0
    estimator_delay_s: float | None = None
    """None: the flavor's (PX4 5 s, ArduPilot 10 s)."""
    params: dict[str, float] = field(default_factory=dict)
    """Parameter values at boot (names of the flavor)."""


@dataclass
class _Setpoint:
    position: tuple[float, float, float] | None
    velocity: tuple[float, float, float] | None
    yaw: float | None
    yaw_rate: float | None
    t: float


@dataclass
class _Nav:
    """The mission (or RTL / land) leg being flown."""

    kind: str  # goto | takeoff | land | rtl | wait
    seq: int
    target: tuple[float, float, float] | None = None
    radius_m: float = 1.0
    hold_s: float = 0.0
    forever: bool = False
    yaw: float | None = None
    phase: str = ""
    arrived_t: float | None = None
    altitude: float = 0.0
    origin: tuple[float, float, float] | None = None
    """Start of a waypoint leg: autopilots fly the straight line from the previous waypoint."""
    end_speed_m_s: float = 0.0
    """Speed to arrive with: 0 before a stop, more where the next leg goes on straight."""


@dataclass
class _Link:
    intervals: dict[int, float]
    due: dict[int, float]
    heartbeat_due: float = 0.0
    gcs_heartbeat_t: float | None = None


@dataclass(frozen=True)
class StatusText:
    t: float
    severity: int
    text: str


class Autopilot:
    """One simulated vehicle and its autopilot; see the module docstring."""

    def __init__(self, settings: AutopilotSettings, send: Send) -> None:
        self.settings = settings
        self.flavor = FLAVORS[settings.flavor]
        self.sysid = settings.system_id
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=COMPONENT_ID)
        self._send = send
        self.geo = GeoFrame(*settings.origin)
        self.grid = settings.grid
        self.dt = 1.0 / settings.physics_hz
        self.t = 0.0
        self.steps = 0
        self.boot_epoch_s = time.time()
        self.params = ParamStore(self.flavor, {**self.flavor.params_from_vehicle(settings.vehicle),
                                               **settings.params})
        self.vparams = self.flavor.vehicle_limits(self.params, settings.vehicle)
        x, y, z = settings.spawn_enu
        z = self.grid.height_at(x, y) if z is None else z
        self.state = VehicleState(position_enu=np.array((x, y, z), dtype=float))
        self.state.on_ground = z <= self.grid.height_at(x, y) + 1e-6
        n, e, d = settings.wind_ned
        self.wind = WindModel((e, n, -d), settings.gust_m_s, seed=settings.seed)
        self._wind_now = np.zeros(3)
        self.estimator_delay_s = (self.flavor.estimator_delay_s if settings.estimator_delay_s
                                  is None else settings.estimator_delay_s)
        self.estimator_ready = False

        self.armed = False
        self.mode = self.flavor.boot_mode
        self.failsafe: str | None = None
        self.collisions = 0
        self.statustexts: list[StatusText] = []
        self.home_enu: tuple[float, float, float] | None = None
        self._flew_since_arm = False
        self._ground_since = 0.0
        self._landing_done = False

        self.missions = MissionServer(self.flavor, self.mav, self._send, self._home_item,
                                      self._mission_changed)
        self.mission_seq = self._first_seq()
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self._mission_total_shown = 0
        self._mission_ready_t = 0.0
        self._nav: _Nav | None = None
        self._speed_override: float | None = None
        self._jumps_done: dict[int, int] = {}
        self._reached_repeat: tuple[int, int, float] | None = None

        self._hold_point: tuple[float, float, float] | None = None
        self._hold_yaw = 0.0
        self._takeoff_z: float | None = None
        self._rtl: _Nav | None = None
        self._land: _Nav | None = None
        self._setpoint: _Setpoint | None = None
        self._last_setpoint_t: float | None = None

        self.links: dict[Any, _Link] = {}
        self._gcs_heartbeat_t: float | None = None
        self._gcs_lost = False
        self._cache: dict[int, Any] = {}
        self.step_listeners: list[Callable[[Autopilot], None]] = []
        self._after_ack: list[Any] = []

    # ==================================================================================
    # Public interface
    # ==================================================================================
    @property
    def position_enu(self) -> np.ndarray:
        return self.state.position_enu

    @property
    def behaviour(self) -> str:
        return self.flavor.behaviour(self.mode)

    @property
    def landed(self) -> bool:
        return self.state.on_ground

    @property
    def last_gcs_heartbeat_s(self) -> float | None:
        """Simulated time of the last ground-station HEARTBEAT (None: never had one)."""
        return self._gcs_heartbeat_t

    def add_link(self, link: Any) -> None:
        if link not in self.links:
            streams = self.flavor.default_streams_hz
            self.links[link] = _Link({m: 1.0 / hz for m, hz in streams.items()},
                                     {m: self.t for m in streams}, self.t)

    def remove_link(self, link: Any) -> None:
        self.links.pop(link, None)

    def advance(self, until_s: float) -> None:
        """Run physics steps (and everything scheduled) up to simulated time `until_s`."""
        while self.t + self.dt <= until_s + 1e-9:
            self._step()

    def next_event_s(self) -> float:
        return self.t + self.dt

    # ==================================================================================
    # Physics step
    # ==================================================================================
    def _step(self) -> None:
        self.steps += 1
        self._cache.clear()
        prev = self.state
        self._wind_now = self.wind.sample(self.dt)
        px, py, _ = prev.position_enu
        ground = self.grid.height_at(px, py)
        command = self._command()
        new = step(prev, command, self.dt, self.vparams, self._wind_now, ground)
        self.t = self.steps * self.dt
        nx, ny, nz = new.position_enu
        if nz < self.grid.height_at(nx, ny) - 1e-6:
            # Stopped at the wall; counted (and the flight ended) only while flying.
            self.state = replace(prev, velocity_enu=np.zeros(3), yaw_rate_rad_s=0.0)
            if self.armed:
                self._collision(nx, ny, nz)
        else:
            self.state = new
        self._logic(prev)
        for listener in self.step_listeners:
            listener(self)
        self._telemetry()
        self.missions.update(self.t)

    def _collision(self, x: float, y: float, z: float) -> None:
        self.collisions += 1
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                        f"Collision at x={x:.1f} y={y:.1f} z={z:.1f} m (#{self.collisions})")
        self._disarm("collision")

    def _terrain(self) -> float:
        x, y, _ = self.state.position_enu
        return self.grid.height_at(x, y)

    # ==================================================================================
    # What the vehicle is told to do this step
    # ==================================================================================
    def _command(self) -> Command:
        if not self.armed:
            return MOTORS_OFF
        behaviour = self.behaviour
        if behaviour == MISSION:
            return self._mission_command()
        if behaviour == OFFBOARD:
            return self._offboard_command()
        if behaviour == TAKEOFF:
            return self._takeoff_command()
        if behaviour == RTL:
            return self._rtl_command(self._rtl_leg())
        if behaviour == LAND:
            return self._land_command(self._land_leg())
        return self._hold_command()

    def _hold_here(self) -> None:
        x, y, z = (float(v) for v in self.state.position_enu)
        self._hold_point = (x, y, z)
        self._hold_yaw = self.state.yaw_rad

    def _hold_command(self) -> Command:
        if self._hold_point is None:
            self._hold_here()
        return Command(position_enu=self._hold_point, yaw_rad=self._hold_yaw)

    def _cruise_m_s(self) -> float:
        if self._speed_override is not None:
            return self._speed_override
        return self.flavor.cruise_m_s(self.params)

    def _goto(self, target: tuple[float, float, float], yaw: float | None = None,
              speed: float | None = None) -> Command:
        """Fly to a point facing the direction of travel (unless given a yaw)."""
        x, y, _ = self.state.position_enu
        if yaw is None:
            dx, dy = target[0] - x, target[1] - y
            yaw = math.atan2(dy, dx) if math.hypot(dx, dy) > 2.0 else self._hold_yaw
            self._hold_yaw = yaw
        return Command(position_enu=target, yaw_rad=yaw,
                       speed_m_s=self._cruise_m_s() if speed is None else speed)

    def _takeoff_command(self) -> Command:
        if self._takeoff_z is None:
            self._takeoff_z = self._home_z() + self._default_takeoff_alt()
        if self._hold_point is None:
            self._hold_here()
        x, y, _ = self._hold_point
        return Command(position_enu=(x, y, self._takeoff_z), yaw_rad=self._hold_yaw)

    def _default_takeoff_alt(self) -> float:
        return self.flavor.default_takeoff_alt_m(self.params)

    def _offboard_command(self) -> Command:
        if self._takeoff_z is not None:  # a GUIDED takeoff, until a setpoint comes
            return self._takeoff_command()
        sp = self._setpoint
        hold_s = self.flavor.velocity_hold_s(self.params)
        if hold_s is not None and sp is not None and sp.position is None and \
                self.t - sp.t > hold_s:
            self._hold_here()
            sp = self._setpoint = _Setpoint(self._hold_point, None, None, None, self.t)
        if sp is None:
            return self._hold_command()
        yaw, yaw_rate = sp.yaw, sp.yaw_rate
        if yaw is None and yaw_rate is None:
            if self.flavor.faces_travel_without_yaw:
                vx, vy = (sp.velocity or (0.0, 0.0, 0.0))[:2]
                if sp.position is not None and math.hypot(vx, vy) < 0.5:
                    x, y, _ = self.state.position_enu
                    vx, vy = sp.position[0] - x, sp.position[1] - y
                if math.hypot(vx, vy) > 0.5:
                    self._hold_yaw = math.atan2(vy, vx)
            yaw = self._hold_yaw
        else:
            self._hold_yaw = self.state.yaw_rad
        return Command(velocity_enu=sp.velocity, position_enu=sp.position, yaw_rad=yaw,
                       yaw_rate_rad_s=yaw_rate)

    # -- land and RTL -------------------------------------------------------------------
    def _land_leg(self) -> _Nav:
        if self._land is None:
            x, y, z = (float(v) for v in self.state.position_enu)
            self._land = _Nav("land", -1, (x, y, z), phase="descend")
        return self._land

    def _land_command(self, leg: _Nav) -> Command:
        x, y, z = (float(v) for v in self.state.position_enu)
        tx, ty, _ = leg.target
        if leg.phase == "approach":
            if math.hypot(tx - x, ty - y) > 1.0:
                return self._goto((tx, ty, leg.target[2]))
            leg.phase = "descend"
        height = z - self.grid.height_at(x, y)
        slow, fast = self.flavor.land_speeds_m_s(self.params)
        speed = fast if height > 10.0 else slow
        return Command(position_enu=(tx, ty, z), velocity_enu=(0.0, 0.0, -speed),
                       yaw_rad=self._hold_yaw)

    def _rtl_leg(self) -> _Nav:
        if self._rtl is None:
            x, y, z = (float(v) for v in self.state.position_enu)
            hx, hy, hz = self.home_enu or (x, y, z)
            rtl_alt = self.flavor.rtl_alt_m(self.params)
            self._rtl = _Nav("rtl", -1, (hx, hy, hz), altitude=max(z, hz + rtl_alt),
                             phase="climb")
            if self.state.on_ground or math.hypot(hx - x, hy - y) < 1.0:
                self._rtl.phase = "land"
        return self._rtl

    def _rtl_command(self, leg: _Nav) -> Command:
        x, y, z = (float(v) for v in self.state.position_enu)
        hx, hy, _ = leg.target
        if leg.phase == "climb":
            if z < leg.altitude - 0.5:
                return Command(position_enu=(x, y, leg.altitude), yaw_rad=self._hold_yaw)
            leg.phase = "return"
            self._hold_point = None
        if leg.phase == "return":
            if math.hypot(hx - x, hy - y) > 1.0 or math.hypot(*self.state.velocity_enu[:2]) > 0.5:
                return self._goto((hx, hy, leg.altitude))
            leg.phase = "land"
            self._land = _Nav("land", -1, (hx, hy, leg.altitude), phase="descend")
        return self._land_command(self._land_leg())

    # ==================================================================================
    # Mission execution
    # ==================================================================================
    def _first_seq(self) -> int:
        return 1 if self.flavor.home_at_seq0 else 0

    def _mission_items(self) -> list[Item]:
        return self.missions.items()

    def _has_mission(self) -> bool:
        return len(self._mission_items()) > self._first_seq()

    def _acceptance_m(self, item: Item) -> float:
        if item.param2 > 0 and item.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            return item.param2
        return self.flavor.acceptance_m(self.params)

    def _item_position(self, item: Item) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in self.state.position_enu)
        if not item.is_global:
            return x, y, z
        lat, lon = (item.x, item.y) if (item.x or item.y) else self.geo.to_global(x, y, z)[:2]
        frame = item.frame
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return self.geo.to_enu(lat, lon, item.z)
        if frame in (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            e, n, _ = self.geo.to_enu(lat, lon, self.geo.alt_m)
            return e, n, self.grid.height_at(e, n) + item.z
        return self.geo.to_enu(lat, lon, self._home_amsl() + item.z)

    def _load_nav(self) -> None:
        """Execute DO items up to the next NAV item and make it the current leg."""
        items = self._mission_items()
        for _ in range(4 * len(items) + 4):
            if self.mission_seq < self._first_seq():
                self.mission_seq = self._first_seq()
            if self.mission_seq >= len(items):
                self._mission_complete()
                return
            item = items[self.mission_seq]
            cmd = item.command
            if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                self._change_speed(item.param1, item.param2)
            elif cmd == mavlink.MAV_CMD_DO_JUMP:
                done = self._jumps_done.get(item.seq, 0)
                if item.param2 < 0 or done < item.param2:
                    self._jumps_done[item.seq] = done + 1
                    self.mission_seq = int(item.param1)
                    continue
            elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
                z = self._item_position(item)[2]
                self._nav = _Nav("takeoff", item.seq, altitude=z, yaw=self._item_yaw(item))
            elif cmd == mavlink.MAV_CMD_NAV_LAND:
                target = self._item_position(item)
                self._nav = _Nav("land", item.seq, (target[0], target[1],
                                                   float(self.state.position_enu[2])),
                                 phase="approach")
            elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._rtl = None
                self._nav = _Nav("rtl", item.seq)
            elif cmd in NAV_WITH_POSITION:
                hold = item.param1 if cmd in (mavlink.MAV_CMD_NAV_WAYPOINT,
                                              mavlink.MAV_CMD_NAV_LOITER_TIME) else 0.0
                target = self._item_position(item)
                self._nav = _Nav("goto", item.seq, target,
                                 self._acceptance_m(item), max(hold, 0.0),
                                 forever=cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                                 yaw=self._item_yaw(item), origin=self._leg_origin(),
                                 end_speed_m_s=0.0 if hold > 0 else
                                 self._corner_speed(target, item.seq))
            elif cmd == mavlink.MAV_CMD_NAV_DELAY:
                self._nav = _Nav("wait", item.seq, hold_s=max(item.param1, 0.0))
            if self._nav is not None:
                self._send_mission_current(None)
                return
            self.mission_seq += 1
        self._mission_complete()  # a jump loop without any NAV item

    def _item_yaw(self, item: Item) -> float | None:
        yaw_deg = item.param4
        if item.command != mavlink.MAV_CMD_NAV_WAYPOINT or not math.isfinite(yaw_deg) \
                or not self.flavor.follows_item_yaw:
            return None
        return wrap_angle(math.pi / 2 - math.radians(yaw_deg))

    def _mission_command(self) -> Command:
        if self.mission_state in (mavlink.MISSION_STATE_COMPLETE, mavlink.MISSION_STATE_NO_MISSION):
            if self._land is not None:
                return self._land_command(self._land)
            return self._hold_command()
        if self.mission_state != mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_ACTIVE
        if self._nav is None:
            self._load_nav()
            if self._nav is None:
                return self._hold_command()
        nav = self._nav
        x, y, z = (float(v) for v in self.state.position_enu)
        ground = self.state.on_ground
        if ground and nav.kind not in ("takeoff", "land") and not self._landing_done:
            if not self.flavor.mission_climbs_by_itself:
                return HOLD_COMMAND  # it leaves the ground only with a takeoff item
            if self._takeoff_z is None:
                self._takeoff_z = self._home_z() + self._default_takeoff_alt()
        if self._takeoff_z is not None and nav.kind != "takeoff":
            if z < self._takeoff_z - 0.5:
                self._hold_point = self._hold_point or (x, y, z)
                return Command(position_enu=(self._hold_point[0], self._hold_point[1],
                                             self._takeoff_z), yaw_rad=self._hold_yaw)
            self._takeoff_z = None
        if nav.kind == "takeoff":
            if self._hold_point is None or ground:
                self._hold_point = (x, y, z)
            if z >= nav.altitude - 0.5:
                self._hold_point = (x, y, nav.altitude)
                self._nav_reached(nav)
            return Command(position_enu=(self._hold_point[0], self._hold_point[1],
                                         max(nav.altitude, z)), yaw_rad=self._hold_yaw)
        if nav.kind == "goto":
            assert nav.target is not None
            if nav.arrived_t is None and math.dist((x, y, z), nav.target) <= nav.radius_m:
                nav.arrived_t = self.t
            if nav.arrived_t is not None and not nav.forever and \
                    self.t - nav.arrived_t >= nav.hold_s:
                self._nav_reached(nav)
            if nav.origin is not None and nav.arrived_t is None:
                return self._follow_leg(nav)
            return self._goto(nav.target, nav.yaw)
        if nav.kind == "wait":
            nav.arrived_t = self.t if nav.arrived_t is None else nav.arrived_t
            if self.t - nav.arrived_t >= nav.hold_s:
                self._nav_reached(nav)
            return self._hold_command()
        if nav.kind == "land":
            self._land = nav
            return self._land_command(nav)
        return self._rtl_command(self._rtl_leg())

    def _leg_origin(self) -> tuple[float, float, float]:
        """The previous waypoint if the vehicle is near it (it was just accepted), else here."""
        here = tuple(float(v) for v in self.state.position_enu)
        held = self._hold_point
        if held is not None and math.dist(held, here) <= 5.0:
            return held
        return here

    def _corner_speed(self, target: tuple[float, float, float], seq: int) -> float:
        """Speed at `target`: cruise where the next leg goes straight on, 0 for a stop or a
        turn of 90 degrees or more (as PX4's and ArduPilot's corner handling slows down)."""
        items = self._mission_items()
        origin = self._leg_origin()
        for item in items[seq + 1:]:
            if item.command in NAV_WITH_POSITION:
                after = self._item_position(item)
                incoming = np.subtract(target, origin)
                outgoing = np.subtract(after, target)
                norms = np.linalg.norm(incoming) * np.linalg.norm(outgoing)
                if norms < 1e-9:
                    return 0.0
                cos_turn = float(np.dot(incoming, outgoing) / norms)
                return self._cruise_m_s() * max(cos_turn, 0.0)
            if item.command >= 16 and item.command < 100:  # another NAV item: land, RTL...
                return 0.0
        return 0.0

    def _follow_leg(self, nav: _Nav) -> Command:
        """Fly the straight line origin -> target at cruise speed (horizontal, as
        DO_CHANGE_SPEED sets it), within the vertical limits, braking to the end speed, with
        a cross-track correction back onto the line."""
        assert nav.target is not None and nav.origin is not None
        p = self.state.position_enu
        a = np.asarray(nav.origin, dtype=float)
        b = np.asarray(nav.target, dtype=float)
        leg = b - a
        length = float(np.linalg.norm(leg))
        if length < 1e-6:
            return self._goto(nav.target, nav.yaw)
        u = leg / length
        along = float(np.clip(np.dot(p - a, u), 0.0, length))
        closest = a + along * u
        run = math.hypot(u[0], u[1])
        speed = self._cruise_m_s() / run if run > 1e-6 else math.inf
        if abs(u[2]) > 1e-9:
            vp = self.vparams
            speed = min(speed, (vp.max_climb_m_s if u[2] > 0 else vp.max_descent_m_s) / abs(u[2]))
        remaining = length - along
        brake = 0.8 * self.vparams.max_accel_m_s2
        speed = min(speed, math.sqrt(nav.end_speed_m_s ** 2 + 2.0 * brake * remaining))
        speed = max(speed, min(0.5, remaining))  # creep the last metres onto the waypoint
        velocity = speed * u + _LEG_CROSS_TRACK_GAIN_1_S * (closest - p)
        yaw = nav.yaw
        if yaw is None:
            yaw = math.atan2(u[1], u[0]) if run > 0.1 else self._hold_yaw
            self._hold_yaw = yaw
        return Command(velocity_enu=tuple(float(v) for v in velocity), yaw_rad=yaw)

    def _nav_reached(self, nav: _Nav) -> None:
        self._send(self.mav.mission_item_reached_encode(nav.seq), None)
        if self.flavor.reached_repeats:
            self._reached_repeat = (nav.seq, self.flavor.reached_repeats, self.t + 1.0)
        self._hold_here()
        if nav.kind == "goto" and nav.target is not None:
            self._hold_point = nav.target  # loiter at the item, not where it was accepted
        self._nav = None
        self.mission_seq += 1
        if self.mission_seq >= len(self._mission_items()):
            self.mission_seq = len(self._mission_items()) - 1
            self._mission_complete()
        else:
            self._send_mission_current(None)

    def _mission_complete(self) -> None:
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            return
        self.mission_state = mavlink.MISSION_STATE_COMPLETE
        self.mission_seq = max(len(self._mission_items()) - 1, self._first_seq())
        self._nav = None
        self._send_mission_current(None)
        if self._land is not None or self.state.on_ground:
            return
        if self._hold_point is None:
            self._hold_here()
        if self.flavor.mission_finished_text is not None:
            self.statustext(mavlink.MAV_SEVERITY_INFO, self.flavor.mission_finished_text)
            self.mode = self.flavor.hold_mode

    def _mission_changed(self, mission_type: int) -> None:
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        self._mission_ready_t = self.t + self.flavor.mission_activation_s
        self.mission_seq = self._first_seq()
        self._nav = None
        self._jumps_done.clear()
        self._speed_override = None
        self.mission_state = (mavlink.MISSION_STATE_NOT_STARTED if self._has_mission()
                              else mavlink.MISSION_STATE_NO_MISSION)
        if self.behaviour == MISSION and not self._has_mission():
            self._enter_mode(self.flavor.hold_mode)

    def _mission_total(self) -> int:
        count = len(self._mission_items())
        return max(count - 1, 0) if self.flavor.home_at_seq0 else count

    def _set_mission_current(self, seq: int) -> bool:
        items = self._mission_items()
        if not self.flavor.home_at_seq0 and not 0 <= seq < len(items):
            return False
        if self.flavor.home_at_seq0:
            if not 0 <= seq < len(items):
                return False
            seq = max(seq, 1)
        self.mission_seq = seq
        self._nav = None
        self._jumps_done.clear()
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._send_mission_current(None)
        return True

    def _restart_mission_if_done(self) -> None:
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.mission_seq = self._first_seq()
            self._jumps_done.clear()
            self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._nav = None
        self._land = None
        self._landing_done = False

    # ==================================================================================
    # Per-step logic: takeoff complete, landing, failsafes, auto-disarm, readiness
    # ==================================================================================
    def _logic(self, prev: VehicleState) -> None:
        if not self.estimator_ready and self.t >= self.estimator_delay_s:
            self.estimator_ready = True
            if self.home_enu is None:
                self._set_home(tuple(float(v) for v in self.state.position_enu))
            if self.flavor.estimator_ready_text is not None:
                self.statustext(mavlink.MAV_SEVERITY_INFO, self.flavor.estimator_ready_text)
        if self._reached_repeat is not None and self.t >= self._reached_repeat[2]:
            seq, left, _ = self._reached_repeat
            self._send(self.mav.mission_item_reached_encode(seq), None)
            self._reached_repeat = (seq, left - 1, self.t + 1.0) if left > 1 else None
        if not self.armed:
            return
        st = self.state
        if not st.on_ground and st.position_enu[2] > self._terrain() + 0.3:
            self._flew_since_arm = True
            self._landing_done = False
        if st.on_ground and not prev.on_ground:
            self._ground_since = self.t
            if self.behaviour in (LAND, RTL) or self._land is not None:
                self._touchdown()
        if self._takeoff_z is not None and self.behaviour in (TAKEOFF, OFFBOARD) and \
                st.position_enu[2] >= self._takeoff_z - 0.3:
            x, y, z = (float(v) for v in st.position_enu)
            self._hold_point = (x, y, max(z, self._takeoff_z))
            self._takeoff_z = None
            if self.behaviour == TAKEOFF:
                self.mode = self.flavor.hold_mode
            else:  # ArduPilot GUIDED: hold the takeoff altitude until told otherwise
                self._setpoint = _Setpoint(self._hold_point, None, None, None, self.t)
        self._failsafes()
        if self.armed and st.on_ground:
            self._auto_disarm()

    def _touchdown(self) -> None:
        self._landing_done = True
        nav = self._nav
        if nav is not None and nav.kind in ("land", "rtl"):
            self._send(self.mav.mission_item_reached_encode(nav.seq), None)
            self._nav = None
            self.mission_seq = nav.seq
            self._mission_complete()

    def _auto_disarm(self) -> None:
        reason = self.flavor.auto_disarm_reason(self.params, self.t - self._ground_since,
                                                self._flew_since_arm, self._landing_done,
                                                self.behaviour)
        if reason is not None:
            self._disarm(reason)

    def _failsafes(self) -> None:
        offboard_loss = self.flavor.offboard_loss(self.params) \
            if self.behaviour == OFFBOARD else None
        if offboard_loss is not None:
            timeout, action = offboard_loss
            last = self._last_setpoint_t
            if last is None or self.t - last > timeout:
                self._failsafe_action("offboard", action, "offboard control lost")
        if self._gcs_heartbeat_t is not None and not self._gcs_lost:
            timeout, action = self.flavor.gcs_loss(self.params)
            if self.t - self._gcs_heartbeat_t > timeout:
                self._gcs_lost = True
                if action is not None and not self.state.on_ground and \
                        self.behaviour not in (RTL, LAND):
                    self._failsafe_action("gcs", action, "GCS connection lost")
        if not self.state.on_ground and battery_remaining(self.state, self.vparams) < 0.05 \
                and self.behaviour != LAND and self.failsafe != "battery":
            self._failsafe_action("battery", "land", "battery critical")

    def _failsafe_action(self, kind: str, action: str, why: str) -> None:
        if action == "disarm":
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {why}, disarming")
            self._disarm(why, force=True)
            return
        mode = {"hold": self.flavor.hold_mode, "rtl": self.flavor.rtl_mode,
                "land": self.flavor.land_mode}[action]
        self._enter_mode(mode)
        self.failsafe = kind if self.armed else None
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {why}, switching to {mode}")

    # ==================================================================================
    # Arming and modes
    # ==================================================================================
    def _arm(self, force: bool) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force:
            reason = None
            if not self.estimator_ready:
                reason = self.flavor.arm_no_estimate_text
            elif self.mode in self.flavor.not_armable_modes:
                reason = self.flavor.arm_mode_text
            elif self.behaviour == MISSION and not self._has_mission():
                reason = "Arming denied: no valid mission"
            if reason is not None:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)
                return self.flavor.arm_rejected_result
        self.armed = True
        self._flew_since_arm = False
        self._landing_done = False
        self._ground_since = self.t
        self._set_home(tuple(float(v) for v in self.state.position_enu))
        self._hold_here()
        self.statustext(mavlink.MAV_SEVERITY_INFO, self.flavor.armed_text)
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, reason: str, force: bool = True) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force and not self.state.on_ground:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return self.flavor.mode_rejected_result
        self.armed = False
        self.failsafe = None
        self._takeoff_z = None
        self._land = None
        self._rtl = None
        self._nav = None
        self._hold_point = None
        if self.flavor.rewinds_mission_after_landing and self._landing_done and \
                self.mission_state in (mavlink.MISSION_STATE_COMPLETE,
                                       mavlink.MISSION_STATE_ACTIVE):
            self.mission_seq = self._first_seq()
            self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
            self._jumps_done.clear()
        self.statustext(mavlink.MAV_SEVERITY_INFO, self.flavor.disarmed_text.format(reason))
        return mavlink.MAV_RESULT_ACCEPTED

    def _mode_allowed(self, mode: str) -> str | None:
        """None if the mode can be entered now, else why not."""
        behaviour = self.flavor.behaviour(mode)
        if behaviour != MANUAL and not self.estimator_ready:
            return "no position estimate"
        if behaviour == MANUAL and self.flavor.manual_refused_when_armed and self.armed:
            return "no RC: position control modes are not available while armed"
        offboard_loss = self.flavor.offboard_loss(self.params) if behaviour == OFFBOARD else None
        if offboard_loss is not None and (self._last_setpoint_t is None or
                                          self.t - self._last_setpoint_t > offboard_loss[0]):
            return "no offboard setpoints"
        if behaviour == MISSION and not self._has_mission():
            return "no mission"
        return None

    def set_mode(self, mode: str | None) -> int:
        """A ground station's mode request; returns the MAV_RESULT."""
        if mode is None:
            return self.flavor.mode_rejected_result
        why = self._mode_allowed(mode)
        if why is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {mode} refused: {why}")
            return self.flavor.mode_rejected_result
        self.failsafe = None
        self._enter_mode(mode)
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter_mode(self, mode: str) -> None:
        previous = self.behaviour
        self.mode = mode
        behaviour = self.behaviour
        if behaviour == previous and behaviour != MISSION:
            return
        if previous == MISSION and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED
            self._nav = None
        self._hold_here()
        self._rtl = None
        if behaviour != LAND or previous == MISSION:
            self._land = None
        if behaviour != TAKEOFF:
            self._takeoff_z = None
        if behaviour == OFFBOARD and self.flavor.offboard_holds_on_entry:
            self._setpoint = _Setpoint(self._hold_point, None, None, None, self.t)
        if behaviour == MISSION:
            self._restart_mission_if_done()

    # ==================================================================================
    # Home and geodesy
    # ==================================================================================
    def _set_home(self, enu: tuple[float, float, float]) -> None:
        self.home_enu = enu
        self._send(self._home_position(), None)

    def _home_z(self) -> float:
        return self.home_enu[2] if self.home_enu is not None else float(self.state.position_enu[2])

    def _home_amsl(self) -> float:
        hx, hy, hz = self.home_enu if self.home_enu is not None else (0.0, 0.0, 0.0)
        return self.geo.to_global(hx, hy, hz)[2]

    def _home_item(self) -> Item:
        hx, hy, hz = self.home_enu if self.home_enu is not None else (0.0, 0.0, 0.0)
        lat, lon, alt = self.geo.to_global(hx, hy, hz)
        return Item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                    0.0, 0.0, 0.0, 0.0, lat, lon, alt)

    def _global_now(self) -> tuple[float, float, float]:
        cached = self._cache.get(-1)
        if cached is None:
            x, y, z = self.state.position_enu
            cached = self._cache[-1] = self.geo.to_global(float(x), float(y), float(z))
        return cached

    # ==================================================================================
    # Incoming messages
    # ==================================================================================
    def handle(self, msg: Any, origin: Any) -> None:
        """Process one message from a ground station (origin: the peer it came from)."""
        kind = msg.get_type()
        if kind in ("BAD_DATA", "UNKNOWN") or kind.startswith("UNKNOWN"):
            return
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own echo
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.sysid) or target_component not in (0, COMPONENT_ID):
            return
        link = getattr(origin, "link", origin)
        self.add_link(link)
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                self.links[link].gcs_heartbeat_t = self.t
                self._gcs_heartbeat_t = self.t
                self._gcs_lost = False
                if self.failsafe == "gcs":
                    self.failsafe = None
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, origin)
        elif kind == "SET_MODE":
            result = mavlink.MAV_RESULT_DENIED
            if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = self.set_mode(self.flavor.mode_from_custom(msg.custom_mode))
            self._ack(self.flavor.set_mode_ack_command, result, msg, origin)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_local_setpoint(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._on_global_setpoint(msg)
        elif kind.startswith("PARAM_"):
            if self.params.handle(msg, origin, self.mav, self._send):
                self.vparams = self.flavor.vehicle_limits(self.params, self.settings.vehicle)
        elif kind == "MISSION_SET_CURRENT":
            self._set_mission_current(msg.seq)
        elif kind.startswith("MISSION_"):
            self.missions.handle(msg, origin, self.t)
        elif kind == "REQUEST_DATA_STREAM":
            self._on_request_data_stream(msg, link)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(self.mav.timesync_encode(int(self.t * 1e9), msg.ts1), origin)

    def _ack(self, command: int, result: int, msg: Any, origin: Any) -> None:
        self._send(self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), origin)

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
            self._send(follow_up, origin)
        self._after_ack = []

    # -- command handlers: (self, params[7], frame, origin) -> MAV_RESULT ---------------
    def _cmd_arm(self, p: list[float], frame: int, origin: Any) -> int:
        force = p[1] == FORCE_MAGIC
        if p[0] == 1.0:
            result = self._arm(force)
            if result == mavlink.MAV_RESULT_ACCEPTED and self.behaviour == MISSION:
                self._restart_mission_if_done()
            return result
        if p[0] == 0.0:
            return self._disarm("external command", force=force)
        return mavlink.MAV_RESULT_DENIED

    def _cmd_takeoff(self, p: list[float], frame: int, origin: Any) -> int:
        if not self.estimator_ready:
            return self.flavor.mode_rejected_result
        z = self.flavor.takeoff_z(p[6], self._home_z(),
                                  lambda amsl: self.geo.to_enu(*self._global_now()[:2], amsl)[2],
                                  self.params)
        if self.flavor.takeoff_mode is None:  # a climb within GUIDED, armed, from the ground
            if self.mode != self.flavor.offboard_mode or not self.armed or \
                    not self.state.on_ground or z is None:
                return mavlink.MAV_RESULT_FAILED
            self._hold_here()
        else:
            self._enter_mode(self.flavor.takeoff_mode)
        self._takeoff_z = z
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_land(self, p: list[float], frame: int, origin: Any) -> int:
        return self.set_mode(self.flavor.land_mode)

    def _cmd_rtl(self, p: list[float], frame: int, origin: Any) -> int:
        return self.set_mode(self.flavor.rtl_mode)

    def _cmd_set_mode(self, p: list[float], frame: int, origin: Any) -> int:
        if not math.isfinite(p[0]) or not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        return self.set_mode(self.flavor.mode_from_command(p[1], p[2]))

    def _cmd_mission_start(self, p: list[float], frame: int, origin: Any) -> int:
        if not self._has_mission() or self.t < self._mission_ready_t:  # or not activated yet
            return self.flavor.command_denied_result
        if not self.armed and not self.flavor.mission_start_arms:
            return mavlink.MAV_RESULT_FAILED
        first = p[0]
        if math.isfinite(first) and first > 0 and first < len(self._mission_items()):
            self._set_mission_current(int(first))
        if not self.armed:
            why = self._mode_allowed(self.flavor.mission_mode)
            if why is not None:
                return self.flavor.mode_rejected_result
            previous = self.mode
            self.mode = self.flavor.mission_mode
            result = self._arm(force=False)
            self.mode = previous
            if result != mavlink.MAV_RESULT_ACCEPTED:
                return result
        result = self.set_mode(self.flavor.mission_mode)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._restart_mission_if_done()
        return result

    def _change_speed(self, speed_type: float, speed: float) -> None:
        if speed_type in (2.0, 3.0):  # climb / descent speed: the vertical limits stay
            return
        if math.isfinite(speed) and speed > 0:
            self._speed_override = min(speed, self.vparams.max_speed_m_s)
        elif speed == -1 or speed == -2:
            self._speed_override = None

    def _cmd_change_speed(self, p: list[float], frame: int, origin: Any) -> int:
        self._change_speed(p[0], p[1])
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_message_interval(self, p: list[float], frame: int, origin: Any) -> int:
        if not math.isfinite(p[0]) or not math.isfinite(p[1]):
            return mavlink.MAV_RESULT_DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return mavlink.MAV_RESULT_ACCEPTED
        if msg_id not in STREAMABLE:
            return mavlink.MAV_RESULT_DENIED
        link = self.links[getattr(origin, "link", origin)]
        if interval_us < 0:
            link.intervals.pop(msg_id, None)
            link.due.pop(msg_id, None)
            return mavlink.MAV_RESULT_ACCEPTED
        if interval_us == 0:
            interval_s = 1.0 / self.flavor.default_streams_hz.get(msg_id, 4.0)
        else:
            interval_s = max(interval_us / 1e6, self.dt)
        link.intervals[msg_id] = interval_s
        link.due[msg_id] = self.t
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, p: list[float], frame: int, origin: Any) -> int:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        link = self.links[getattr(origin, "link", origin)]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval = 1_000_000
        elif msg_id in STREAMABLE:
            interval = int(link.intervals[msg_id] * 1e6) if msg_id in link.intervals else -1
        else:
            interval = 0
        self._after_ack.append(self.mav.message_interval_encode(max(msg_id, 0), interval))
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p: list[float], frame: int, origin: Any) -> int:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._after_ack.append(self._autopilot_version())
            return mavlink.MAV_RESULT_ACCEPTED
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION and self.home_enu is None:
            return mavlink.MAV_RESULT_FAILED
        if msg_id in STREAMABLE:
            self._after_ack.append(self._build(msg_id))
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED  # a message this autopilot does not produce

    def _cmd_capabilities(self, p: list[float], frame: int, origin: Any) -> int:
        self._after_ack.append(self._autopilot_version())
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_get_home(self, p: list[float], frame: int, origin: Any) -> int:
        if self.home_enu is None:
            return mavlink.MAV_RESULT_FAILED
        self._after_ack.append(self._home_position())
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_home(self, p: list[float], frame: int, origin: Any) -> int:
        if p[0] == 1.0:
            self._set_home(tuple(float(v) for v in self.state.position_enu))
            return mavlink.MAV_RESULT_ACCEPTED
        if not all(math.isfinite(v) for v in p[4:7]) or not -90 <= p[4] <= 90:
            return mavlink.MAV_RESULT_DENIED
        self._set_home(self.geo.to_enu(p[4], p[5], p[6]))
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mission_current(self, p: list[float], frame: int, origin: Any) -> int:
        ok = math.isfinite(p[0]) and self._set_mission_current(int(p[0]))
        return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED

    def _cmd_reposition(self, p: list[float], frame: int, origin: Any) -> int:
        if not self.armed or self.state.on_ground:
            return self.flavor.command_denied_result
        x, y, z = (float(v) for v in self.state.position_enu)
        lat, lon, alt = p[4], p[5], p[6]
        if math.isfinite(lat) and math.isfinite(lon) and (lat or lon):
            x, y, _ = self.geo.to_enu(lat, lon, self.geo.alt_m)
        if math.isfinite(alt):
            relative = frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            z = self._home_z() + alt if relative else alt - self.geo.alt_m
        yaw = None if not math.isfinite(p[3]) else wrap_angle(math.pi / 2 - p[3])
        change_mode = math.isfinite(p[1]) and int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode != self.flavor.reposition_mode:
            if not change_mode:
                return self.flavor.command_denied_result
            self._enter_mode(self.flavor.reposition_mode)
        if self.behaviour == OFFBOARD:  # a GUIDED position target
            self._setpoint = _Setpoint((x, y, z), None, yaw, None, self.t)
        else:  # the loiter point moves
            self._hold_point = (x, y, z)
            self._hold_yaw = self.state.yaw_rad if yaw is None else yaw
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_pause_continue(self, p: list[float], frame: int, origin: Any) -> int:
        if p[0] == 0.0:
            return self.set_mode(self.flavor.pause_mode)
        if p[0] == 1.0:
            return self.set_mode(self.flavor.mission_mode)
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
        if self.flavor.setpoints_in_any_mode:
            return True
        return self.mode == self.flavor.offboard_mode and self.armed and not self.state.on_ground

    def _store_setpoint(self, position: tuple | None, velocity: tuple | None, mask: int,
                        yaw_ned: float, yaw_rate_ned: float) -> None:
        yaw = None
        if not mask & 1024 and math.isfinite(yaw_ned):
            yaw = wrap_angle(math.pi / 2 - yaw_ned)
        yaw_rate = None
        if not mask & 2048 and math.isfinite(yaw_rate_ned):
            yaw_rate = -yaw_rate_ned
        self._setpoint = _Setpoint(position, velocity, yaw, yaw_rate, self.t)
        self._last_setpoint_t = self.t
        if self.flavor.takeoff_mode is None:  # a setpoint ends a GUIDED takeoff
            self._takeoff_z = None

    def _on_local_setpoint(self, msg: Any) -> None:
        frame = msg.coordinate_frame
        if frame not in self.flavor.offboard_frames or not self._accepts_setpoints():
            return
        mask = msg.type_mask
        x, y, z = (float(v) for v in self.state.position_enu)
        yaw_ned = wrap_angle(math.pi / 2 - self.state.yaw_rad)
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
        self._store_setpoint(position, velocity, mask, msg.yaw, msg.yaw_rate)

    def _on_global_setpoint(self, msg: Any) -> None:
        frame = msg.coordinate_frame
        if frame not in GLOBAL_FRAMES or not self._accepts_setpoints():
            return
        mask = msg.type_mask
        position = None
        if mask & 0b111 != 0b111:
            item = Item(0, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                        msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
            position = self._item_position(item)
        velocity = None
        if mask & 0b111000 != 0b111000:
            velocity = (msg.vy, msg.vx, -msg.vz)
        if position is None and velocity is None:
            velocity = (0.0, 0.0, 0.0)
        self._store_setpoint(position, velocity, mask, msg.yaw, msg.yaw_rate)

    def _on_request_data_stream(self, msg: Any, link: Any) -> None:
        group = DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
        state = self.links[link]
        for msg_id in group:
            if msg.start_stop and msg.req_message_rate > 0:
                state.intervals[msg_id] = max(1.0 / msg.req_message_rate, self.dt)
                state.due[msg_id] = self.t
            else:
                state.intervals.pop(msg_id, None)
                state.due.pop(msg_id, None)

    # ==================================================================================
    # Outgoing messages
    # ==================================================================================
    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (PX4: only to links with a recent GCS heartbeat) and keep it."""
        self.statustexts.append(StatusText(self.t, severity, text))
        del self.statustexts[:-100]
        msg = self.mav.statustext_encode(severity, text.encode()[:50])
        for link, state in self.links.items():
            window = self.flavor.statustext_window_s
            if window is None or (state.gcs_heartbeat_t is not None and
                                  self.t - state.gcs_heartbeat_t <= window):
                self._send(msg, link)

    def _send_mission_current(self, dest: Any) -> None:
        self._send(self._mission_current(), dest)

    def _telemetry(self) -> None:
        t = self.t + 1e-9
        for link, state in self.links.items():
            if state.heartbeat_due <= t:
                self._send(self._build(mavlink.MAVLINK_MSG_ID_HEARTBEAT), link)
                state.heartbeat_due = max(state.heartbeat_due + 1.0, self.t)
            for msg_id, due in state.due.items():
                if due <= t:
                    msg = self._build(msg_id)
                    if msg is not None:
                        self._send(msg, link)
                    interval = state.intervals[msg_id]
                    state.due[msg_id] = due + interval if due + interval > self.t else \
                        self.t + interval

    def _build(self, msg_id: int) -> Any:
        msg = self._cache.get(msg_id)
        if msg is None:
            msg = self._BUILDERS[msg_id](self)
            self._cache[msg_id] = msg
        return msg

    def _time_boot_ms(self) -> int:
        return int(self.t * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> Any:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.behaviour != MANUAL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.behaviour in (MISSION, RTL, LAND, TAKEOFF):
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if self.flavor.manual_input_in_every_mode or self.behaviour == MANUAL:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe is not None:
            status = mavlink.MAV_STATE_CRITICAL
        elif self.armed:
            status = mavlink.MAV_STATE_ACTIVE
        elif self.flavor.boot_state_until_ready and not self.estimator_ready:
            status = mavlink.MAV_STATE_BOOT
        else:
            status = mavlink.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, self.flavor.autopilot, base,
                                         self.flavor.custom_mode(self.mode), status, 3)

    def _sys_status(self) -> Any:
        health = SENSORS
        if not self.estimator_ready:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        elif not self.armed:
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        st, vp = self.state, self.vparams
        volts = battery_voltage_v(st, vp)
        return self.mav.sys_status_encode(
            SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK, SENSORS, health, 150,
            int(volts * 1000), int(st.power_w / volts * 100),
            int(round(100 * battery_remaining(st, vp))), 0, 0, 0, 0, 0, 0)

    def _gps_fix(self) -> bool:
        return self.t >= min(1.0, self.estimator_delay_s)

    def _gps_raw_int(self) -> Any:
        st = self.state
        vx, vy, vz = st.velocity_enu
        if not self._gps_fix():
            return self.mav.gps_raw_int_encode(int(self.t * 1e6), mavlink.GPS_FIX_TYPE_NO_FIX,
                                               0, 0, 0, 9999, 9999, 0, 0, 3)
        lat, lon, alt = self._global_now()
        cog = math.degrees(math.atan2(vx, vy)) % 360.0
        return self.mav.gps_raw_int_encode(
            int(self.t * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
            int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
            int(math.hypot(vx, vy) * 100), int(cog * 100) % 36000, 12,
            int(round(alt * 1000)), 500, 800, 200, 0, 0)

    def _attitude_angles(self) -> tuple[float, float, float]:
        st = self.state
        ax, ay, _ = st.acceleration_enu
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        forward, left = c * ax + s * ay, -s * ax + c * ay
        pitch = -math.atan2(forward, 9.81)  # nose down to speed up
        roll = math.atan2(-left, 9.81)      # right wing down to go right
        return roll, pitch, wrap_angle(math.pi / 2 - st.yaw_rad)

    def _attitude(self) -> Any:
        roll, pitch, yaw = self._attitude_angles()
        return self.mav.attitude_encode(self._time_boot_ms(), roll, pitch, yaw, 0.0, 0.0,
                                        -self.state.yaw_rate_rad_s)

    def _attitude_quaternion(self) -> Any:
        roll, pitch, yaw = self._attitude_angles()
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        return self.mav.attitude_quaternion_encode(self._time_boot_ms(), *q, 0.0, 0.0,
                                                   -self.state.yaw_rate_rad_s)

    def _local_position_ned(self) -> Any:
        x, y, z = self.state.position_enu
        vx, vy, vz = self.state.velocity_enu
        return self.mav.local_position_ned_encode(self._time_boot_ms(), y, x, -z, vy, vx, -vz)

    def _global_position_int(self) -> Any:
        vx, vy, vz = self.state.velocity_enu
        hdg = int(math.degrees(wrap_angle(math.pi / 2 - self.state.yaw_rad)) * 100) % 36000
        if self.flavor.zero_position_until_ready and not self.estimator_ready:
            return self.mav.global_position_int_encode(self._time_boot_ms(), 0, 0, 0, 0,
                                                       0, 0, 0, hdg)
        lat, lon, alt = self._global_now()
        relative = alt - self._home_amsl() if self.home_enu is not None else 0.0
        return self.mav.global_position_int_encode(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), int(round(relative * 1000)),
            int(round(vy * 100)), int(round(vx * 100)), int(round(-vz * 100)), hdg)

    def _home_position(self) -> Any:
        hx, hy, hz = self.home_enu if self.home_enu is not None else (0.0, 0.0, 0.0)
        lat, lon, alt = self.geo.to_global(hx, hy, hz)
        return self.mav.home_position_encode(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            hy, hx, -hz, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(self.t * 1e6))

    def _home_position_streamed(self) -> Any:
        return self._home_position() if self.home_enu is not None else None

    def _battery_status(self) -> Any:
        st, vp = self.state, self.vparams
        volts = battery_voltage_v(st, vp)
        cell_mv = int(volts / vp.battery_cells * 1000)
        cells = [cell_mv] * vp.battery_cells + [65535] * (10 - vp.battery_cells)
        remaining = battery_remaining(st, vp)
        current = st.power_w / volts
        used_mah = st.energy_used_wh / volts * 1000
        time_left = int(remaining * vp.battery_capacity_wh * 3600 / max(st.power_w, 1.0))
        return self.mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            int(current * 100), int(used_mah), int(st.energy_used_wh * 36),
            int(round(remaining * 100)), time_left, mavlink.MAV_BATTERY_CHARGE_STATE_OK)

    def _vfr_hud(self) -> Any:
        st = self.state
        vx, vy, vz = st.velocity_enu
        wx, wy, _ = self._wind_now
        heading = int(math.degrees(wrap_angle(math.pi / 2 - st.yaw_rad))) % 360
        throttle = 0 if not self.armed else int(min(100.0, st.power_w / self.vparams.hover_power_w
                                                    * 50.0))
        return self.mav.vfr_hud_encode(math.hypot(vx - wx, vy - wy), math.hypot(vx, vy), heading,
                                       throttle, self._global_now()[2], vz)

    def _landed_state(self) -> int:
        if self.state.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.behaviour == LAND or self._land is not None:
            return mavlink.MAV_LANDED_STATE_LANDING
        if self._takeoff_z is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _extended_sys_state(self) -> Any:
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                  self._landed_state())

    def _mission_current(self) -> Any:
        if self.t >= self._mission_ready_t:  # PX4 shows a new mission about 1 s after its ACK
            self._mission_total_shown = self._mission_total()
        total = self._mission_total_shown
        if total == 0:
            total = self.flavor.no_mission_total
        mission_mode = 1 if self.behaviour == MISSION else 2
        return self.mav.mission_current_encode(self.mission_seq, total, self.mission_state,
                                               mission_mode)

    def _system_time(self) -> Any:
        return self.mav.system_time_encode(int((self.boot_epoch_s + self.t) * 1e6),
                                           self._time_boot_ms())

    def _gps_global_origin(self) -> Any:
        return self.mav.gps_global_origin_encode(int(round(self.geo.lat_deg * 1e7)),
                                                 int(round(self.geo.lon_deg * 1e7)),
                                                 int(round(self.geo.alt_m * 1000)),
                                                 int(self.t * 1e6))

    def _autopilot_version(self) -> Any:
        f = self.flavor
        return self.mav.autopilot_version_encode(
            f.capabilities, f.firmware_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            f.vendor_id, f.product_id, 0x51715A0000 + self.sysid)

    _BUILDERS: dict[int, Callable[[Autopilot], Any]] = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position_streamed,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    }
