"""MavlinkConnection against the pymavlink-built peer. In memory on virtual time: target and
flavor from the first HEARTBEAT, our heartbeat period in vehicle time, link loss and recovery
timed to the heartbeat timeout, fan-out to several consumers, MAVLink 2 signing. Over real
sockets: what the transport says when nothing answers, garbage and bad CRCs in UDP datagrams and
a TCP stream, a TCP vehicle that restarts."""

from __future__ import annotations

import asyncio
import os
import random
import time

import pytest
from helpers.link_peer import FakeVehicle, connected, in_virtual_time, in_wall_time
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.errors import LinkError
from gcs_planner.link import ARDUPILOT, PX4, MavlinkConnection, command_long
from gcs_planner.link.clock import VehicleClock
from gcs_planner.link.connection import LOOP_STALL_S
from gcs_planner.link.transport import MemoryTransport

pytestmark = pytest.mark.timeout(30)


@pytest.mark.parametrize("flavor, expected", [("px4", PX4), ("ardupilot", ARDUPILOT)])
def test_first_autopilot_heartbeat_sets_target_and_flavor(flavor: str, expected: str) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(flavor, wait=False)
        async with conn, vehicle:
            beat = await conn.wait_heartbeat(5)
            assert beat.autopilot in (
                mavlink.MAV_AUTOPILOT_PX4,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            )
            assert (conn.target_system, conn.target_component) == (1, 1)
            assert conn.flavor == expected
            assert conn.link_alive.is_set() and not conn.link_lost.is_set()

    in_virtual_time(scenario())


def test_other_gcs_heartbeats_are_not_taken_for_the_vehicle() -> None:
    async def scenario() -> None:
        transport = MemoryTransport(name="shared")
        async with MavlinkConnection(transport=transport) as conn:
            other_gcs = FakeVehicle(system_id=254, heartbeat_period_s=1.0)
            other_gcs.heartbeat = lambda: mavlink.MAVLink_heartbeat_message(  # type: ignore[method-assign]
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
            )
            async with other_gcs:
                other_gcs.attach(transport)
                with pytest.raises(LinkError, match="no heartbeat from memory://shared within 5 s"):
                    await conn.wait_heartbeat(5)
                assert sum(m.get_type() == "HEARTBEAT" for m in other_gcs.received) >= 5
                assert conn.target_system is None and conn.flavor is None

    in_virtual_time(scenario())


def test_no_heartbeat_names_the_url_and_what_the_transport_saw() -> None:
    async def scenario() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0") as conn:
            with pytest.raises(LinkError) as info:
                await conn.wait_heartbeat(0.3)
            port = conn.local_address[1]
            assert str(info.value) == (
                f"no heartbeat from udpin://127.0.0.1:0 within 0.3 s "
                f"(listening on 127.0.0.1:{port}, nothing received)"
            )

    in_wall_time(scenario())


def test_tcpout_to_nobody_says_why() -> None:
    async def scenario() -> None:
        probe = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
        port = probe.sockets[0].getsockname()[1]
        probe.close()
        await probe.wait_closed()
        async with MavlinkConnection(f"tcpout://127.0.0.1:{port}") as conn:
            with pytest.raises(LinkError, match="refused"):
                await conn.wait_heartbeat(0.5)
        # Refused all along: said after REFUSED_FOR_S, not at the end of a long timeout.
        loop = asyncio.get_running_loop()
        async with MavlinkConnection(f"tcpout://127.0.0.1:{port}") as conn:
            started = loop.time()
            with pytest.raises(LinkError, match="nothing listens there"):
                await conn.wait_heartbeat(60.0)
            assert loop.time() - started < 30.0

    in_wall_time(scenario())


@pytest.mark.parametrize("speedup, interval_s, apart_s", [(1, 1.0, 1.0), (4, 1.0, 0.25)])
def test_gcs_heartbeat_identifies_as_gcs_at_its_period_of_vehicle_time(
    speedup: float, interval_s: float, apart_s: float
) -> None:
    async def scenario() -> tuple[list, list[float]]:
        conn, vehicle = await connected(speedup=speedup, heartbeat_interval_s=interval_s)
        async with conn, vehicle:
            await asyncio.sleep(10.5 * apart_s)
            beats = [
                (m, t)
                for m, t in zip(vehicle.received, vehicle.arrival_times, strict=True)
                if m.get_type() == "HEARTBEAT"
            ]
            return [m for m, _ in beats], [t for _, t in beats]

    beats, times = in_virtual_time(scenario())
    assert len(beats) == 11
    assert [b - a for a, b in zip(times, times[1:], strict=False)] == [pytest.approx(apart_s)] * 10
    assert all(
        b.type == mavlink.MAV_TYPE_GCS
        and b.autopilot == mavlink.MAV_AUTOPILOT_INVALID
        and b.get_srcSystem() == 255
        and b.get_srcComponent() == 190
        for b in beats
    )


