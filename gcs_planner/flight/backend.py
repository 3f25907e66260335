"""What the flight sequencer needs from a vehicle, and the state every backend keeps.

`VehicleBackend` is the one cut between the sequencer (what to fly, when, and what to do when
something goes wrong) and a MAVLink client (how to say it to the autopilot): our pymavlink
link (`MavlinkBackend`) and MAVSDK (`MavsdkBackend`) implement it. A backend keeps a
`VehicleState` up to date from its telemetry, in the map frame and the vehicle's own clock,
and wakes waiters on every change; the waits below are shared. Durations are vehicle seconds
(a SITL may run faster than wall time): `clock` turns them into loop seconds.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..core.controller import VelocityCommand
from ..core.geometry import yaw_enu_from_ned
from ..errors import FlightError, LinkError
from ..link.clock import LoopSeconds, VehicleClock, VehicleSeconds
from ..link.mission import MissionItem
from ..report.wind import WindObservations

ModeRole = Literal["offboard", "mission", "hold", "land", "rtl"]
"""What a flight mode is for, whatever the autopilot calls it (OFFBOARD / GUIDED ...)."""
PositionListener = Callable[["VehicleState"], None]

LINK_LOSS_FLOOR_S = LoopSeconds(0.2)
"""Loop seconds: the shortest silence taken for a lost link, however fast the vehicle's clock
runs (link.heartbeat_timeout_s 3 s holds up to speedup 15; at 20 it is 4 s): at 0.1 s a
loaded machine lost the link for nothing in a few of 50 flights at speedup 20."""

HOLD_EXTRAPOLATION_MAX_S = 1.0
"""Vehicle seconds: the oldest position a hold's stopping point is extrapolated from (the
sequencer holds after STALE_POSITION_S, 0.5 s, without one); older, a backend holds with a
zero-velocity setpoint instead."""

LONG_WAIT_FLOOR_S = LoopSeconds(20.0)
"""Shortest loop-time budget of a long wait (take-off, landing) however fast the vehicle's
clock runs: a busy machine must not look like a stuck vehicle."""


def stopping_point(position: npt.ArrayLike, velocity: npt.ArrayLike, age_s: float,
                   decel_m_s2: float) -> tuple[float, float, float]:
    """Where a vehicle seen at `position` `age_s` ago, flying at `velocity` (any one frame),
    comes to rest braking at `decel_m_s2`: ahead by v age + v |v| / (2 a) along its velocity.
    A hold is a position setpoint there: a zero-velocity one leaves PX4's velocity loop (a PI
    against drag) creeping on for seconds (0.6-0.75 m/s 4 s after a stop from 5-8 m/s, real
    PX4 SITL), and a hold at `position` itself would pull the vehicle back over its braking."""
    v = np.asarray(velocity, dtype=float)
    ahead = v * (age_s + float(np.linalg.norm(v)) / (2.0 * decel_m_s2))
    x, y, z = np.asarray(position, dtype=float) + ahead
    return float(x), float(y), float(z)


@dataclass
class VehicleState:
    """The vehicle as its telemetry shows it: map frame (ENU, m), vehicle time (s)."""

    position: np.ndarray | None = None
    """Latest map-frame position; None before the first one."""
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    """Map-frame yaw, counter-clockwise from east."""
    time_s: float = 0.0
    """Vehicle time (time_boot_ms) of the latest position."""
    positions: int = 0
    """Positions received so far."""
    received_at: LoopSeconds | None = None
    """Loop time at which the latest position arrived (how stale it is)."""
    mode: str = "?"
    """The autopilot's own name of its flight mode."""
    armed: bool | None = None
    on_ground: bool | None = None
    """From the landed state; None before it is known."""
    mission_seq: int = -1
    """The mission item the vehicle is on, as far as its telemetry tells (-1: unknown)."""
    collisions: int = 0
    link_lost: bool = False
    lat_lon_alt: tuple[float, float, float] = (float("nan"),) * 3
    """Latest WGS84 latitude, longitude (deg) and altitude AMSL (m)."""
    battery_remaining: float | None = None
    battery_voltage_v: float | None = None
    home_amsl_m: float | None = None
    """Home's altitude above sea level as it was when the vehicle armed (set_home_altitude)."""
    home_floor_m: float = 0.0
    """Map height of the matter home stands on (a roof the vehicle takes off from; 0 on the
    ground). The autopilot counts heights from home, the map from its ground: map z = height
    above home + home_floor_m (a take-off from a 53 m roof flew 53 m above the plan)."""
    listeners: list[PositionListener] = field(default_factory=list)
    """Called on every new position (the recorder, telemetry publishing, the controller)."""
    _changed: asyncio.Event | None = None

    def new_position(self, t: float, p: np.ndarray, v: tuple[float, float, float],
                     lat_lon_alt: tuple[float, float, float]) -> None:
        self.time_s, self.position, self.velocity = t, p, v
        self.lat_lon_alt = lat_lon_alt
        self.positions += 1
        self.received_at = LoopSeconds(asyncio.get_running_loop().time())
        for listener in list(self.listeners):
            listener(self)
        self.notify()

    def set_home_altitude(self, amsl_m: float) -> None:
        """Take home's altitude while disarmed and keep it once armed: PX4 "corrects" its home
        altitude in flight (commander's HomePosition with the GNSS height reference), on its SIH
        SITL by about 1 m every 2 s, which made a level flight's recorded height jump."""
        if self.home_amsl_m is None or not self.armed:
            self.home_amsl_m = amsl_m

    def notify(self) -> None:
        """Wake every waiter: something changed."""
        if self._changed is not None:
            self._changed.set()
            self._changed = None

    async def changed(self, timeout: float) -> None:
        """Until the next change, or `timeout` loop seconds."""
        if self._changed is None:
            self._changed = asyncio.Event()
        # asyncio.timeout, not wait_for: 3.11's wait_for loses a cancellation that arrives as
        # the event fires (at 50 Hz of positions, a SIGTERM was lost that way).
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                await self._changed.wait()


