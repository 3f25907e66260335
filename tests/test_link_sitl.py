"""The link against the SITL stub (sitl_stub, an independent autopilot stand-in) on both flavors.

In memory on virtual time (deterministic, whatever the machine's load): mission and fence upload
and read back, through 20 % loss plus duplication and reordering, arming while the estimator
is not ready, takeoff, mode changes, offboard velocity with the setpoint stream's period, a
mission flown on PX4, our heartbeat period against the stub's GCS failsafe, link loss. Over real
sockets: a round trip over UDP and TCP, and the stub as a subprocess through its command line
over a lossy UDP link (e2e)."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest
from helpers.link_peer import in_virtual_time, in_wall_time
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.link import (
    DEFAULT_RATES_HZ,
    FENCE,
    MavlinkConnection,
    MissionItem,
    OffboardStreamer,
    Telemetry,
    VelocityNed,
    arm,
    download_mission,
    fence_polygon,
    land,
    mission_differences,
    request_intervals,
    set_mode,
    start_mission,
    takeoff,
    upload_mission,
)
from gcs_planner.link.clock import VehicleClock
from gcs_planner.link.connection import LOOP_STALL_S
from gcs_planner.link.transport import MemoryTransport, Transport
from sitl_stub import FaultSettings, Sitl, SitlConfig
from sitl_stub.flavors import FLAVORS

pytestmark = pytest.mark.timeout(60)
SPEEDUP = 10.0
NO_FAULTS = FaultSettings()
# Over real sockets, simulated time follows the wall clock: a stall of this process (a loaded
# machine) looks like silence to the in-process stub, so its GCS-loss failsafe is off there.
NO_GCS_FAILSAFE = {"px4": {"NAV_DLL_ACT": 0.0}, "ardupilot": {"FS_GCS_ENABLE": 0.0}}


@asynccontextmanager
async def stub_link(
    flavor: str,
    faults: FaultSettings = NO_FAULTS,
    speedup: float = SPEEDUP,
    seed: int = 3,
    wait_home: bool = True,
    **conn_options: float,
) -> AsyncIterator[tuple[Sitl, MavlinkConnection, Telemetry]]:
    """A stub of `flavor` joined to our connection in memory (run it on virtual time): its
    heartbeat seen, telemetry requested, home known unless not `wait_home` (the stub sends it
    once its estimator is ready, after the flavor's delay)."""
    sitl = Sitl(SitlConfig(urls=(), flavor=flavor, speedup=speedup, faults=faults, seed=seed))
    transport = MemoryTransport(name="stub")
    transport.to_peer = sitl.attach_memory_link(transport.feed)
    conn = MavlinkConnection(transport=transport, clock=VehicleClock(speedup), **conn_options)
    async with sitl, conn:
        await conn.wait_heartbeat(5)
        async with telemetry_requested(conn, faults.active, wait_home) as telemetry:
            yield sitl, conn, telemetry


@asynccontextmanager
async def telemetry_requested(
    conn: MavlinkConnection, lossy: bool, wait_home: bool = True
) -> AsyncIterator[Telemetry]:
    with Telemetry(conn) as telemetry:
        refused = await request_intervals(conn)
        assert refused == {} or lossy  # a lossy link may lose every ack of one
        if wait_home and telemetry.home is None:
            await telemetry.next("home", timeout=30)
        yield telemetry


def record_sent(transport: Transport, message: str) -> list[tuple[float, mavlink.MAVLink_message]]:
    """(loop time, message) of each `message` we send, as it reaches the stub in memory."""
    assert isinstance(transport, MemoryTransport)
    parser = mavlink.MAVLink(None)
    sent: list[tuple[float, mavlink.MAVLink_message]] = []
    to_stub = transport.to_peer

    def forward(frame: bytes) -> None:
        now = asyncio.get_running_loop().time()
        for msg in parser.parse_buffer(frame) or []:
            if msg.get_type() == message:
                sent.append((now, msg))
        to_stub(frame)

    transport.to_peer = forward
    return sent


def gaps(sent: list[tuple[float, mavlink.MAVLink_message]]) -> list[float]:
    return [b[0] - a[0] for a, b in zip(sent, sent[1:], strict=False)]


def mission_for(flavor: str, lat: float, lon: float) -> list[MissionItem]:
    items = []
    if flavor == "ardupilot":
        items.append(MissionItem.at(0, mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0))  # home slot
    items.append(MissionItem.at(len(items), mavlink.MAV_CMD_NAV_TAKEOFF, lat, lon, 10.0))
    items.append(
        MissionItem(
            len(items),
            mavlink.MAV_FRAME_MISSION,
            mavlink.MAV_CMD_DO_CHANGE_SPEED,
            param1=1,
            param2=6.0,
            param3=-1,
        )
    )
    for k in range(1, 4):
        items.append(
            MissionItem.at(
                len(items),
                mavlink.MAV_CMD_NAV_WAYPOINT,
                lat + 1e-4 * k,
                lon - 5e-5 * k,
                10.0 + k,
                params=(0, 1.0),
            )
        )
    items.append(
        MissionItem.at(len(items), mavlink.MAV_CMD_NAV_LAND, lat + 3e-4, lon - 1.5e-4, 0.0)
    )
    return items


def fence_around(lat: float, lon: float) -> list[MissionItem]:
    d = 1e-3
    return fence_polygon(
        [(lat - d, lon - d), (lat - d, lon + d), (lat + d, lon + d), (lat + d, lon - d)]
    )


async def round_trip(conn: MavlinkConnection, telemetry: Telemetry) -> None:
    """Upload a mission and a fence, read both back, and the mission again."""
    home = telemetry.home
    items = mission_for(conn.flavor, home.lat_deg, home.lon_deg)
    await upload_mission(conn, items)
    assert mission_differences(items, await download_mission(conn), conn.flavor) == []
    fence = fence_around(home.lat_deg, home.lon_deg)
    await upload_mission(conn, fence, mission_type=FENCE)
    back_fence = await download_mission(conn, mission_type=FENCE)
    assert mission_differences(fence, back_fence, conn.flavor) == []
    assert mission_differences(items, await download_mission(conn), conn.flavor) == []


async def take_off(sitl: Sitl, conn: MavlinkConnection, telemetry: Telemetry, alt_m: float) -> None:
    if conn.flavor == "ardupilot":
        assert await set_mode(conn, "GUIDED") == "GUIDED"  # ArduPilot arms in GUIDED
    await arm(conn)  # retried while the estimator is not ready yet
    assert sitl.armed and telemetry.armed
    await takeoff(conn, alt_m, home_amsl_m=telemetry.home.alt_amsl_m)
    while (await telemetry.next("global_position", timeout=5)).relative_alt_m < alt_m - 0.5:
        pass


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_and_fence_round_trip(flavor: str) -> None:
    async def scenario() -> None:
        async with stub_link(flavor) as (sitl, conn, telemetry):
            assert conn.flavor == flavor
            loop = asyncio.get_running_loop()
            started = loop.time()
            await round_trip(conn, telemetry)
            assert loop.time() == started  # in memory, nothing lost: no step waited at all

    in_virtual_time(scenario())


@pytest.mark.parametrize("seed", [3, 4, 5])
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_upload_through_loss_duplication_and_reordering(flavor: str, seed: int) -> None:
    async def scenario() -> None:
        faults = FaultSettings(loss=0.2, duplicate=0.1, reorder=0.1)
        async with stub_link(flavor, faults=faults, seed=seed) as (sitl, conn, telemetry):
            home = telemetry.home
            items = mission_for(flavor, home.lat_deg, home.lon_deg)
            items_sent = record_sent(conn.transport, "MISSION_ITEM_INT")
            await upload_mission(conn, items)
            assert len(items_sent) > len(items)  # the faults did hit: some items went twice
            assert mission_differences(items, await download_mission(conn), conn.flavor) == []

    in_virtual_time(scenario())


def test_arming_is_retried_until_the_estimator_is_ready() -> None:
    async def scenario() -> None:
        async with stub_link("px4", wait_home=False) as (sitl, conn, telemetry):
            commands = record_sent(conn.transport, "COMMAND_LONG")
            await arm(conn)
            arming = [c for c in commands if c[1].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
            # Refused until the estimator is ready (5 s), tried every second of vehicle time.
            assert sitl.autopilot.core.estimator_delay_s == 5.0 and 4 <= len(arming) <= 6
            assert gaps(arming) == [pytest.approx(conn.clock.loop_s(1.0), abs=0.01)] * (
                len(arming) - 1
            )
            assert sitl.armed

    in_virtual_time(scenario())


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_arm_take_off_hold_and_land(flavor: str) -> None:
    async def scenario() -> None:
        async with stub_link(flavor) as (sitl, conn, telemetry):
            await take_off(sitl, conn, telemetry, 10.0)
            assert sitl.position_enu[2] > 9.0
            assert await set_mode(conn, "hold") == ("AUTO.LOITER" if flavor == "px4" else "BRAKE")
            assert sitl.mode == telemetry.mode
            await land(conn)
            while telemetry.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND or telemetry.armed:
                await telemetry.next(
                    "landed_state" if telemetry.armed is False else "armed", timeout=10
                )
            assert sitl.position_enu[2] < 0.5 and sitl.collisions == 0

    in_virtual_time(scenario())


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_offboard_velocity_moves_the_vehicle_north(flavor: str) -> None:
    async def scenario() -> None:
        speedup, rate_hz = 4.0, 20.0
        async with stub_link(flavor, speedup=speedup) as (sitl, conn, telemetry):
            await take_off(sitl, conn, telemetry, 5.0)
            setpoints = record_sent(conn.transport, "SET_POSITION_TARGET_LOCAL_NED")
            async with OffboardStreamer(
                conn, rate_hz=rate_hz, initial=VelocityNed(0, 0, 0, 0)
            ) as stream:
                await conn.clock.sleep(1.0)  # PX4 wants setpoints before the switch
                assert await set_mode(conn, "offboard") == (
                    "OFFBOARD" if flavor == "px4" else "GUIDED"
                )
                stream.update(VelocityNed(3.0, 0.0, 0.0, 0.0))
                while (await telemetry.next("local_position", timeout=5)).north_m_s < 2.5:
                    pass
                start_north = sitl.position_enu[1]
                await conn.clock.sleep(3.0)  # fly north for 3 s of vehicle time
                assert sitl.mode == telemetry.mode
                moved_m = sitl.position_enu[1] - start_north
            # PX4 flies by a velocity estimate that is off the true one (the stub as its SITL
            # measured: FLAVORS["px4"].velocity_estimate_error): moved by the true one, within
            # two standard deviations of it over the 3 s.
            error = FLAVORS[flavor].velocity_estimate_error
            slack = 0.0 if error is None else 2.0 * error[0][1] * 3.0
            assert 2.5 * 3.0 - slack <= moved_m <= 3.0 * 3.0 + 0.2 + slack
            assert len(setpoints) > 4.0 * rate_hz  # 4 s of vehicle time and more
            assert max(gaps(setpoints)) <= 1.0 / rate_hz / speedup + 1e-9  # never later
            assert sitl.autopilot.core.failsafe is None

    in_virtual_time(scenario())


def test_px4_mission_start_waits_for_the_new_mission_and_reports_items() -> None:
    async def scenario() -> None:
        async with stub_link("px4") as (sitl, conn, telemetry):
            home = telemetry.home
            items = mission_for("px4", home.lat_deg, home.lon_deg)
            await upload_mission(conn, items)
            starts = record_sent(conn.transport, "COMMAND_LONG")
            await start_mission(conn)  # denied until MISSION_CURRENT shows it: retried
            assert len(starts) >= 2 and max(gaps(starts)) >= conn.clock.loop_s(0.2)
            # PX4 reports the end in MISSION_CURRENT.mission_state.
            while not (
                telemetry.mission and telemetry.mission.state == mavlink.MISSION_STATE_COMPLETE
            ):
                await telemetry.next("mission", timeout=30)
            waypoints = [i.seq for i in items if i.command == mavlink.MAV_CMD_NAV_WAYPOINT]
            assert [seq for seq in telemetry.reached if seq in waypoints] == waypoints
            assert sitl.collisions == 0

    in_virtual_time(scenario())


@pytest.mark.parametrize("interval_s", [1.0, 6.0])
def test_our_heartbeat_period_is_vehicle_time(interval_s: float) -> None:
    """At speedup 10 our heartbeats are interval_s of vehicle time apart (a tenth of it in
    loop seconds), and the vehicle stays in GUIDED: its GCS-loss failsafe ships off, and a
    sped-up stub measures heartbeat gaps in wall time anyway."""

    async def scenario() -> None:
        async with stub_link("ardupilot", heartbeat_interval_s=interval_s) as (
            sitl,
            conn,
            telemetry,
        ):
            beats = record_sent(conn.transport, "HEARTBEAT")
            await take_off(sitl, conn, telemetry, 5.0)
            await conn.clock.sleep(20.0)
            assert gaps(beats) == pytest.approx([conn.clock.loop_s(interval_s)] * len(gaps(beats)))
            assert sitl.mode == "GUIDED"

    in_virtual_time(scenario())


def test_link_loss_the_heartbeat_timeout_after_the_stub_stops() -> None:
    async def scenario() -> None:
        async with stub_link("px4", heartbeat_timeout_s=3.0) as (sitl, conn, telemetry):
            loop = asyncio.get_running_loop()
            heard: list[float] = []
            conn.add_listener(lambda _msg: heard.append(loop.time()), "HEARTBEAT")
            await conn.clock.sleep(5.0)
            assert conn.link_alive.is_set() and len(heard) >= 4
            await sitl.stop()
            await conn.link_lost.wait()
            # Loop seconds: the timeout, then the reader's pass to drain what a stall left unread.
            assert loop.time() - heard[-1] == pytest.approx(3.0 + LOOP_STALL_S)
            assert not conn.link_alive.is_set()

    in_virtual_time(scenario())


# --- over real sockets, in wall time -----------------------------------------------------------


@pytest.mark.parametrize("transport, flavor", [("udp", "px4"), ("tcp", "ardupilot")])
def test_round_trip_over_real_sockets(transport: str, flavor: str) -> None:
    async def scenario() -> None:
        scheme = {"udp": "udpin", "tcp": "tcpin"}[transport]
        config = SitlConfig(
            urls=(f"{scheme}://127.0.0.1:0",),
            flavor=flavor,
            speedup=SPEEDUP,
            estimator_delay_s=1.0,
            params=NO_GCS_FAILSAFE[flavor],
        )
        async with Sitl(config) as sitl:
            ours = sitl.bound_urls[0].replace("udpin", "udpout").replace("tcpin", "tcpout")
            async with MavlinkConnection(ours, clock=VehicleClock(SPEEDUP)) as conn:
                await conn.wait_heartbeat(5)
                assert conn.flavor == flavor
                async with telemetry_requested(conn, lossy=False) as telemetry:
                    await round_trip(conn, telemetry)

    in_wall_time(scenario(), 40)


@pytest.mark.e2e
def test_stub_subprocess_over_lossy_udp() -> None:
    async def scenario() -> None:
        clock = VehicleClock(SPEEDUP)
        async with MavlinkConnection("udpin://127.0.0.1:0", clock=clock) as conn:
            port = conn.local_address[1]
            stub = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "sitl_stub",
                "--mavlink",
                f"udpout://127.0.0.1:{port}",
                "--flavor",
                "ardupilot",
                "--speedup",
                str(SPEEDUP),
                "--loss",
                "0.2",
                "--param",
                "FS_GCS_ENABLE=0",
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
            try:
                ready = await asyncio.wait_for(stub.stdout.readline(), 20)
                assert ready.startswith(b"sitl_stub ready:"), ready
                await conn.wait_heartbeat(10)
                assert conn.flavor == "ardupilot"
                refused = await request_intervals(conn)  # with 20 % loss an ack may never come
                if refused:
                    await request_intervals(
                        conn, {name: DEFAULT_RATES_HZ[name] for name in refused}
                    )
                with Telemetry(conn) as telemetry:
                    home = telemetry.home or await telemetry.next("home", timeout=5)
                    items = mission_for("ardupilot", home.lat_deg, home.lon_deg)
                    await upload_mission(conn, items)
                    assert (
                        mission_differences(items, await download_mission(conn), "ardupilot") == []
                    )
            finally:
                stub.terminate()
                await asyncio.wait_for(stub.wait(), 10)
            assert stub.returncode == 0

    in_wall_time(scenario(), 50)
