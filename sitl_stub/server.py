"""The running stub: endpoints + simulated clock + autopilot, in-process or in a thread.

    async with Sitl(SitlConfig(urls=("udpin://127.0.0.1:0",), speedup=10)) as sitl:
        print(sitl.bound_urls, sitl.position_enu, sitl.collisions, sitl.mode, sitl.armed)

`ThreadedSitl` runs the same thing on its own event loop in a background thread, for clients
with blocking APIs (pymavlink's mavutil) in the calling thread.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot import Autopilot
from .core import AutopilotSettings
from .transport import (
    Endpoint,
    FaultSettings,
    MemoryEndpoint,
    Peer,
    make_endpoint,
    parse_url,
    signing_state,
)
from .vehicle import VehicleParams, battery_remaining, with_limits
from .world import DEFAULT_HOME, FLAT, SitlError, load_mission_world

MIN_SLEEP_S = 0.002
"""Shortest wall-clock sleep of the main loop: at high speedups it runs several steps a wake."""
MAX_CATCH_UP_S = 0.2
"""Most simulated time run in one go without reading messages: a stalled loop (a busy machine)
must not make setpoints or heartbeats look late to the vehicle's own failsafes."""
REJECTED_REPORT_S = 5.0
"""Simulated seconds between STATUSTEXTs announcing frames rejected for their signature."""
TICK_S = 0.02
"""Simulated time between wakes of the main loop (physics still steps at its own rate):
waking for every 10 ms step would cost more than the physics itself."""


@dataclass(frozen=True)
class SitlConfig:
    """Settings of one stub (what the command line sets)."""

    urls: tuple[str, ...] = ("udpin://127.0.0.1:14540",)
    flavor: str | None = None
    """px4 or ardupilot; None: the mission's link.flavor, else px4."""
    home: tuple[float, float, float] | None = None
    """Map origin (lat_deg, lon_deg, alt_m AMSL); None: the mission's home, else a default."""
    mission: Path | None = None
    heights: Path | None = None
    """A real map's grid (.npz), replacing the mission's map."""
    spawn: tuple[float, ...] | None = None
    """Boot position in map metres (x, y[, z]); None: on the ground under the mission start."""
    speedup: float = 1.0
    seed: int = 0
    faults: FaultSettings = FaultSettings()
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """(speed m/s, from compass degrees, turbulence m/s): the flavor's simulator parameters."""
    gust_m_s: float = 0.0
    log: Path | None = None
    log_hz: float = 20.0
    physics_hz: float = 100.0
    system_id: int = 1
    estimator_delay_s: float | None = None
    params: dict[str, float] = field(default_factory=dict)
    vehicle: VehicleParams | None = None
    signing_key: bytes | None = None
    """MAVLink 2 signing secret (32 bytes): sign everything, drop unsigned input."""
    battery_wh: float | None = None
    """Battery capacity (None: the vehicle's, 75 Wh): a soak flies many flights on one."""
    link_outages: tuple[tuple[float, float, bool], ...] = ()
    """(start, duration, downlink only) in simulated seconds: every link drops everything
    both ways then (or only what the vehicle sends)."""


