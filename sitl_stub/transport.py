"""asyncio MAVLink endpoints (udpin, udpout, tcpin) with seeded fault injection both ways.

An endpoint is one *link* (own stream rates, own sequence numbers); the ground stations on it
are its *peers*. Bytes are parsed with pymavlink's generated codec per peer, with robust
parsing, so garbage, truncated frames and bad CRCs are dropped without disturbing the stream.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import hmac
import os
import random
import socket
import stat
import string
import struct
import time
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .world import SitlError

SIGNING_EPOCH_S = 1420070400
"""MAVLink 2 signing timestamps count 10 us units from 2015-01-01."""
SIGNING_NEW_STREAM_S = 60
"""A new signed stream is accepted if its timestamp is at most this far behind ours."""
MAX_PARSERS = 64
"""Per-peer parsers kept (the oldest dropped): senders from many ports cannot grow memory."""
TCP_BACKLOG_LIMIT = 1 << 20
"""Bytes queued for a TCP peer that does not read, beyond which its data is dropped."""
REORDER_HOLD_S = 0.05
"""Longest simulated time a packet chosen for reordering waits for the next one."""


@dataclass(frozen=True)
class FaultSettings:
    """Probabilities per packet (each direction) and a fixed one-way latency."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    latency_ms: float = 0.0

    @property
    def active(self) -> bool:
        return bool(self.loss or self.duplicate or self.reorder or self.latency_ms)


class FaultInjector:
    """Drops, duplicates, swaps and delays packets; `time_scale` turns simulated seconds into
    wall seconds (1 / speedup)."""

    def __init__(self, faults: FaultSettings, rng: random.Random, time_scale: float) -> None:
        self.faults = faults
        self.rng = rng
        self.time_scale = time_scale
        self._held: tuple[bytes, Callable[[bytes], None]] | None = None
        self._held_timer: asyncio.TimerHandle | None = None

    def push(self, data: bytes, deliver: Callable[[bytes], None]) -> None:
        f = self.faults
        if not f.active:
            deliver(data)
            return
        if self.rng.random() < f.loss:
            return
        copies = 2 if self.rng.random() < f.duplicate else 1
        for _ in range(copies):
            if self._held is None and self.rng.random() < f.reorder:
                self._held = (data, deliver)
                self._held_timer = asyncio.get_running_loop().call_later(
                    REORDER_HOLD_S * self.time_scale, self._release)
                continue
            self._deliver(data, deliver)
            self._release()

    def _release(self) -> None:
        if self._held is not None:
            data, deliver = self._held
            self._held = None
            if self._held_timer is not None:
                self._held_timer.cancel()
            self._deliver(data, deliver)

    def _deliver(self, data: bytes, deliver: Callable[[bytes], None]) -> None:
        if self.faults.latency_ms > 0:
            asyncio.get_running_loop().call_later(
                self.faults.latency_ms / 1000.0 * self.time_scale, deliver, data)
        else:
            deliver(data)


@dataclass(frozen=True)
class Peer:
    """One ground station on a link: where replies to it go."""

    link: Endpoint
    address: Any


def parse_url(url: str) -> tuple[str, str, int]:
    """(scheme, host, port) of udpin:// udpout:// tcpin:// URLs (MAVSDK's scheme)."""
    scheme, sep, rest = url.partition("://")
    if scheme == "memory" and sep:
        return scheme, rest, 0
    if not sep or scheme not in ("udpin", "udpout", "tcpin"):
        raise SitlError(f"{url}: expected udpin://HOST:PORT, udpout://HOST:PORT or "
                        f"tcpin://HOST:PORT")
    host, colon, port_text = rest.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not colon or not 0 <= port <= 65535 or (scheme == "udpout" and port == 0):
        raise SitlError(f"{url}: expected HOST:PORT with a port number")
    return scheme, host or ("0.0.0.0" if scheme != "udpout" else "127.0.0.1"), port


def signing_now() -> int:
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


