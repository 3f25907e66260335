"""MAVSDK v4 (the native binding) as an independent client of the SITL stub, both flavors.

One flight per flavor, the way DESIGN.md says a MAVSDK client flew the real SITLs: connect,
request the position rate, wait for a usable position (PX4: the health MAVSDK derives from
SYS_STATUS, GPS_RAW_INT and HOME_POSITION), upload a MissionRaw mission (ArduPilot: home
placeholder first) and read it back, arm and take off with Action, start the mission
airborne, fly Offboard body velocities, land with Action and wait until disarmed.
MAVSDK keeps wall-clock heartbeats and setpoint rates, so the stub runs at a modest speedup.
"""

from __future__ import annotations

import asyncio
import math
import socket
import sys
import time

import pymap3d
import pytest
from helpers import REPO
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_stub import Sitl, SitlConfig

pytestmark = pytest.mark.e2e

HOME = (-0.3142, -78.4437, 2500.0)
SPEEDUP = 3.0


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def item(seq: int, command: int, x: float, y: float, z: float, frame: int = 6,
         p2: float = 0.0) -> MissionItem:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, *HOME)
    current = 1 if seq == 0 else 0  # MAVSDK insists on exactly one current item
    return MissionItem(seq, frame, command, current, 1, 0.0, p2, 0.0, float("nan"),
                       int(round(lat * 1e7)), int(round(lon * 1e7)), z, 0)


def mission(flavor: str) -> list[MissionItem]:
    legs = [(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 10), (M.MAV_CMD_NAV_WAYPOINT, 25, 0, 10),
            (M.MAV_CMD_NAV_WAYPOINT, 25, 20, 12)]
    items = []
    if flavor == "ardupilot":
        items.append(MissionItem(0, 0, M.MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0))
    for command, x, y, z in legs:
        items.append(item(len(items), command, x, y, z, p2=1.0))
    return items


async def until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def first(gen, predicate, timeout_s: float, what: str):
    async def scan():
        async for value in gen:
            if predicate(value):
                return value
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


async def with_retries(call, tries: int = 10, pause_s: float = 0.5):
    for attempt in range(tries):
        try:
            return await call()
        except ActionError:
            if attempt == tries - 1:
                raise
            await asyncio.sleep(pause_s)


async def fly(flavor: str) -> None:
    if flavor == "px4":  # as PX4 SITL: the vehicle sends to the ground station's UDP port
        port = free_port(socket.SOCK_DGRAM)
        stub_url, client_url = f"udpout://127.0.0.1:{port}", f"udpin://127.0.0.1:{port}"
    else:  # as ArduPilot SITL: a TCP server
        port = free_port(socket.SOCK_STREAM)
        stub_url, client_url = f"tcpin://127.0.0.1:{port}", f"tcpout://127.0.0.1:{port}"
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Sitl(SitlConfig(urls=(stub_url,), flavor=flavor, speedup=SPEEDUP,
                               estimator_delay_s=3.0)) as sitl, Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(client_url)
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        mission_raw, offboard = MissionRawAsync(system), OffboardAsync(system)

        await telemetry.set_rate_position(10.0)
        position = await first(telemetry.subscribe_position(),
                               lambda p: p.latitude_deg != 0, 10, "a position")
        assert position.latitude_deg == pytest.approx(HOME[0], abs=1e-6)
        assert position.absolute_altitude_m == pytest.approx(HOME[2], abs=0.1)
        if flavor == "px4":
            await first(telemetry.subscribe_health(),
                        lambda h: h.is_global_position_ok and h.is_home_position_ok
                        and h.is_armable, 10, "global and home position ok")

        items = mission(flavor)
        await mission_raw.upload_mission(items)
        back = await mission_raw.download_mission()
        assert len(back) == len(items)
        for got, sent in list(zip(back, items, strict=True))[1 if flavor == "ardupilot" else 0:]:
            assert (got.command, got.x, got.y, got.z) == (sent.command, sent.x, sent.y, sent.z)

        await with_retries(action.arm)
        await action.set_takeoff_altitude(5.0)
        await with_retries(action.takeoff)
        await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 4.0,
                    20, "takeoff")
        await mission_raw.start_mission()
        total = len(items)
        await first(mission_raw.subscribe_mission_progress(),
                    lambda p: p.total == total and p.current == total, 40, "mission finished")
        await until(lambda: math.dist(sitl.position_enu, (25, 20, 12)) < 0.5, 10, "hover")
        assert sitl.mode == ("AUTO.LOITER" if flavor == "px4" else "AUTO")

        await offboard.set_velocity_body(VelocityBodyYawspeed(2.0, 0.0, 0.0, 0.0))
        await offboard.start()
        start, t0 = sitl.position_enu, sitl.sim_time_s
        yaw = sitl.autopilot.state.yaw_rad
        await asyncio.sleep(2.0)
        moved, elapsed = sitl.position_enu - start, sitl.sim_time_s - t0
        forward = moved[0] * math.cos(yaw) + moved[1] * math.sin(yaw)
        # Position and clock are read one after the other from the running stub's thread:
        # allow one physics step of 2 m/s between them (0.02 m), and a little more. The
        # vehicle's velocity loop is calibrated on the real SITLs (PX4: a PI loop against drag,
        # 64 % of a step in 1 s; ArduPilot: jerk-limited): up to 2 s of lag, as in
        # test_sitl_mavlink's offboard travel.
        assert 2.0 * (elapsed - 2.0) < forward < 2.0 * elapsed + 0.1
        assert sitl.mode == ("OFFBOARD" if flavor == "px4" else "GUIDED")
        await offboard.stop()

        await action.land()
        await first(telemetry.subscribe_armed(), lambda armed: not armed, 40, "disarmed")
        assert sitl.position_enu[2] == pytest.approx(0.0, abs=0.05)
        assert sitl.collisions == 0
        if flavor == "ardupilot":
            assert sitl.autopilot.mission_seq == 1  # rewound after landing


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mavsdk_connects_uploads_flies_mission_offboard_and_lands(flavor: str):
    asyncio.run(fly(flavor))


