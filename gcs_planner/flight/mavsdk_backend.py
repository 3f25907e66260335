"""The MAVSDK backend (link.backend: mavsdk): the flight said through MAVSDK v4's native
binding (`mavsdk.asyncio`) instead of our pymavlink link; the sequencer is the same.

Plugins: Telemetry (attitude, mode, armed, landed state, health, status text, battery; the
rates of every stream), Action (arm, take-off, land, disarm), MissionRaw (upload, read back,
start, progress; MAVSDK's Mission plugin does not support ArduPilot), Offboard (velocity
setpoints), Param (fence altitude) and MavlinkDirect (positions with their timestamps and extra
GCS heartbeats, below).

Flows, both flavors:
- mission: the items as MissionRaw items, upload, download and compare with
  `link.mission.mission_differences`; arm and take off with Action to the start's altitude
  (ArduPilot refuses to arm in AUTO: Action arms and takes off in GUIDED), then start the
  mission airborne; progress from MissionRaw.
- offboard: a hold setpoint for a second of vehicle time, Offboard start (PX4 OFFBOARD,
  ArduPilot GUIDED), then VelocityBodyYawspeed (controller.frame body; yaw rate in deg/s) or
  VelocityNedYaw (frame local; MAVSDK's NED setpoint takes an absolute yaw, so the follower's
  reference heading is sent). A hold is PositionNedYaw at the vehicle's stopping point in its
  local NED frame (Telemetry's position_velocity_ned: LOCAL_POSITION_NED), see
  `VehicleBackend.hold_point_ned`.

Vehicle time: Telemetry's Position carries no timestamp, and pairing it with another stream's
(the attitude's, or wall time x speedup) gave stamps off by up to a sample period at speedup
10. So positions come from GLOBAL_POSITION_INT itself through MavlinkDirect's subscription:
lat/lon/relative_alt (-> map frame with geo.global_to_map), vx/vy/vz and time_boot_ms, the
vehicle's own clock, which stamps the recorder, drives the follower and integrates the energy.

Speedup: MAVSDK sends its own GCS HEARTBEAT at 1 Hz of wall time, so at `--speedup S` a
simulator would see one every S simulated seconds: PX4's COM_DL_LOSS_T (10 s) and ArduPilot's
FS_GCS_TIMEOUT (5 s) would trip for S >= 5-10, and PX4 sends STATUSTEXT (collision reports)
only to links with a GCS heartbeat in the last 2.5 s, so S > 2.5 would lose them. Rather than
raising the vehicle's failsafe parameters, this backend tops MAVSDK's heartbeat up with its own
GCS HEARTBEAT through MavlinkDirect at 1 Hz of simulated time (S Hz wall) whenever S > 1, as the
pymavlink link does. Offboard setpoints go out on every position update (and MAVSDK resends the
last one at 20 Hz wall), well within PX4's 1 s COM_OF_LOSS_T and ArduPilot's 3 s GUID_TIMEOUT.

Lossy links: MAVSDK retries each message, and this backend retries what MAVSDK gives up on
(a whole mission transfer, arming, take-off, mode changes, landing), believing the vehicle's
state over a lost acknowledgement; duplicated or reordered positions are dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import Any

import numpy as np
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, MavsdkError, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import (
    OffboardAsync,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, StatusTextType, TelemetryAsync
from mavsdk.logging import LogLevel, log_subscribe, log_unsubscribe

from ..core.controller import VelocityCommand
from ..core.geometry import yaw_enu_from_ned
from ..errors import FlightError, LinkError
from ..geo import Home, global_to_map
from ..link.clock import VehicleClock, VehicleSeconds
from ..link.connection import ARDUPILOT, LOOP_STALL_S, PX4
from ..link.mission import MissionItem, mission_differences
from ..mission import Mission
from .backend import LINK_LOSS_FLOOR_S, ModeRole, VehicleBackend

Say = Callable[[str], None]

FLAVORS = {Autopilot.PX4: PX4, Autopilot.ARDUPILOT: ARDUPILOT}
AIRBORNE = (LandedState.IN_AIR, LandedState.TAKING_OFF)
INTEGER_PARAMS = frozenset({"FENCE_TYPE", "FENCE_ENABLE"})
"""ArduPilot's integer fence parameters (MAVSDK's Param sets a value by its exact type)."""
RETRY_PAUSE_S = 0.5
"""Vehicle time between retries of a refused arm, take-off or mission start."""
_GCS_HEARTBEAT = json.dumps({"type": 6, "autopilot": 8, "base_mode": 0, "custom_mode": 0,
                             "system_status": 4, "mavlink_version": 3})
"""MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE."""


# --- conversions (pure) -------------------------------------------------------------------------

def to_raw_item(item: MissionItem) -> RawItem:
    """A link MissionItem as MAVSDK's MissionRaw item; seq 0 is current (MAVSDK insists on one)."""
    return RawItem(item.seq, item.frame, item.command, 1 if item.seq == 0 else 0,
                   item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                   item.x, item.y, item.z, item.mission_type)