def read_key_file(path: Path) -> bytes:
    """The 32-byte signing key in `path` (64 hex digits, or 32 raw bytes). SitlError (exit 2)
    unless the file exists, is private to its owner (no group/other permission bits) and holds
    a key; the message never repeats the file's content. (gcs_planner.link has the agent's
    twin: the stub imports nothing from gcs_planner.)"""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO must not block us
    except OSError as exc:
        if len(str(path)) == 64 and all(c in string.hexdigits for c in str(path)):
            raise SitlError("signing key file: that is a key, not a file name; keep the key in a "
                            "file only its owner may read") from None  # and never echo it
        raise SitlError(f"signing key file {path}: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise SitlError(f"signing key file {path}: not a regular file")
        if mode & 0o077:
            raise SitlError(f"signing key file {path}: group or others may read it (mode "
                            f"{stat.S_IMODE(mode):03o}); make it private: chmod 600 {path}")
        data = os.read(fd, 4096)
    finally:
        os.close(fd)
    if len(data) == 32:
        return data
    try:
        key = bytes.fromhex(data.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise SitlError(f"signing key file {path}: expected 64 hex digits or 32 raw bytes")
    return key


def signing_state(key: bytes | None) -> mavlink.MAVLinkSigning | None:
    """The signing state all links of one vehicle share (as ArduPilot shares its streams):
    a frame replayed on another link, or from another address, is still a replay."""
    if key is None:
        return None
    signing = mavlink.MAVLinkSigning()
    signing.secret_key, signing.sign_outgoing, signing.link_id = key, True, 1
    signing.timestamp = signing_now()
    return signing


class SigningCodec(mavlink.MAVLink):
    """pymavlink's codec with the signature checked before the stream's timestamp is kept:
    pymavlink keeps it first, so one forged frame with a far-future timestamp made every later
    genuine frame of that (link, system, component) stream look like a replay."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()
        if not hmac.compare_digest(digest[:6], bytes(msgbuf[-6:])):
            return False
        low, high = struct.unpack("<IH", msgbuf[-12:-6])
        timestamp = low + (high << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay
        if last is None and timestamp + SIGNING_NEW_STREAM_S * 100_000 < signing.timestamp:
            return False  # a new stream must be recent
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


class Endpoint:
    """Base link: sequence numbers, fault injection, per-peer parsers, optional signing
    (with a key, everything sent is signed and unsigned or badly signed input is dropped and
    counted in `rejected_frames`; `on_rejected` hears of each)."""

    datagram = False
    """True when every received chunk holds whole frames (UDP, memory): a frame left
    unfinished at the end of a chunk is garbage, not the start of the next chunk."""

    def __init__(self, url: str, system_id: int, faults: FaultSettings, seed: int,
                 time_scale: float, on_message: Callable[[Any, Peer], None],
                 signing: mavlink.MAVLinkSigning | None = None) -> None:
        self.url = url
        self.scheme, self.host, self.port = parse_url(url)
        self.encoder = SigningCodec(None, srcSystem=system_id,
                                    srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.signing = signing
        """With signing (see `signing_state`): sign all we send, take only good signatures."""
        if signing is not None:
            self.encoder.signing = signing
        self.on_message = on_message
        self.on_rejected: Callable[[Endpoint], None] | None = None
        self._out = FaultInjector(faults, random.Random(f"{seed}:{url}:out"), time_scale)
        self._in = FaultInjector(faults, random.Random(f"{seed}:{url}:in"), time_scale)
        self._parsers: OrderedDict[Any, mavlink.MAVLink] = OrderedDict()
        self.bytes_in = 0
        self.bytes_out = 0
        self.rejected_frames = 0
        """Frames with a good CRC refused for their signature (unsigned, wrong key, replayed)."""
        self.accepted: Counter[Any] = Counter()
        """Messages handed on, by sender address."""

    @property
    def bound_url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"

    def send(self, msg: Any, peer: Peer | None = None) -> None:
        """Pack once for this link; send to one peer or to all of them."""
        targets = self._targets() if peer is None else [peer.address]
        if not targets:
            return
        if self.signing is not None:
            self.signing.timestamp = max(self.signing.timestamp, signing_now())
        data = msg.pack(self.encoder)
        for address in targets:
            self._out.push(data, functools.partial(self._write, address=address))

    def forward(self, data: bytes, origin: Peer) -> None:
        """Another system's frame as it came (its ids, sequence and signature), to every peer
        of this link but the one it came from."""
        for address in self._targets():
            if origin.link is not self or address != origin.address:
                self._out.push(data, functools.partial(self._write, address=address))

    def _received(self, data: bytes, address: Any) -> None:
        self.bytes_in += len(data)
        self._in.push(data, lambda d: self._parse(d, address))

    def _parser(self, address: Any) -> mavlink.MAVLink:
        parser = self._parsers.get(address)
        if parser is not None:
            self._parsers.move_to_end(address)
            return parser
        parser = self._parsers[address] = SigningCodec(None)
        parser.robust_parsing = True
        if self.signing is not None:
            parser.signing = self.signing
        if len(self._parsers) > MAX_PARSERS:
            self._parsers.popitem(last=False)
        return parser

    def _parse(self, data: bytes, address: Any) -> None:
        parser = self._parser(address)
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input: drop it, keep going
            messages = []
            parser.buf, parser.buf_index = bytearray(), 0
        if self.datagram:
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        peer = Peer(self, address)
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if getattr(msg, "reason", "") == "Invalid signature":
                    self.rejected_frames += 1
                    if self.on_rejected is not None:
                        self.on_rejected(self)
                continue
            if kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                continue
            self._adopt(address)
            self.accepted[address] += 1
            self.on_message(msg, peer)

    def _adopt(self, address: Any) -> None:
        """A valid (and, with a key, correctly signed) frame came from `address`."""

    def _forget(self, address: Any) -> None:
        self._parsers.pop(address, None)

    # -- per transport ---------------------------------------------------------------
    def _targets(self) -> list[Any]:
        raise NotImplementedError

    def _write(self, data: bytes, address: Any) -> None:
        raise NotImplementedError

    async def start(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, endpoint: UdpEndpoint) -> None:
        self.endpoint = endpoint

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.endpoint._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        pass  # ICMP port unreachable from a vanished peer: keep serving the others


class UdpEndpoint(Endpoint):
    """udpin: bind and answer every sender of a valid frame. udpout: send to a ground
    station's port (and answer whoever sends valid frames to our ephemeral port)."""

    datagram = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._transport: asyncio.DatagramTransport | None = None
        self.peers: dict[Any, None] = {}
        if self.scheme == "udpout":
            self.peers[(self.host, self.port)] = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        local = (self.host, self.port) if self.scheme == "udpin" else ("0.0.0.0", 0)
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), local_addr=local, family=socket.AF_INET)
        except OSError as exc:
            raise SitlError(f"{self.url}: cannot bind ({exc.strerror})", exit_code=4) from None
        if self.scheme == "udpin":
            self.port = self._transport.get_extra_info("sockname")[1]

    def _datagram(self, data: bytes, addr: Any) -> None:
        self._received(data, addr)

    def _adopt(self, address: Any) -> None:
        # Only now: stray datagrams must not make their sender a peer (real PX4 SITL takes
        # the last sender of anything as its partner and stops talking to its ground station).
        if address not in self.peers:
            self.peers[address] = None
            if len(self.peers) > MAX_PARSERS:
                fixed = (self.host, self.port) if self.scheme == "udpout" else None
                del self.peers[next(a for a in self.peers if a != fixed)]

    def _targets(self) -> list[Any]:
        return list(self.peers)

    def _write(self, data: bytes, address: Any) -> None:
        if self._transport is not None and not self._transport.is_closing():
            self.bytes_out += len(data)
            self._transport.sendto(data, address)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


