"""The SITL stub against a raw ground station in memory, on virtual time: deterministic timing
(failsafes, retries, auto-disarm) whatever the machine's load, and what the stub answers as
the real PX4 and ArduPilot SITL answered (see DESIGN.md, "Measured on the real autopilots").

Loop time stands for wall time: a sped-up stub counts simulated time as loop time x speedup,
and measures ground stations' heartbeat gaps in loop (wall) time.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs_planner.link.clock import run_virtual
from sitl_stub import Sitl, SitlConfig

pytestmark = pytest.mark.timeout(60)
NAN = float("nan")
HOME = (-0.3142, -78.4437, 2500.0)


class MemoryGcs:
    """A ground station joined to a stub in memory: records what it receives with the loop
    time, sends what it is told, and heartbeats every `heartbeat_s` loop seconds (None: not).
    Frames are decoded, in order, when `received` is read: a long hover nobody watches costs
    no decoding of its telemetry."""

    def __init__(self, sitl: Sitl, heartbeat_s: float | None) -> None:
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self._received: list[tuple[float, Any]] = []
        self._frames: list[tuple[float, bytes]] = []
        self._to_stub = sitl.attach_memory_link(self._from_stub)
        self.heartbeat_s = heartbeat_s
        self._beat: asyncio.Task | None = None

    def _from_stub(self, frame: bytes) -> None:
        self._frames.append((asyncio.get_running_loop().time(), bytes(frame)))

    @property
    def received(self) -> list[tuple[float, Any]]:
        """(loop time of arrival, message), every message received so far."""
        frames, self._frames = self._frames, []
        for now, frame in frames:
            for msg in self.parser.parse_buffer(frame) or []:
                self._received.append((now, msg))
        return self._received

    def send(self, msg: Any) -> None:
        self._to_stub(msg.pack(self.mav))

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    async def _beats(self) -> None:
        while self.heartbeat_s is not None:
            self.heartbeat()
            await asyncio.sleep(self.heartbeat_s)

    def start(self) -> None:
        self.heartbeat()
        self._beat = asyncio.create_task(self._beats())

    def of(self, kind: str, since: float = -math.inf) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.received if m.get_type() == kind and t >= since]

    async def wait(self, kind: str, cond: Callable[[Any], bool] = lambda m: True,
                   timeout: float = 30.0) -> Any:
        start = len(self.received)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline:
            for _, msg in self.received[start:]:
                if msg.get_type() == kind and cond(msg):
                    return msg
            start = len(self.received)
            await asyncio.sleep(0.01)
        raise AssertionError(f"no {kind} within {timeout} loop seconds")

    async def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
        return (await self.wait("COMMAND_ACK", lambda a: a.command == command)).result

    async def set_mode(self, base_main_sub: tuple[float, ...]) -> int:
        return await self.command(M.MAV_CMD_DO_SET_MODE, *base_main_sub)


PX4_LOITER = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
AP_GUIDED = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)


@asynccontextmanager
async def stub_and_gcs(flavor: str, speedup: float = 10.0, heartbeat_s: float | None = 1.0,
                       **config: Any) -> AsyncIterator[tuple[Sitl, MemoryGcs]]:
    config.setdefault("estimator_delay_s", 0.5)
    sitl = Sitl(SitlConfig(urls=(), flavor=flavor, speedup=speedup, home=HOME, **config))
    gcs = MemoryGcs(sitl, heartbeat_s)
    async with sitl:
        gcs.start()
        await gcs.wait("HEARTBEAT")
        try:
            yield sitl, gcs
        finally:
            gcs.heartbeat_s = None


async def airborne(sitl: Sitl, gcs: MemoryGcs, altitude_m: float = 10.0) -> None:
    """Armed and hovering at altitude_m above home."""
    await asyncio.sleep(1.0 / sitl.config.speedup)  # the estimator gets ready
    if sitl.settings.flavor == "px4":
        assert await gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert await gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN,
                                 HOME[2] + altitude_m) == 0
    else:
        assert await gcs.set_mode(AP_GUIDED) == 0
        assert await gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert await gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m) == 0
    while sitl.position_enu[2] < altitude_m - 0.5:
        await asyncio.sleep(0.05)


def texts(gcs: MemoryGcs) -> list[str]:
    return [m.text for _, m in gcs.of("STATUSTEXT")]


# -- GCS-loss failsafe ------------------------------------------------------------------------
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_gcs_loss_failsafe_is_off_as_the_autopilots_ship(flavor: str) -> None:
    async def scenario() -> None:
        async with stub_and_gcs(flavor) as (sitl, gcs):
            await airborne(sitl, gcs)
            gcs.heartbeat_s = None  # the ground station goes quiet for 100 s of wall time
            await asyncio.sleep(100.0)
            assert sitl.mode in ("AUTO.LOITER", "GUIDED") and sitl.armed
            assert not [t for t in sitl.autopilot.statustexts if "GCS" in t.text]

    run_virtual(scenario())


@pytest.mark.parametrize("flavor, param, timeout_s, mode", [
    ("px4", "NAV_DLL_ACT", 10.0, "AUTO.RTL"), ("ardupilot", "FS_GCS_ENABLE", 5.0, "RTL")])
def test_gcs_loss_counts_heartbeat_gaps_in_wall_time_when_sped_up(
        flavor: str, param: str, timeout_s: float, mode: str) -> None:
    """At speedup 10, a ground station beating at 1 Hz of wall time (MAVSDK) is 10 simulated
    seconds apart: still connected. Silence for the timeout of wall time: the failsafe, said."""

    async def scenario() -> None:
        async with stub_and_gcs(flavor, heartbeat_s=1.0, params={param: 1.0 if flavor ==
                                                                 "ardupilot" else 2.0}) \
                as (sitl, gcs):
            await airborne(sitl, gcs)
            await asyncio.sleep(30.0)  # 300 simulated seconds of 1 Hz wall-time heartbeats
            assert sitl.mode != mode
            gcs.heartbeat_s = None
            loop = asyncio.get_running_loop()
            quiet_since = loop.time()
            while sitl.mode != mode:
                await asyncio.sleep(0.01)
            assert loop.time() - quiet_since == pytest.approx(timeout_s, abs=1.05)
            lost = [t for t in sitl.autopilot.statustexts if "GCS connection lost" in t.text]
            assert len(lost) == 1 and lost[0].severity == M.MAV_SEVERITY_CRITICAL

    run_virtual(scenario())


def test_px4_statustext_reaches_a_ground_station_beating_in_wall_time() -> None:
    """PX4 sends STATUSTEXT only to links with a GCS heartbeat in the last 2.5 s: at speedup 10
    a 1 Hz wall-time heartbeat (MAVSDK) is well within it, a silent link gets none."""

    async def scenario() -> None:
        async with stub_and_gcs("px4", heartbeat_s=1.0) as (sitl, gcs):
            await airborne(sitl, gcs)
            for k in range(20):
                sitl.autopilot.statustext(M.MAV_SEVERITY_INFO, f"note {k}")
                await asyncio.sleep(0.37)
            assert [t for t in texts(gcs) if t.startswith("note")] == \
                [f"note {k}" for k in range(20)]
            gcs.heartbeat_s = None
            await asyncio.sleep(3.0)
            sitl.autopilot.statustext(M.MAV_SEVERITY_INFO, "unheard")
            await asyncio.sleep(0.1)
            assert "unheard" not in texts(gcs)

    run_virtual(scenario())


@pytest.mark.parametrize("mode, descends", [(5, True), (17, False)], ids=["LOITER", "BRAKE"])
def test_ardupilot_with_no_rc_descends_in_loiter_and_holds_in_brake(mode: int,
                                                                    descends: bool) -> None:
    """LOITER flies the pilot's sticks, and with no RC the throttle reads low: the real Copter
    SITL descended at 2.5 m/s and landed (2026-12-24). BRAKE holds with no pilot input."""

    async def scenario() -> None:
        async with stub_and_gcs("ardupilot") as (sitl, gcs):
            await airborne(sitl, gcs, 20.0)
            assert await gcs.set_mode((M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)) == 0
            await asyncio.sleep(2.0 / sitl.config.speedup)  # within its vertical acceleration
            t0, z0 = sitl.sim_time_s, sitl.position_enu[2]
            await asyncio.sleep(3.0 / sitl.config.speedup)
            dz = sitl.position_enu[2] - z0
            rate = -dz / (sitl.sim_time_s - t0)
            if descends:
                assert rate > 1.4, rate  # at the descent limit the stub's vehicle allows
                while not sitl.autopilot.state.on_ground:
                    await asyncio.sleep(0.1)
            else:
                assert abs(dz) < 0.3, dz

    run_virtual(scenario())


# -- PX4 on the ground ------------------------------------------------------------------------
def test_px4_disarms_11_s_after_arming_without_take_off() -> None:
    """COM_DISARM_PRFLT 10 s plus its land detector's second (real PX4 SITL: 11.0 s)."""

    async def scenario() -> None:
        async with stub_and_gcs("px4", speedup=1.0, wind=(2.2, 63.0, 1.0), gust_m_s=2.0) \
                as (sitl, gcs):
            await asyncio.sleep(1.0)
            assert await gcs.set_mode(PX4_LOITER) == 0
            assert await gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            armed = sitl.sim_time_s
            while sitl.armed:
                await asyncio.sleep(0.01)
            assert sitl.sim_time_s - armed == pytest.approx(11.0, abs=0.05)
            await asyncio.sleep(0.1)
            assert "Disarmed by auto preflight disarming" in texts(gcs)

    run_virtual(scenario())