def from_raw_item(raw: RawItem) -> MissionItem:
    """MAVSDK's MissionRaw item as a link MissionItem (for mission_differences)."""
    return MissionItem(raw.seq, raw.frame, raw.command, raw.current, raw.autocontinue,
                       raw.param1, raw.param2, raw.param3, raw.param4, raw.x, raw.y, raw.z,
                       raw.mission_type)


def body_setpoint(cmd: VelocityCommand) -> VelocityBodyYawspeed:
    """Forward-right-down velocity and the clockwise yaw rate in deg/s (MAVSDK's unit)."""
    forward, right, down = cmd.body_frd
    return VelocityBodyYawspeed(forward, right, down, math.degrees(cmd.yaw_rate_ned_rad_s))


def ned_setpoint(cmd: VelocityCommand) -> VelocityNedYaw:
    """Local NED velocity with the follower's reference heading (yaw_enu_from_ned is its own
    inverse: it turns a map yaw into a NED one)."""
    north, east, down = cmd.ned
    return VelocityNedYaw(north, east, down, math.degrees(yaw_enu_from_ned(cmd.yaw_ref_rad)))


def position_fields(fields_json: str) -> tuple[float, float, float, float, float,
                                               tuple[float, float, float]] | None:
    """GLOBAL_POSITION_INT's JSON (MavlinkDirect) as (vehicle time s, lat deg, lon deg, altitude
    above home m, altitude AMSL m, map-frame ENU velocity m/s); None if malformed or before a
    position estimate (ArduPilot reports lat = lon = 0 until then)."""
    try:
        f = json.loads(fields_json)
        t = f["time_boot_ms"] / 1000.0
        lat, lon = f["lat"] / 1e7, f["lon"] / 1e7
        alt_rel, alt_amsl = f["relative_alt"] / 1000.0, f["alt"] / 1000.0
        v = (f["vy"] / 100.0, f["vx"] / 100.0, -f["vz"] / 100.0)
    except (ValueError, KeyError, TypeError):
        return None
    values = (t, lat, lon, alt_rel, alt_amsl, *v)
    if not all(math.isfinite(x) for x in values) or (lat == 0 and lon == 0):
        return None
    return t, lat, lon, alt_rel, alt_amsl, v


def _why(exc: MavsdkError) -> str:
    result = getattr(exc, "result", None)
    return getattr(result, "name", None) or str(exc) or type(exc).__name__



# --- connecting ---------------------------------------------------------------------------------

@contextlib.asynccontextmanager
async def connect_mavsdk(url: str, mission: Mission, clock: VehicleClock, say: Say,
                         after_bind: Any = None) -> AsyncIterator[MavsdkBackend]:
    """Connect MAVSDK to `url` (MAVSDK's scheme), start `after_bind` (an async context
    manager: the built-in SITL, once MAVSDK listens), wait for the autopilot."""
    link = mission.link
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    config.system_id, config.component_id = link.system_id, link.component_id
    with _mavsdk_log_to(say):
        async with Mavsdk(config) as mavsdk:
            try:
                await mavsdk.add_any_connection(url)
            except MavsdkError as exc:
                raise LinkError(f"MAVSDK cannot open {url}: "
                                f"{str(exc).strip() or 'refused'}") from None
            async with after_bind or contextlib.nullcontext():
                system = await mavsdk.first_autopilot(timeout_s=link.connect_timeout_s)
                if system is None:
                    raise LinkError(f"no autopilot on {url} within {link.connect_timeout_s:g} s")
                kind = await system.autopilot_type()
                flavor = FLAVORS.get(kind, PX4)
                system_id = await system.get_system_id()
                say(f"connected (MAVSDK): {flavor} autopilot, system {system_id}"
                    + ("" if kind in FLAVORS else f" (MAVSDK says {kind.name}: flown as PX4)"))
                async with MavsdkBackend(system, system_id, flavor, mission, clock,
                                         say) as backend:
                    yield backend


