"""`gcs-planner web --mqtt`: every vehicle publishing under a topic prefix, from a broker.

Subscribes to PREFIX/+/{status,plan,telemetry} (the MqttBridge's topics, see
gcs_planner/mqtt/__init__.py); the retained status and plan arrive at once, so a vehicle
already flying shows up with its plan. A broker that cannot be reached at start is an error;
one that goes away later is retried with backoff while the page shows what it last knew.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
from collections.abc import Callable
from types import TracebackType

import aiomqtt

from ..errors import LinkError
from ..mqtt.bridge import connection_failure
from ..mqtt.login import BrokerLogin
from .state import FEED_KINDS, LiveState

log = logging.getLogger(__name__)

RECONNECT_MIN_S = 0.5
RECONNECT_MAX_S = 10.0
CONNECT_TIMEOUT_S = 5.0


def vehicle_and_kind(prefix: str, topic: str) -> tuple[str, str] | None:
    """PREFIX/VEHICLE/KIND -> (VEHICLE, KIND) for the kinds the view shows, else None."""
    rest = topic.removeprefix(f"{prefix}/") if prefix else topic
    if prefix and rest == topic:
        return None
    vehicle, sep, kind = rest.partition("/")
    if not sep or not vehicle or kind not in FEED_KINDS:
        return None
    return vehicle, kind


class MqttFeed:
    """`async with MqttFeed(state, login, prefix):` feeds `state` until the block ends.

    Entering connects once and raises LinkError (one line) if the broker cannot be reached or
    refuses the login."""

    def __init__(self, state: LiveState, login: BrokerLogin, prefix: str,
                 warn: Callable[[str], None]) -> None:
        self.state = state
        self.login = login
        self.address = login.address
        self.prefix = prefix
        self.warn = warn
        self._identifier = f"gcs-planner-web-{secrets.token_hex(4)}"
        self._runner: asyncio.Task[None] | None = None

    def _client(self) -> aiomqtt.Client:
        return aiomqtt.Client(
            self.address.host, self.address.port, username=self.address.username,
            password=self.login.password, identifier=self._identifier,
            tls_context=self.login.tls, timeout=CONNECT_TIMEOUT_S, logger=log.getChild("client"))

    async def __aenter__(self) -> MqttFeed:
        client = self._client()
        try:
            await client.__aenter__()
        except (aiomqtt.MqttError, OSError) as exc:
            failure = connection_failure(exc)
            if not failure.startswith(("login refused", "TLS failed")):
                failure = f"unreachable: {failure}"
            raise LinkError(f"MQTT broker {self.address.display} {failure}") from None
        try:
            await self._subscribe(client)
        except aiomqtt.MqttError as exc:
            await client.__aexit__(None, None, None)
            raise LinkError(f"MQTT broker {self.address.display}: subscribing failed: "
                            f"{exc}") from None
        self._runner = asyncio.create_task(self._run(client), name="live-view-mqtt")
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._runner is not None:
            self._runner.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._runner

    async def _subscribe(self, client: aiomqtt.Client) -> None:
        base = f"{self.prefix}/+" if self.prefix else "+"
        await client.subscribe([(f"{base}/{kind}", 1) for kind in FEED_KINDS])

    async def _run(self, client: aiomqtt.Client | None) -> None:
        delay = RECONNECT_MIN_S
        while True:
            try:
                async with contextlib.AsyncExitStack() as stack:
                    if client is None:
                        client = await stack.enter_async_context(self._client())
                        await self._subscribe(client)
                        self.warn(f"MQTT broker {self.address.display}: reconnected")
                    else:  # the first client, connected by __aenter__
                        stack.push_async_exit(client)
                    delay = RECONNECT_MIN_S
                    await self._receive(client)
            except (aiomqtt.MqttError, OSError) as exc:
                self.warn(f"MQTT broker {self.address.display}: {connection_failure(exc)} "
                          f"(retrying in {delay:g} s)")
            client = None
            await asyncio.sleep(delay)
            delay = min(2 * delay, RECONNECT_MAX_S)

    async def _receive(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            found = vehicle_and_kind(self.prefix, message.topic.value)
            if found is None or not message.payload:
                continue  # an empty payload clears a retained message: nothing to show
            try:
                payload = json.loads(message.payload)
            except (TypeError, ValueError, UnicodeDecodeError):
                log.debug("not JSON on %s", message.topic.value)
                continue
            if isinstance(payload, dict):
                self.state.feed(*found, payload)
