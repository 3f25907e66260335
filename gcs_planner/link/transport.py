"""Asyncio byte transports behind one small interface: `send(bytes)`, `await receive()`, `close()`.

UDP (udpin binds and replies to the sender of the last valid frame from the vehicle, as the
connection tells it with `adopt_sender`; udpout sends to a fixed peer), TCP (tcpout
connects and reconnects with backoff; tcpin listens and serves the latest client) and serial
(POSIX termios, reopened with backoff when the device goes away). `send` never blocks: it drops
the bytes when there is no peer or the peer does not drain them; MAVLink tolerates loss.
Reconnect backoffs are loop seconds (they pace socket calls, not the vehicle's protocol).
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any, cast

from ..errors import LinkError
from .urls import LinkUrl, parse_url

_INBOX_CHUNKS = 4096
_TX_BUFFER_LIMIT = 1 << 16
_UDP_RECEIVE_BUFFER = 1 << 21
_BACKOFF_FIRST_S = 0.05
_BACKOFF_MAX_S = 2.0

Address = tuple[Any, ...]
"""A socket address: (host, port) for IPv4, (host, port, flowinfo, scope_id) for IPv6."""


def _reason(exc: BaseException) -> str:
    errno = getattr(exc, "errno", None)
    if isinstance(exc, OSError) and not isinstance(exc, socket.gaierror) and errno and errno > 0:
        return os.strerror(errno)  # asyncio's "Connect call failed (...)" hides the reason
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


class Transport:
    """Base: an inbox of received chunks (oldest dropped when full) and the common lifecycle."""

    datagram = False
    """True when every received chunk is whole frames (UDP, memory), not a byte stream."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self.status = "not opened"
        """Human-readable state, used in error messages ("connecting: Connection refused")."""
        self.dropped_tx = 0
        self.dropped_rx = 0
        self.refused_since: float | None = None
        """Loop time since when every connection attempt was refused (nothing listens)."""
        self._inbox: deque[tuple[bytes, Address | None]] = deque()
        self._sender: Address | None = None
        """Where the chunk `receive` returned last came from (a UDP address, else None)."""
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False
        self._lost: asyncio.Future[None] | None = None
        self._task: asyncio.Task[None] | None = None

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    @property
    def connected(self) -> bool:
        """True when `send` has somewhere to send to."""
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) for udp/tcp, useful with port 0; None for serial."""
        return None

    async def receive(self) -> bytes:
        """The next received chunk; LinkError once the transport is closed."""
        while not self._inbox:
            if self._closed:
                raise LinkError(f"{self.url}: link closed")
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        data, self._sender = self._inbox.popleft()
        return data

    def adopt_sender(self) -> None:
        """The chunk `receive` returned last held a valid frame from the vehicle: udpin
        replies go to its sender from now on (no-op for other transports)."""

    def close(self) -> None:
        self._closed = True
        if self._task is not None:
            self._task.cancel()
        self._set_lost()
        self._wake()

    def _deliver(self, data: bytes, sender: Address | None = None) -> None:
        self._inbox.append((bytes(data), sender))
        if len(self._inbox) > _INBOX_CHUNKS:
            self._inbox.popleft()
            self.dropped_rx += 1
        self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def _set_lost(self) -> None:
        if self._lost is not None and not self._lost.done():
            self._lost.set_result(None)

    async def _keep_connected(self, connect: Callable[[], Awaitable[None]]) -> None:
        """Call `connect` until it succeeds, wait until the link is lost, repeat (with backoff)."""
        loop = asyncio.get_running_loop()
        delay = _BACKOFF_FIRST_S
        while not self._closed:
            self._lost = loop.create_future()
            try:
                await connect()
            except OSError as exc:
                self.status = f"connecting to {self.url}: {_reason(exc)}"
                if isinstance(exc, ConnectionRefusedError):
                    self.refused_since = self.refused_since or loop.time()
                else:
                    self.refused_since = None
                await asyncio.sleep(delay)  # reconnect backoff, not synchronisation
                delay = min(2 * delay, _BACKOFF_MAX_S)
                continue
            delay, self.refused_since = _BACKOFF_FIRST_S, None
            await self._lost


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the peer is not up yet: keep going.
        self.owner.status = f"{self.owner.url}: {_reason(exc)}"


class UdpTransport(Transport):
    """udpin: bind HOST:PORT, reply to the last sender; udpout: send to HOST:PORT."""

    datagram = True

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: Address | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        local: tuple[str, int] = (self.url.host, self.url.port)
        if self.url.scheme == "udpout":
            try:
                infos = await loop.getaddrinfo(self.url.host, self.url.port, type=socket.SOCK_DGRAM)
            except OSError as exc:
                raise LinkError(f"cannot resolve {self.url}: {_reason(exc)}") from None
            family, *_, address = infos[0]
            self._peer = address
            local = ("::" if family == socket.AF_INET6 else "0.0.0.0", 0)
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), local_addr=local
            )
        except OSError as exc:
            raise LinkError(f"cannot open {self.url}: {_reason(exc)}") from None
        try:
            # A burst (a vehicle catching up after a stall) must not overflow the default buffer.
            self._transport.get_extra_info("socket").setsockopt(
                socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RECEIVE_BUFFER
            )
        except OSError:
            pass  # the system's limit applies
        bound = self.local_address
        assert bound is not None  # bound by the create_datagram_endpoint above
        host, port = bound
        self.status = (
            f"listening on {host}:{port}, nothing received"
            if self.url.listens
            else f"sending to {self.url}"
        )

    @property
    def connected(self) -> bool:
        return self._transport is not None and self._peer is not None

    @property
    def peer(self) -> Address | None:
        """Where `send` goes: fixed for udpout, the last sender for udpin."""
        return self._peer

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._transport is None:
            return None
        return self._transport.get_extra_info("sockname")[:2]

    def _on_datagram(self, data: bytes, addr: Address) -> None:
        self._deliver(data, addr)

    def adopt_sender(self) -> None:
        # Not on arrival: a stray datagram must not take the vehicle's place (real PX4 SITL
        # makes the last sender of anything its partner and never talks to its GCS again).
        if self.url.scheme == "udpin" and self._sender is not None:
            self._peer = self._sender

    def send(self, data: bytes) -> None:
        if self._transport is None or self._peer is None or self._transport.is_closing():
            self.dropped_tx += 1
            return
        self._transport.sendto(data, self._peer)

    def close(self) -> None:
        super().close()
        if self._transport is not None:
            self._transport.close()


class _StreamProtocol(asyncio.Protocol):
    transport: asyncio.Transport
    """Set by connection_made, before the owner sees this stream."""

    def __init__(self, owner: _StreamTransport) -> None:
        self.owner = owner

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # A stream protocol's transport (create_connection, create_server) is a Transport.
        self.transport = cast(asyncio.Transport, transport)
        self.owner._on_connected(self)

    def data_received(self, data: bytes) -> None:
        if self.owner._stream is self:
            self.owner._deliver(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._on_disconnected(self, exc)


class _StreamTransport(Transport):
    """TCP: one live stream at a time; bytes sent while none is up are dropped."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._stream: _StreamProtocol | None = None

    @property
    def connected(self) -> bool:
        return self._stream is not None

    def _on_connected(self, stream: _StreamProtocol) -> None:
        if self._closed:
            stream.transport.close()
            return
        if self._stream is not None:
            self._stream.transport.close()  # a reconnecting peer replaces the stale stream
        self._stream = stream
        peer = stream.transport.get_extra_info("peername")
        self.status = f"{self.url}: connected to {peer[0]}:{peer[1]}" if peer else "connected"

    def _on_disconnected(self, stream: _StreamProtocol, exc: Exception | None) -> None:
        if stream is self._stream:
            self._stream = None
            self.status = f"{self.url}: peer went away" + (f" ({_reason(exc)})" if exc else "")
            self._set_lost()

    def send(self, data: bytes) -> None:
        stream = self._stream
        if stream is None or stream.transport.is_closing():
            self.dropped_tx += 1
            return
        if stream.transport.get_write_buffer_size() > _TX_BUFFER_LIMIT:
            self.dropped_tx += 1  # the peer does not read: drop rather than grow without bound
            return
        stream.transport.write(data)

    def close(self) -> None:
        super().close()
        if self._stream is not None:
            self._stream.transport.close()
            self._stream = None