def build_settings(config: SitlConfig) -> AutopilotSettings:
    """Resolve a config (and its mission file) into the autopilot's settings."""
    for url in config.urls:
        parse_url(url)
    if not config.speedup > 0 or not math.isfinite(config.speedup):
        raise SitlError("--speedup must be a positive number")
    if not config.physics_hz >= 100.0:
        raise SitlError("--physics-hz must be at least 100")
    if config.signing_key is not None and len(config.signing_key) != 32:
        raise SitlError("the signing key must be 32 bytes (64 hex digits)")
    grid, origin, flavor, spawn_xy, vehicle = FLAT, DEFAULT_HOME, None, (0.0, 0.0), VehicleParams()
    if config.mission is not None:
        world = load_mission_world(config.mission, config.heights)
        grid, origin, flavor = world.grid, world.home, world.flavor
        spawn_xy = world.start_xy or spawn_xy
        limits = world.vehicle_limits
        vehicle = with_limits(
            vehicle, max_speed_m_s=limits.get("max_speed_m_s"),
            max_climb_m_s=limits.get("max_climb_m_s"),
            max_descent_m_s=limits.get("max_descent_m_s"),
            max_accel_m_s2=limits.get("max_accel_m_s2"),
            max_yaw_rate_rad_s=(math.radians(limits["max_yaw_rate_deg_s"])
                                if "max_yaw_rate_deg_s" in limits else None))
    if config.vehicle is not None:
        vehicle = config.vehicle
    if config.battery_wh is not None:
        vehicle = dataclasses.replace(vehicle, battery_capacity_wh=config.battery_wh)
    flavor = config.flavor or flavor or "px4"
    if flavor not in ("px4", "ardupilot"):
        raise SitlError(f"flavor {flavor!r}: expected px4 or ardupilot")
    spawn: tuple[float, float, float | None] = (spawn_xy[0], spawn_xy[1], None)
    if config.spawn is not None:
        spawn = (config.spawn[0], config.spawn[1],
                 config.spawn[2] if len(config.spawn) > 2 else None)
    return AutopilotSettings(
        flavor=flavor, system_id=config.system_id, origin=config.home or origin, grid=grid,
        spawn_enu=spawn, vehicle=vehicle, physics_hz=config.physics_hz,
        wind=config.wind, gust_m_s=config.gust_m_s, seed=config.seed,
        estimator_delay_s=config.estimator_delay_s, params=dict(config.params))


class CsvLog:
    """The true state, one row every 1/hz simulated seconds."""

    COLUMNS = ("t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "yaw_rad",
               "armed", "mode", "on_ground", "battery", "energy_wh", "collisions",
               "mission_seq")

    def __init__(self, path: Path, hz: float) -> None:
        try:
            self._file: IO[str] = open(path, "w", buffering=1 << 16)
        except OSError as exc:
            raise SitlError(f"{path}: cannot write the log ({exc.strerror})") from None
        self._file.write(",".join(self.COLUMNS) + "\n")
        self._period = 1.0 / hz
        self._next = self._period  # rows at whole multiples of the period

    def __call__(self, ap: Autopilot) -> None:
        if ap.t + 1e-9 < self._next:
            return
        self._next += self._period
        st = ap.state
        x, y, z = st.position_enu
        vx, vy, vz = st.velocity_enu
        self._file.write(
            f"{ap.t:.3f},{x:.3f},{y:.3f},{z:.3f},{vx:.3f},{vy:.3f},{vz:.3f},{st.yaw_rad:.4f},"
            f"{int(ap.armed)},{ap.mode},{int(st.on_ground)},"
            f"{battery_remaining(st, ap.vparams):.4f},{st.energy_used_wh:.4f},"
            f"{ap.collisions},{ap.mission_seq}\n")

    def close(self) -> None:
        self._file.close()


class SimClock:
    """Simulated seconds since start: the event loop's time (wall time, or the tests' virtual
    time) times the speedup."""

    def __init__(self, speedup: float, wall: Callable[[], float] = time.monotonic) -> None:
        self.speedup = speedup
        self._wall = wall
        self._t0 = wall()

    def now(self) -> float:
        return (self._wall() - self._t0) * self.speedup

    def slip(self, sim_s: float) -> None:
        """Let simulated time fall behind by sim_s: under load the simulation slows down
        rather than jumping ahead of the messages it has not read yet."""
        self._t0 += sim_s / self.speedup


