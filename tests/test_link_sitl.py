"""The link against the SITL stub (sitl_stub, an independent autopilot stand-in) on both flavors:
mission and fence upload + read back over UDP and TCP, with 20 % loss plus duplication and
reordering, arming and takeoff, mode changes, offboard velocity, link loss, and the stub as a
real subprocess through its command line."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from contextlib import asynccontextmanager

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_link_peer import in_wall_time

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
from sitl_stub import FaultSettings, Sitl, SitlConfig

pytestmark = pytest.mark.timeout(60)
# Simulated time follows the wall clock times SPEEDUP, so a stall of this process (a loaded
# machine) looks like silence to the in-process stub: keep it moderate, and switch off its
# GCS-loss failsafe where link loss is not what a test is about.
SPEEDUP = 10.0
NO_FAULTS = FaultSettings()
NO_GCS_FAILSAFE = {"px4": {"NAV_DLL_ACT": 0.0}, "ardupilot": {"FS_GCS_ENABLE": 0.0}}


@asynccontextmanager
async def flying_link(
    flavor: str,
    transport: str = "udp",
    faults: FaultSettings = NO_FAULTS,
    speedup: float = SPEEDUP,
):
    """A stub of `flavor` and our connection to it, heartbeat seen, telemetry requested."""
    scheme = {"udp": "udpin", "tcp": "tcpin"}[transport]
    config = SitlConfig(
        urls=(f"{scheme}://127.0.0.1:0",),
        flavor=flavor,
        speedup=speedup,
        faults=faults,
        estimator_delay_s=2.0,
        seed=3,
        params=NO_GCS_FAILSAFE[flavor],
    )
    async with Sitl(config) as sitl:
        ours = sitl.bound_urls[0].replace("udpin", "udpout").replace("tcpin", "tcpout")
        async with MavlinkConnection(ours, clock=VehicleClock(speedup)) as conn:
            await conn.wait_heartbeat(5)
            with Telemetry(conn) as telemetry:
                refused = await request_intervals(conn)
                assert refused == {} or faults.active  # a lossy link may lose every ack of one
                if telemetry.home is None:
                    await telemetry.next("home", timeout=5)
                yield sitl, conn, telemetry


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


@pytest.mark.parametrize("transport", ["udp", "tcp"])
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_and_fence_round_trip(flavor: str, transport: str) -> None:
    async def scenario() -> None:
        async with flying_link(flavor, transport) as (sitl, conn, telemetry):
            assert conn.flavor == flavor
            home = telemetry.home
            items = mission_for(flavor, home.lat_deg, home.lon_deg)
            await upload_mission(conn, items)
            back = await download_mission(conn)
            assert mission_differences(items, back, conn.flavor) == []
            fence = fence_polygon(
                [
                    (home.lat_deg - 1e-3, home.lon_deg - 1e-3),
                    (home.lat_deg - 1e-3, home.lon_deg + 1e-3),
                    (home.lat_deg + 1e-3, home.lon_deg + 1e-3),
                    (home.lat_deg + 1e-3, home.lon_deg - 1e-3),
                ]
            )
            await upload_mission(conn, fence, mission_type=FENCE)
            back_fence = await download_mission(conn, mission_type=FENCE)
            assert mission_differences(fence, back_fence, conn.flavor) == []
            assert mission_differences(items, await download_mission(conn), conn.flavor) == []

    in_wall_time(scenario(), 40)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_upload_through_loss_duplication_and_reordering(flavor: str) -> None:
    async def scenario() -> None:
        faults = FaultSettings(loss=0.2, duplicate=0.1, reorder=0.1)
        async with flying_link(flavor, faults=faults) as (sitl, conn, telemetry):
            home = telemetry.home
            items = mission_for(flavor, home.lat_deg, home.lon_deg)
            await upload_mission(conn, items)
            assert mission_differences(items, await download_mission(conn), conn.flavor) == []

    in_wall_time(scenario(), 50)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_arm_take_off_hold_and_land(flavor: str) -> None:
    async def scenario() -> None:
        async with flying_link(flavor) as (sitl, conn, telemetry):
            if flavor == "ardupilot":
                assert await set_mode(conn, "GUIDED") == "GUIDED"  # ArduPilot arms in GUIDED
            await arm(conn)  # retried while the estimator is not ready yet
            assert sitl.armed and telemetry.armed
            await takeoff(conn, 10.0, home_amsl_m=telemetry.home.alt_amsl_m)
            while (await telemetry.next("global_position", timeout=5)).relative_alt_m < 9.0:
                pass
            assert sitl.position_enu[2] > 8.5
            assert await set_mode(conn, "hold") == ("AUTO.LOITER" if flavor == "px4" else "LOITER")
            assert sitl.mode == telemetry.mode
            await land(conn)
            while telemetry.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND or telemetry.armed:
                await telemetry.next(
                    "landed_state" if telemetry.armed is False else "armed", timeout=10
                )
            assert sitl.position_enu[2] < 0.5 and sitl.collisions == 0

    in_wall_time(scenario(), 50)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_offboard_velocity_moves_the_vehicle_north(flavor: str) -> None:
    async def scenario() -> None:
        # PX4 fails safe 1.1 s of vehicle time after setpoints stop: at a high speedup a short
        # stall of this process would be enough, so this test runs slower.
        async with flying_link(flavor, speedup=4.0) as (sitl, conn, telemetry):
            if flavor == "ardupilot":
                await set_mode(conn, "GUIDED")
            await arm(conn)
            await takeoff(conn, 5.0, home_amsl_m=telemetry.home.alt_amsl_m)
            while (await telemetry.next("global_position", timeout=5)).relative_alt_m < 4.5:
                pass
            start_north = sitl.position_enu[1]
            async with OffboardStreamer(
                conn, rate_hz=20, initial=VelocityNed(0, 0, 0, 0)
            ) as stream:
                await conn.clock.sleep(1.0)  # PX4 wants setpoints before the switch
                assert await set_mode(conn, "offboard") == (
                    "OFFBOARD" if flavor == "px4" else "GUIDED"
                )
                stream.update(VelocityNed(3.0, 0.0, 0.0, 0.0))
                while (await telemetry.next("local_position", timeout=5)).north_m_s < 2.5:
                    pass
                await conn.clock.sleep(3.0)  # fly north for 3 s of vehicle time
                assert sitl.mode == telemetry.mode
            assert sitl.position_enu[1] - start_north > 6.0
            assert stream.sent > 40

    in_wall_time(scenario(), 50)


def test_px4_mission_start_waits_for_the_new_mission_and_reports_items() -> None:
    async def scenario() -> None:
        async with flying_link("px4") as (sitl, conn, telemetry):
            home = telemetry.home
            items = mission_for("px4", home.lat_deg, home.lon_deg)
            await upload_mission(conn, items)
            await start_mission(conn)  # denied until MISSION_CURRENT shows it: retried
            # PX4 reports the end in MISSION_CURRENT.mission_state.
            while not (
                telemetry.mission and telemetry.mission.state == mavlink.MISSION_STATE_COMPLETE
            ):
                await telemetry.next("mission", timeout=10)
            waypoints = [i.seq for i in items if i.command == mavlink.MAV_CMD_NAV_WAYPOINT]
            assert [seq for seq in telemetry.reached if seq in waypoints] == waypoints
            assert sitl.collisions == 0

    in_wall_time(scenario(), 50)


def test_link_loss_when_the_stub_stops() -> None:
    async def scenario() -> None:
        config = SitlConfig(urls=("udpin://127.0.0.1:0",), speedup=SPEEDUP)
        sitl = Sitl(config)
        await sitl.start()
        ours = sitl.bound_urls[0].replace("udpin", "udpout")
        clock = VehicleClock(SPEEDUP)
        async with MavlinkConnection(ours, clock=clock, heartbeat_timeout_s=0.5) as conn:
            await conn.wait_heartbeat(5)
            await sitl.stop()
            await asyncio.wait_for(conn.link_lost.wait(), 3)
            assert not conn.link_alive.is_set()

    in_wall_time(scenario(), 20)


def test_stub_subprocess_over_lossy_udp() -> None:
    async def scenario() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0", clock=VehicleClock(SPEEDUP)) as conn:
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