class VehicleBackend(abc.ABC):
    """One connected autopilot, seen by the sequencer. Subclasses feed `state` and implement
    the commands; waiting is shared."""

    flavor: str
    """"px4" or "ardupilot" (anything else is flown as PX4)."""

    def __init__(self, clock: VehicleClock, say: Callable[[str], None]) -> None:
        self.clock = clock
        self.say = say
        self.state = VehicleState()
        self.local_ned: tuple[tuple[float, float, float], tuple[float, float, float],
                              LoopSeconds] | None = None
        """The latest position and velocity in the vehicle's local NED frame (its EKF origin),
        and the loop time they arrived: what a hold's position setpoint is made of."""
        self.hold_decel_m_s2 = 3.0
        """Braking assumed for a hold's stopping point (a backend sets the mission's
        max_accel_m_s2: the acceleration the plan is timed and the follower commands with).
        PX4's offboard position control and ArduPilot's guided brake at least this hard
        (tilt-limited; their MPC_ACC_HOR / WPNAV_ACCEL, 3 and 2.5 m/s^2 as they ship, are set
        to it in mission mode); a harder braking than the vehicle's puts the point short, so
        it overshoots and comes back, never sent further than its own stop."""
        self.held_at: tuple[float, float, float, float] | None = None
        """The stopping point (local NED) and heading (NED yaw, rad) held until the next
        command (None: not holding there)."""

    def hold_point_ned(self) -> tuple[float, float, float, float] | None:
        """Where to hold, in the local NED frame, and the heading to keep (NED yaw, rad): the
        point already held, else the stopping point of the latest local position
        extrapolated over its age (the sequencer holds once positions are STALE_POSITION_S
        old), kept until `release_hold`. None without a local position of the last
        HOLD_EXTRAPOLATION_MAX_S (then a zero velocity)."""
        if self.held_at is None and self.local_ned is not None:
            position, velocity, received_at = self.local_ned
            age_s = self.clock.vehicle_s(LoopSeconds(self.clock.now() - received_at))
            if age_s <= HOLD_EXTRAPOLATION_MAX_S:
                self.held_at = (*stopping_point(position, velocity, age_s, self.hold_decel_m_s2),
                                float(yaw_enu_from_ned(self.state.yaw_rad)))
        return self.held_at

    def hold_at(self, point: npt.ArrayLike) -> bool:
        """Hold at `point` (map frame) rather than at the stopping point, until
        `release_hold`: the map-frame offset from the latest position, added to the local
        NED one (the two frames differ by their origins only). False without both."""
        here = self.state.position
        if self.local_ned is None or here is None:
            return False
        (north, east, down), _, _ = self.local_ned
        dx, dy, dz = np.asarray(point, dtype=float) - np.asarray(here, dtype=float)
        self.held_at = (float(north + dy), float(east + dx), float(down - dz),
                        float(yaw_enu_from_ned(self.state.yaw_rad)))
        return True

    # An intentional no-op hook: a backend that cannot see other commanders keeps it.
    def watch_foreign_commands(self, warn: Callable[[str], None],  # noqa: B027
                               on_commander: Callable[[str], None] | None = None) -> None:
        """Call `warn` on signs that another system is on the link or commands the vehicle,
        `on_commander` on signs that another ground station commands it (link/watch.py),
        where the backend sees them (our link does; MAVSDK hides its own)."""

    watches_stations = False
    """True if the backend sees other ground stations (watch_foreign_commands does something)."""

    def foreign_commander(self) -> str | None:
        """The refusal line of the first sign that another ground station commands the
        vehicle since the watch began (None: none, or the backend cannot tell)."""
        return None

    def listened_s(self) -> float:
        """Vehicle seconds the watch has listened (0 without one)."""
        return 0.0

    def claim_vehicle(self) -> None:  # noqa: B027
        """Tell other ground stations (other agents) that we fly the vehicle from now on."""

    def refuse_if_commanded(self) -> None:
        """FlightError (the flight's one line) if another ground station commands the vehicle:
        called before anything is armed."""
        line = self.foreign_commander()
        if line is not None:
            raise FlightError(line)

    def wind_observations(self) -> WindObservations:
        """What the autopilot has said of the wind so far: its estimates and what explains
        their absence (a backend that reads none: why)."""
        return WindObservations(self.flavor, None,
                                unread="this backend reads no wind estimate (pymavlink does)")

    async def read_wind_settings(self) -> None:  # noqa: B027
        """After the flight, where the autopilot estimated nothing: read what explains it
        (ArduPilot's EKF3 drag fusion parameters); never fails."""

    def release_hold(self) -> None:
        """A real command came (or offboard starts anew): the next hold is a new point."""
        self.held_at = None

    # --- waiting (shared) -------------------------------------------------------------------

    def check_alive(self, when: str, *, collisions: bool = True, link: bool = True) -> None:
        """Raise if the link is lost or the vehicle reported a collision (unless told not to
        mind either)."""
        if link and self.state.link_lost:
            raise LinkError(f"link to the vehicle lost {when}")
        if collisions and self.state.collisions:
            raise FlightError(f"collision reported by the vehicle {when}")

    async def wait_until(self, condition: Callable[[], bool], what: str, timeout_s: float, *,
                         fail_on_collision: bool = True,
                         fail_on_link_loss: bool = True) -> None:
        """Until condition() holds, re-checked on every state change; `timeout_s` in vehicle
        seconds (FlightError after it; without fail_on_link_loss a lost link is waited out
        until then)."""
        # The floor: LONG_WAIT_FLOOR_S, or the timeout itself when shorter.
        deadline = self.clock.deadline(VehicleSeconds(timeout_s),
                                       LoopSeconds(min(timeout_s, LONG_WAIT_FLOOR_S)))
        while not condition():
            self.check_alive(f"while waiting for {what}", collisions=fail_on_collision,
                             link=fail_on_link_loss)
            left = self.clock.left(deadline)
            if left <= 0:
                self.check_alive(f"while waiting for {what}", collisions=False)
                raise FlightError(f"timed out after {timeout_s:g} s waiting for {what}")
            await self.state.changed(
                min(left, self.clock.loop_s(VehicleSeconds(0.5), LoopSeconds(0.05))))

    async def hold_vehicle_time(self, seconds: float, timeout_s: float) -> None:
        """Let `seconds` of the vehicle's own time pass."""
        until = self.state.time_s + seconds
        await self.wait_until(lambda: self.state.time_s >= until,
                              f"{seconds:g} s of vehicle time", timeout_s)

    async def next_position(self, what: str, timeout_s: float) -> None:
        seen = self.state.positions
        await self.wait_until(lambda: self.state.positions > seen, what, timeout_s)

    async def wait_altitude(self, altitude_m: float, timeout_s: float) -> None:
        state = self.state
        await self.wait_until(lambda: state.position is not None
                              and state.position[2] >= altitude_m - 0.5,
                              f"take-off to {altitude_m:g} m", timeout_s)

    async def wait_landed(self, what: str, timeout_s: float) -> None:
        """Until on the ground (or disarmed)."""
        state = self.state
        await self.wait_until(lambda: state.on_ground is True or state.armed is False,
                              what, timeout_s, fail_on_collision=False)

    async def settle_disarmed(self, timeout_s: float) -> None:
        """On the ground: let the autopilot disarm itself, else disarm it."""
        state = self.state
        with contextlib.suppress(FlightError):
            await self.wait_until(lambda: state.armed is False, "auto-disarm", timeout_s / 4,
                                  fail_on_collision=False)
        if state.armed:
            await self.disarm()

    async def leave_landing_mode(self, timeout_s: float) -> None:
        """PX4 refuses to arm in AUTO.LAND or AUTO.RTL ("not possible in this mode"), where
        an earlier flight ended: hold first (ArduPilot is put in GUIDED to arm anyway)."""
        if self.flavor != "ardupilot" and (self.is_mode("land") or self.is_mode("rtl")):
            await self.set_mode("hold", timeout_s)
            await self.wait_until(lambda: self.is_mode("hold"), "hold mode", timeout_s)

    async def preflight(self, timeout_s: float) -> np.ndarray:
        """Until the vehicle can fly (position, home, fix); its map position. Nothing is armed
        yet, so a gap in the heartbeats is waited out (a busy sped-up PX4 went silent for
        0.75 s, its 3 s of vehicle time, while it started)."""
        await self.wait_until(lambda: self.ready_to_fly() and not self.state.link_lost,
                              "a global position and home", timeout_s, fail_on_link_loss=False)
        assert self.state.position is not None
        return self.state.position

    # --- what each backend says its own way ---------------------------------------------------

    @abc.abstractmethod
    def ready_to_fly(self) -> bool:
        """A position, home and a GPS fix (and on PX4 armable health)."""

    @abc.abstractmethod
    def is_mode(self, role: ModeRole) -> bool:
        """Whether the vehicle is now in the flavor's mode for that role."""

    @abc.abstractmethod
    async def request_telemetry(self, position_hz: float) -> None:
        """Ask for the streams the flight reads (ArduPilot streams nothing until asked)."""

    @abc.abstractmethod
    async def upload_fence(self, items: list[MissionItem],
                           altitude_params: dict[str, float]) -> None:
        """The inclusion polygon and the autopilot's altitude-limit parameters (a missing
        parameter is said, not fatal)."""

    @abc.abstractmethod
    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        """Arm (retrying while the vehicle is not ready) and climb to altitude_m above home."""

    @abc.abstractmethod
    async def upload_mission(self, items: list[MissionItem]) -> None:
        """Upload, read back and compare as the autopilot means it; FlightError on a mismatch."""

    @abc.abstractmethod
    async def set_current_item(self, seq: int) -> None:
        """Make mission item seq the one flown to now (MISSION_SET_CURRENT, confirmed)."""

    @abc.abstractmethod
    async def start_mission(self, altitude_m: float, timeout_s: float) -> None:
        """Get the uploaded mission flying from the ground (take-off as the flavor needs)."""

    @abc.abstractmethod
    async def start_offboard(self, timeout_s: float) -> None:
        """Stream a hold setpoint, then switch to offboard (PX4) / guided (ArduPilot)."""

    @abc.abstractmethod
    async def send_velocity(self, command: VelocityCommand | None) -> None:
        """The controller's setpoint, kept flowing until the next one. None: hold, a position
        setpoint at the vehicle's stopping point (`stopping_point`), fixed until a command
        comes however often None is sent again."""

    @abc.abstractmethod
    async def end_offboard(self) -> None:
        """Stop streaming setpoints."""

    @abc.abstractmethod
    async def set_mode(self, role: ModeRole, timeout_s: float) -> None:
        """Switch to the flavor's mode for `role`; LinkError if refused."""

    @abc.abstractmethod
    async def land(self, timeout_s: float) -> None:
        """Command a landing where the vehicle is (not waiting for it)."""

    @abc.abstractmethod
    async def return_to_launch(self) -> None:
        """Command a return to launch (not waiting for it)."""

    @abc.abstractmethod
    async def disarm(self) -> None:
        """Disarm (on the ground)."""

    @abc.abstractmethod
    async def get_param(self, name: str) -> float:
        """A parameter's value; LinkError if the vehicle does not answer for it."""

    @abc.abstractmethod
    async def set_param(self, name: str, value: float) -> None:
        """Set a parameter; LinkError if it is refused or the vehicle keeps another value."""

    @abc.abstractmethod
    def energy_used_j(self) -> float:
        """Electrical energy the vehicle has used so far."""