class TcpOutTransport(_StreamTransport):
    """Connect to HOST:PORT; reconnect with backoff (50 ms doubling to 2 s) if the peer goes."""

    async def open(self) -> None:
        loop = asyncio.get_running_loop()

        async def connect() -> None:
            await loop.create_connection(
                lambda: _StreamProtocol(self), self.url.host, self.url.port
            )

        self.status = f"connecting to {self.url}"
        self._task = asyncio.create_task(self._keep_connected(connect))


class TcpInTransport(_StreamTransport):
    """Listen on HOST:PORT; the most recent client is the peer."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._server: asyncio.base_events.Server | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._server = await loop.create_server(
                lambda: _StreamProtocol(self), self.url.host, self.url.port
            )
        except OSError as exc:
            raise LinkError(f"cannot listen on {self.url}: {_reason(exc)}") from None
        bound = self.local_address
        assert bound is not None  # listening: create_server above raised otherwise
        host, port = bound
        self.status = f"listening on {host}:{port}, no client"

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._server is None or not self._server.sockets:
            return None
        return self._server.sockets[0].getsockname()[:2]

    def close(self) -> None:
        super().close()
        if self._server is not None:
            self._server.close()


class SerialTransport(Transport):
    """A serial device in raw mode at the URL's baud rate (POSIX termios; no extra package)."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._fd: int | None = None
        self._tx = bytearray()
        try:
            import termios
        except ImportError:
            raise LinkError(f"{url}: serial links need a POSIX system (termios)") from None
        self._speed = getattr(termios, f"B{url.port}", None)
        if self._speed is None:
            raise LinkError(f"{url}: unsupported baud rate {url.port}")

    async def open(self) -> None:
        try:
            self._open_device()
        except OSError as exc:
            raise LinkError(f"cannot open {self.url}: {_reason(exc)}") from None

        async def reopen() -> None:
            if self._fd is None:
                self._open_device()

        self._task = asyncio.create_task(self._keep_connected(reopen))

    def _open_device(self) -> None:
        import termios
        import tty

        fd = os.open(self.url.host, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[2] |= termios.CLOCAL | termios.CREAD
            attrs[4] = attrs[5] = self._speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (OSError, termios.error) as exc:
            os.close(fd)
            raise OSError(f"not a serial device ({exc})") from None
        self._fd = fd
        asyncio.get_running_loop().add_reader(fd, self._readable)
        self.status = f"{self.url}: open"

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 4096)  # type: ignore[arg-type]  # a reader only while open
        except BlockingIOError:
            return
        except OSError as exc:
            self._drop_device(exc)
            return
        if not data:
            self._drop_device(None)
            return
        self._deliver(data)

    def send(self, data: bytes) -> None:
        if self._fd is None or len(self._tx) > _TX_BUFFER_LIMIT:
            self.dropped_tx += 1
            return
        self._tx += data
        self._flush()

    def _flush(self) -> None:
        if self._fd is None:
            return
        loop = asyncio.get_running_loop()
        try:
            written = os.write(self._fd, self._tx)
            del self._tx[:written]
        except BlockingIOError:
            pass
        except OSError as exc:
            self._drop_device(exc)
            return
        if self._tx:
            loop.add_writer(self._fd, self._flush)
        else:
            loop.remove_writer(self._fd)

    def _drop_device(self, exc: BaseException | None) -> None:
        if self._fd is None:
            return
        loop = asyncio.get_running_loop()
        loop.remove_reader(self._fd)
        loop.remove_writer(self._fd)
        os.close(self._fd)
        self._fd = None
        self._tx.clear()
        self.status = f"{self.url}: device went away" + (f" ({_reason(exc)})" if exc else "")
        self._set_lost()

    def close(self) -> None:
        super().close()
        self._drop_device(None)


