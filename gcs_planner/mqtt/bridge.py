"""MqttBridge: telemetry, retained status and plan out, typed commands in, never in the way.

The caller only ever touches in-memory state (latest telemetry sample, pending status
snapshots, latest plan); one background task owns the broker connection, reconnecting
with capped exponential backoff for as long as the bridge is open. The bridge is the one
place telemetry is rate-limited: callers publish every sample. All pacing uses the event
loop's clock (loop.time(), asyncio.sleep), so it follows a virtual-time loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import secrets
import ssl
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Mapping
from types import TracebackType
from typing import Any

import aiomqtt
from aiomqtt.exceptions import MqttConnectError

from ..mission.model import MqttSettings
from .login import BrokerLogin, settings_login
from .protocol import Command, CommandError, Topics, command_name, encode_json, parse_command
from .throttle import LatestThrottle

log = logging.getLogger(__name__)

STATUS_MIN_INTERVAL_S = 0.25
"""Progress-only status updates are coalesced to at most 4 a second; phase changes and
acknowledgements all go out."""
CLOSE_TIMEOUT_S = 2.0
COMMAND_QUEUE_SIZE = 64


def new_run_id() -> str:
    """This agent's run on the status topic: its start (UTC) and a random tag, so a retained
    status left by an earlier run is never read as this one's."""
    started = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return f"{started}-{secrets.token_hex(3)}"


@dataclasses.dataclass(frozen=True)
class _Status:
    phase: str
    progress: float | None
    error: str | None
    time: float
    run: str
    ack: dict[str, Any] | None = None

    def payload(self) -> bytes:
        return encode_json(dataclasses.asdict(self))

    def same_but_progress(self, other: _Status) -> bool:
        """The same phase, error and answer (but for their times): the later replaces this one
        before it is sent (a flood of one refusal goes out once, as its latest)."""
        def answer(status: _Status) -> dict[str, Any] | None:
            return None if status.ack is None else {**status.ack, "time": None}
        return (self.phase, self.error, answer(self)) == (other.phase, other.error, answer(other))


class _ThreadsafeEvent:
    """An asyncio.Event any thread may set; sets from other threads are coalesced."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._lock = threading.Lock()
        self._scheduled = False

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Called on the loop's thread: later sets from other threads go through `loop`."""
        self._loop, self._loop_thread = loop, threading.get_ident()

    def set(self) -> None:
        loop = self._loop
        if loop is None:
            return  # not started: the first connection publishes everything anyway
        if threading.get_ident() == self._loop_thread:
            self.event.set()
            return
        with self._lock:
            if self._scheduled:
                return
            self._scheduled = True
        with contextlib.suppress(RuntimeError):  # the loop has closed: nothing left to wake
            loop.call_soon_threadsafe(self._set_in_loop)

    def _set_in_loop(self) -> None:
        with self._lock:
            self._scheduled = False
        self.event.set()


REFUSED_LOGIN_CODES = {4, 5, 134, 135}
"""CONNACK codes of a refused login: 3.1.1 bad user name or password, not authorised; 5.0 the
same."""


def connection_failure(exc: BaseException) -> str:
    """One line saying why a connection failed; a refused login says so in words."""
    while isinstance(exc, BaseExceptionGroup):
        exc = exc.exceptions[0]
    code = getattr(exc, "rc", None)
    code = getattr(code, "value", code)
    if isinstance(exc, MqttConnectError) and code in REFUSED_LOGIN_CODES:
        return f"login refused ({exc}): check the user name and password"
    if isinstance(exc, ssl.SSLError):
        return f"TLS failed: {getattr(exc, 'reason', None) or exc}".splitlines()[0]
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


