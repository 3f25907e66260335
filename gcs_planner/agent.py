"""The flight agent: validate -> map -> plan -> verify -> connect -> preflight -> fence -> fly
-> land -> report. The asyncio edge over the pure core; nothing here computes paths or laws.

The map frame is anchored at the mission's home: the vehicle's GLOBAL_POSITION_INT is
converted into it (geo.global_to_map), and map z is the altitude above home.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core.controller import PathFollower, VelocityCommand
from .core.geometry import closest_point_on_polyline, yaw_enu_from_ned
from .core.timing import TimedPath
from .errors import FlightError, LinkError, MissionError
from .geo import global_to_map
from .link import (ARDUPILOT, FENCE, PX4, MavlinkConnection, OffboardStreamer,
                   Telemetry, VelocityBody, VelocityNed, arm, disarm, download_mission,
                   fence_altitude_params, land, mission_differences, return_to_launch, set_mode,
                   set_param, start_mission, takeoff, upload_mission)
from .link.telemetry import request_intervals
from .mission import Mission
from .missionplan import fence_items, mission_items
from .planning import PlanResult, plan_path
from .report import FlightReport, FlightSamples, flight_metrics, write_report
from .world import World, column_clear, follower_settings, require_free

Say = Callable[[str], None]

ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
FOLLOW_MODES = {PX4: "OFFBOARD", ARDUPILOT: "GUIDED"}
HOLD_MODES = {PX4: "AUTO.LOITER", ARDUPILOT: "LOITER"}
MISSION_MODES = {PX4: "AUTO.MISSION", ARDUPILOT: "AUTO"}


@dataclass(frozen=True)
class FlyOptions:
    """What the CLI adds to the mission: where the vehicle is and how to fly it."""

    connect: str | None = None
    """MAVSDK-style URL of the vehicle; None starts the built-in SITL stub."""
    speedup: float = 1.0
    """Built-in SITL only: simulated time runs this many times faster than wall time."""
    report_dir: Path | None = None
    seed: int | None = None
    sitl_args: tuple[str, ...] = ()
    plan: PlanResult | None = None
    """Fly this verified plan instead of planning (e.g. one GA candidate after another)."""


@dataclass(frozen=True)
class FlightRecord:
    """What a backend hands back after a flight: the samples of the path-following phase
    (map frame, vehicle time, cross-track to the plan), collisions the vehicle reported,
    energy used (J) and the autopilot flavor."""

    samples: FlightSamples
    collisions: int
    energy_j: float
    flavor: str


@dataclass
class FlightOutcome:
    plan: PlanResult
    report: FlightReport
    samples: FlightSamples
    flavor: str
    mode: str
    aborted: bool = False


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def plan_in_thread(world: World, start: np.ndarray, goal: np.ndarray, seed: int | None,
                         progress: Callable[[str, float], None] | None) -> PlanResult:
    """plan_path off the event loop, before the vehicle is connected (with progress)."""
    return await asyncio.to_thread(plan_path, world, start, goal, seed=seed, progress=progress)


def _plan_quietly(world: World, start: np.ndarray, goal: np.ndarray,
                  seed: int | None) -> PlanResult:
    return plan_path(world, start, goal, seed=seed)


def _plan_in_child(world: World, start: np.ndarray, goal: np.ndarray,
                   seed: int | None) -> PlanResult:
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as pool:
        return pool.submit(_plan_quietly, world, start, goal, seed).result()


async def plan_in_process(world: World, start: np.ndarray, goal: np.ndarray,
                          seed: int | None) -> PlanResult:
    """plan_path in a child process, while a vehicle is connected: compiled planner loops
    may hold the GIL for longer than a sped-up autopilot waits for a setpoint or heartbeat.
    Starting and joining the child blocks, so that happens in a thread."""
    return await asyncio.to_thread(_plan_in_child, world, start, goal, seed)


# --- the flight recorder ------------------------------------------------------------------------

@dataclass
class Recorder:
    """One row per position update while `recording`; vehicle time, map frame."""

    recording: bool = False
    t_s: list[float] = field(default_factory=list)
    position: list[np.ndarray] = field(default_factory=list)
    velocity: list[tuple[float, float, float]] = field(default_factory=list)
    yaw_rad: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)

    def add(self, t: float, p: np.ndarray, v: tuple[float, float, float], yaw: float,
            mode: str) -> None:
        if self.recording:
            self.t_s.append(t)
            self.position.append(p)
            self.velocity.append(v)
            self.yaw_rad.append(yaw)
            self.mode.append(mode)

    def samples(self, planned: np.ndarray) -> FlightSamples:
        t = np.asarray(self.t_s, dtype=np.float64)
        p = np.asarray(self.position, dtype=np.float64).reshape(-1, 3)
        cross = closest_point_on_polyline(planned, p).distance_m if len(p) else np.zeros(0)
        return FlightSamples(t, p, np.asarray(self.velocity, dtype=np.float64).reshape(-1, 3),
                             np.asarray(self.yaw_rad, dtype=np.float64), list(self.mode), cross)


# --- the vehicle session ------------------------------------------------------------------------

class Vehicle:
    """One connected autopilot: telemetry in map frame, the recorder, and failure events."""

    def __init__(self, conn: MavlinkConnection, telemetry: Telemetry, mission: Mission,
                 say: Say, mqtt: object | None) -> None:
        self.conn = conn
        self.telemetry = telemetry
        self.mission = mission
        self.say = say
        self.mqtt = mqtt
        self.flavor = conn.flavor or PX4
        self.recorder = Recorder()
        self.position: np.ndarray | None = None
        """Latest map-frame position."""
        self.velocity = (0.0, 0.0, 0.0)
        self.time_s = 0.0
        """Vehicle time of the latest position (time_boot_ms)."""
        self.collisions = 0
        self.collided = asyncio.Event()
        self.on_position: Callable[[float, np.ndarray, float], None] | None = None
        """Called on every new position (vehicle time, map position, map yaw): the control hook."""
        self._removers = [conn.add_listener(self._position, "GLOBAL_POSITION_INT"),
                          conn.add_listener(self._statustext, "STATUSTEXT")]

    def close(self) -> None:
        for remove in self._removers:
            remove()

    @property
    def yaw_rad(self) -> float:
        """Map-frame yaw (counter-clockwise from east)."""
        att = self.telemetry.attitude
        return float(yaw_enu_from_ned(att.yaw_rad)) if att is not None else 0.0

    @property
    def mode(self) -> str:
        return self.telemetry.mode or "?"

    def _position(self, msg: object) -> None:
        if not self.conn.is_from_target(msg) or (msg.lat == 0 and msg.lon == 0):
            return  # ArduPilot reports 0, 0 until its estimator has a position
        home = self.mission.home
        p = global_to_map(np.float64(msg.lat / 1e7), np.float64(msg.lon / 1e7),
                          np.float64(msg.relative_alt / 1000.0), home)
        t = msg.time_boot_ms / 1000.0
        v = (msg.vy / 100.0, msg.vx / 100.0, -msg.vz / 100.0)
        self.position, self.velocity, self.time_s = p, v, t
        yaw = self.yaw_rad
        self.recorder.add(t, p, v, yaw, self.mode)
        if self.on_position is not None:
            self.on_position(t, p, yaw)
        if self.mqtt is not None:
            self._publish_telemetry(msg, p, v, yaw)

    def _publish_telemetry(self, msg: object, p: np.ndarray, v: tuple, yaw: float) -> None:
        from .mqtt import telemetry_sample

        battery = self.telemetry.battery
        self.mqtt.publish_telemetry(telemetry_sample(
            position_m=p.tolist(), velocity_m_s=v, yaw_deg=math.degrees(yaw),
            lat_deg=msg.lat / 1e7, lon_deg=msg.lon / 1e7, alt_m=msg.alt / 1000.0,
            battery_remaining=None if battery is None else battery.remaining_fraction,
            battery_voltage_v=None if battery is None else battery.voltage_v,
            mode=self.mode, armed=bool(self.telemetry.armed)))

    def _statustext(self, msg: object) -> None:
        if not self.conn.is_from_target(msg):
            return
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        if msg.severity <= mavlink.MAV_SEVERITY_CRITICAL and "collision" in text.lower():
            self.collisions += 1
            self.collided.set()
            self.say(f"vehicle: {text.strip()}")

    # --- waiting ------------------------------------------------------------------------------

    def check_alive(self, when: str, *, collisions: bool = True) -> None:
        """Raise if the link is lost or (unless told otherwise) the vehicle reported a collision."""
        if self.conn.link_lost.is_set():
            raise LinkError(f"link to the vehicle lost {when}")
        if collisions and self.collided.is_set():
            raise FlightError(f"collision reported by the vehicle {when}")

    async def wait_until(self, condition: Callable[[], bool], what: str, timeout_s: float,
                         *, fail_on_collision: bool = True) -> None:
        """Wait (wall time) for a condition re-checked on every position update and heartbeat."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not condition():
            self.check_alive(f"while waiting for {what}", collisions=fail_on_collision)
            left = deadline - loop.time()
            if left <= 0:
                raise FlightError(f"timed out after {timeout_s:g} s waiting for {what}")
            with contextlib.suppress(LinkError):
                await self.conn.recv(("GLOBAL_POSITION_INT", "HEARTBEAT", "EXTENDED_SYS_STATE"),
                                     timeout=min(left, 0.5))

    async def hold_vehicle_time(self, seconds: float, timeout_s: float) -> None:
        """Let `seconds` of vehicle time pass (it may run faster than wall time)."""
        until = self.time_s + seconds
        await self.wait_until(lambda: self.time_s >= until, f"{seconds:g} s of vehicle time",
                              timeout_s)

    # --- phases -------------------------------------------------------------------------------

    async def preflight(self, timeout_s: float) -> np.ndarray:
        """GPS fix, home and a position; returns the vehicle's map position."""
        telem = self.telemetry
        await self.wait_until(
            lambda: telem.gps_fix_ok and telem.home is not None and self.position is not None,
            "GPS 3D fix, home position and a global position", timeout_s)
        assert self.position is not None
        return self.position

    async def upload_fence(self, world: World) -> None:
        hm = world.height_map
        items = fence_items(hm.x_max, hm.y_max, self.mission.home)
        await upload_mission(self.conn, items, mission_type=FENCE)
        for name, value in fence_altitude_params(self.flavor, self.mission.map.ceiling_m).items():
            try:
                await set_param(self.conn, name, value)
            except LinkError as exc:  # an autopilot without that parameter still gets the polygon
                self.say(f"fence: {name} not set ({exc})")

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        if self.flavor == ARDUPILOT:
            await set_mode(self.conn, "GUIDED")
        await arm(self.conn, timeout_s=self.mission.link.arm_timeout_s)
        home = self.telemetry.home
        await takeoff(self.conn, altitude_m, home_amsl_m=None if home is None else home.alt_amsl_m)
        await self.wait_until(lambda: self.position is not None
                              and self.position[2] >= altitude_m - 0.5,
                              f"take-off to {altitude_m:g} m", timeout_s)

    async def wait_landed(self, what: str, timeout_s: float) -> None:
        telem = self.telemetry
        await self.wait_until(lambda: telem.landed_state == ON_GROUND or telem.armed is False,
                              what, timeout_s, fail_on_collision=False)

    async def settle_disarmed(self, timeout_s: float) -> None:
        """On the ground: let the autopilot disarm itself, else disarm it."""
        with contextlib.suppress(FlightError):
            await self.wait_until(lambda: self.telemetry.armed is False, "auto-disarm",
                                  timeout_s, fail_on_collision=False)
        if self.telemetry.armed:
            await disarm(self.conn)

    async def land_and_disarm(self, timeout_s: float) -> None:
        await land(self.conn)
        await self.wait_landed("landing", timeout_s)
        await self.settle_disarmed(timeout_s / 4)