def test_px4_takeoff_while_disarmed_enters_takeoff_mode_without_arming() -> None:
    """As the real PX4 SITL answers: ACCEPTED, AUTO.TAKEOFF, still disarmed."""

    async def scenario() -> None:
        async with stub_and_gcs("px4") as (sitl, gcs):
            await asyncio.sleep(0.2)
            assert await gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN,
                                     HOME[2] + 10.0) == M.MAV_RESULT_ACCEPTED
            await asyncio.sleep(0.2)
            assert sitl.mode == "AUTO.TAKEOFF" and not sitl.armed
            assert sitl.position_enu[2] == 0.0

    run_virtual(scenario())


# -- mission protocol -------------------------------------------------------------------------
def _latlon(north_m: float) -> tuple[int, int]:
    return int(round((HOME[0] + north_m / 111_319.5) * 1e7)), int(round(HOME[1] * 1e7))


async def upload(gcs: MemoryGcs, items: list[tuple], mission_type: int = 0) -> int:
    """Answer the stub's requests until its MISSION_ACK; returns the result."""
    since = asyncio.get_running_loop().time()
    gcs.send(gcs.mav.mission_count_encode(1, 1, len(items), mission_type))
    answered = 0
    while True:
        await asyncio.sleep(0.005)
        acks = gcs.of("MISSION_ACK", since)
        if acks:
            return acks[-1][1].type
        requests = gcs.of("MISSION_REQUEST", since) + gcs.of("MISSION_REQUEST_INT", since)
        for _, req in requests[answered:]:
            frame, command, p1, p2, p3, p4, x, y, z = items[req.seq]
            gcs.send(gcs.mav.mission_item_int_encode(1, 1, req.seq, frame, command, 0, 1, p1, p2,
                                                     p3, p4, x, y, z, mission_type))
        answered = len(requests)


