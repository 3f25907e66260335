"""The pymavlink backend: the flight said through our own asyncio MAVLink link (`link/`).

The vehicle's GLOBAL_POSITION_INT is converted into the map frame (geo.global_to_map) and
stamped with its own time_boot_ms; mode, armed, landed state and mission progress come from
`link.Telemetry`. Offboard setpoints are re-sent by an `OffboardStreamer` at
`link.setpoint_rate_hz` of vehicle time, so the vehicle never fails safe while we wait.
A hold is a position setpoint in the vehicle's own local NED frame (LOCAL_POSITION_NED, its EKF
origin: no map-frame conversion) at its stopping point, braking at the mission's
max_accel_m_s2 (`VehicleBackend.hold_point_ned`).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..core.controller import VelocityCommand
from ..core.geometry import yaw_enu_from_ned
from ..errors import FlightError, LinkError
from ..geo import Home, global_to_map
from ..link import (
    ARDUPILOT,
    FENCE,
    PX4,
    MavlinkConnection,
    MissionTransferError,
    OffboardStreamer,
    PositionNed,
    Telemetry,
    VelocityBody,
    VelocityNed,
    arm,
    clear_mission,
    disarm,
    download_mission,
    get_param,
    land,
    mission_differences,
    resolve_mode,
    return_to_launch,
    set_current_item,
    set_mode,
    set_param,
    start_mission,
    takeoff,
    upload_mission,
)
from ..link.clock import LoopSeconds, VehicleClock, VehicleSeconds
from ..link.mission import MissionItem
from ..link.telemetry import request_intervals, request_wind, wind_message
from ..link.transport import Transport
from ..link.watch import ForeignCommandWatch
from ..mission import Mission
from ..report.wind import DRAG_FUSION_PARAMS, WindObservations
from .backend import LINK_LOSS_FLOOR_S, ModeRole, VehicleBackend

Say = Callable[[str], None]

ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
TRANSFER_ATTEMPTS = 3
"""Whole mission transfers tried before giving up: each step is already retried
(link.mission_retries), but at 30 % loss each way a 40-item upload still times out once in
three (measured, bench/lossy_link_bench.py)."""
_HOLD = VelocityNed(0.0, 0.0, 0.0, 0.0)
"""The hold without a recent local position (the vehicle's velocity loop then creeps on)."""


@contextlib.asynccontextmanager
async def connect_mavlink(target: str | Transport, mission: Mission, clock: VehicleClock,
                          say: Say, after_bind: Any = None) -> AsyncIterator[MavlinkBackend]:
    """Open the link (a URL or a transport), start `after_bind` (an async context manager:
    the built-in SITL, once we listen), wait for the autopilot's heartbeat."""
    link = mission.link
    url, transport = (target, None) if isinstance(target, str) else (None, target)
    conn = MavlinkConnection.from_settings(link, url, clock=clock, transport=transport)
    # The timeout is vehicle time: a sped-up SITL's heartbeats stop as fast as its clock runs.
    conn.heartbeat_timeout_s = clock.loop_s(VehicleSeconds(link.heartbeat_timeout_s),
                                            LINK_LOSS_FLOOR_S)
    async with conn, (after_bind or contextlib.nullcontext()):
        heartbeat = await conn.wait_heartbeat(link.connect_timeout_s)
        say(f"connected: {conn.flavor} autopilot, system {conn.target_system}, "
            f"type {heartbeat.type}")
        with Telemetry(conn) as telemetry:
            backend = MavlinkBackend(conn, telemetry, mission, say)
            try:
                yield backend
            finally:
                await backend.close()


class MavlinkBackend(VehicleBackend):
    """One autopilot over our link; see the module docstring."""

    def __init__(self, conn: MavlinkConnection, telemetry: Telemetry, mission: Mission,
                 say: Say) -> None:
        super().__init__(conn.clock, say)
        self.conn = conn
        self.telemetry = telemetry
        self.flavor = conn.flavor if conn.flavor in (PX4, ARDUPILOT) else PX4
        self.home: Home = mission.home
        self.link_settings = mission.link
        self.body_frame = mission.controller.frame == "body"
        self.hold_decel_m_s2 = mission.vehicle.max_accel_m_s2
        self._local_boot_ms = 0
        self._stream: OffboardStreamer | None = None
        self._mission_total: int | None = None
        """Items of the mission we uploaded (MISSION_CURRENT of another is not progress)."""
        self.wind_refused: str | None = None
        """How the vehicle refused the wind estimate's interval (None: accepted)."""
        self.drag_fusion: dict[str, float] | None = None
        """ArduPilot's EKF3 drag fusion parameters, read where it estimated no wind."""
        self._removers = [
            conn.add_listener(self._on_position, "GLOBAL_POSITION_INT"),
            conn.add_listener(self._on_local_position, "LOCAL_POSITION_NED"),
            conn.add_listener(self._on_statustext, "STATUSTEXT"),
            conn.add_listener(self._on_status, "HEARTBEAT", "EXTENDED_SYS_STATE",
                              "MISSION_CURRENT", "MISSION_ITEM_REACHED", "BATTERY_STATUS",
                              "SYS_STATUS")]
        self._watch = asyncio.create_task(self._watch_link())
        self._foreign: ForeignCommandWatch | None = None

    watches_stations = True

    def watch_foreign_commands(self, warn: Callable[[str], None],
                               on_commander: Callable[[str], None] | None = None) -> None:
        self._foreign = ForeignCommandWatch(self.conn, warn, on_commander)

    def foreign_commander(self) -> str | None:
        return None if self._foreign is None else self._foreign.commander

    def claim_vehicle(self) -> None:
        self.conn.claim()

    def listened_s(self) -> float:
        if self._foreign is None:
            return 0.0
        return self.clock.vehicle_s(LoopSeconds(self.clock.now() - self._foreign.started))

    async def close(self) -> None:
        for remove in self._removers:
            remove()
        if self._foreign is not None:
            self._foreign.close()
        self._watch.cancel()
        await self.end_offboard()

    # --- telemetry into the state -------------------------------------------------------------

    def _on_position(self, msg: Any) -> None:
        if not self.conn.is_from_target(msg) or (msg.lat == 0 and msg.lon == 0):
            return  # ArduPilot reports 0, 0 until its estimator has a position
        lat, lon, alt_amsl = msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0
        home = self.telemetry.home
        if home is not None:
            self.state.set_home_altitude(home.alt_amsl_m)
        # Height above home as alt (AMSL) minus home's as it was at arming: PX4's relative_alt
        # follows its in-flight home corrections (see VehicleState.set_home_altitude).
        home_amsl_m = self.state.home_amsl_m
        above_home = msg.relative_alt / 1000.0 if home_amsl_m is None else alt_amsl - home_amsl_m
        p = global_to_map(np.float64(lat), np.float64(lon),
                          np.float64(above_home + self.state.home_floor_m), self.home)
        attitude = self.telemetry.attitude
        if attitude is not None:
            self.state.yaw_rad = float(yaw_enu_from_ned(attitude.yaw_rad))
        self.state.new_position(msg.time_boot_ms / 1000.0, p,
                                (msg.vy / 100.0, msg.vx / 100.0, -msg.vz / 100.0),
                                (lat, lon, alt_amsl))

    def _on_local_position(self, msg: Any) -> None:
        if not self.conn.is_from_target(msg) or \
                0 < self._local_boot_ms - msg.time_boot_ms < 10_000:
            return  # a reordered (older) sample; much older: the vehicle rebooted
        self._local_boot_ms = msg.time_boot_ms
        self.local_ned = ((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), self.clock.now())

    def _on_statustext(self, msg: Any) -> None:
        if not self.conn.is_from_target(msg):
            return
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        if msg.severity <= mavlink.MAV_SEVERITY_CRITICAL and "collision" in text.lower():
            self.state.collisions += 1
            self.say(f"vehicle: {text.strip()}")
            self.state.notify()

    def _on_status(self, msg: Any) -> None:
        """Telemetry has taken the message in (its listener runs first): copy what the
        sequencer reads."""
        telem, state = self.telemetry, self.state
        state.mode = telem.mode or "?"
        state.armed = telem.armed
        state.on_ground = None if telem.landed_state is None else telem.landed_state == ON_GROUND
        progress = telem.mission
        current = -1
        if progress is not None and progress.total in (None, self._mission_total):
            current = progress.seq  # not the count of an earlier mission
        state.mission_seq = max(current, max(telem.reached, default=-2) + 1)
        battery = telem.battery
        if battery is not None:
            state.battery_remaining = battery.remaining_fraction
            state.battery_voltage_v = battery.voltage_v
        state.notify()

    async def _watch_link(self) -> None:
        while True:
            await self.conn.link_lost.wait()
            self.state.link_lost = True
            self.state.notify()
            await self.conn.link_alive.wait()
            self.state.link_lost = False
            self.state.notify()

    # --- the backend's operations -------------------------------------------------------------

    def ready_to_fly(self) -> bool:
        telem = self.telemetry
        return telem.gps_fix_ok and telem.home is not None and self.state.position is not None

    def is_mode(self, role: ModeRole) -> bool:
        return self.state.mode == resolve_mode(self.flavor, role)

    async def request_telemetry(self, position_hz: float) -> None:
        refused = await request_intervals(self.conn, {
            "GLOBAL_POSITION_INT": position_hz, "ATTITUDE": position_hz, "SYS_STATUS": 2.0,
            "BATTERY_STATUS": 1.0, "GPS_RAW_INT": 2.0, "EXTENDED_SYS_STATE": 2.0,
            "HOME_POSITION": 0.5, "MISSION_CURRENT": 2.0,
            "LOCAL_POSITION_NED": position_hz})  # the frame of a hold's position setpoint
        if refused:
            # PX4 refuses some rates of messages it streams anyway (MISSION_CURRENT): only a
            # stream that does not come is worth a line.
            with contextlib.suppress(FlightError):
                await self.wait_until(lambda: refused.keys() <= self.conn.received_types,
                                      "the refused streams", 2.0)
            missing = {k: v for k, v in refused.items() if k not in self.conn.received_types}
            if missing:
                self.say(f"telemetry not streamed (rate refused): {missing}")
        # Apart: it comes in the air only, and without it the report says why.
        self.wind_refused = await request_wind(self.conn)
        if self.wind_refused is not None:
            self.say(f"wind estimate not streamed: {wind_message(self.conn.flavor)} "
                     f"refused ({self.wind_refused})")

    def wind_observations(self) -> WindObservations:
        telem = self.telemetry
        return WindObservations.of(
            self.conn.flavor or self.flavor, wind_message(self.conn.flavor),
            [(w.vehicle_time_s, w.east_m_s, w.north_m_s) for w in telem.wind_estimates],
            without_estimate=telem.wind_without_estimate, refused=self.wind_refused,
            drag_fusion=self.drag_fusion)

    async def read_wind_settings(self) -> None:
        telem = self.telemetry
        if self.flavor != ARDUPILOT or telem.wind_estimates or not telem.wind_without_estimate:
            return
        values = await asyncio.gather(*(get_param(self.conn, name)
                                        for name in DRAG_FUSION_PARAMS), return_exceptions=True)
        read = {name: value[0] for name, value in zip(DRAG_FUSION_PARAMS, values, strict=True)
                if isinstance(value, tuple)}
        self.drag_fusion = read or None

    async def _transfer(self, what: str, call: Callable[[float, int], Any]) -> Any:
        """A mission transfer (call(timeout_s, retries)), tried again as a whole when it times
        out or the vehicle cancels it (its own timeout); refusals are final."""
        link = self.link_settings
        for attempt in range(1, TRANSFER_ATTEMPTS + 1):
            try:
                return await call(link.mission_timeout_s, link.mission_retries)
            except MissionTransferError as exc:
                cancelled = exc.result == mavlink.MAV_MISSION_OPERATION_CANCELLED
                if (exc.result is not None and not cancelled) or attempt == TRANSFER_ATTEMPTS:
                    raise
                self.say(f"{what} failed ({exc}): trying again")

    async def upload_fence(self, items: list[MissionItem],
                           altitude_params: dict[str, float]) -> None:
        # A mission left on the vehicle is checked against the new fence (real PX4: "First
        # waypoint far away from home", "Geofence violation for waypoint 1"): clear it first.
        await self._transfer("mission clear", lambda timeout_s, retries: clear_mission(
            self.conn, timeout_s=timeout_s, retries=retries))
        await self._transfer("fence upload", lambda timeout_s, retries: upload_mission(
            self.conn, items, mission_type=FENCE, timeout_s=timeout_s, retries=retries))
        # Read back: an exclusion zone the autopilot dropped would be flown without its fence.
        read_back = await self._transfer("fence read-back", lambda timeout_s, retries:
                                         download_mission(self.conn, mission_type=FENCE,
                                                          timeout_s=timeout_s, retries=retries))
        problems = mission_differences(items, read_back, self.flavor)
        if problems:  # nothing is flown: the sequencer stops here
            raise FlightError(f"fence read back differs from the upload: {problems[0]}")
        for name, value in altitude_params.items():
            try:
                await set_param(self.conn, name, value)
            except LinkError as exc:  # an autopilot without that parameter still gets the polygon
                self.say(f"fence: {name} not set ({exc})")

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        self.refuse_if_commanded()
        if self.flavor == ARDUPILOT:
            await set_mode(self.conn, "GUIDED")
        await self.leave_landing_mode(timeout_s)
        await arm(self.conn, timeout_s=self.link_settings.arm_timeout_s)
        await takeoff(self.conn, altitude_m - self.state.home_floor_m,
                      home_amsl_m=self.state.home_amsl_m)
        await self.wait_altitude(altitude_m, timeout_s)

    async def upload_mission(self, items: list[MissionItem]) -> None:
        for attempt in range(1, TRANSFER_ATTEMPTS + 1):
            await self._transfer("mission upload", lambda timeout_s, retries: upload_mission(
                self.conn, items, timeout_s=timeout_s, retries=retries))
            read_back = await self._transfer(
                "mission read-back", lambda timeout_s, retries: download_mission(
                    self.conn, timeout_s=timeout_s, retries=retries))
            problems = mission_differences(items, read_back, self.flavor)
            if not problems:
                break
            if attempt == TRANSFER_ATTEMPTS:  # nothing is flown: the sequencer stops here
                raise FlightError(f"mission read back differs from the upload: {problems[0]}")
            self.say(f"mission read back differs from the upload ({problems[0]}): "
                     "uploading again")
        self.telemetry.clear_reached()
        self._mission_total = len(items)

    async def set_current_item(self, seq: int) -> None:
        await self._transfer("mission current item", lambda timeout_s, retries: set_current_item(
            self.conn, seq, timeout_s=timeout_s, retries=retries))

    async def start_mission(self, altitude_m: float, timeout_s: float) -> None:
        if self.flavor == ARDUPILOT:
            # ArduPilot refuses to arm in AUTO: arm and take off in GUIDED, then AUTO.
            await self.takeoff(altitude_m, timeout_s)
            await set_mode(self.conn, "mission")
        else:  # PX4 arms on MISSION_START and climbs by itself
            self.refuse_if_commanded()
            await self.leave_landing_mode(timeout_s)
            await arm(self.conn, timeout_s=self.link_settings.arm_timeout_s)
            await start_mission(self.conn)
        await self.wait_altitude(altitude_m, timeout_s)

    def _hold(self) -> PositionNed | VelocityNed:
        point = self.hold_point_ned()
        if point is None:
            return _HOLD
        return PositionNed(*point)

    async def start_offboard(self, timeout_s: float) -> None:
        # The same position hold as in flight: at the start the vehicle hovers (stopping
        # point = here), after a failsafe it may still be braking out of its own hold.
        self.release_hold()
        if self._stream is None:
            self._stream = OffboardStreamer(self.conn, rate_hz=self.link_settings.setpoint_rate_hz,
                                            initial=self._hold())
            await self._stream.start()
        else:  # back into offboard after a failsafe: the stream still runs
            self._stream.update(self._hold())
        await self.hold_vehicle_time(1.0, timeout_s)
        await set_mode(self.conn, "offboard")
        await self.wait_until(lambda: self.is_mode("offboard"), "offboard mode", timeout_s)

    async def send_velocity(self, command: VelocityCommand | None) -> None:
        if self._stream is None:
            raise FlightError("no setpoint stream: offboard was not started")
        if command is None:
            hold = self._hold()
            if hold != self._stream.latest:  # the same hold the stream re-sends by itself
                self._stream.update(hold)
            return
        self.release_hold()
        if self.body_frame:
            self._stream.update(VelocityBody(*command.body_frd,
                                             yaw_rate_rad_s=command.yaw_rate_ned_rad_s))
        else:
            self._stream.update(VelocityNed(*command.ned,
                                            yaw_rate_rad_s=command.yaw_rate_ned_rad_s))

    async def end_offboard(self) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            await stream.stop()

    async def set_mode(self, role: ModeRole, timeout_s: float) -> None:
        await set_mode(self.conn, role)

    async def land(self, timeout_s: float) -> None:
        await land(self.conn)

    async def return_to_launch(self) -> None:
        await return_to_launch(self.conn)

    async def disarm(self) -> None:
        await disarm(self.conn)

    async def get_param(self, name: str) -> float:
        return (await get_param(self.conn, name))[0]

    async def set_param(self, name: str, value: float) -> None:
        await set_param(self.conn, name, value)

    def energy_used_j(self) -> float:
        return self.telemetry.energy_used_j