# --- the supervisor -----------------------------------------------------------------------------

class Agent:
    """Sequences one `fly`: see the module docstring. `say` prints a progress line."""

    def __init__(self, world: World, options: FlyOptions, say: Say, mqtt: object | None = None,
                 progress: Callable[[str, float], None] | None = None) -> None:
        self.world = world
        self.mission = world.mission
        self.options = options
        self.say = say
        self.mqtt = mqtt
        self.progress = progress
        self.plan: PlanResult | None = None
        self.aborted = False
        self.goal: np.ndarray | None = None
        """The goal flown to, once a `goto` replaced the mission's."""
        self._paused = False
        self._replan: np.ndarray | None = None
        """A `goto` goal waiting for the offboard loop to replan."""
        self._pending_sitl: contextlib.AbstractAsyncContextManager | None = None

    def status(self, phase: str, progress: float = 0.0, error: str | None = None) -> None:
        if self.mqtt is not None:
            self.mqtt.publish_status(phase, progress, error)

    def _plan_progress(self, stage: str, fraction: float) -> None:
        self.status("plan", fraction)
        if self.progress is not None:
            self.progress(stage, fraction)

    @property
    def timeout_s(self) -> float:
        """Wall-time budget for one phase (take-off, landing): generous, shorter when sped up."""
        return max(20.0, 300.0 / max(self.options.speedup, 1.0))

    async def run(self) -> FlightOutcome:
        mission = self.mission
        goal = np.asarray(mission.goal, dtype=np.float64)
        if self.options.plan is not None:
            self.plan = self.options.plan
            self._announce_plan()
        elif mission.start != "vehicle":
            self.status("plan")
            self.plan = await plan_in_thread(self.world, np.asarray(mission.start), goal,
                                             self.options.seed, self._plan_progress)
            self._announce_plan()
        if mission.link.backend == "mavsdk":
            return await self._run_mavsdk()
        async with self._connection() as conn:
            self.status("connect")
            heartbeat = await conn.wait_heartbeat(mission.link.connect_timeout_s)
            with Telemetry(conn) as telemetry:
                vehicle = Vehicle(conn, telemetry, mission, self.say, self.mqtt)
                try:
                    self.say(f"connected: {conn.flavor} autopilot, system {conn.target_system}, "
                             f"type {heartbeat.type}")
                    await self._fly(vehicle, goal)
                except (FlightError, LinkError):
                    self._report_failed_flight(self._record(vehicle))
                    raise
                finally:
                    vehicle.close()
        return self._finish(self._record(vehicle))

    def _record(self, vehicle: Vehicle) -> FlightRecord:
        assert self.plan is not None
        return FlightRecord(vehicle.recorder.samples(self.plan.waypoints), vehicle.collisions,
                            vehicle.telemetry.energy_used_j, vehicle.flavor)

    def _report_failed_flight(self, record: "FlightRecord") -> None:
        """Still write the report of what was flown, when something was (for the post-mortem)."""
        if self.plan is None or not len(record.samples.t_s) or self.options.report_dir is None:
            return
        with contextlib.suppress(Exception):  # the flight's own error is the one to report
            self._finish(record)
            self.say(f"report of the failed flight: {self.options.report_dir}")

    async def _run_mavsdk(self) -> FlightOutcome:
        """The same plan flown through MAVSDK's plugins (link.backend: mavsdk)."""
        from .mavsdk_backend import fly_with_mavsdk

        if self.plan is None:
            raise MissionError(f"{self.mission.source}: start: 'vehicle' needs link.backend "
                               "pymavlink")
        async with self._vehicle_url() as url:
            self.status("connect")
            record = await fly_with_mavsdk(self, url)
        return self._finish(record)

    def _announce_plan(self) -> None:
        plan = self.plan
        assert plan is not None
        self.say(f"plan: {plan.length_m:.1f} m ({plan.chosen}), clearance "
                 f"{plan.min_clearance_m:.2f} m, {plan.timed.duration_s:.1f} s, "
                 f"{len(plan.mission_waypoints)} mission waypoints, planned in "
                 f"{plan.timings_s['total']:.2f} s")
        if self.mqtt is not None:
            self.mqtt.publish_plan(plan.to_json_dict())

    @contextlib.asynccontextmanager
    async def _vehicle_url(self) -> AsyncIterator[str]:
        """The URL a client connects to: --connect / link.url, or the built-in SITL's, which
        is started here (sending to a free loopback port, as PX4 SITL sends to 14540)."""
        link = self.mission.link
        url = self.options.connect or link.url
        if url is not None:
            yield url
            return
        from .sitl_process import builtin_sitl

        port = free_udp_port()
        self.say(f"starting the built-in SITL ({link.flavor}, speedup "
                 f"{self.options.speedup:g}) on udp 127.0.0.1:{port}")
        # The client binds first (it is a listening URL), the stub starts sending after.
        self._pending_sitl = builtin_sitl(
            f"udpout://127.0.0.1:{port}", mission_path=self.mission.source, flavor=link.flavor,
            speedup=self.options.speedup, seed=self.options.seed or 0,
            extra_args=self.options.sitl_args)
        yield f"udpin://127.0.0.1:{port}"

    @contextlib.asynccontextmanager
    async def builtin_sitl_started(self) -> AsyncIterator[None]:
        """Start the built-in SITL prepared by `_vehicle_url`, if any (after binding)."""
        pending, self._pending_sitl = self._pending_sitl, None
        if pending is None:
            yield
            return
        async with pending:
            yield

    @contextlib.asynccontextmanager
    async def _connection(self) -> AsyncIterator[MavlinkConnection]:
        link = self.mission.link
        async with self._vehicle_url() as url:
            # Protocol timeouts, our heartbeat and setpoint rates are in vehicle time: a
            # simulator's failsafes run on its clock.
            async with MavlinkConnection.from_settings(link, url,
                                                       speedup=self.options.speedup) as conn:
                async with self.builtin_sitl_started():
                    yield conn

    async def _fly(self, vehicle: Vehicle, goal: np.ndarray) -> None:
        mission = self.mission
        conn = vehicle.conn
        # Position at a rate the controller can use, capped in wall time when sped up.
        fast = min(mission.controller.rate_hz, max(10.0, 400.0 / max(self.options.speedup, 1.0)))
        refused = await request_intervals(conn, {
            "GLOBAL_POSITION_INT": fast, "ATTITUDE": fast, "SYS_STATUS": 2.0,
            "BATTERY_STATUS": 1.0, "GPS_RAW_INT": 2.0, "EXTENDED_SYS_STATE": 2.0,
            "HOME_POSITION": 0.5, "MISSION_CURRENT": 2.0,
            "LOCAL_POSITION_NED": 0.0})  # unused (the map frame comes from GPS): PX4 streams it
        if refused:
            self.say(f"telemetry rates refused: {refused}")
        self.status("preflight")
        here = await vehicle.preflight(max(60.0, mission.link.connect_timeout_s))
        start = self._start_point(here)
        if self.plan is None:
            self.status("plan")
            self.plan = await plan_in_process(self.world, start, goal, self.options.seed)
            self._announce_plan()
        self._check_vertical_legs(start)
        self.status("fence")
        await vehicle.upload_fence(self.world)
        commands = asyncio.create_task(self._commands(vehicle))
        try:
            if mission.link.mode == "mission":
                await self._fly_mission(vehicle, start)
            else:
                await self._fly_offboard(vehicle, start)
        finally:
            commands.cancel()

    def _start_point(self, here: np.ndarray) -> np.ndarray:
        """The path's first point, checked against where the vehicle is."""
        mission = self.mission
        if mission.start == "vehicle":
            xy = here[:2]
            floor = float(self.world.free.height_at(xy[None])[0])
            start = np.array([xy[0], xy[1], max(floor + 1.0, self.world.free.lo[2] + 1.0)])
            return require_free(self.world, "start (from the vehicle)", start)
        start = np.asarray(mission.start, dtype=np.float64)
        off = float(np.linalg.norm(here[:2] - start[:2]))
        if off > mission.link.start_tolerance_m:
            raise FlightError(
                f"the vehicle is {off:.1f} m from the mission's start ({start[0]:g}, "
                f"{start[1]:g}); tolerance {mission.link.start_tolerance_m:g} m "
                f"(link.start_tolerance_m), or set start: vehicle")
        return start

    def _check_vertical_legs(self, start: np.ndarray) -> None:
        """The take-off climb and the landing descent are flown vertically: they must keep
        the clearance from everything but the ground they leave or land on."""
        goal = self.goal if self.goal is not None else np.asarray(self.mission.goal)
        for label, point in (("take-off climb at the start", start),
                             ("landing descent at the goal", goal)):
            if not column_clear(self.world, point):
                raise FlightError(
                    f"the {label} ({point[0]:g}, {point[1]:g}) passes within the "
                    f"{self.world.free.clearance_m:g} m clearance of nearby matter")

    # --- offboard (the thesis's controller) ---------------------------------------------------

    def _setpoint(self, cmd: VelocityCommand) -> VelocityNed | VelocityBody:
        if self.mission.controller.frame == "body":
            return VelocityBody(*cmd.body_frd, yaw_rate_rad_s=cmd.yaw_rate_ned_rad_s)
        return VelocityNed(*cmd.ned, yaw_rate_rad_s=cmd.yaw_rate_ned_rad_s)

    def _follower(self, timed: TimedPath) -> PathFollower:
        return PathFollower(timed.points, timed.speed_m_s, follower_settings(self.mission))

    async def _fly_offboard(self, vehicle: Vehicle, start: np.ndarray) -> None:
        assert self.plan is not None
        conn = vehicle.conn
        self.status("takeoff")
        await vehicle.takeoff(float(start[2]), self.timeout_s)
        hold = VelocityNed(0.0, 0.0, 0.0, 0.0)
        path = self.plan.timed
        follower = self._follower(path)
        # Load the compiled kernels before the setpoint stream starts: at a high speedup the
        # first call's delay (0.2 s with an empty numba cache) would leave the stream stale.
        self._follower(path).update(vehicle.time_s, path.points[0], vehicle.yaw_rad)
        async with OffboardStreamer(conn, rate_hz=self.mission.link.setpoint_rate_hz,
                                    initial=hold) as stream:
            # PX4 refuses OFFBOARD without a setpoint stream; give it a second of vehicle time.
            await vehicle.hold_vehicle_time(1.0, self.timeout_s)
            follow_mode = FOLLOW_MODES.get(vehicle.flavor, "OFFBOARD")
            await set_mode(conn, follow_mode)
            self.say(f"following the path in {follow_mode}")
            done = asyncio.Event()
            vehicle.recorder.recording = True

            def control(t: float, p: np.ndarray, yaw: float) -> None:
                if self._paused or self.aborted:
                    stream.update(hold)
                    return
                cmd = follower.update(t, p, yaw)
                stream.update(hold if cmd.done else self._setpoint(cmd))
                if cmd.done:
                    done.set()

            vehicle.on_position = control
            try:
                while not done.is_set():
                    self.status("fly", follower.s_ref_m / max(follower.length_m, 1e-9))
                    vehicle.check_alive("in flight")
                    if self.aborted:
                        break
                    if not self._paused and vehicle.mode != follow_mode:
                        raise FlightError(f"the vehicle left {follow_mode} (now {vehicle.mode}): "
                                          "failsafe or pilot override")
                    if self._replan is not None:
                        follower = await self._replan_offboard(vehicle, stream, hold)
                    with contextlib.suppress(asyncio.TimeoutError, TimeoutError):
                        await asyncio.wait_for(done.wait(), 0.25)
            finally:
                vehicle.on_position = None
                stream.update(hold)
            if self.aborted:
                await self._abort(vehicle)
                return
            self.status("land")
            self.say("goal reached: landing")
            await vehicle.hold_vehicle_time(1.0, self.timeout_s)
            await vehicle.land_and_disarm(self.timeout_s)
        vehicle.recorder.recording = False

    async def _replan_offboard(self, vehicle: Vehicle, stream: OffboardStreamer,
                               hold: VelocityNed) -> PathFollower:
        """`goto`: hold, plan from here to the new goal, verify, and follow the new path."""
        goal, self._replan = self._replan, None
        self._paused = True
        stream.update(hold)
        assert vehicle.position is not None
        here = vehicle.position.copy()
        self.say(f"goto ({goal[0]:g}, {goal[1]:g}, {goal[2]:g}): replanning from "
                 f"({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f})")
        try:
            self.plan = await plan_in_process(self.world, here, goal, self.options.seed)
        except (MissionError, FlightError) as exc:
            self.status("fly", error=f"goto refused: {exc}")
            self.say(f"goto refused: {exc}")
            raise FlightError(f"goto refused: {exc}") from None
        finally:
            self._paused = False
        self._announce_plan()
        self.goal = goal
        return self._follower(self.plan.timed)

    # --- mission mode -------------------------------------------------------------------------

    async def _fly_mission(self, vehicle: Vehicle, start: np.ndarray) -> None:
        assert self.plan is not None
        conn = vehicle.conn
        v = self.mission.vehicle
        items = mission_items(self.plan.mission_waypoints, self.plan.timed, self.mission.home,
                              vehicle.flavor, max_climb_m_s=v.max_climb_m_s,
                              max_descent_m_s=v.max_descent_m_s)
        self.status("upload")
        await upload_mission(conn, items)
        back = await download_mission(conn)
        problems = mission_differences(items, back, vehicle.flavor)
        if problems:
            raise FlightError(f"mission read back differs from the upload: {problems[0]}")
        self.say(f"mission uploaded and verified: {len(items)} items")
        vehicle.telemetry.clear_reached()
        self.status("takeoff")
        if vehicle.flavor == ARDUPILOT:
            # ArduPilot refuses to arm in AUTO: arm and take off in GUIDED, then AUTO.
            await vehicle.takeoff(float(start[2]), self.timeout_s)
            await set_mode(conn, MISSION_MODES[ARDUPILOT])
        else:
            await arm(conn, timeout_s=self.mission.link.arm_timeout_s)
            await start_mission(conn)
        last_waypoint = len(items) - 2  # the item before the final NAV_LAND
        telem = vehicle.telemetry
        await vehicle.wait_until(lambda: vehicle.position is not None
                                 and vehicle.position[2] >= start[2] - 0.5,
                                 "take-off", self.timeout_s)
        vehicle.recorder.recording = True
        self.say("flying the mission")
        flight_timeout = 60.0 + 4.0 * self.plan.timed.duration_s / max(self.options.speedup, 1.0)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + flight_timeout
        while last_waypoint not in telem.reached:
            if self.aborted:
                await self._abort(vehicle)
                return
            vehicle.check_alive("in flight")
            reached = max(telem.reached, default=0)
            self.status("fly", reached / max(last_waypoint, 1))
            left = deadline - loop.time()
            if left <= 0:
                raise FlightError(f"mission not finished within {flight_timeout:.0f} s")
            with contextlib.suppress(LinkError):
                await telem.next("reached", min(left, 0.25))
        self.status("land")
        self.say("last waypoint reached: landing")
        await vehicle.wait_landed("landing", self.timeout_s)
        vehicle.recorder.recording = False
        await vehicle.settle_disarmed(self.timeout_s / 4)

    # --- MQTT commands --------------------------------------------------------------------------

    async def _commands(self, vehicle: Vehicle) -> None:
        if self.mqtt is None:
            return
        from .mqtt import Abort, Goto, Pause, Resume

        while True:
            command = await self.mqtt.commands.get()
            self.say(f"command: {command}")
            match command:
                case Abort():
                    self.aborted = True
                case Pause():
                    self._paused = True
                    if self.mission.link.mode == "mission":
                        await self._safe(set_mode(vehicle.conn, HOLD_MODES[vehicle.flavor]))
                case Resume():
                    self._paused = False
                    if self.mission.link.mode == "mission":
                        await self._safe(set_mode(vehicle.conn, MISSION_MODES[vehicle.flavor]))
                case Goto(goal=goal):
                    if self.mission.link.mode == "mission":
                        self.status("fly", error="goto is supported in offboard mode only")
                    else:
                        self._replan = np.asarray(goal, dtype=np.float64)

    async def _safe(self, operation: object) -> None:
        try:
            await operation
        except LinkError as exc:
            self.status("fly", error=str(exc))
            self.say(f"command failed: {exc}")

    async def _abort(self, vehicle: Vehicle) -> None:
        """Hold, then return to launch and wait for the landing."""
        self.status("abort")
        self.say("abort: hold, then return to launch")
        await self._safe(set_mode(vehicle.conn, HOLD_MODES[vehicle.flavor]))
        await vehicle.hold_vehicle_time(1.0, self.timeout_s)
        await return_to_launch(vehicle.conn)
        await vehicle.wait_landed("return to launch", 4 * self.timeout_s)
        vehicle.recorder.recording = False

    # --- report ---------------------------------------------------------------------------------

    def _finish(self, record: "FlightRecord") -> FlightOutcome:
        assert self.plan is not None
        planned = self.plan.waypoints
        samples = record.samples
        if len(samples.t_s) == 0:
            raise FlightError("no position samples were recorded during the flight")
        goal = self.goal if self.goal is not None else np.asarray(self.mission.goal)
        report = flight_metrics(
            samples.t_s, samples.position, planned, goal=goal,
            goal_tolerance_m=self.mission.controller.goal_tolerance_m,
            collisions=record.collisions, energy_wh=record.energy_j / 3600.0,
            planned_duration_s=self.plan.timed.duration_s)
        if self.options.report_dir is not None:
            write_report(self.options.report_dir, report, samples)
            from .plots.flight import plot_flight

            plot_flight(Path(self.options.report_dir) / "flight.png", samples, planned,
                        height_map=self.world.height_map,
                        title=f"{self.mission.name}: {self.mission.link.mode} flight")
        self.status("done", 1.0)
        return FlightOutcome(self.plan, report, samples, record.flavor, self.mission.link.mode,
                             self.aborted)


async def fly(world: World, options: FlyOptions, say: Say,
              progress: Callable[[str, float], None] | None = None) -> FlightOutcome:
    """Plan and fly the world's mission; MQTT mirrors it when the mission has an mqtt section."""
    mission = world.mission
    if mission.mqtt is None:
        return await Agent(world, options, say, None, progress).run()
    from .mqtt import MqttBridge

    async with MqttBridge(mission.mqtt) as mqtt:
        agent = Agent(world, options, say, mqtt, progress)
        try:
            return await agent.run()
        except Exception as exc:
            mqtt.publish_status("failed", 0.0, str(exc))
            raise
