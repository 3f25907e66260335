"""MavlinkConnection over real sockets against the pymavlink-built peer: target and flavor from
the first HEARTBEAT, quick heartbeat timeouts, link loss and recovery, garbage and bad CRCs,
fan-out to several consumers, MAVLink 2 signing, a TCP vehicle that restarts."""

from __future__ import annotations

import asyncio
import os
import random
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_link_peer import FakeVehicle, connected, run

from gcs_planner.errors import LinkError
from gcs_planner.link import ARDUPILOT, PX4, MavlinkConnection, command_long
from gcs_planner.link.clock import REPLY_FLOOR_S, VehicleClock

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

    run(scenario())


def test_other_gcs_heartbeats_are_not_taken_for_the_vehicle() -> None:
    async def scenario() -> None:
        conn = await MavlinkConnection("udpin://127.0.0.1:0").open()
        async with conn:
            other_gcs = FakeVehicle(system_id=254)
            other_gcs.heartbeat = lambda: mavlink.MAVLink_heartbeat_message(  # type: ignore[method-assign]
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
            )
            await other_gcs.connect_udp(conn.local_address[1])
            with pytest.raises(LinkError, match="no heartbeat"):
                await conn.wait_heartbeat(0.3)
            await other_gcs.close()

    run(scenario())


def test_no_heartbeat_raises_quickly_with_the_url() -> None:
    async def scenario() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0") as conn:
            started = time.monotonic()
            with pytest.raises(LinkError) as info:
                await conn.wait_heartbeat(0.3)
            elapsed = time.monotonic() - started
            assert elapsed < 1.0
            port = conn.local_address[1]
            assert str(info.value) == (
                f"no heartbeat from udpin://127.0.0.1:0 within 0.3 s "
                f"(listening on 127.0.0.1:{port}, nothing received)"
            )

    run(scenario())


def test_tcpout_to_nobody_says_why() -> None:
    async def scenario() -> None:
        probe = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
        port = probe.sockets[0].getsockname()[1]
        probe.close()
        await probe.wait_closed()
        async with MavlinkConnection(f"tcpout://127.0.0.1:{port}") as conn:
            with pytest.raises(LinkError, match="refused"):
                await conn.wait_heartbeat(0.5)

    run(scenario())


def test_gcs_heartbeat_identifies_as_gcs_at_its_rate() -> None:
    async def scenario() -> list:
        conn, vehicle = await connected(wait=False, heartbeat_interval_s=0.05)
        async with conn, vehicle:
            await conn.wait_heartbeat(5)
            await asyncio.sleep(0.5)  # let a known number of our heartbeats go out
            return [m for m in vehicle.received if m.get_type() == "HEARTBEAT"]

    beats = run(scenario())
    assert 6 <= len(beats) <= 13
    assert all(
        b.type == mavlink.MAV_TYPE_GCS
        and b.autopilot == mavlink.MAV_AUTOPILOT_INVALID
        and b.get_srcSystem() == 255
        and b.get_srcComponent() == 190
        for b in beats
    )


def test_link_loss_is_detected_and_recovery_noticed() -> None:
    async def scenario() -> float:
        conn, vehicle = await connected(wait=False, heartbeat_timeout_s=0.3)
        async with conn, vehicle:
            await conn.wait_heartbeat(5)
            vehicle.heartbeats = False
            stopped = time.monotonic()
            await asyncio.wait_for(conn.link_lost.wait(), 3)
            detected_after = time.monotonic() - stopped
            assert not conn.link_alive.is_set()
            vehicle.heartbeats = True
            await asyncio.wait_for(conn.link_alive.wait(), 3)
            assert not conn.link_lost.is_set()
            return detected_after

    detected_after = run(scenario())
    assert 0.2 <= detected_after <= 1.0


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

    seen, stats = run(scenario())
    assert seen == list(range(50))
    assert stats["skipped_bytes"] > 50 * 20


def test_every_consumer_sees_every_message() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(wait=False)
        async with conn, vehicle:
            await conn.wait_heartbeat(5)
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

    run(scenario())


def test_recv_times_out_and_ignores_other_systems() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(wait=False)
        async with conn, vehicle:
            await conn.wait_heartbeat(5)
            stranger = FakeVehicle(system_id=7)
            stranger._udp, stranger.remote = vehicle._udp, vehicle.remote
            waiter = asyncio.create_task(conn.recv("MISSION_ITEM_REACHED", timeout=0.3))
            await asyncio.sleep(0)
            stranger.send(mavlink.MAVLink_mission_item_reached_message(1))
            with pytest.raises(LinkError, match="no MISSION_ITEM_REACHED from udpin://"):
                await waiter

    run(scenario())


def test_signed_link_accepts_only_frames_signed_with_the_key() -> None:
    key = os.urandom(32)

    async def scenario(vehicle_key: bytes | None) -> tuple[bool, list]:
        conn, vehicle = await connected(wait=False, signing_key=key, heartbeat_interval_s=0.05)
        if vehicle_key is not None:
            vehicle.mav.signing.secret_key = vehicle_key
            vehicle.mav.signing.sign_outgoing = True
            vehicle.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        async with conn, vehicle:
            try:
                await conn.wait_heartbeat(0.5)
            except LinkError:
                await asyncio.sleep(0.3)  # proving an absence: give our heartbeats time to arrive
                return False, vehicle.received
            # The peer acks only what it could verify (its codec rejects bad signatures).
            await command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, 148)
            return True, vehicle.received

    accepted, received = run(scenario(key))
    assert accepted
    assert received and all(m.get_signed() for m in received)
    accepted, received = run(scenario(None))
    assert not accepted  # unsigned frames are rejected
    accepted, received = run(scenario(os.urandom(32)))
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

    run(scenario())


def test_from_settings_uses_the_mission_link_section() -> None:
    from gcs_planner.mission.model import LinkSettings

    settings = LinkSettings(
        url="udpin://127.0.0.1:0",
        system_id=250,
        component_id=191,
        heartbeat_interval_s=1.0,
        signing_key_hex="ab" * 32,
    )
    conn = MavlinkConnection.from_settings(settings, clock=VehicleClock(20))
    assert (conn.system_id, conn.component_id) == (250, 191)
    assert conn.clock.speedup == 20 and conn.heartbeat_interval_s == 1.0
    assert conn.clock.loop_s(conn.heartbeat_interval_s) == pytest.approx(0.05)
    assert conn.clock.loop_s(1.0, REPLY_FLOOR_S) == 0.2  # reply timeouts keep a floor
    assert conn.codec.signing.secret_key == bytes.fromhex("ab" * 32)
    assert (
        str(MavlinkConnection.from_settings(settings, "tcpout://10.0.0.2:5760").url)
        == "tcpout://10.0.0.2:5760"
    )
    with pytest.raises(LinkError, match="no link URL"):
        MavlinkConnection.from_settings(LinkSettings())