class TcpServerEndpoint(Endpoint):
    """tcpin: a TCP server (as ArduPilot SITL on 5760); each connection is a peer."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._server: asyncio.base_events.Server | None = None
        self._writers: dict[Any, asyncio.StreamWriter] = {}
        self._tasks: set[asyncio.Task] = set()

    async def start(self) -> None:
        try:
            self._server = await asyncio.start_server(self._serve, self.host, self.port,
                                                      family=socket.AF_INET)
        except OSError as exc:
            raise SitlError(f"{self.url}: cannot listen ({exc.strerror})", exit_code=4) from None
        self.port = self._server.sockets[0].getsockname()[1]

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        address = writer.get_extra_info("peername")
        self._writers[address] = writer
        try:
            while data := await reader.read(65536):
                self._received(data, address)
        except (ConnectionError, OSError):
            pass
        finally:
            self._writers.pop(address, None)
            self._forget(address)
            writer.close()
            if task is not None:
                self._tasks.discard(task)

    def _targets(self) -> list[Any]:
        return list(self._writers)

    def _write(self, data: bytes, address: Any) -> None:
        writer = self._writers.get(address)
        if writer is None or writer.is_closing():
            return
        if writer.transport.get_write_buffer_size() > TCP_BACKLOG_LIMIT:
            return  # the peer does not read: drop, as a full serial buffer would
        self.bytes_out += len(data)
        writer.write(data)

    def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for writer in list(self._writers.values()):
            writer.close()
        for task in list(self._tasks):
            task.cancel()


class MemoryEndpoint(Endpoint):
    """memory://NAME: one in-process ground station, no socket (see Sitl.attach_memory_link).
    Frames go out through `to_gcs` on the next loop iteration, in order."""

    ADDRESS = "memory"
    datagram = True

    def __init__(self, *args: Any, to_gcs: Callable[[bytes], None], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._to_gcs = to_gcs
        self._closed = False

    @property
    def bound_url(self) -> str:
        return f"memory://{self.host}"

    def feed(self, data: bytes) -> None:
        """Bytes from the ground station."""
        if not self._closed:
            self._received(data, self.ADDRESS)

    def _targets(self) -> list[Any]:
        return [] if self._closed else [self.ADDRESS]

    def _write(self, data: bytes, address: Any) -> None:
        self.bytes_out += len(data)
        asyncio.get_running_loop().call_soon(self._to_gcs, data)

    async def start(self) -> None:
        pass

    def close(self) -> None:
        self._closed = True


def make_endpoint(url: str, system_id: int, faults: FaultSettings, seed: int,
                  time_scale: float, on_message: Callable[[Any, Peer], None],
                  signing: mavlink.MAVLinkSigning | None = None) -> Endpoint:
    scheme, _, _ = parse_url(url)
    cls = TcpServerEndpoint if scheme == "tcpin" else UdpEndpoint
    return cls(url, system_id, faults, seed, time_scale, on_message, signing)
