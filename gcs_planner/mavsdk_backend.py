"""The MAVSDK backend of `fly` (link.backend: mavsdk): the same verified plan flown through
MAVSDK v4's native binding (`mavsdk.asyncio`) instead of our pymavlink link.

Plugins: Telemetry (attitude, mode, armed, landed state, health, status text, battery; the
rates of every stream), Action (arm, take-off, land, disarm), MissionRaw (upload, read back,
start, progress; MAVSDK's Mission plugin does not support ArduPilot), Offboard (velocity
setpoints), Param (fence altitude) and MavlinkDirect (positions with their timestamps and extra
GCS heartbeats, below).

Flows, both flavors:
- mission: `missionplan.mission_items` as MissionRaw items (ArduPilot: home placeholder at seq
  0), upload, download and compare with `link.mission.mission_differences`; arm and take off
  with Action to the start's altitude (ArduPilot refuses to arm in AUTO: Action arms and takes
  off in GUIDED), start the mission airborne, follow MissionRaw progress to the final NAV_LAND,
  wait until landed and disarmed.
- offboard: Action take-off to the start's altitude, a hold setpoint for a second of vehicle
  time, Offboard start (PX4 OFFBOARD, ArduPilot GUIDED), then the path follower on every
  position update, sending VelocityBodyYawspeed (controller.frame body; yaw rate in deg/s) or
  VelocityNedYaw (frame local; MAVSDK's NED setpoint takes an absolute yaw, so the follower's
  reference heading is sent); at the goal: hold, Offboard stop, Action land, wait disarmed.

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

Not supported here (pymavlink backend only): `start: vehicle` and the MQTT commands (abort,
pause, resume, goto); MQTT status and telemetry are published.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, MavsdkError, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import (FlightMode, LandedState, StatusTextType,
                                              TelemetryAsync)
from mavsdk.logging import LogLevel, log_subscribe, log_unsubscribe

from .core.controller import VelocityCommand
from .core.geometry import yaw_enu_from_ned
from .errors import FlightError, LinkError
from .geo import global_to_map
from .link.commands import fence_altitude_params
from .link.connection import ARDUPILOT, PX4
from .link.mission import MissionItem, mission_differences
from .missionplan import fence_items, mission_items

if TYPE_CHECKING:
    from .agent import Agent, FlightRecord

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


# --- the vehicle, as MAVSDK's telemetry shows it ------------------------------------------

class MavsdkVehicle:
    """Telemetry in the map frame, the recorder, failure flags; waits re-check on every update."""

    def __init__(self, system: System, system_id: int, agent: "Agent", flavor: str) -> None:
        from .agent import Recorder

        self.system = system
        self.system_id = system_id
        self.agent = agent
        self.flavor = flavor
        self.speedup = max(agent.options.speedup, 1.0)
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.recorder = Recorder()
        self.record_from_mode: str | None = None
        """Start recording at the first position in this flight mode (the command's ack may come
        late, or be lost while the vehicle already flies)."""
        self.position: np.ndarray | None = None
        """Latest map-frame position (m)."""
        self.position_count = 0
        self.time_s = 0.0
        """Vehicle time of the latest position (s)."""
        self.velocity = (0.0, 0.0, 0.0)
        """Latest map-frame velocity (m/s)."""
        self.home_amsl_m: float | None = None
        """Home altitude above sea level (alt - relative_alt of the latest position)."""
        self.yaw_rad = 0.0
        """Map-frame yaw (counter-clockwise from east)."""
        self.mode = "?"
        self.armed: bool | None = None
        self.landed: LandedState | None = None
        self.health: Any = None
        self.mission_current = -1
        self.mission_total = 0
        self.collisions = 0
        self.energy_j = 0.0
        self.link_lost = False
        self.lat_lon_deg = (math.nan, math.nan)
        self._battery: Any = None
        self._power_at: tuple[float, float] | None = None
        self._tick = asyncio.Event()
        self._tasks: list[asyncio.Task] = []

    async def __aenter__(self) -> "MavsdkVehicle":
        t = self.telemetry
        follow = [(t.subscribe_attitude_euler(), self._on_attitude),
                  (self.direct.subscribe_message("GLOBAL_POSITION_INT"), self._on_position),
                  (t.subscribe_flight_mode(), lambda v: setattr(self, "mode", v.name)),
                  (t.subscribe_armed(), lambda v: setattr(self, "armed", v)),
                  (t.subscribe_landed_state(), lambda v: setattr(self, "landed", v)),
                  (t.subscribe_health(), lambda v: setattr(self, "health", v)),
                  (t.subscribe_status_text(), self._on_status_text),
                  (t.subscribe_battery(), self._on_battery),
                  (self.mission_raw.subscribe_mission_progress(), self._on_mission_progress),
                  (self.system.is_connected_state(), self._on_connected)]
        self._tasks = [asyncio.create_task(self._follow(gen, handler)) for gen, handler in follow]
        if self.speedup > 1.0:
            self._tasks.append(asyncio.create_task(self._heartbeats()))
        await self._request_rates()
        return self

    async def __aexit__(self, *exc: object) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    # --- subscriptions ----------------------------------------------------------------------------

    async def _follow(self, updates: AsyncIterator[Any], handler: Callable[[Any], None]) -> None:
        async for value in updates:
            handler(value)
            self._pulse()

    def _pulse(self) -> None:
        """Wake every waiter: something changed."""
        self._tick.set()
        self._tick = asyncio.Event()

    def _on_attitude(self, angle: Any) -> None:
        if math.isfinite(angle.yaw_deg):
            self.yaw_rad = float(yaw_enu_from_ned(math.radians(angle.yaw_deg)))

    def _on_position(self, message: MavlinkMessage) -> None:
        """GLOBAL_POSITION_INT from the autopilot: map position, velocity, vehicle time."""
        if message.system_id != self.system_id:
            return
        fields = position_fields(message.fields_json)
        if fields is None:
            return
        t, lat, lon, alt_rel, alt_amsl, v = fields
        if self.position is not None and t <= self.time_s:
            return  # a duplicated or reordered (older) sample
        p = global_to_map(np.float64(lat), np.float64(lon), np.float64(alt_rel),
                          self.agent.mission.home)
        self.time_s, self.position, self.velocity = t, p, v
        self.lat_lon_deg, self.home_amsl_m = (lat, lon), alt_amsl - alt_rel
        self.position_count += 1
        if self.record_from_mode == self.mode:
            self.recorder.recording, self.record_from_mode = True, None
        self.recorder.add(t, p, v, self.yaw_rad, self.mode)
        if self.agent.mqtt is not None:
            self._publish_telemetry(p, alt_amsl)

    def _publish_telemetry(self, p: np.ndarray, alt_amsl_m: float) -> None:
        from .mqtt import telemetry_sample

        battery = self._battery
        remaining = None if battery is None or not math.isfinite(battery.remaining_percent) \
            else battery.remaining_percent / 100.0
        voltage = None if battery is None or not math.isfinite(battery.voltage_v) \
            else battery.voltage_v
        self.agent.mqtt.publish_telemetry(telemetry_sample(
            position_m=p.tolist(), velocity_m_s=self.velocity,
            yaw_deg=math.degrees(self.yaw_rad), lat_deg=self.lat_lon_deg[0],
            lon_deg=self.lat_lon_deg[1], alt_m=alt_amsl_m,
            battery_remaining=remaining, battery_voltage_v=voltage, mode=self.mode,
            armed=bool(self.armed)))

    def _on_status_text(self, status: Any) -> None:
        if status.type >= StatusTextType.CRITICAL and "collision" in status.text.lower():
            self.collisions += 1
            self.agent.say(f"vehicle: {status.text.strip()}")

    def _on_battery(self, battery: Any) -> None:
        """Energy: voltage x current integrated over vehicle time (MAVSDK drops energy_consumed)."""
        self._battery = battery
        power = battery.voltage_v * battery.current_battery_a
        now = self.time_s
        if not math.isfinite(power):
            return
        if self._power_at is not None and now > self._power_at[0]:
            self.energy_j += 0.5 * (power + self._power_at[1]) * (now - self._power_at[0])
        self._power_at = (now, power)

    def _on_mission_progress(self, progress: Any) -> None:
        self.mission_current, self.mission_total = progress.current, progress.total

    def _on_connected(self, connected: bool) -> None:
        if not connected:
            self.link_lost = True

    async def _heartbeats(self) -> None:
        """GCS HEARTBEAT at 1 Hz of simulated time (MAVSDK's own is 1 Hz of wall time)."""
        config = self.agent.mission.link
        message = MavlinkMessage("HEARTBEAT", config.system_id, config.component_id, 0, 0,
                                 _GCS_HEARTBEAT)
        while True:
            with contextlib.suppress(MavsdkError):
                await self.direct.send_message(message)
            await asyncio.sleep(1.0 / self.speedup)

    async def _request_rates(self) -> None:
        """Position and attitude at what the controller uses, capped in wall time when sped up
        (ArduPilot streams nothing until asked; PX4 streams anyway)."""
        fast = min(self.agent.mission.controller.rate_hz, max(10.0, 400.0 / self.speedup))
        t = self.telemetry
        refused = []
        for name, call, rate in (("position", t.set_rate_position, fast),
                                 ("attitude", t.set_rate_attitude_euler, fast),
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
            self.agent.say(f"telemetry rates refused: {', '.join(refused)}")

    # --- waiting ------------------------------------------------------------------------------

    def _check(self, what: str, fail_on_collision: bool) -> None:
        if self.link_lost:
            raise LinkError(f"link to the vehicle lost while waiting for {what}")
        if fail_on_collision and self.collisions:
            raise FlightError(f"collision reported by the vehicle while waiting for {what}")
        for task in self._tasks:
            if task.done() and not task.cancelled() and task.exception() is not None:
                raise LinkError(f"MAVSDK telemetry failed: {task.exception()}")

    async def wait_until(self, condition: Callable[[], bool], what: str, timeout_s: float, *,
                         fail_on_collision: bool = True) -> None:
        """Wait (wall time) for a condition re-checked on every telemetry update."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            self._check(what, fail_on_collision)
            if condition():
                return
            left = deadline - loop.time()
            if left <= 0:
                raise FlightError(f"timed out after {timeout_s:g} s waiting for {what}")
            tick = self._tick
            with contextlib.suppress(asyncio.TimeoutError, TimeoutError):
                await asyncio.wait_for(tick.wait(), left)

    async def next_update(self, what: str, timeout_s: float) -> None:
        """Wait for any telemetry update."""
        tick = self._tick
        await self.wait_until(tick.is_set, what, timeout_s)

    async def next_position(self, timeout_s: float, what: str) -> None:
        """Wait for a position newer than the one last seen."""
        seen = self.position_count
        await self.wait_until(lambda: self.position_count > seen, what, timeout_s)

    async def hold_vehicle_time(self, seconds: float, timeout_s: float) -> None:
        """Let `seconds` of vehicle time pass (it may run faster than wall time)."""
        until = self.time_s + seconds
        await self.wait_until(lambda: self.time_s >= until, f"{seconds:g} s of vehicle time",
                              timeout_s)

    async def retry(self, what: str, call: Callable[[], Awaitable[Any]], timeout_s: float, *,
                    done: Callable[[], bool] = lambda: False) -> None:
        """Call until it is accepted or `done()` shows it worked anyway (a refused resend)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            try:
                await call()
                return
            except MavsdkError as exc:
                why = _why(exc)
            if done():
                return
            if loop.time() >= deadline:
                raise FlightError(f"{what} refused for {timeout_s:g} s: {why}")
            await self.hold_vehicle_time(RETRY_PAUSE_S, timeout_s)

    async def transfer(self, what: str, call: Callable[[], Awaitable[Any]]) -> Any:
        """A mission transfer, tried again as a whole when MAVSDK gives up on it (it may, on a
        lossy link with duplicated or reordered packets: PROTOCOL_ERROR, TIMEOUT)."""
        attempts = 1 + self.agent.mission.link.mission_retries
        for attempt in range(1, attempts + 1):
            try:
                return await call()
            except MavsdkError as exc:
                why = _why(exc)
            self._check(what, fail_on_collision=True)
            if attempt < attempts:
                self.agent.say(f"{what} failed ({why}): trying again")
        raise LinkError(f"{what} failed {attempts} times: {why}")

    # --- phases -------------------------------------------------------------------------------

    async def preflight(self, timeout_s: float) -> np.ndarray:
        """A global position and home (and, on PX4, armable health); the map position."""
        def ready() -> bool:
            h = self.health
            return (self.position is not None and h is not None and h.is_global_position_ok
                    and h.is_home_position_ok and (self.flavor != PX4 or h.is_armable))

        await self.wait_until(ready, "a global position and home", timeout_s)
        assert self.position is not None
        return self.position

    async def upload_fence(self) -> None:
        """The map's bounds as an inclusion polygon, the ceiling as altitude parameters."""
        agent = self.agent
        hm = agent.world.height_map
        items = fence_items(hm.x_max, hm.y_max, agent.mission.home)
        raw = [to_raw_item(i) for i in items]
        await self.transfer("geofence upload", lambda: self.mission_raw.upload_geofence(raw))
        for name, value in fence_altitude_params(self.flavor, agent.mission.map.ceiling_m).items():
            as_int = name in INTEGER_PARAMS
            try:
                try:
                    await self._set_param(name, value, as_int)
                except ParamError as exc:
                    if exc.result != ParamResult.WRONG_TYPE:
                        raise
                    await self._set_param(name, value, not as_int)
            except MavsdkError as exc:  # an autopilot without that parameter still gets the polygon
                agent.say(f"fence: {name} not set ({_why(exc)})")

    async def _set_param(self, name: str, value: float, as_int: bool) -> None:
        if as_int:
            await self.param.set_param_int(name, int(value))
        else:
            await self.param.set_param_float(name, value)

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        """Arm (retrying while the vehicle is not ready) and take off to altitude_m above home.

        Action.takeoff climbs to the takeoff altitude (PX4: the MIS_TAKEOFF_ALT parameter, at
        most 80 m); above that, take off to what it allows, then climb straight up with
        Action.goto_location."""
        first_m = altitude_m
        try:
            await self.action.set_takeoff_altitude(altitude_m)
        except MavsdkError as exc:
            try:
                first_m = float(await self.action.get_takeoff_altitude())
            except MavsdkError:
                raise FlightError(f"take-off altitude {altitude_m:g} m refused: "
                                  f"{_why(exc)}") from None
        await self._arm_and_lift_off(timeout_s)
        await self.wait_altitude(min(first_m, altitude_m), timeout_s)
        if first_m < altitude_m - 0.5:
            assert self.home_amsl_m is not None  # set with the first position (preflight)
            lat, lon = self.lat_lon_deg
            try:
                await self.action.goto_location(lat, lon, self.home_amsl_m + altitude_m,
                                                math.nan)
            except MavsdkError as exc:
                raise FlightError(f"climb to {altitude_m:g} m refused: {_why(exc)}") from None
            await self.wait_altitude(altitude_m, timeout_s)

    async def _arm_and_lift_off(self, timeout_s: float) -> None:
        """Arm and command the take-off until the vehicle is airborne. A sped-up autopilot may
        disarm itself (no take-off within 10-12 s of its time) while MAVSDK still waits, in
        wall time, for a lost acknowledgement: then arm again."""
        arm_s = max(timeout_s, self.agent.mission.link.arm_timeout_s / self.speedup)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + arm_s
        while True:
            await self.retry("arming", self.action.arm, arm_s, done=lambda: self.armed is True)
            await self.wait_until(lambda: self.armed is True, "the armed state", timeout_s)
            await self.retry("take-off", self.action.takeoff, timeout_s,
                             done=lambda: self.landed in AIRBORNE)
            await self.wait_until(lambda: self.landed in AIRBORNE or self.armed is False,
                                  "lift-off", timeout_s)
            if self.armed is not False:
                return
            if loop.time() >= deadline:
                raise FlightError(f"the vehicle kept disarming before take-off for {arm_s:g} s")
            self.agent.say("the vehicle disarmed before taking off: arming again")

    async def wait_altitude(self, altitude_m: float, timeout_s: float) -> None:
        await self.wait_until(lambda: self.position is not None
                              and self.position[2] >= altitude_m - 0.5,
                              f"take-off to {altitude_m:g} m", timeout_s)

    async def land_and_disarm(self, timeout_s: float) -> None:
        await self.retry("landing", self.action.land, timeout_s,
                         done=lambda: self.mode == FlightMode.LAND.name)
        await self.wait_landed(timeout_s)

    async def wait_landed(self, timeout_s: float) -> None:
        """Until on the ground or disarmed, then until disarmed (disarming if it does not)."""
        await self.wait_until(lambda: self.landed == LandedState.ON_GROUND or self.armed is False,
                              "landing", timeout_s, fail_on_collision=False)
        self.recorder.recording = False
        with contextlib.suppress(FlightError):
            await self.wait_until(lambda: self.armed is False, "auto-disarm", timeout_s / 4,
                                  fail_on_collision=False)
        if self.armed:
            with contextlib.suppress(MavsdkError):
                await self.action.disarm()


# --- the flight ---------------------------------------------------------------------------------

async def fly_with_mavsdk(agent: "Agent", url: str) -> "FlightRecord":
    """Connect MAVSDK to `url` (MAVSDK's scheme), fly the agent's verified plan and land."""
    with _mavsdk_log_to(agent.say):
        return await _connect_and_fly(agent, url)


@contextlib.contextmanager
def _mavsdk_log_to(say: Callable[[str], None]) -> Iterator[None]:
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


async def _connect_and_fly(agent: "Agent", url: str) -> "FlightRecord":
    from .agent import FlightRecord

    link = agent.mission.link
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    config.system_id, config.component_id = link.system_id, link.component_id
    async with Mavsdk(config) as mavsdk:
        try:
            await mavsdk.add_any_connection(url)
        except MavsdkError as exc:
            raise LinkError(f"MAVSDK cannot open {url}: {str(exc).strip() or 'refused'}") from None
        async with agent.builtin_sitl_started():
            system = await mavsdk.first_autopilot(timeout_s=link.connect_timeout_s)
            if system is None:
                raise LinkError(f"no autopilot on {url} within {link.connect_timeout_s:g} s")
            kind = await system.autopilot_type()
            flavor = FLAVORS.get(kind, PX4)
            system_id = await system.get_system_id()
            agent.say(f"connected (MAVSDK): {flavor} autopilot, system {system_id}"
                      + ("" if kind in FLAVORS else f" (MAVSDK says {kind.name}: flown as PX4)"))
            async with MavsdkVehicle(system, system_id, agent, flavor) as vehicle:
                def record() -> FlightRecord:
                    samples = vehicle.recorder.samples(agent.plan.waypoints)
                    return FlightRecord(samples, vehicle.collisions, vehicle.energy_j, flavor)

                try:
                    await _fly(agent, vehicle)
                except (FlightError, LinkError):
                    agent._report_failed_flight(record())
                    raise
                return record()


async def _fly(agent: "Agent", vehicle: MavsdkVehicle) -> None:
    mission = agent.mission
    agent.status("preflight")
    here = await vehicle.preflight(max(60.0, mission.link.connect_timeout_s))
    start = agent._start_point(here)
    agent._check_vertical_legs(start)
    agent.status("fence")
    await vehicle.upload_fence()
    if mission.link.mode == "mission":
        await _fly_mission(agent, vehicle, start)
    else:
        await _fly_offboard(agent, vehicle, start)


def _flight_timeout_s(agent: "Agent") -> float:
    assert agent.plan is not None
    return 60.0 + 4.0 * agent.plan.timed.duration_s / max(agent.options.speedup, 1.0)


async def _fly_mission(agent: "Agent", vehicle: MavsdkVehicle, start: np.ndarray) -> None:
    assert agent.plan is not None
    v = agent.mission.vehicle
    items = mission_items(agent.plan.mission_waypoints, agent.plan.timed, agent.mission.home,
                          vehicle.flavor, max_climb_m_s=v.max_climb_m_s,
                          max_descent_m_s=v.max_descent_m_s)
    agent.status("upload")
    raw = [to_raw_item(i) for i in items]
    mission_raw = vehicle.mission_raw
    await vehicle.transfer("mission upload", lambda: mission_raw.upload_mission(raw))
    back = [from_raw_item(r) for r in
            await vehicle.transfer("mission download", mission_raw.download_mission)]
    problems = mission_differences(items, back, vehicle.flavor)
    if problems:
        raise FlightError(f"mission read back differs from the upload: {problems[0]}")
    agent.say(f"mission uploaded and verified: {len(items)} items")
    agent.status("takeoff")
    await vehicle.takeoff(float(start[2]), agent.timeout_s)
    vehicle.record_from_mode = FlightMode.MISSION.name
    await vehicle.retry("mission start", vehicle.mission_raw.start_mission, agent.timeout_s,
                        done=lambda: vehicle.mode == FlightMode.MISSION.name)
    agent.say("flying the mission")
    land_seq = len(items) - 1

    def landing_item_current() -> bool:
        return vehicle.mission_total == len(items) and vehicle.mission_current >= land_seq

    timeout_s = _flight_timeout_s(agent)
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not landing_item_current():
        agent.status("fly", max(vehicle.mission_current, 0) / land_seq)
        if vehicle.mode != FlightMode.MISSION.name and vehicle.landed == LandedState.ON_GROUND:
            raise FlightError(f"the vehicle landed in {vehicle.mode} before the mission's end")
        left = deadline - asyncio.get_running_loop().time()
        if left <= 0:
            raise FlightError(f"mission not finished within {timeout_s:.0f} s")
        await vehicle.next_update("mission progress", left)
    agent.status("land")
    agent.say("last waypoint reached: landing")
    await vehicle.wait_landed(agent.timeout_s)


async def _fly_offboard(agent: "Agent", vehicle: MavsdkVehicle, start: np.ndarray) -> None:
    assert agent.plan is not None
    agent.status("takeoff")
    await vehicle.takeoff(float(start[2]), agent.timeout_s)
    body = agent.mission.controller.frame == "body"
    offboard = vehicle.offboard

    async def send(cmd: VelocityCommand | None) -> None:
        """A setpoint (None: hold where we are)."""
        if body:
            await offboard.set_velocity_body(
                VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0) if cmd is None else body_setpoint(cmd))
        else:
            hold_yaw = math.degrees(yaw_enu_from_ned(vehicle.yaw_rad))
            await offboard.set_velocity_ned(
                VelocityNedYaw(0.0, 0.0, 0.0, hold_yaw) if cmd is None else ned_setpoint(cmd))

    path = agent.plan.timed
    follower = agent._follower(path)
    # Load the compiled kernels now, not on the first position in OFFBOARD.
    agent._follower(path).update(vehicle.time_s, path.points[0], vehicle.yaw_rad)
    try:
        await send(None)
        # PX4 refuses OFFBOARD without a setpoint stream; give it a second of vehicle time.
        await vehicle.hold_vehicle_time(1.0, agent.timeout_s)
    except MavsdkError as exc:
        raise FlightError(f"offboard setpoint refused: {_why(exc)}") from None
    vehicle.record_from_mode = FlightMode.OFFBOARD.name
    await vehicle.retry("offboard start", offboard.start, agent.timeout_s,
                        done=lambda: vehicle.mode == FlightMode.OFFBOARD.name)
    await vehicle.wait_until(lambda: vehicle.mode == FlightMode.OFFBOARD.name,
                             "offboard mode", agent.timeout_s)
    agent.say(f"following the path in offboard ({vehicle.mode})")
    timeout_s = _flight_timeout_s(agent)
    deadline = asyncio.get_running_loop().time() + timeout_s
    try:
        while True:
            left = deadline - asyncio.get_running_loop().time()
            if left <= 0:
                raise FlightError(f"path not finished within {timeout_s:.0f} s")
            await vehicle.next_position(min(left, agent.timeout_s), "a position in offboard")
            if vehicle.mode != FlightMode.OFFBOARD.name:
                raise FlightError(f"the vehicle left offboard (now {vehicle.mode}): failsafe "
                                  "or pilot override")
            cmd = follower.update(vehicle.time_s, vehicle.position, vehicle.yaw_rad)
            await send(None if cmd.done else cmd)
            agent.status("fly", follower.s_ref_m / max(follower.length_m, 1e-9))
            if cmd.done:
                break
        agent.status("land")
        agent.say("goal reached: landing")
        await vehicle.hold_vehicle_time(1.0, agent.timeout_s)
    except MavsdkError as exc:
        raise FlightError(f"offboard setpoint refused: {_why(exc)}") from None
    with contextlib.suppress(MavsdkError):
        await offboard.stop()
    await vehicle.land_and_disarm(agent.timeout_s)