class MemoryTransport(Transport):
    """An in-process link (no socket): `send` hands each frame to `to_peer` on the next loop
    iteration, in order; `feed` takes the peer's bytes. Frames arrive whole, as datagrams."""

    datagram = True

    def __init__(self, to_peer: Callable[[bytes], None] | None = None,
                 name: str = "memory") -> None:
        super().__init__(LinkUrl("memory", name, 0))
        self.to_peer = to_peer
        self.status = "in memory"

    async def open(self) -> None:
        pass

    @property
    def connected(self) -> bool:
        return self.to_peer is not None and not self._closed

    def feed(self, data: bytes) -> None:
        """Bytes from the peer."""
        if not self._closed:
            self._deliver(data)

    def send(self, data: bytes) -> None:
        to_peer = self.to_peer
        if to_peer is None or not self.connected:
            self.dropped_tx += 1
            return
        asyncio.get_running_loop().call_soon(to_peer, bytes(data))


def make_transport(url: str | LinkUrl) -> Transport:
    """The transport for a URL (not opened yet)."""
    parsed = parse_url(url) if isinstance(url, str) else url
    if parsed.scheme in ("udpin", "udpout"):
        return UdpTransport(parsed)
    if parsed.scheme == "tcpout":
        return TcpOutTransport(parsed)
    if parsed.scheme == "tcpin":
        return TcpInTransport(parsed)
    return SerialTransport(parsed)
