"""`MavlinkConnection`: pymavlink's codec over an asyncio transport, with message fan-out.

One reader task parses what the transport receives (surviving garbage and bad CRCs) and hands
every message to synchronous listeners and to any number of `Subscription` queues, so several
consumers see the same message. The first autopilot HEARTBEAT fixes the target system and the
flavor (PX4 or ArduPilot); afterwards a missing heartbeat for `heartbeat_timeout_s` sets
`link_lost`. We send a MAV_TYPE_GCS heartbeat every `heartbeat_interval_s`. Sending never blocks.

Time: everything reads the event loop's clock through `conn.clock` (a `VehicleClock`), never
`time.monotonic`, so a test's virtual-time loop drives it all. Protocol durations (command and
mission timeouts, retry pacing, `heartbeat_interval_s`, setpoint rates) are vehicle seconds,
turned into loop seconds by `conn.clock.loop_s` (divided by the speedup of a sped-up SITL).
`heartbeat_timeout_s` and plumbing waits (`wait_heartbeat`, `recv`, `Subscription.get`,
`Telemetry.next`) are loop seconds. Only MAVLink 2 signing timestamps use wall time, as they must.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import stat
import string
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError, MissionError
from .clock import PERIOD_FLOOR_S, LoopSeconds, VehicleClock, VehicleSeconds
from .framing import FrameParser, SigningCodec
from .transport import Transport, make_transport
from .urls import parse_url

if TYPE_CHECKING:
    from ..mission.model import LinkSettings

log = logging.getLogger("gcs_planner.link")



class Message(Protocol):
    """A pymavlink message (pymavlink has no types): the header's getters are typed, the
    fields (a different set per message type) are Any."""

    def get_type(self) -> str: ...
    def get_srcSystem(self) -> int: ...
    def get_srcComponent(self) -> int: ...
    def __getattr__(self, name: str) -> Any: ...


Predicate = Callable[[Message], bool]

PX4 = "px4"
ARDUPILOT = "ardupilot"
GENERIC = "generic"
_FLAVORS = {mavlink.MAV_AUTOPILOT_PX4: PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}
LOOP_STALL_S = 0.1
"""Loop seconds: a loss timer firing this late means our own event loop was blocked."""
_SIGNING_EPOCH_S = 1420070400  # MAVLink 2 signing timestamps count 10 us units from 2015-01-01
_STATUSTEXT_KEPT = 200
REFUSED_FOR_S = 5.0
"""A TCP vehicle refusing connections this long (loop s) is not there: say so at once."""
REFUSED_CHECK_S = 0.25
MODE_COMMANDS = frozenset({
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_MISSION_START,
    mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_PAUSE_CONTINUE,
    mavlink.MAV_CMD_NAV_TAKEOFF})
"""Commands after which the autopilot picks its modes itself (see `requested_mode`), but
MISSION_START (it asks for the mission mode) and an ArduPilot take-off (it stays in GUIDED)."""
CLAIM_CUSTOM_MODE = 0x47435350
"""custom_mode of our GCS HEARTBEAT once we fly the vehicle ("GCSP"; 0 before): a ground
station's custom_mode means nothing to an autopilot, and another agent hearing it (PX4 forwards
heartbeats between its links, ArduPilot routes them) knows at once that the vehicle is taken."""
_MISSION_MODE: dict[str | None, int] = {PX4: 4 << 16 | 4 << 24, ARDUPILOT: 3}
"""custom_mode of AUTO.MISSION (PX4) and AUTO (ArduPilot)."""


def read_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte MAVLink signing key in the file (64 hex digits, or 32 raw bytes).
    MissionError (exit 2) unless it exists, is private to its owner (no group or other
    permission bits) and holds a key; the message never shows the file's content.
    (sitl_stub.transport.read_key_file is the stub's twin: the stub imports nothing of ours.)"""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO must not block us
    except OSError as exc:
        if len(str(path)) == 64 and all(c in string.hexdigits for c in str(path)):
            raise MissionError("signing key file: that is a key, not a file name; keep the key "
                               "in a file only its owner may read") from None  # never echo it
        raise MissionError(f"signing key file {path}: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise MissionError(f"signing key file {path}: not a regular file")
        if mode & 0o077:
            raise MissionError(f"signing key file {path}: group or others may read it (mode "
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
        raise MissionError(f"signing key file {path}: expected 64 hex digits or 32 raw bytes")
    return key


async def cancel_tasks(*tasks: asyncio.Task | None) -> None:
    """Cancel tasks and wait until they are gone (whatever they raised)."""
    live = [task for task in tasks if task is not None]
    for task in live:
        task.cancel()
    for task in live:
        try:
            await task
        except (asyncio.CancelledError, Exception):
            pass


class Subscription:
    """A queue of the messages of some types (all types if none given), oldest dropped when full.

    Use as a context manager (sync or async) so it unsubscribes; iterate with `async for`.
    """

    def __init__(self, conn: MavlinkConnection, types: frozenset[str] | None, maxsize: int) -> None:
        self.types = types
        self.dropped = 0
        self.closed = False
        self._conn = conn
        self._queue: deque[Message] = deque(maxlen=maxsize)
        self._waiter: asyncio.Future[None] | None = None

    def _put(self, msg: Message) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append(msg)
        self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def get(
        self, timeout: float | None = None, predicate: Predicate | None = None
    ) -> Message | None:
        """The next queued message passing `predicate` (others dropped); None on timeout (loop
        seconds) or close."""
        loop = asyncio.get_running_loop()
        clock = self._conn.clock
        deadline = None if timeout is None else LoopSeconds(clock.now() + timeout)
        while True:
            while self._queue:
                msg = self._queue.popleft()
                if predicate is None or predicate(msg):
                    return msg
            if self.closed:
                return None
            remaining = None if deadline is None else clock.left(deadline)
            if remaining is not None and remaining <= 0:
                return None
            self._waiter = loop.create_future()
            timer = None if remaining is None else loop.call_later(remaining, self._wake)
            try:
                await self._waiter
            finally:
                self._waiter = None
                if timer is not None:
                    timer.cancel()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._conn._unsubscribe(self)
            self._wake()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> Subscription:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Message:
        msg = await self.get()
        if msg is None:
            raise StopAsyncIteration
        return msg


class _TransportWriter:
    """The file-like object pymavlink's codec writes packed frames to."""

    def __init__(self, conn: MavlinkConnection) -> None:
        self.conn = conn

    def write(self, data: bytes) -> None:
        if self.conn.transport is not None:
            self.conn.transport.send(data)


class MavlinkConnection:
    """An open MAVLink link to one vehicle. `async with MavlinkConnection(url) as conn: ...`"""

    def __init__(
        self,
        url: str | None = None,
        *,
        transport: Transport | None = None,
        clock: VehicleClock | None = None,
        system_id: int = 255,
        component_id: int = 190,
        heartbeat_interval_s: float = 1.0,
        heartbeat_timeout_s: float = 3.0,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        target_system: int | None = None,
        target_component: int | None = None,
    ) -> None:
        self.clock = clock if clock is not None else VehicleClock()
        """Vehicle time from the event loop's: every protocol duration goes through it."""
        if transport is not None:
            self.url = transport.url
        elif url is not None:
            self.url = parse_url(url)
        else:
            raise LinkError("no link URL and no transport")
        self.system_id = system_id
        self.component_id = component_id
        self.heartbeat_interval_s = heartbeat_interval_s
        """Our heartbeat period, vehicle seconds."""
        self.heartbeat_timeout_s = heartbeat_timeout_s
        """Silence after which the link counts as lost, loop seconds."""
        self.target_system = target_system
        """System id of the autopilot: given, or taken from its first HEARTBEAT."""
        self.target_component = target_component
        self.flavor: str | None = None
        """"px4", "ardupilot" or "generic", from the autopilot's HEARTBEAT; None before it."""
        self.autopilot: int | None = None
        self.vehicle_type: int | None = None
        self.last_heartbeat: Message | None = None
        self.received_types: set[str] = set()
        """Every message type received so far (from anyone)."""
        self.statustexts: deque[tuple[LoopSeconds, int, str]] = deque(maxlen=_STATUSTEXT_KEPT)
        """(loop time, severity, text) of the target's STATUSTEXT messages, newest last."""
        self.link_alive = asyncio.Event()
        """Set while the target's heartbeats arrive within heartbeat_timeout_s."""
        self.link_lost = asyncio.Event()
        """Set once heartbeats stopped for heartbeat_timeout_s (cleared when they resume)."""
        self.transport: Transport | None = transport
        self.codec = SigningCodec(_TransportWriter(self), system_id, component_id)
        self._signing = signing_key is not None
        if signing_key is not None:  # then unsigned and badly signed input is dropped
            if len(signing_key) != 32:
                raise LinkError(f"MAVLink signing key must be 32 bytes, got {len(signing_key)}")
            signing = self.codec.signing
            signing.secret_key = bytes(signing_key)
            signing.sign_outgoing = True
            signing.link_id = signing_link_id
        self.last_command_t = LoopSeconds(-math.inf)
        """Loop time of the last command (COMMAND_LONG/INT, SET_MODE) we sent."""
        self.sent_commands: dict[int, LoopSeconds] = {}
        """Loop time we last sent each command (MAV_CMD; a SET_MODE under the ids it is
        acknowledged with): a COMMAND_ACK to us of one we did not send is someone else's."""
        self.last_mission_t = LoopSeconds(-math.inf)
        """Loop time of the last mission-protocol message (MISSION_COUNT, _ITEM_INT, _REQUEST,
        _ACK, _CLEAR_ALL ...) we sent: the vehicle's outside our transfers answer another."""
        self.sent_heartbeats = 0
        """Our own HEARTBEATs sent (no autopilot sends them back to the link they came from)."""
        self.requested_mode: int | None = None
        """custom_mode we last asked for, until a command lets the autopilot choose its modes
        (take-off, land, RTL, mission start...): leaving it unasked is someone else's doing."""
        self._parser = FrameParser(self.codec)
        self._listeners: dict[str | None, list[Callable[[Message], None]]] = {}
        self._subscriptions: dict[str | None, set[Subscription]] = {}
        self._target_found = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self._loss_timer: asyncio.TimerHandle | None = None
        self._opened_at = LoopSeconds(0.0)
        self._heartbeat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )

    @classmethod
    def from_settings(
        cls,
        settings: LinkSettings,
        url: str | None = None,
        *,
        clock: VehicleClock | None = None,
        transport: Transport | None = None,
    ) -> MavlinkConnection:
        """Configured from a mission's link section (url overrides link.url, a transport both);
        `clock`: the vehicle's (a sped-up SITL's: VehicleClock(speedup)), real time if None."""
        url = url or settings.url
        if url is None and transport is None:
            raise LinkError("no link URL: set link.url or pass --connect")
        key_file = settings.signing_key_file
        key = None if key_file is None else read_signing_key(key_file)
        return cls(
            url,
            transport=transport,
            clock=clock,
            system_id=settings.system_id,
            component_id=settings.component_id,
            heartbeat_interval_s=settings.heartbeat_interval_s,
            heartbeat_timeout_s=settings.heartbeat_timeout_s,
            signing_key=key,
        )

    # --- lifecycle -------------------------------------------------------------------------

    async def open(self) -> MavlinkConnection:
        """Open the transport and start the reader and heartbeat tasks (again: no-op)."""
        if self._tasks:
            return self
        if self.transport is None:
            self.transport = make_transport(self.url)
        await self.transport.open()
        self._opened_at = self.clock.now()
        self._tasks = [
            asyncio.create_task(self._read_loop(), name=f"mavlink-read {self.url}"),
            asyncio.create_task(self._heartbeat_loop(), name=f"mavlink-heartbeat {self.url}"),
        ]
        return self

    async def close(self) -> None:
        await cancel_tasks(*self._tasks)
        self._tasks = []
        if self._loss_timer is not None:
            self._loss_timer.cancel()
        if self.transport is not None:
            self.transport.close()
        for subs in list(self._subscriptions.values()):
            for sub in list(subs):
                sub.close()

    async def __aenter__(self) -> MavlinkConnection:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Bound (host, port) of a udp/tcp link: with port 0 in the URL, where to point the peer."""
        return None if self.transport is None else self.transport.local_address

    @property
    def stats(self) -> dict[str, int]:
        """Counters: messages received and sent, bytes skipped, frames rejected, sends dropped."""
        return {
            "received": self._parser.messages,
            "sent": self.codec.total_packets_sent,
            "skipped_bytes": self._parser.skipped_bytes,
            "rejected_frames": self._parser.rejected_frames,
            "dropped_tx": 0 if self.transport is None else self.transport.dropped_tx,
        }

    def time_boot_ms(self) -> int:
        """Loop time since we opened, in ms, for the time_boot_ms fields of what we send."""
        return int((self.clock.now() - self._opened_at) * 1000) & 0xFFFFFFFF

    # --- sending ---------------------------------------------------------------------------

    def send(self, msg: Message) -> None:
        """Pack with our ids (and signature) and hand to the transport; never blocks."""
        if self._signing:
            # Keep the signing clock near wall time so a peer that restarts accepts our stream.
            now = int((time.time() - _SIGNING_EPOCH_S) * 100_000)
            self.codec.signing.timestamp = max(self.codec.signing.timestamp, now)
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
            self._note_command(msg, kind)
        elif kind.startswith("MISSION_") and kind != "MISSION_SET_CURRENT":
            self.last_mission_t = self.clock.now()
        self.codec.send(msg)

    def claim(self) -> None:
        """From now on our heartbeat says we fly the vehicle (CLAIM_CUSTOM_MODE); one at once."""
        self._heartbeat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, CLAIM_CUSTOM_MODE,
            mavlink.MAV_STATE_ACTIVE, 3)
        self.send(self._heartbeat)
        self.sent_heartbeats += 1

    def _note_command(self, msg: Message, kind: str) -> None:
        self.last_command_t = self.clock.now()
        if kind == "SET_MODE":  # acknowledged as DO_SET_MODE (PX4) or as SET_MODE's id (ArduPilot)
            for command in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAVLINK_MSG_ID_SET_MODE):
                self.sent_commands[command] = self.last_command_t
        else:
            self.sent_commands[msg.command] = self.last_command_t
        if kind == "SET_MODE":
            self.requested_mode = msg.custom_mode
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = (int(p) if math.isfinite(p) else 0 for p in (msg.param2, msg.param3))
            self.requested_mode = (
                (main & 0xFF) << 16 | (sub & 0xFF) << 24 if self.flavor == PX4 else main
            )
        elif msg.command == mavlink.MAV_CMD_MISSION_START:
            self.requested_mode = _MISSION_MODE.get(self.flavor)
        elif msg.command == mavlink.MAV_CMD_NAV_TAKEOFF and self.flavor == ARDUPILOT:
            pass
        elif msg.command in MODE_COMMANDS:
            self.requested_mode = None

    # --- receiving -------------------------------------------------------------------------

    def subscribe(self, *types: str, maxsize: int = 256) -> Subscription:
        """A queue of every message of these types (every message if none) from now on."""
        sub = Subscription(self, frozenset(types) if types else None, maxsize)
        for key in types or (None,):
            self._subscriptions.setdefault(key, set()).add(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        for key in sub.types or (None,):
            self._subscriptions.get(key, set()).discard(sub)

    def add_listener(self, callback: Callable[[Message], None], *types: str) -> Callable[[], None]:
        """Call `callback(msg)` synchronously for each message of these types (all if none).
        Returns a function that removes the listener."""
        keys: Iterable[str | None] = types or (None,)
        for key in keys:
            self._listeners.setdefault(key, []).append(callback)

        def remove() -> None:
            for key in keys:
                if callback in self._listeners.get(key, []):
                    self._listeners[key].remove(callback)

        return remove

    def require_target(self) -> tuple[int, int]:
        """(system, component) of the vehicle; LinkError before its first heartbeat."""
        if self.target_system is None:
            raise LinkError(f"{self.url}: no vehicle yet (wait for its heartbeat first)")
        return self.target_system, self.target_component or mavlink.MAV_COMP_ID_AUTOPILOT1

    def is_from_target(self, msg: Message) -> bool:
        """True if msg comes from the autopilot (any sender while the target is unknown)."""
        if self.target_system is None:
            return True
        if msg.get_srcSystem() != self.target_system:
            return False
        return self.target_component is None or msg.get_srcComponent() == self.target_component

    def is_for_us(self, msg: Message) -> bool:
        """False for messages addressed to another system or component (target fields, if any)."""
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.system_id) and component in (0, self.component_id)

    async def recv(
        self,
        types: str | tuple[str, ...],
        predicate: Predicate | None = None,
        timeout: float = 1.0,
        from_target: bool = True,
    ) -> Message:
        """The next message of `types` (arriving after this call) passing the filters.
        LinkError after `timeout` loop seconds. To avoid missing a reply, subscribe before
        sending the request."""
        names = (types,) if isinstance(types, str) else tuple(types)
        with self.subscribe(*names) as sub:
            msg = await sub.get(timeout, self._filter(predicate, from_target))
        if msg is None:
            raise LinkError(f"no {'/'.join(names)} from {self.url} within {timeout:g} s")
        return msg

    def _filter(self, predicate: Predicate | None, from_target: bool) -> Predicate:
        def accept(msg: Message) -> bool:
            if from_target and not self.is_from_target(msg):
                return False
            return self.is_for_us(msg) and (predicate is None or predicate(msg))

        return accept

    async def wait_heartbeat(self, timeout: float) -> Message:
        """Wait for the autopilot's first HEARTBEAT (sets target, flavor); LinkError after
        `timeout` loop seconds."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        try:
            async with asyncio.timeout(timeout):  # wait_for may lose a cancellation (3.11)
                while not self._target_found.is_set():
                    self._raise_if_refused(timeout - (deadline - loop.time()))
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(REFUSED_CHECK_S):
                            await self._target_found.wait()
        except TimeoutError:
            hint = (
                ""
                if self.transport is None or self.transport.connected
                else f" ({self.transport.status})"
            )
            raise LinkError(f"no heartbeat from {self.url} within {timeout:g} s{hint}") from None
        assert self.last_heartbeat is not None
        return self.last_heartbeat

    def _raise_if_refused(self, waited_s: float) -> None:
        """A TCP peer that refuses every connection for REFUSED_FOR_S: nothing listens there,
        no need to wait out the whole connect timeout."""
        refused_since = None if self.transport is None else self.transport.refused_since
        if refused_since is not None and self.clock.now() - refused_since >= REFUSED_FOR_S:
            raise LinkError(f"{self.url}: connection refused for {waited_s:.0f} s: nothing "
                            "listens there (is the vehicle or simulator running?)")

    def statustext_since(self, t: float) -> str | None:
        """The newest STATUSTEXT received after loop time t, if any (to explain a refusal)."""
        if self.statustexts and self.statustexts[-1][0] >= t:
            return self.statustexts[-1][2]
        return None

    # --- internals -------------------------------------------------------------------------

    async def _read_loop(self) -> None:
        assert self.transport is not None
        datagram = self.transport.datagram
        while True:
            try:
                chunk = await self.transport.receive()
            except LinkError:
                return
            messages = self._parser.feed(chunk, datagram)
            if any(self.is_from_target(msg) for msg in messages):
                # udpin replies go to the vehicle's address, never to a sender of garbage,
                # of badly signed frames or of other systems' frames.
                self.transport.adopt_sender()
            for msg in messages:
                self._dispatch(msg)

    async def _heartbeat_loop(self) -> None:
        while True:
            self.send(self._heartbeat)
            self.sent_heartbeats += 1
            await self.clock.sleep(VehicleSeconds(self.heartbeat_interval_s), PERIOD_FLOOR_S)

    def _dispatch(self, msg: Message) -> None:
        kind = msg.get_type()
        self.received_types.add(kind)
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif kind == "STATUSTEXT" and self.is_from_target(msg):
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.statustexts.append((self.clock.now(), msg.severity, text))
        # Listeners first: a queue consumer then finds the telemetry already updated.
        for callback in (*self._listeners.get(kind, ()), *self._listeners.get(None, ())):
            try:
                callback(msg)
            except Exception:  # one faulty consumer must not stop the link
                log.exception("listener %r failed on %s", callback, kind)
        for sub in (*self._subscriptions.get(kind, ()), *self._subscriptions.get(None, ())):
            sub._put(msg)

    def _on_heartbeat(self, msg: Message) -> None:
        if self.flavor is None:  # the first autopilot heartbeat (of the given target, if any)
            is_autopilot = msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            if not (is_autopilot and msg.type != mavlink.MAV_TYPE_GCS and self.is_from_target(msg)):
                return
            self.target_system = msg.get_srcSystem()
            self.target_component = msg.get_srcComponent()
            self.autopilot = msg.autopilot
            self.vehicle_type = msg.type
            self.flavor = _FLAVORS.get(msg.autopilot, GENERIC)
            log.info(
                "%s: target %d/%d, flavor %s",
                self.url,
                self.target_system,
                self.target_component,
                self.flavor,
            )
        elif not self.is_from_target(msg):
            return
        self.last_heartbeat = msg
        self._target_found.set()
        self._arm_loss_timer()
        if not self.link_alive.is_set():
            if self.link_lost.is_set():
                log.warning("%s: link regained", self.url)
            self.link_lost.clear()
            self.link_alive.set()

    def _arm_loss_timer(self) -> None:
        if self._loss_timer is not None:
            self._loss_timer.cancel()
        self._loss_timer = asyncio.get_running_loop().call_later(  # loop seconds
            self.heartbeat_timeout_s, self._suspect_lost
        )

    def _suspect_lost(self) -> None:
        assert self._loss_timer is not None
        loop = asyncio.get_running_loop()
        if loop.time() - self._loss_timer.when() > LOOP_STALL_S:
            # The timer fired late: our own loop was blocked (a first JIT compile, a loaded
            # machine), and the vehicle's heartbeats may sit unread in the socket. That is our
            # silence, not the link's: give the reader a full timeout to catch up.
            self._arm_loss_timer()
            return
        # Even on time, a shorter stall may have left datagrams unread (one is read per loop
        # pass): let the reader drain them before calling the link lost. A heartbeat among
        # them re-arms the timer, cancelling this confirmation.
        self._loss_timer = loop.call_later(
            min(LOOP_STALL_S, 0.1 * self.heartbeat_timeout_s), self._declare_lost)

    def _declare_lost(self) -> None:
        log.warning("%s: no heartbeat for %g s: link lost", self.url, self.heartbeat_timeout_s)
        self.link_alive.clear()
        self.link_lost.set()