@contextlib.contextmanager
def _mavsdk_log_to(say: Say) -> Iterator[None]:
    """MAVSDK's own warnings and errors as progress lines (not its debug chatter on stdout)."""
    loop = asyncio.get_running_loop()

    def forward(level: LogLevel, message: str, _file: str | None, _line: int) -> bool:
        if level >= LogLevel.WARN:
            loop.call_soon_threadsafe(say, f"MAVSDK: {message.strip()}")
        return True  # handled: no default console output

    log_subscribe(forward)
    try:
        yield
    finally:
        log_unsubscribe()


# --- the backend --------------------------------------------------------------------------------

MODES: dict[ModeRole, str] = {"offboard": FlightMode.OFFBOARD.name,
                              "mission": FlightMode.MISSION.name, "hold": FlightMode.HOLD.name,
                              "land": FlightMode.LAND.name,
                              "rtl": FlightMode.RETURN_TO_LAUNCH.name}
"""MAVSDK's flight-mode names (its names for ArduPilot's GUIDED, AUTO... too)."""


class MavsdkBackend(VehicleBackend):
    """One autopilot through MAVSDK's plugins; see the module docstring."""

    def __init__(self, system: System, system_id: int, flavor: str, mission: Mission,
                 clock: VehicleClock, say: Say) -> None:
        super().__init__(clock, say)
        self.system = system
        self.system_id = system_id
        self.flavor = flavor
        self.home: Home = mission.home
        self.link_settings = mission.link
        self.body_frame = mission.controller.frame == "body"
        self.hold_decel_m_s2 = mission.vehicle.max_accel_m_s2
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.landed: LandedState | None = None
        self.health: Any = None
        self.energy_j = 0.0
        self._uploaded_total: int | None = None
        """Items of the mission we uploaded (progress of another mission is not ours)."""
        self._power_at: tuple[float, float] | None = None
        self._tasks: list[asyncio.Task] = []
        self._heartbeat_at: float | None = None
        """Loop time of the autopilot's latest HEARTBEAT."""

    async def __aenter__(self) -> MavsdkBackend:
        t = self.telemetry
        follow = [(t.subscribe_attitude_euler(), self._on_attitude),
                  (self.direct.subscribe_message("GLOBAL_POSITION_INT"), self._on_position),
                  (t.subscribe_position_velocity_ned(), self._on_local_position),
                  (self.direct.subscribe_message("HEARTBEAT"), self._on_heartbeat),
                  (t.subscribe_flight_mode(), self._on_mode),
                  (t.subscribe_armed(), self._on_armed),
                  (t.subscribe_landed_state(), self._on_landed),
                  (t.subscribe_health(), lambda v: setattr(self, "health", v)),
                  (t.subscribe_home(), self._on_home),
                  (t.subscribe_status_text(), self._on_status_text),
                  (t.subscribe_battery(), self._on_battery),
                  (self.mission_raw.subscribe_mission_progress(), self._on_mission_progress),
                  (self.system.is_connected_state(), self._on_connected)]
        self._tasks = [asyncio.create_task(self._follow(gen, handler)) for gen, handler in follow]
        self._tasks.append(asyncio.create_task(self._watch_heartbeats()))
        if self.clock.speedup > 1.0:
            self._tasks.append(asyncio.create_task(self._heartbeats()))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    # --- subscriptions ----------------------------------------------------------------------------

    async def _follow(self, updates: AsyncIterator[Any], handler: Callable[[Any], None]) -> None:
        async for value in updates:
            handler(value)
            self.state.notify()

    def _on_attitude(self, angle: Any) -> None:
        if math.isfinite(angle.yaw_deg):
            self.state.yaw_rad = float(yaw_enu_from_ned(math.radians(angle.yaw_deg)))

    def _on_position(self, message: MavlinkMessage) -> None:
        """GLOBAL_POSITION_INT from the autopilot: map position, velocity, vehicle time."""
        if message.system_id != self.system_id:
            return
        fields = position_fields(message.fields_json)
        if fields is None:
            return
        t, lat, lon, alt_rel, alt_amsl, v = fields
        if self.state.position is not None and t <= self.state.time_s:
            return  # a duplicated or reordered (older) sample
        # Height above home as alt (AMSL) minus home's as it was at arming: PX4's relative_alt
        # follows its in-flight home corrections (see VehicleState.set_home_altitude).
        home_amsl_m = self.state.home_amsl_m
        above_home = alt_rel if home_amsl_m is None else alt_amsl - home_amsl_m
        p = global_to_map(np.float64(lat), np.float64(lon),
                          np.float64(above_home + self.state.home_floor_m), self.home)
        self.state.new_position(t, p, v, (lat, lon, alt_amsl))

    def _on_local_position(self, local: Any) -> None:
        p, v = local.position, local.velocity
        if all(math.isfinite(x) for x in (p.north_m, p.east_m, p.down_m)):
            self.local_ned = ((p.north_m, p.east_m, p.down_m),
                              (v.north_m_s, v.east_m_s, v.down_m_s), self.clock.now())

    def _on_home(self, home: Any) -> None:
        if math.isfinite(home.absolute_altitude_m):
            self.state.set_home_altitude(home.absolute_altitude_m)

    def _on_mode(self, mode: Any) -> None:
        self.state.mode = mode.name

    def _on_armed(self, armed: bool) -> None:
        self.state.armed = armed

    def _on_landed(self, landed: LandedState) -> None:
        self.landed = landed
        self.state.on_ground = landed == LandedState.ON_GROUND

    def _on_status_text(self, status: Any) -> None:
        if status.type >= StatusTextType.CRITICAL and "collision" in status.text.lower():
            self.state.collisions += 1
            self.say(f"vehicle: {status.text.strip()}")

    def _on_battery(self, battery: Any) -> None:
        """Energy: voltage x current integrated over vehicle time (MAVSDK drops energy_consumed)."""
        state = self.state
        state.battery_remaining = (battery.remaining_percent / 100.0
                                   if math.isfinite(battery.remaining_percent) else None)
        state.battery_voltage_v = battery.voltage_v if math.isfinite(battery.voltage_v) else None
        power = battery.voltage_v * battery.current_battery_a
        now = state.time_s
        if not math.isfinite(power):
            return
        if self._power_at is not None and now > self._power_at[0]:
            self.energy_j += 0.5 * (power + self._power_at[1]) * (now - self._power_at[0])
        self._power_at = (now, power)

    def _on_mission_progress(self, progress: Any) -> None:
        if progress.total == self._uploaded_total:
            self.state.mission_seq = progress.current

    def _on_connected(self, connected: bool) -> None:
        if not connected:
            self.state.link_lost = True

    def _on_heartbeat(self, message: MavlinkMessage) -> None:
        if message.system_id == self.system_id:
            self._heartbeat_at = asyncio.get_running_loop().time()
            self.state.link_lost = False

    async def _watch_heartbeats(self) -> None:
        """The link is lost after link.heartbeat_timeout_s of vehicle time without the
        autopilot's HEARTBEAT (MAVSDK's own connection state counts 3 s of wall time)."""
        timeout = self.clock.loop_s(VehicleSeconds(self.link_settings.heartbeat_timeout_s),
                                    LINK_LOSS_FLOOR_S)
        loop = asyncio.get_running_loop()
        while True:
            asleep_at = loop.time()
            await asyncio.sleep(timeout / 4)
            if loop.time() - asleep_at - timeout / 4 > LOOP_STALL_S:
                continue  # our own loop was blocked, not the link silent (see LOOP_STALL_S)
            silent = self._heartbeat_at is not None and loop.time() - self._heartbeat_at > timeout
            if silent and not self.state.link_lost:
                self.state.link_lost = True
                self.state.notify()

    async def _heartbeats(self) -> None:
        """GCS HEARTBEAT at 1 Hz of simulated time (MAVSDK's own is 1 Hz of wall time)."""
        link = self.link_settings
        message = MavlinkMessage("HEARTBEAT", link.system_id, link.component_id, 0, 0,
                                 _GCS_HEARTBEAT)
        while True:
            with contextlib.suppress(MavsdkError):
                await self.direct.send_message(message)
            await self.clock.sleep(VehicleSeconds(1.0))

    # --- retries ------------------------------------------------------------------------------

    def check_alive(self, when: str, *, collisions: bool = True, link: bool = True) -> None:
        super().check_alive(when, collisions=collisions, link=link)
        for task in self._tasks:
            if task.done() and not task.cancelled() and task.exception() is not None:
                raise LinkError(f"MAVSDK telemetry failed: {task.exception()}")

    async def retry(self, what: str, call: Callable[[], Awaitable[Any]], timeout_s: float, *,
                    done: Callable[[], bool] = lambda: False) -> None:
        """Call until it is accepted or `done()` shows it worked anyway (a refused resend)."""
        deadline = self.clock.deadline(VehicleSeconds(timeout_s))
        while True:
            try:
                await call()
                return
            except MavsdkError as exc:
                why = _why(exc)
            if done():
                return
            if self.clock.left(deadline) <= 0:
                raise FlightError(f"{what} refused for {timeout_s:g} s: {why}")
            await self.hold_vehicle_time(RETRY_PAUSE_S, timeout_s)

    async def transfer(self, what: str, call: Callable[[], Awaitable[Any]]) -> Any:
        """A mission transfer, tried again as a whole when MAVSDK gives up on it (it may, on a
        lossy link with duplicated or reordered packets: PROTOCOL_ERROR, TIMEOUT)."""
        attempts = 1 + self.link_settings.mission_retries
        for attempt in range(1, attempts + 1):
            try:
                return await call()
            except MavsdkError as exc:
                why = _why(exc)
            self.check_alive(f"during the {what}")
            if attempt < attempts:
                self.say(f"{what} failed ({why}): trying again")
        raise LinkError(f"{what} failed {attempts} times: {why}")

    # --- the backend's operations -------------------------------------------------------------

    def ready_to_fly(self) -> bool:
        h = self.health
        return (self.state.position is not None and h is not None and h.is_global_position_ok
                and h.is_home_position_ok and (self.flavor != PX4 or h.is_armable))

    def is_mode(self, role: ModeRole) -> bool:
        return self.state.mode == MODES[role]

    async def request_telemetry(self, position_hz: float) -> None:
        """ArduPilot streams nothing until asked; PX4 streams anyway."""
        t = self.telemetry
        refused = []
        for name, call, rate in (("position", t.set_rate_position, position_hz),
                                 ("local position", t.set_rate_position_velocity_ned,
                                  position_hz),
                                 ("attitude", t.set_rate_attitude_euler, position_hz),
                                 ("battery", t.set_rate_battery, 1.0),
                                 ("home", t.set_rate_home, 0.5),
                                 ("GPS", t.set_rate_gps_info, 2.0),
                                 ("landed state", t.set_rate_landed_state, 2.0)):
            try:
                await call(rate)
            except MavsdkError as exc:
                refused.append(f"{name} ({_why(exc)})")
        # Health (SYS_STATUS and friends) is what preflight reads; MAVSDK asks for several
        # messages at once and reports a refusal if any one is refused, so do not report it.
        with contextlib.suppress(MavsdkError):
            await t.set_rate_health(2.0)
        if refused:
            self.say(f"telemetry rates refused: {', '.join(refused)}")

    async def upload_fence(self, items: list[MissionItem],
                           altitude_params: dict[str, float]) -> None:
        raw = [to_raw_item(i) for i in items]
        # A mission left on the vehicle is checked against the new fence (real PX4: "First
        # waypoint far away from home", "Geofence violation for waypoint 1"): clear it first.
        await self.transfer("mission clear", self.mission_raw.clear_mission)
        await self.transfer("geofence upload", lambda: self.mission_raw.upload_geofence(raw))
        # Read back: an exclusion zone the autopilot dropped would be flown without its fence.
        back = [from_raw_item(r) for r in
                await self.transfer("geofence download", self.mission_raw.download_geofence)]
        problems = mission_differences(items, back, self.flavor)
        if problems:  # nothing is flown: the sequencer stops here
            raise FlightError(f"fence read back differs from the upload: {problems[0]}")
        for name, value in altitude_params.items():
            as_int = name in INTEGER_PARAMS
            try:
                try:
                    await self._set_param(name, value, as_int)
                except ParamError as exc:
                    if exc.result != ParamResult.WRONG_TYPE:
                        raise
                    await self._set_param(name, value, not as_int)
            except MavsdkError as exc:  # an autopilot without that parameter still gets the polygon
                self.say(f"fence: {name} not set ({_why(exc)})")

    async def get_param(self, name: str) -> float:
        try:
            try:
                return float(await self.param.get_param_float(name))
            except ParamError as exc:
                if exc.result != ParamResult.WRONG_TYPE:
                    raise
                return float(await self.param.get_param_int(name))
        except MavsdkError as exc:
            raise LinkError(f"parameter {name}: {_why(exc)}") from None

    async def set_param(self, name: str, value: float) -> None:
        # Set with the parameter's own type, read first: the real PX4 leaves a PARAM_SET of
        # the wrong type unanswered (MAVSDK retried RTL_CONE_ANG, an int32, as a float until
        # its timeout), where a WRONG_TYPE answer would have let us try the other.
        try:
            as_int = False
            try:
                await self.param.get_param_float(name)
            except ParamError as exc:
                if exc.result != ParamResult.WRONG_TYPE:
                    raise
                as_int = True
            await self._set_param(name, value, as_int)
        except MavsdkError as exc:
            raise LinkError(f"parameter {name}: set {value:g} refused ({_why(exc)})") from None

    async def _set_param(self, name: str, value: float, as_int: bool) -> None:
        if as_int:
            await self.param.set_param_int(name, int(value))
        else:
            await self.param.set_param_float(name, value)

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        """Action.takeoff climbs to the takeoff altitude (PX4: the MIS_TAKEOFF_ALT parameter, at
        most 80 m); above that, or where the vehicle ends its take-off lower, climb straight
        up with Action.goto_location."""
        floor_m = self.state.home_floor_m  # map heights; MAVSDK's are above home
        refused: MavsdkError | None = None
        try:
            await self.action.set_takeoff_altitude(altitude_m - floor_m)
        except MavsdkError as exc:
            refused = exc
        try:
            first_m = min(float(await self.action.get_takeoff_altitude()) + floor_m, altitude_m)
        except MavsdkError:
            if refused is not None:
                raise FlightError(f"take-off altitude {altitude_m:g} m refused: "
                                  f"{_why(refused)}") from None
            first_m = altitude_m
        await self._arm_and_lift_off(timeout_s)
        state = self.state
        # The real PX4 once took off to its default 2.5 m with MIS_TAKEOFF_ALT set to 5 and
        # hovered there in AUTO.LOITER: its take-off ends in hold, wherever that is (a hold
        # seen while still climbing, or below 1 m, is the mode from before the take-off).
        def ended_in_hold() -> bool:
            assert state.position is not None
            return (self.is_mode("hold") and abs(state.velocity[2]) < 0.3
                    and state.position[2] > floor_m + 1.0)

        await self.wait_until(lambda: state.position is not None and (
            state.position[2] >= first_m - 0.5 or ended_in_hold()),
            f"take-off to {first_m:g} m", timeout_s)
        assert state.position is not None
        if state.position[2] < first_m - 0.5:
            self.say(f"the take-off ended at {state.position[2]:.1f} m, not {first_m:g} m: "
                     f"climbing on")
        if state.position[2] < altitude_m - 0.5:
            if self.state.home_amsl_m is None:
                raise FlightError(f"climb to {altitude_m:g} m: the vehicle reported no home")
            lat, lon, _ = self.state.lat_lon_alt
            try:
                await self.action.goto_location(
                    lat, lon, self.state.home_amsl_m + altitude_m - floor_m, math.nan)
            except MavsdkError as exc:
                raise FlightError(f"climb to {altitude_m:g} m refused: {_why(exc)}") from None
            await self.wait_altitude(altitude_m, timeout_s)

    async def _arm_and_lift_off(self, timeout_s: float) -> None:
        """Arm and command the take-off until the vehicle is airborne. A sped-up autopilot may
        disarm itself (no take-off within 10-12 s of its time) while MAVSDK still waits, in
        wall time, for a lost acknowledgement: then arm again."""
        state = self.state
        arm_s = max(timeout_s, self.link_settings.arm_timeout_s)
        await self.leave_landing_mode(timeout_s)
        deadline = self.clock.deadline(VehicleSeconds(arm_s))
        while True:
            await self.retry("arming", self.action.arm, arm_s, done=lambda: state.armed is True)
            await self.wait_until(lambda: state.armed is True, "the armed state", timeout_s)
            await self.retry("take-off", self.action.takeoff, timeout_s,
                             done=lambda: self.landed in AIRBORNE)
            await self.wait_until(lambda: self.landed in AIRBORNE or state.armed is False,
                                  "lift-off", timeout_s)
            if state.armed is not False:
                return
            if self.clock.left(deadline) <= 0:
                raise FlightError(f"the vehicle kept disarming before take-off for {arm_s:g} s")
            self.say("the vehicle disarmed before taking off: arming again")

    async def upload_mission(self, items: list[MissionItem]) -> None:
        raw = [to_raw_item(i) for i in items]
        mission_raw = self.mission_raw
        await self.transfer("mission upload", lambda: mission_raw.upload_mission(raw))
        back = [from_raw_item(r) for r in
                await self.transfer("mission download", mission_raw.download_mission)]
        problems = mission_differences(items, back, self.flavor)
        if problems:
            raise FlightError(f"mission read back differs from the upload: {problems[0]}")
        self._uploaded_total = len(items)
        self.state.mission_seq = -1

    async def set_current_item(self, seq: int) -> None:
        mission_raw = self.mission_raw
        await self.transfer("mission current item",
                            lambda: mission_raw.set_current_mission_item(seq))

    async def start_mission(self, altitude_m: float, timeout_s: float) -> None:
        await self.takeoff(altitude_m, timeout_s)
        await self.set_mode("mission", timeout_s)

    async def start_offboard(self, timeout_s: float) -> None:
        self.release_hold()  # as in flight: a position hold (hovering: here)
        try:
            await self.send_velocity(None)
            # PX4 refuses OFFBOARD without a setpoint stream; give it a second of vehicle time.
            await self.hold_vehicle_time(1.0, timeout_s)
        except MavsdkError as exc:
            raise FlightError(f"offboard setpoint refused: {_why(exc)}") from None
        await self.set_mode("offboard", timeout_s)
        await self.wait_until(lambda: self.is_mode("offboard"), "offboard mode", timeout_s)

    async def send_velocity(self, command: VelocityCommand | None) -> None:
        offboard = self.offboard
        hold = self.hold_point_ned() if command is None else None
        if command is not None:
            self.release_hold()
        try:
            if hold is not None:
                north, east, down, yaw_ned = hold
                await offboard.set_position_ned(PositionNedYaw(north, east, down,
                                                               math.degrees(yaw_ned)))
            elif self.body_frame:
                await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0)
                                                 if command is None else body_setpoint(command))
            else:
                hold_yaw = math.degrees(yaw_enu_from_ned(self.state.yaw_rad))
                await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, hold_yaw)
                                                if command is None else ned_setpoint(command))
        except MavsdkError as exc:
            raise FlightError(f"offboard setpoint refused: {_why(exc)}") from None

    async def end_offboard(self) -> None:
        with contextlib.suppress(MavsdkError):
            await self.offboard.stop()

    async def _start_offboard_holding(self) -> None:
        """Offboard.start with a hold setpoint set just before: MAVSDK forgets its setpoint
        when the vehicle leaves offboard (a failsafe), and refuses NO_SETPOINT_SET."""
        await self.send_velocity(None)
        await self.offboard.start()

    async def set_mode(self, role: ModeRole, timeout_s: float) -> None:
        calls = {"offboard": self._start_offboard_holding,
                 "mission": self.mission_raw.start_mission,
                 "hold": self.action.hold, "land": self.action.land,
                 "rtl": self.action.return_to_launch}
        await self.retry(f"{role} mode", calls[role], timeout_s, done=lambda: self.is_mode(role))

    async def land(self, timeout_s: float) -> None:
        await self.set_mode("land", timeout_s)

    async def return_to_launch(self) -> None:
        await self.set_mode("rtl", 10.0)

    async def disarm(self) -> None:
        with contextlib.suppress(MavsdkError):
            await self.action.disarm()

    def energy_used_j(self) -> float:
        return self.energy_j