class Sitl:
    """One stub vehicle serving MAVLink on its endpoints. Use `async with` or start/stop."""

    def __init__(self, config: SitlConfig) -> None:
        self.config = config
        self.settings = build_settings(config)
        self.autopilot = Autopilot(self.settings, self._send)
        self.endpoints: list[Endpoint] = []
        self.clock = SimClock(config.speedup)
        self._task: asyncio.Task | None = None
        self._log: CsvLog | None = None
        self._rejected_told_t: float | None = None
        self._signing = signing_state(config.signing_key)
        self._outages = list(config.link_outages)
        """(start, duration, downlink only) of link cuts, simulated seconds."""

    # -- state for assertions ----------------------------------------------------------
    @property
    def bound_urls(self) -> list[str]:
        return [e.bound_url for e in self.endpoints]

    @property
    def position_enu(self) -> np.ndarray:
        return self.autopilot.state.position_enu.copy()

    @property
    def collisions(self) -> int:
        return self.autopilot.collisions

    @property
    def mode(self) -> str:
        return self.autopilot.mode

    @property
    def armed(self) -> bool:
        return self.autopilot.armed

    @property
    def sim_time_s(self) -> float:
        return self.autopilot.t

    @property
    def rejected_frames(self) -> int:
        """Frames refused for their signature (unsigned, wrong key, replayed), all links."""
        return sum(e.rejected_frames for e in self.endpoints)
    # -- link cuts (tests of a ground station that loses its vehicle) ------------------------
    def cut_link(self, seconds: float, downlink_only: bool = False) -> None:
        """From now, drop everything sent and received on every link for `seconds` of
        simulated time (a radio out of range; downlink_only: only what the vehicle sends):
        the autopilot flies on with its failsafes."""
        self._outages.append((self.autopilot.t, seconds, downlink_only))

    def _cut(self, sending: bool) -> bool:
        t = self.autopilot.t
        return any(start <= t < start + length and (sending or not down)
                   for start, length, down in self._outages)

    # -- lifecycle ---------------------------------------------------------------------
    def attach_memory_link(self, to_gcs: Callable[[bytes], None],
                           name: str = "gcs") -> Callable[[bytes], None]:
        """An in-process link (no socket): every frame the stub sends is handed to `to_gcs`
        (later, from the event loop); returns the function that takes the GCS's bytes. With
        `urls=()` and a VirtualTimeLoop, a GCS and the stub fly on virtual time."""
        c = self.config
        endpoint = MemoryEndpoint(f"memory://{name}", c.system_id, c.faults, c.seed,
                                  1.0 / c.speedup, self._on_message, self._signing,
                                  to_gcs=to_gcs)
        endpoint.on_rejected = self._on_rejected
        self.endpoints.append(endpoint)
        self.autopilot.add_link(endpoint)
        return endpoint.feed

    async def start(self) -> None:
        scale = 1.0 / self.config.speedup
        try:
            for url in self.config.urls:
                endpoint = make_endpoint(url, self.config.system_id, self.config.faults,
                                         self.config.seed, scale, self._on_message,
                                         self._signing)
                endpoint.on_rejected = self._on_rejected
                await endpoint.start()
                self.endpoints.append(endpoint)
                self.autopilot.add_link(endpoint)
            if self.config.log is not None:
                self._log = CsvLog(self.config.log, self.config.log_hz)
                self.autopilot.step_listeners.append(self._log)
        except BaseException:
            self._close()
            raise
        loop_time = asyncio.get_running_loop().time
        self.clock = SimClock(self.config.speedup, loop_time)
        if self.config.speedup > 1:
            self.autopilot.core.gcs_clock = loop_time
        self._task = asyncio.create_task(self._run(), name="sitl-stub")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        self._close()

    def _close(self) -> None:
        for endpoint in self.endpoints:
            endpoint.close()
        if self._log is not None:
            self._log.close()
            self._log = None

    async def __aenter__(self) -> Sitl:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def wait(self) -> None:
        """Until stopped (or the loop fails)."""
        if self._task is not None:
            await self._task

    async def _run(self) -> None:
        ap, clock = self.autopilot, self.clock
        shortest = max(MIN_SLEEP_S, TICK_S / clock.speedup)
        while True:
            self._catch_up()
            delay = (ap.next_event_s() - clock.now()) / clock.speedup
            await asyncio.sleep(max(delay, shortest))

    # -- plumbing --------------------------------------------------------------------
    def _catch_up(self) -> None:
        """Run the simulation up to now, but never more than MAX_CATCH_UP_S in one go: after
        a stall, messages that arrived meanwhile are handled before their timeouts expire."""
        ap, clock = self.autopilot, self.clock
        behind = clock.now() - ap.t
        if behind > MAX_CATCH_UP_S:
            clock.slip(behind - MAX_CATCH_UP_S)
        ap.advance(clock.now())

    def _on_message(self, msg: Any, peer: Peer) -> None:
        self._catch_up()
        if not self._cut(sending=False):
            self._route(msg, peer)
            self.autopilot.handle(msg, peer)

    def _route(self, msg: Any, peer: Peer) -> None:
        """MAVLink routing, as both autopilots do it between their links (PX4's forwarding,
        on for its ground-station links; ArduPilot's routing between channels): a message not
        addressed to this vehicle alone (a HEARTBEAT, anything broadcast or for another
        system) goes on, unchanged, to every other ground station; never back to its sender.
        So two ground stations on one vehicle hear each other's heartbeats."""
        if getattr(msg, "target_system", 0) == self.config.system_id or \
                msg.get_type() == "BAD_DATA" or self._cut(sending=True):
            return
        data = bytes(msg.get_msgbuf())
        for endpoint in self.endpoints:
            endpoint.forward(data, peer)

    def _on_rejected(self, endpoint: Endpoint) -> None:
        """Say so (at most every REJECTED_REPORT_S): someone without the key talks to us."""
        now = self.autopilot.t
        if self._rejected_told_t is not None and now - self._rejected_told_t < REJECTED_REPORT_S:
            return
        self._rejected_told_t = now
        self.autopilot.statustext(mavlink.MAV_SEVERITY_WARNING,
                                  f"{self.rejected_frames} unsigned or badly signed frames "
                                  "rejected")

    def _send(self, msg: Any, dest: Any) -> None:
        if self._cut(sending=True):
            return
        if dest is None:
            for endpoint in self.endpoints:
                endpoint.send(msg)
        elif isinstance(dest, Endpoint):
            dest.send(msg)
        elif isinstance(dest, Peer):
            dest.link.send(msg, dest)