class MqttBridge:
    """`async with MqttBridge(settings) as bridge:` publish_* from anywhere, read `bridge.commands`.

    The publish_* methods are synchronous, cheap, never raise on network trouble and are
    safe to call from any thread (e.g. a planner's progress callback in a worker thread).
    """

    def __init__(self, settings: MqttSettings, login: BrokerLogin | None = None) -> None:
        """`login` None: read the settings' password and TLS files now (MissionError if bad)."""
        self.settings = settings
        self.login = settings_login(settings) if login is None else login
        self.address = self.login.address
        self.topics = Topics.of(settings.prefix, settings.vehicle)
        self.commands: asyncio.Queue[Command] = asyncio.Queue(COMMAND_QUEUE_SIZE)
        """Typed commands (Abort, Pause, Resume, Goto) in arrival order."""
        self.connection_count = 0
        """Successful connections so far (reconnections included)."""
        self.last_connection_error: str | None = None
        """Why the latest connection attempt or session failed; None once connected."""
        self._warned_error: str | None = None

        self._client_id = f"gcs-planner-{settings.vehicle}-{secrets.token_hex(4)}"
        self._lock = threading.Lock()
        self.run_id = new_run_id()
        """Names this run in every status (the last will's too)."""
        self._status = _Status("starting", 0.0, None, time.time(), self.run_id)
        # Every answer goes out: a round of at most the command queue's size fits.
        self._status_pending: deque[_Status] = deque(maxlen=COMMAND_QUEUE_SIZE)
        self._plan: dict[str, Any] | None = None
        self._plan_version = 0
        self._plan_sent_version = 0
        self._telemetry: LatestThrottle[dict[str, Any]] = LatestThrottle(settings.telemetry_hz)
        self._telemetry_offered = _ThreadsafeEvent()
        self._wake = _ThreadsafeEvent()
        """Set when there is retained state (status, plan) to send, or the bridge is closing."""
        self._connected = asyncio.Event()
        self._stopping = False
        self._runner: asyncio.Task[None] | None = None

    # ----- the caller's side: cheap, synchronous, thread-safe -----

    def publish_telemetry(self, sample: Mapping[str, Any]) -> None:
        """Offer a sample (shallow copy, stamped with "time" if it has none); call it for every
        sample: the latest goes out, at most telemetry_hz of the event loop's clock."""
        copy = dict(sample)
        copy.setdefault("time", time.time())
        with self._lock:
            self._telemetry.offer(copy)
        self._telemetry_offered.set()

    def publish_status(self, phase: str, progress: float | None,
                       error: str | None = None) -> None:
        """Set the retained status. `error` None keeps the last error while the phase stays
        (a later phase clears it), a string replaces it; progress None: not running."""
        if progress is not None:
            progress = min(max(float(progress), 0.0), 1.0) if math.isfinite(progress) else 0.0
        with self._lock:
            last_status = self._status
            if error is None and phase == last_status.phase:
                error = last_status.error
            self._set_status(dataclasses.replace(last_status, phase=str(phase),
                                                 progress=progress, error=error,
                                                 time=time.time()))

    def acknowledge(self, command: str | None, accepted: bool, detail: str) -> None:
        """Answer a command on the status topic: `ack` {command, accepted, detail, time}
        (command None: one that could not be read)."""
        now = time.time()
        with self._lock:
            ack = {"command": command, "accepted": bool(accepted), "detail": detail, "time": now}
            self._set_status(dataclasses.replace(self._status, ack=ack, time=now))

    def _set_status(self, status: _Status) -> None:
        """Under the lock: the new status, queued to go out; a progress-only change replaces
        the pending one (the latest wins)."""
        last = self._status_pending[-1] if self._status_pending else None
        if last is not None and last.same_but_progress(status):
            self._status_pending[-1] = status
        else:
            self._status_pending.append(status)
        self._status = status
        self._wake.set()

    def publish_plan(self, plan: Mapping[str, Any]) -> None:
        """Set the retained plan (shallow copy, stamped with "time" if it has none)."""
        copy = dict(plan)
        copy.setdefault("time", time.time())
        with self._lock:
            self._plan = copy
            self._plan_version += 1
        self._wake.set()

    async def iter_commands(self) -> AsyncIterator[Command]:
        """`async for command in bridge.iter_commands():` the same values as `bridge.commands`."""
        while True:
            yield await self.commands.get()

    @property
    def status(self) -> dict[str, Any]:
        """The current status as published: phase, progress, error, time."""
        return dataclasses.asdict(self._status)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self) -> None:
        """Return once connected, subscribed to commands and the retained state is published."""
        await self._connected.wait()

    # ----- lifetime -----

    async def __aenter__(self) -> MqttBridge:
        loop = asyncio.get_running_loop()
        self._wake.bind(loop)
        self._telemetry_offered.bind(loop)
        self._runner = asyncio.create_task(self._run(), name=f"mqtt-bridge-{self.settings.vehicle}")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Publish status "offline" (no progress, no error: the run has ended) if connected;
        disconnect."""
        runner = self._runner
        if runner is None or runner.done():
            return
        self.publish_status("offline", None)
        self._stopping = True
        self._wake.set()
        if self.connected:
            await asyncio.wait([runner], timeout=CLOSE_TIMEOUT_S)
        while not runner.done():
            # A frozen broker may hold the client's own disconnect: cancel again until it gives up.
            runner.cancel()
            await asyncio.wait([runner], timeout=0.5)

    # ----- the background task -----

    async def _run(self) -> None:
        delay = self.settings.reconnect_min_s
        while not self._stopping:
            connections = self.connection_count
            try:
                await self._session()
            except Exception as exc:  # nothing from the broker may reach the flight
                self._note_failure(exc)
            self._connected.clear()
            if self._stopping:
                return
            if connections != self.connection_count:
                delay = self.settings.reconnect_min_s
            await asyncio.sleep(delay)
            delay = min(2 * delay, self.settings.reconnect_max_s)

    def _note_failure(self, exc: BaseException) -> None:
        error = connection_failure(exc)
        self.last_connection_error = error
        # A new kind of failure is worth a warning; retries failing the same way stay quiet.
        level = logging.DEBUG if error == self._warned_error else logging.WARNING
        self._warned_error = error
        log.log(level, "MQTT broker %s: %s (the flight goes on; retrying with backoff)",
                self.address.display, error)

    async def _session(self) -> None:
        address, settings = self.address, self.settings
        client = aiomqtt.Client(
            address.host, address.port,
            username=address.username, password=self.login.password,
            identifier=self._client_id,
            will=aiomqtt.Will(self.topics.status, self._offline_payload(), qos=1, retain=True),
            clean_session=True,  # commands sent while we were away are stale: do not queue them
            keepalive=settings.keepalive_s,
            timeout=settings.keepalive_s,
            tls_context=self.login.tls,
            max_queued_incoming_messages=COMMAND_QUEUE_SIZE,
            logger=log.getChild("client"),
        )
        async with client:
            await client.subscribe(self.topics.command, qos=1)
            await self._publish_retained(client, republish=True)
            self.connection_count += 1
            self.last_connection_error = self._warned_error = None
            self._connected.set()
            log.info("MQTT connected to %s as %s", address.display, self._client_id)
            tasks = [
                asyncio.create_task(self._receive_commands(client)),
                asyncio.create_task(self._send_telemetry(client)),
                asyncio.create_task(self._send_retained(client)),
            ]
            try:
                done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for task in tasks:
                    task.cancel()
                await asyncio.wait(tasks)
            for task in done:
                task.result()  # re-raise the failure that ended the session

    def _offline_payload(self) -> bytes:
        return _Status("offline", None, None, time.time(), self.run_id).payload()

    async def _publish_retained(self, client: aiomqtt.Client, *, republish: bool) -> None:
        """Pending status snapshots in order, the plan if new; with `republish`, all of it."""
        with self._lock:
            statuses = list(self._status_pending)
            self._status_pending.clear()
            if republish and not statuses:
                statuses = [self._status]
            plan, version = self._plan, self._plan_version
        for status in statuses:
            await client.publish(self.topics.status, status.payload(), qos=1, retain=True)
        if plan is not None and (republish or version != self._plan_sent_version):
            await client.publish(self.topics.plan, encode_json(plan), qos=1, retain=True)
            self._plan_sent_version = version

    async def _send_retained(self, client: aiomqtt.Client) -> None:
        while True:
            await self._wake.event.wait()
            self._wake.event.clear()
            await self._publish_retained(client, republish=False)
            with self._lock:
                if self._stopping and not self._status_pending:
                    return  # "offline" is out: the session ends with a clean DISCONNECT
            await asyncio.sleep(STATUS_MIN_INTERVAL_S)

    async def _send_telemetry(self, client: aiomqtt.Client) -> None:
        loop = asyncio.get_running_loop()
        offered = self._telemetry_offered.event
        while True:
            offered.clear()  # before looking: a sample offered from now on sets it again
            with self._lock:
                now = loop.time()
                sample, wait_s = self._telemetry.take(now), self._telemetry.wait_s(now)
            if sample is not None:
                await client.publish(self.topics.telemetry, encode_json(sample), qos=0)
            elif wait_s is None:
                await offered.wait()  # nothing new: repeating a sample would look like fresh data
            else:
                await asyncio.sleep(wait_s)  # samples offered meanwhile replace the pending one

    async def _receive_commands(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            self._accept_command(message.payload, retained=message.retain)

    def _accept_command(self, payload: object, *, retained: bool) -> None:
        if payload in (b"", "", None):
            return  # an empty message is how MQTT clears a retained one: not a command
        if retained:
            self._reject(f"ignored a retained command: clear the retained message on "
                         f"{self.topics.command}")
            return
        if not isinstance(payload, (bytes, bytearray, str)):
            payload = str(payload)
        try:
            command = parse_command(payload)
        except CommandError as exc:
            self._reject(f"command rejected: {exc}")
            return
        try:
            self.commands.put_nowait(command)
        except asyncio.QueueFull:
            self._reject(f"command dropped: {COMMAND_QUEUE_SIZE} commands are still unread",
                         command_name(command))
            return
        log.info("MQTT command %s", command)

    def _reject(self, message: str, command: str | None = None) -> None:
        log.warning("MQTT %s", message)
        self.acknowledge(command, False, message)
