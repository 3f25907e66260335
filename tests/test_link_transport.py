"""Transports over real loopback sockets and a real pseudo-terminal: round trips, peer learning,
a TCP peer that vanishes and comes back, bad addresses, sending with nobody to send to; and the
in-memory transport the other link tests use, on virtual time."""

from __future__ import annotations

import asyncio
import os
import socket

import pytest
from helpers.link_peer import in_virtual_time, in_wall_time

from gcs_planner.errors import LinkError
from gcs_planner.link.transport import MemoryTransport, make_transport

pytestmark = pytest.mark.timeout(30)


class Datagrams(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[bytes, tuple]] = asyncio.Queue()

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.queue.put_nowait((data, addr))


async def udp_socket() -> tuple[asyncio.DatagramTransport, Datagrams, int]:
    loop = asyncio.get_running_loop()
    protocol = Datagrams()
    transport, _ = await loop.create_datagram_endpoint(
        lambda: protocol, local_addr=("127.0.0.1", 0)
    )
    return transport, protocol, transport.get_extra_info("sockname")[1]


def test_udpin_round_trip_replies_to_the_latest_adopted_sender() -> None:
    async def scenario() -> None:
        link = make_transport("udpin://127.0.0.1:0")
        await link.open()
        port = link.local_address[1]
        assert port != 0
        link.send(b"nobody yet")
        assert link.dropped_tx == 1 and not link.connected
        first, first_in, first_port = await udp_socket()
        first.sendto(b"hello", ("127.0.0.1", port))
        assert await link.receive() == b"hello"
        assert not link.connected  # not a peer until the connection found a valid frame in it
        link.adopt_sender()
        link.send(b"back")
        assert (await first_in.queue.get()) == (b"back", ("127.0.0.1", port))
        second, second_in, _ = await udp_socket()
        second.sendto(b"me now", ("127.0.0.1", port))
        assert await link.receive() == b"me now"
        link.adopt_sender()
        link.send(b"to second")
        assert (await second_in.queue.get())[0] == b"to second"
        assert first_in.queue.empty()
        link.close()
        with pytest.raises(LinkError, match="closed"):
            await link.receive()
        first.close()
        second.close()

    in_wall_time(scenario())


def test_udpout_sends_to_its_peer_and_receives_replies() -> None:
    async def scenario() -> None:
        server, server_in, port = await udp_socket()
        link = make_transport(f"udpout://127.0.0.1:{port}")
        await link.open()
        link.send(b"ping")
        data, addr = await server_in.queue.get()
        assert data == b"ping"
        server.sendto(b"pong", addr)
        assert await link.receive() == b"pong"
        link.close()
        server.close()

    in_wall_time(scenario())


def test_udpout_survives_a_peer_that_is_not_there() -> None:
    async def scenario() -> None:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()  # nothing listens there now: ICMP port unreachable comes back
        link = make_transport(f"udpout://127.0.0.1:{port}")
        await link.open()
        for _ in range(5):
            link.send(b"anyone?")
        server, server_in, _ = await udp_socket()
        link2 = make_transport(f"udpout://127.0.0.1:{server.get_extra_info('sockname')[1]}")
        await link2.open()
        link2.send(b"still fine")
        assert (await server_in.queue.get())[0] == b"still fine"
        for item in (link, link2, server):
            item.close()

    in_wall_time(scenario())


def test_udpin_on_a_busy_port_is_a_one_line_link_error() -> None:
    async def scenario() -> None:
        busy, _, port = await udp_socket()
        link = make_transport(f"udpin://127.0.0.1:{port}")
        with pytest.raises(LinkError) as info:
            await link.open()
        assert f"udpin://127.0.0.1:{port}" in str(info.value) and "\n" not in str(info.value)
        busy.close()

    in_wall_time(scenario())