class ThreadedSitl:
    """`with ThreadedSitl(config) as sitl:` a Sitl on its own loop in a daemon thread."""

    def __init__(self, config: SitlConfig, start_timeout_s: float = 10.0) -> None:
        self.config = config
        self.start_timeout_s = start_timeout_s
        self.sitl: Sitl | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None

    def __enter__(self) -> Sitl:
        self._thread = threading.Thread(target=self._main, name="sitl-stub", daemon=True)
        self._thread.start()
        if not self._ready.wait(self.start_timeout_s):
            raise SitlError("the SITL stub did not start in time")
        if self._error is not None:
            raise self._error
        assert self.sitl is not None
        return self.sitl

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(10.0)

    def call(self, fn: Any, *args: Any) -> Any:
        """Run fn(*args) on the stub's loop thread and return its result."""
        assert self._loop is not None
        future: Any = asyncio.run_coroutine_threadsafe(self._call(fn, *args), self._loop)
        return future.result(10.0)

    @staticmethod
    async def _call(fn: Any, *args: Any) -> Any:
        return fn(*args)

    def _main(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            self.sitl = Sitl(self.config)
            await self.sitl.start()
        except BaseException as exc:  # reported to the caller of __enter__
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            await self.sitl.stop()


async def run_sitl(config: SitlConfig, ready: Any = None) -> None:
    """Run a stub until cancelled; `ready(sitl)` is called once it listens."""
    async with Sitl(config) as sitl:
        if ready is not None:
            ready(sitl)
        await sitl.wait()