@pytest.mark.parametrize("speedup", [1.0, 10.0])
def test_link_loss_is_declared_the_timeout_after_the_last_heartbeat(speedup: float) -> None:
    async def scenario() -> None:
        # heartbeat_timeout_s is loop seconds, whatever the vehicle's speedup.
        conn, vehicle = await connected(speedup=speedup, heartbeat_timeout_s=3.0)
        loop = asyncio.get_running_loop()
        heard: list[float] = []
        conn.add_listener(lambda _msg: heard.append(loop.time()), "HEARTBEAT")
        async with conn, vehicle:
            await asyncio.sleep(5.0)
            assert not conn.link_lost.is_set()
            vehicle.heartbeats = False
            await conn.link_lost.wait()
            # The timeout, then a short pass for the reader to drain what a stall left unread.
            assert loop.time() - heard[-1] == pytest.approx(3.0 + LOOP_STALL_S)
            assert not conn.link_alive.is_set()
            vehicle.heartbeats = True
            await conn.link_alive.wait()
            assert loop.time() == heard[-1]  # at the first heartbeat back
            assert not conn.link_lost.is_set()

    in_virtual_time(scenario())


def test_our_own_stalled_loop_is_not_a_lost_link() -> None:
    """A first JIT compile blocked the loop for longer than the link timeout at speedup 10
    (0.3 s): the vehicle's heartbeats waited unread in the socket, and `make fly` on a fresh
    clone ended with "link lost". Our silence is not the link's."""
    async def scenario() -> None:
        vehicle = FakeVehicle(heartbeat_period_s=0.1)
        conn = await MavlinkConnection("udpin://127.0.0.1:0", clock=VehicleClock(10.0),
                                       heartbeat_timeout_s=0.3).open()
        await vehicle.connect_udp(conn.local_address[1])
        async with conn, vehicle:
            await conn.wait_heartbeat(5)
            declared = asyncio.ensure_future(conn.link_lost.wait())  # ever, even if regained
            await asyncio.sleep(0.5)
            time.sleep(0.6)  # the loop blocked, as by a compile
            await asyncio.sleep(0.5)
            assert not declared.done() and conn.link_alive.is_set()
            vehicle.heartbeats = False  # a real silence is still seen
            await asyncio.wait_for(declared, 1.0)

    in_wall_time(scenario())


def test_time_boot_ms_counts_loop_time_since_open() -> None:
    async def scenario() -> None:
        await asyncio.sleep(7.0)  # the loop's clock is not ours
        conn, vehicle = await connected(speedup=4.0)
        async with conn, vehicle:
            assert conn.time_boot_ms() == 0
            await asyncio.sleep(2.5)
            assert conn.time_boot_ms() == 2500

    in_virtual_time(scenario())


def _garbage(rng: random.Random, n: int) -> bytes:
    # Random bytes rich in start markers, plus frames with a broken CRC.
    return bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(n))


@pytest.mark.parametrize("url_kind", ["udp", "tcp"])
def test_garbage_and_bad_crcs_do_not_lose_valid_messages(url_kind: str) -> None:
    async def scenario() -> tuple[list[int], dict]:
        vehicle = FakeVehicle()
        if url_kind == "udp":
            conn = await MavlinkConnection("udpin://127.0.0.1:0").open()
            await vehicle.connect_udp(conn.local_address[1])
        else:
            port = await vehicle.listen_tcp()
            conn = await MavlinkConnection(f"tcpout://127.0.0.1:{port}").open()
        async with conn, vehicle:
            await conn.wait_heartbeat(5)
            rng = random.Random(7)
            seen: list[int] = []
            with conn.subscribe("ATTITUDE") as sub:
                for i in range(50):
                    good = mavlink.MAVLink_attitude_message(i, 0, 0, 0.01 * i, 0, 0, 0).pack(
                        vehicle.mav
                    )
                    broken = bytearray(good)
                    broken[-1] ^= 0xFF
                    vehicle.write(_garbage(rng, rng.randrange(1, 60)) + bytes(broken) + good)
                while len(seen) < 50:
                    msg = await sub.get(3)
                    assert msg is not None, f"only {len(seen)} of 50 arrived"
                    seen.append(msg.time_boot_ms)
            return seen, conn.stats

    seen, stats = in_wall_time(scenario())
    assert seen == list(range(50))
    assert stats["skipped_bytes"] > 50 * 20


def test_every_consumer_sees_every_message() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle:
            heard: list[int] = []
            remove = conn.add_listener(lambda m: heard.append(m.seq), "MISSION_ITEM_REACHED")
            with conn.subscribe("MISSION_ITEM_REACHED") as a, conn.subscribe() as everything:
                waiter = asyncio.create_task(
                    conn.recv("MISSION_ITEM_REACHED", lambda m: m.seq == 2)
                )
                await asyncio.sleep(0)  # let recv subscribe before the messages go out
                for seq in range(3):
                    vehicle.send(mavlink.MAVLink_mission_item_reached_message(seq))
                assert (await waiter).seq == 2
                assert [(await a.get(1)).seq for _ in range(3)] == [0, 1, 2]
                got = []
                while len(got) < 3:
                    msg = await everything.get(1)
                    if msg.get_type() == "MISSION_ITEM_REACHED":
                        got.append(msg.seq)
                assert got == [0, 1, 2]
            assert heard == [0, 1, 2]
            remove()
            vehicle.send(mavlink.MAVLink_mission_item_reached_message(9))
            await conn.recv("MISSION_ITEM_REACHED", timeout=2)
            assert heard == [0, 1, 2]

    in_virtual_time(scenario())