def test_tcpout_reconnects_after_the_peer_vanishes() -> None:
    async def scenario() -> None:
        accepted: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = asyncio.Queue()

        async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            await accepted.put((reader, writer))

        server = await asyncio.start_server(on_client, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = make_transport(f"tcpout://127.0.0.1:{port}")
        await link.open()
        reader, writer = await accepted.get()
        writer.write(b"from vehicle")
        assert await link.receive() == b"from vehicle"
        link.send(b"from gcs")
        assert await reader.readexactly(8) == b"from gcs"

        # The vehicle goes away entirely; sends are dropped, not raised.
        server.close()
        writer.close()
        await server.wait_closed()
        while link.connected:
            await asyncio.sleep(0.01)  # no event for "our socket noticed the FIN"
        link.send(b"lost")
        assert link.dropped_tx >= 1
        assert "connecting" in link.status or "went away" in link.status

        server = await asyncio.start_server(on_client, "127.0.0.1", port)
        reader, writer = await asyncio.wait_for(accepted.get(), 10)
        writer.write(b"back again")
        assert await link.receive() == b"back again"
        link.send(b"welcome")
        assert await reader.readexactly(7) == b"welcome"
        link.close()
        writer.close()
        server.close()

    in_wall_time(scenario())


def test_tcpin_serves_the_latest_client() -> None:
    async def scenario() -> None:
        link = make_transport("tcpin://127.0.0.1:0")
        await link.open()
        port = link.local_address[1]
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(b"one")
        assert await link.receive() == b"one"
        link.send(b"reply")
        assert await reader.readexactly(5) == b"reply"
        reader2, writer2 = await asyncio.open_connection("127.0.0.1", port)
        writer2.write(b"two")
        assert await link.receive() == b"two"
        link.send(b"to two")
        assert await reader2.readexactly(6) == b"to two"
        assert await reader.read() == b""  # the stale client was closed
        link.close()
        writer.close()
        writer2.close()

    in_wall_time(scenario())


def test_serial_over_a_pseudo_terminal() -> None:
    async def scenario() -> None:
        master, slave = os.openpty()
        path = os.ttyname(slave)
        link = make_transport(f"serial://{path}:57600")
        await link.open()
        os.write(master, b"\xfd\x09raw bytes")
        assert await link.receive() == b"\xfd\x09raw bytes"
        link.send(b"to the device")
        loop = asyncio.get_running_loop()
        readable = loop.create_future()
        loop.add_reader(master, lambda: readable.done() or readable.set_result(None))
        await readable
        loop.remove_reader(master)
        assert os.read(master, 100) == b"to the device"
        link.close()
        os.close(master)
        os.close(slave)

    in_wall_time(scenario())


@pytest.mark.parametrize(
    "url, fragment",
    [
        ("serial:///dev/does-not-exist:57600", "No such file"),
        ("serial:///dev/null:57600", "not a serial device"),
        ("serial:///dev/ttyS0:12345", "unsupported baud rate"),
    ],
)
def test_serial_errors_are_one_line(url: str, fragment: str) -> None:
    async def scenario() -> None:
        with pytest.raises(LinkError, match=fragment) as info:
            link = make_transport(url)
            await link.open()
        assert "\n" not in str(info.value)

    in_wall_time(scenario())


def test_memory_transport_delivers_in_order_on_the_next_iteration_and_drops_when_closed() -> None:
    async def scenario() -> None:
        peer_got: list[bytes] = []
        link = MemoryTransport(name="m")
        link.send(b"nobody yet")
        assert link.dropped_tx == 1 and not link.connected
        link.to_peer = peer_got.append
        link.send(b"one")
        link.send(b"two")
        assert peer_got == []  # handed over from the loop, never inside send
        await asyncio.sleep(0)
        assert peer_got == [b"one", b"two"]
        link.feed(b"back")
        assert await link.receive() == b"back" and link.datagram
        link.close()
        link.send(b"late")
        link.feed(b"late")
        await asyncio.sleep(0)
        assert peer_got == [b"one", b"two"] and link.dropped_tx == 2
        with pytest.raises(LinkError, match="memory://m: link closed"):
            await link.receive()

    in_virtual_time(scenario())