async def download(gcs: MemoryGcs, mission_type: int = 0) -> list[Any]:
    gcs.send(gcs.mav.mission_request_list_encode(1, 1, mission_type))
    count = (await gcs.wait("MISSION_COUNT")).count
    items = []
    for seq in range(count):
        gcs.send(gcs.mav.mission_request_int_encode(1, 1, seq, mission_type))
        items.append(await gcs.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s))
    return items


def test_ardupilot_reads_a_mission_back_as_its_sitl_does() -> None:
    """Env2's kinds of items, as the real ArduPilot Copter SITL (4.7-dev) read them back right
    after boot: home at seq 0 (all 0 before home is set), frame 6 -> 3, DO_CHANGE_SPEED's frame
    2 -> 0, NAV_WAYPOINT keeps only its hold time (whole seconds), NAV_TAKEOFF's NaN yaw 0,
    NAV_LAND's NaN yaw 1.0, altitudes cut to whole centimetres, params in float32."""
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    up = [(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, *_latlon(0), 584.0),
          (rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, *_latlon(0), 12.3456),
          (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 4.321, -1.0, 0, 0, 0, 0.0),
          (rel, M.MAV_CMD_NAV_WAYPOINT, 0, 1.0, 0, NAN, *_latlon(20), 12.3456),
          (rel, M.MAV_CMD_NAV_WAYPOINT, 1.5, 2.5, 0, 45.0, *_latlon(30), -0.0049),
          (rel, M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, *_latlon(30), 0.0)]

    async def scenario() -> None:
        async with stub_and_gcs("ardupilot", estimator_delay_s=60.0) as (sitl, gcs):
            assert await upload(gcs, up) == M.MAV_MISSION_ACCEPTED
            back = [(m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
                    for m in await download(gcs)]
            def f32(v: float) -> float:
                return float(np.float32(v))

            assert back == [
                (0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0.0),
                (3, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, *_latlon(0), f32(12.34)),
                (0, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, f32(4.321), -1.0, 0, 0, 0, 0.0),
                (3, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, *_latlon(20), f32(12.34)),
                (3, M.MAV_CMD_NAV_WAYPOINT, 1.0, 0, 0, 0, *_latlon(30), 0.0),
                (3, M.MAV_CMD_NAV_LAND, 0, 0, 0, 1.0, *_latlon(30), 0.0)]

    run_virtual(scenario())


def test_fence_and_rally_lists_and_vehicle_side_retries() -> None:
    """Fence and rally lists beside the mission; a GCS that never answers gets 1 request and
    5 retries 1.5 simulated seconds apart, then OPERATION_CANCELLED."""
    fence = [(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, 0, 0, 0,
              *_latlon(n), 0.0) for n in (-50, 50, 50, -50)]
    rally = [(M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0,
              *_latlon(10), 20.0)]
    mission = [(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0,
                *_latlon(k * 10), 10.0) for k in range(3)]

    async def scenario() -> None:
        async with stub_and_gcs("px4", speedup=20.0) as (sitl, gcs):
            assert await upload(gcs, mission) == M.MAV_MISSION_ACCEPTED
            assert await upload(gcs, fence, M.MAV_MISSION_TYPE_FENCE) == 0
            assert await upload(gcs, rally, M.MAV_MISSION_TYPE_RALLY) == 0
            bad = fence[:1] + [(0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0.0)]
            assert await upload(gcs, bad, M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_UNSUPPORTED
            back = await download(gcs, M.MAV_MISSION_TYPE_FENCE)
            assert [(b.command, b.x, b.y) for b in back] == [(f[1], f[6], f[7]) for f in fence]
            assert len(await download(gcs, M.MAV_MISSION_TYPE_RALLY)) == 1
            assert len(await download(gcs)) == len(mission)
            gcs.send(gcs.mav.mission_clear_all_encode(1, 1, M.MAV_MISSION_TYPE_FENCE))
            assert (await gcs.wait("MISSION_ACK", lambda m: m.mission_type == 1)).type == 0
            assert await download(gcs, M.MAV_MISSION_TYPE_FENCE) == []
            since = asyncio.get_running_loop().time()
            gcs.send(gcs.mav.mission_count_encode(1, 1, 3, 0))
            ack = await gcs.wait("MISSION_ACK", timeout=5)
            assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
            requests = gcs.of("MISSION_REQUEST", since)
            assert {m.seq for _, m in requests} == {0} and len(requests) == 6
            gaps = [(b - a) * 20.0
                    for (a, _), (b, _) in zip(requests[:-1], requests[1:], strict=True)]
            assert gaps == pytest.approx([1.5] * 5, abs=0.03)  # simulated seconds
            assert len(await download(gcs)) == len(mission)  # still the old mission

    run_virtual(scenario())


# -- geofence ---------------------------------------------------------------------------------
def _fence_square(half_m: float) -> list[tuple]:
    dlat, dlon = half_m / 111_319.5, half_m / (111_319.5 * math.cos(math.radians(HOME[0])))
    corners = [(-dlat, -dlon), (-dlat, dlon), (dlat, dlon), (dlat, -dlon)]
    return [(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, 0, 0, 0,
             int(round((HOME[0] + a) * 1e7)), int(round((HOME[1] + b) * 1e7)), 0.0)
            for a, b in corners]


async def fly_east(sitl: Sitl, gcs: MemoryGcs, speed_m_s: float, seconds: float) -> None:
    """Offboard (PX4) / GUIDED (ArduPilot) velocity east, streamed at 20 Hz of vehicle time."""
    mask = 0b110111000111  # velocity only
    period = 0.05 / sitl.config.speedup
    for _ in range(10):
        gcs.send(gcs.mav.set_position_target_local_ned_encode(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, speed_m_s, 0, 0, 0, 0, 0, 0))
        await asyncio.sleep(period)
    if sitl.settings.flavor == "px4":
        assert await gcs.set_mode((M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)) == 0
    for _ in range(int(seconds / 0.05)):
        if sitl.mode not in ("OFFBOARD", "GUIDED"):
            return
        gcs.send(gcs.mav.set_position_target_local_ned_encode(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, speed_m_s, 0, 0, 0, 0, 0, 0))
        await asyncio.sleep(period)


@pytest.mark.parametrize("flavor, params, mode, breached_at_m", [
    ("px4", {}, "AUTO.LOITER", 30.0),
    ("px4", {"GF_PREDICT": 1.0}, "AUTO.LOITER", None),  # where its braking distance would
    ("ardupilot", {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 5.0}, "RTL", 30.0)])
def test_the_fence_is_enforced_as_the_flavor_does(
        flavor: str, params: dict[str, float], mode: str, breached_at_m: float | None) -> None:
    """A 60 m square fence: flying east at 5 m/s, PX4 holds (GF_ACTION 2) where it leaves
    the fence (or where its braking distance would, with GF_PREDICT), ArduPilot returns
    (FENCE_ACTION 1) once enabled; both say so."""

    async def scenario() -> None:
        async with stub_and_gcs(flavor, params=params) as (sitl, gcs):
            trail: list[tuple[float, float, float]] = []
            sitl.autopilot.step_listeners.append(lambda ap: trail.append(
                (ap.t, float(ap.state.position_enu[0]), float(ap.state.velocity_enu[0]))))
            assert await upload(gcs, _fence_square(30.0), M.MAV_MISSION_TYPE_FENCE) == 0
            await airborne(sitl, gcs)
            assert not sitl.autopilot.core.fence_breached
            await fly_east(sitl, gcs, 5.0, 20.0)
            assert sitl.mode == mode
            said = [t for t in sitl.autopilot.statustexts
                    if "fence" in t.text.lower() and t.severity == M.MAV_SEVERITY_CRITICAL]
            assert said, [t.text for t in sitl.autopilot.statustexts]
            x_then, v_then = next((x, v) for t, x, v in trail if t >= said[0].t - 1e-9)
            # GF_PREDICT: where stopping at MPC_ACC_HOR (3 m/s^2) from the speed it had (PX4
            # reaches about 86 % of a 5 m/s setpoint, as the real one) would leave the fence.
            expected = 30.0 - v_then ** 2 / (2 * 3.0) if breached_at_m is None else breached_at_m
            assert x_then == pytest.approx(expected, abs=0.3)
            assert breached_at_m is not None or 3.5 < v_then < 5.0

    run_virtual(scenario())


def test_no_fence_no_breach_in_sys_status() -> None:
    """ArduPilot reports its fence present and healthy (MAVProxy says "fence breach" when the
    health bit is clear), enabled only with FENCE_ENABLE; PX4's SITL reports no fence bit."""

    async def scenario() -> None:
        for flavor, present, enabled in (("ardupilot", True, False), ("px4", False, False)):
            async with stub_and_gcs(flavor) as (sitl, gcs):
                gcs.send(gcs.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                     M.MAVLINK_MSG_ID_SYS_STATUS, 2e5, 0, 0,
                                                     0, 0, 0))
                status = await gcs.wait("SYS_STATUS")
                bit = M.MAV_SYS_STATUS_GEOFENCE
                assert bool(status.onboard_control_sensors_present & bit) is present
                assert bool(status.onboard_control_sensors_enabled & bit) is enabled
                assert bool(status.onboard_control_sensors_health & bit) is present

    run_virtual(scenario())