def test_recv_times_out_and_ignores_other_systems() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle, FakeVehicle(system_id=7) as stranger:
            stranger.heartbeats = False
            stranger.send_into(conn.transport.feed)
            loop = asyncio.get_running_loop()
            started = loop.time()
            waiter = asyncio.create_task(conn.recv("MISSION_ITEM_REACHED", timeout=0.3))
            await asyncio.sleep(0)
            stranger.send(mavlink.MAVLink_mission_item_reached_message(1))
            with pytest.raises(
                LinkError, match="no MISSION_ITEM_REACHED from memory://vehicle within 0.3 s"
            ):
                await waiter
            assert loop.time() - started == pytest.approx(0.3)
            vehicle.send(mavlink.MAVLink_mission_item_reached_message(1))
            assert (await conn.recv("MISSION_ITEM_REACHED", timeout=0.3)).seq == 1

    in_virtual_time(scenario())


def test_signed_link_accepts_only_frames_signed_with_the_key() -> None:
    key = os.urandom(32)

    async def scenario(vehicle_key: bytes | None) -> tuple[bool, list]:
        conn, vehicle = await connected(wait=False, signing_key=key)
        if vehicle_key is not None:
            vehicle.mav.signing.secret_key = vehicle_key
            vehicle.mav.signing.sign_outgoing = True
            vehicle.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        async with conn, vehicle:
            try:
                await conn.wait_heartbeat(3)
            except LinkError:
                return False, vehicle.received  # three of our heartbeats went out meanwhile
            # The peer acks only what it could verify (its codec rejects bad signatures).
            await command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, 148)
            return True, vehicle.received

    accepted, received = in_virtual_time(scenario(key))
    assert accepted
    assert received and all(m.get_signed() for m in received)
    accepted, received = in_virtual_time(scenario(None))
    assert not accepted  # unsigned frames are rejected
    assert [m.get_type() for m in received][:3] == ["HEARTBEAT"] * 3  # ours went out
    accepted, received = in_virtual_time(scenario(os.urandom(32)))
    assert not accepted and received == []  # a wrong key fails both ways


def test_signing_key_must_be_32_bytes() -> None:
    with pytest.raises(LinkError, match="32 bytes, got 16"):
        MavlinkConnection("udpin://127.0.0.1:0", signing_key=b"k" * 16)


def test_tcp_vehicle_restart_reconnects_and_link_comes_back() -> None:
    async def scenario() -> None:
        vehicle = FakeVehicle()
        port = await vehicle.listen_tcp()
        async with MavlinkConnection(f"tcpout://127.0.0.1:{port}", heartbeat_timeout_s=0.3) as conn:
            await conn.wait_heartbeat(5)
            await vehicle.close()
            await asyncio.wait_for(conn.link_lost.wait(), 3)
            restarted = FakeVehicle()
            await restarted.listen_tcp(port)
            async with restarted:
                await asyncio.wait_for(conn.link_alive.wait(), 10)
                conn.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
                count = await conn.recv("MISSION_COUNT", timeout=3)
                assert count.count == 0

    in_wall_time(scenario())


def test_from_settings_uses_the_mission_link_section(tmp_path) -> None:
    from gcs_planner.mission.model import LinkSettings

    key_file = tmp_path / "key"
    key_file.write_text("ab" * 32 + "\n")
    key_file.chmod(0o600)
    settings = LinkSettings(
        url="udpin://127.0.0.1:0",
        system_id=250,
        component_id=191,
        heartbeat_interval_s=1.0,
        signing_key_file=key_file,
    )
    clock = VehicleClock(20)
    conn = MavlinkConnection.from_settings(settings, clock=clock)
    assert (conn.system_id, conn.component_id) == (250, 191)
    assert conn.clock is clock and conn.heartbeat_interval_s == 1.0
    assert conn.codec.signing.secret_key == bytes.fromhex("ab" * 32)
    assert MavlinkConnection.from_settings(settings).clock.speedup == 1.0
    memory = MavlinkConnection.from_settings(LinkSettings(), transport=MemoryTransport(name="m"))
    assert str(memory.url) == "memory://m"
    assert (
        str(MavlinkConnection.from_settings(settings, "tcpout://10.0.0.2:5760").url)
        == "tcpout://10.0.0.2:5760"
    )
    with pytest.raises(LinkError, match="no link URL"):
        MavlinkConnection.from_settings(LinkSettings())