# -- an independent client against the stub's command line, sped up -----------------------------
RUNS = 20
FAST_SPEEDUP = 10.0
AT_ONCE = 4
"""Flights in parallel (each stub process and MAVSDK instance is light at speedup 10)."""


def short_mission(flavor: str) -> list[MissionItem]:
    """Take-off to 10 m, two legs, land (ArduPilot: home placeholder first)."""
    legs = [(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 10), (M.MAV_CMD_NAV_WAYPOINT, 20, 0, 10),
            (M.MAV_CMD_NAV_WAYPOINT, 20, 15, 10), (M.MAV_CMD_NAV_LAND, 20, 15, 0)]
    items = []
    if flavor == "ardupilot":
        items.append(MissionItem(0, 0, M.MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0))
    for command, x, y, z in legs:
        items.append(item(len(items), command, x, y, z, p2=1.0))
    return items


async def fly_short_mission(flavor: str) -> tuple[float, set[str]]:
    """One MissionRaw flight against `python -m sitl_stub --speedup 10` (a fresh process);
    returns the highest relative altitude and every flight mode MAVSDK saw."""
    kind = socket.SOCK_DGRAM if flavor == "px4" else socket.SOCK_STREAM
    port = free_port(kind)
    stub_url, client_url = ((f"udpout://127.0.0.1:{port}", f"udpin://127.0.0.1:{port}")
                            if flavor == "px4" else
                            (f"tcpin://127.0.0.1:{port}", f"tcpout://127.0.0.1:{port}"))
    stub = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl_stub", "--flavor", flavor, "--speedup", str(FAST_SPEEDUP),
        "--mavlink", stub_url, "--home=" + ",".join(map(str, HOME)),
        stdout=asyncio.subprocess.PIPE, cwd=REPO)
    highest, modes = 0.0, set()
    try:
        assert b"sitl_stub ready" in await asyncio.wait_for(stub.stdout.readline(), 20)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(client_url)
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            telemetry, action = TelemetryAsync(system), ActionAsync(system)
            mission_raw = MissionRawAsync(system)

            async def watch() -> None:
                nonlocal highest
                async for p in telemetry.subscribe_position():
                    highest = max(highest, p.relative_altitude_m)

            async def watch_modes() -> None:
                async for mode in telemetry.subscribe_flight_mode():
                    modes.add(mode.name)

            watchers = [asyncio.create_task(watch()), asyncio.create_task(watch_modes())]
            await telemetry.set_rate_position(10.0)
            await first(telemetry.subscribe_position(), lambda p: p.latitude_deg != 0, 20,
                        "a position")
            items = short_mission(flavor)
            await mission_raw.upload_mission(items)
            assert len(await mission_raw.download_mission()) == len(items)
            await with_retries(action.arm, tries=40)
            if flavor == "ardupilot":  # takes off in GUIDED, then flies the mission in AUTO
                await action.set_takeoff_altitude(10.0)
                await with_retries(action.takeoff)
                await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 9,
                            20, "takeoff")
            await mission_raw.start_mission()
            await first(telemetry.subscribe_armed(), lambda armed: not armed, 60,
                        "landed and disarmed")
            for task in watchers:
                task.cancel()
    finally:
        stub.terminate()
        await stub.wait()
    return highest, modes


@pytest.mark.timeout(600)
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mavsdk_mission_at_speedup_10_passes_20_runs_of_20(flavor: str) -> None:
    """Issue 9: MAVSDK beats at 1 Hz of wall time whatever the speedup; counted in simulated
    time, the stub's GCS-loss failsafe once climbed to 60 m and returned home in 2 runs of 4.
    Every run must fly its mission at 10 m and land, never in a return mode."""

    async def runs() -> list[tuple[float, set[str]]]:
        slots = asyncio.Semaphore(AT_ONCE)

        async def one() -> tuple[float, set[str]]:
            async with slots:
                return await fly_short_mission(flavor)

        return await asyncio.gather(*(one() for _ in range(RUNS)))

    results = asyncio.run(runs())
    bad = [(k, round(h, 1), sorted(m)) for k, (h, m) in enumerate(results)
           if h > 11.5 or any("RETURN" in mode or "RTL" in mode for mode in m)]
    assert bad == []
