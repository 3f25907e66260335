"""MqttBridge against a real Mosquitto: telemetry rate, retained state, will, commands, outages.

Times are the event loop's (the clock the bridge paces itself by); the rate rule itself is
tested on an injected clock in test_mqtt_throttle.py.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
from helpers.mqtt_broker import MOSQUITTO, Mosquitto

from gcs_planner.mission.model import MqttSettings
from gcs_planner.mqtt import Abort, Goto, MqttBridge, Pause, Resume, Topics, telemetry_sample
from gcs_planner.mqtt.bridge import CLOSE_TIMEOUT_S
from gcs_planner.mqtt.throttle import EARLY_S

pytestmark = pytest.mark.skipif(not MOSQUITTO.exists(), reason="needs /usr/sbin/mosquitto")

REPO = Path(__file__).resolve().parents[1]
VEHICLE = "uav-test"
TOPICS = Topics.of("gcs", VEHICLE)


def settings(url: str, **fields: Any) -> MqttSettings:
    return MqttSettings(url=url, vehicle=VEHICLE, reconnect_min_s=0.1, reconnect_max_s=0.4,
                        **fields)


def run(scenario: Coroutine[Any, Any, None], timeout_s: float = 20.0) -> None:
    asyncio.run(asyncio.wait_for(scenario, timeout_s))


@dataclass
class Received:
    at: float
    """Loop time of arrival."""
    topic: str
    data: Any
    retain: bool


class Subscriber:
    """An independent MQTT client recording every message on some topics, with awaitable arrival."""

    def __init__(self, url: str, *topics: str) -> None:
        port = int(url.rsplit(":", 1)[1])
        self.client = aiomqtt.Client("127.0.0.1", port)
        self.topics = topics
        self.messages: list[Received] = []
        self._arrived = asyncio.Event()

    async def __aenter__(self) -> Subscriber:
        await self.client.__aenter__()
        for topic in self.topics:
            await self.client.subscribe(topic, qos=1)
        self._task = asyncio.create_task(self._collect())
        return self

    async def __aexit__(self, *exc: object) -> None:
        self._task.cancel()
        await asyncio.wait([self._task])
        await self.client.__aexit__(None, None, None)

    async def _collect(self) -> None:
        async for message in self.client.messages:
            data = json.loads(message.payload)
            received = Received(asyncio.get_running_loop().time(), str(message.topic), data,
                                message.retain)
            self.messages.append(received)
            self._arrived.set()

    def on(self, topic: str) -> list[Received]:
        return [m for m in self.messages if m.topic == topic]

    async def wait_for(self, topic: str, predicate: Callable[[Any], bool] = lambda d: True,
                       timeout_s: float = 5.0) -> Received:
        seen = 0
        async with asyncio.timeout(timeout_s):
            while True:
                for message in self.messages[seen:]:
                    if message.topic == topic and predicate(message.data):
                        return message
                seen = len(self.messages)
                self._arrived.clear()
                await self._arrived.wait()


def sample(number: int) -> dict[str, Any]:
    data = telemetry_sample(
        position_m=np.array([number * 0.1, 2.0, 10.0], dtype=np.float32),
        velocity_m_s=np.array([1.0, 0.0, 0.0]), yaw_deg=np.float64(45.0),
        lat_deg=-0.3142, lon_deg=-78.4437, alt_m=np.float32(2510.0),
        battery_remaining=np.float32(0.9), battery_voltage_v=15.8, mode="OFFBOARD",
        armed=np.bool_(True),
    )
    data["number"] = np.int64(number)
    return data


STALL_S = 0.5
"""What the 50 Hz caller may lose between two ticks. A network call on the caller's path
stalls it for seconds (a TCP connect, a 10 s keepalive); a loaded machine for tens of ms."""
CALL_S = 0.1
"""Longest publish_* call: a copy and a wake-up, never a socket write."""
BACKOFF_SLACK_S = 0.35
"""Lateness a reconnection delay may show on a loaded machine, below what an uncapped
doubling would add (0.4 s more on the fourth retry)."""


async def publish_at_50_hz(bridge: MqttBridge, stop: asyncio.Event, intervals: list[float],
                           call_times: list[float], *, status: bool = True) -> int:
    """The agent's stand-in: a 50 Hz loop that measures its own period and publish-call cost."""
    loop = asyncio.get_running_loop()
    number, last = 0, loop.time()
    while not stop.is_set():
        await asyncio.sleep(0.02)
        now = loop.time()
        intervals.append(now - last)
        last = now
        number += 1
        before = time.perf_counter()
        bridge.publish_telemetry(sample(number))
        if status and number % 10 == 0:
            bridge.publish_status("fly", number / 1000)
        call_times.append(time.perf_counter() - before)
    return number


def test_telemetry_goes_out_at_most_at_the_rate_latest_sample_last(broker: Mosquitto) -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        async with Subscriber(broker.url, TOPICS.telemetry) as sub, \
                MqttBridge(settings(broker.url, telemetry_hz=10.0)) as bridge:
            await asyncio.wait_for(bridge.wait_connected(), 5)
            stop, intervals, calls = asyncio.Event(), [], []
            started = loop.time()
            caller = asyncio.create_task(publish_at_50_hz(bridge, stop, intervals, calls))
            await asyncio.sleep(2.0)
            stop.set()
            published = await caller
            burst = range(published + 1, published + 11)
            for number in burst:  # without yielding to the loop: only the last can go out
                bridge.publish_telemetry(sample(number))
            last = await sub.wait_for(TOPICS.telemetry, lambda d: d["number"] == burst[-1])
            await asyncio.sleep(0.5)  # what a backlog would still send arrives meanwhile

        received = sub.on(TOPICS.telemetry)
        # Sent no faster than 10 Hz of loop time from the first publish call to the arrival of
        # the last sample (the first goes out at once): however slow the machine, never more.
        allowed = math.floor((last.at - started) / (0.1 - EARLY_S)) + 1
        assert 2 <= len(received) <= allowed, (len(received), allowed)
        numbers = [m.data["number"] for m in received]
        assert numbers == sorted(set(numbers))
        # The latest sample wins: the burst's others were replaced, and nothing drains after it.
        assert numbers[-1] == burst[-1] and not set(burst[:-1]) & set(numbers)
        first = received[0].data
        assert first["local"]["y_m"] == 2.0 and first["armed"] is True
        assert first["battery"]["remaining"] == pytest.approx(0.9)
        assert abs(first["time"] - time.time()) < 10
        assert first["global"]["lat_deg"] == -0.3142
    run(scenario())


def test_status_and_plan_are_retained_in_order_and_seen_by_late_subscribers(
        broker: Mosquitto) -> None:
    plan = {"waypoints": np.array([[0, 0, 5], [10, 5, 8], [20, 20, 10]], dtype=np.float32),
            "length_m": np.float64(31.2), "candidates": ("mutation", "evolution")}

    async def scenario() -> None:
        async with Subscriber(broker.url, TOPICS.status, TOPICS.plan) as live:
            async with MqttBridge(settings(broker.url)) as bridge:
                await asyncio.wait_for(bridge.wait_connected(), 5)
                bridge.publish_status("map", 0.2)
                for i in range(100):  # a planner's progress burst: coalesced, not 100 messages
                    bridge.publish_status("plan", i / 99)
                bridge.publish_plan(plan)
                await asyncio.to_thread(bridge.publish_status, "verify", 1.0)  # from a thread
                await live.wait_for(TOPICS.status, lambda d: d["phase"] == "verify")
                await live.wait_for(TOPICS.plan)

                async with Subscriber(broker.url, TOPICS.status, TOPICS.plan) as late:
                    status = await late.wait_for(TOPICS.status)
                    retained_plan = await late.wait_for(TOPICS.plan)
                bridge.publish_status("land", 0.9, "link degraded")
                bridge.publish_status("land", 0.95)
                await live.wait_for(TOPICS.status, lambda d: d["progress"] == 0.95)
                bridge.publish_status("done", 1.0)
                done = await live.wait_for(TOPICS.status, lambda d: d["phase"] == "done")
                run_id = bridge.run_id
            closed = await live.wait_for(TOPICS.status, lambda d: d["phase"] == "offline")

        phases = [m.data["phase"] for m in live.on(TOPICS.status)]
        assert phases[0] == "starting"
        assert [p for p in phases if p in ("map", "plan", "verify")][:1] == ["map"]
        assert phases.index("map") < phases.index("plan") < phases.index("verify")
        assert phases.count("plan") < 20
        plan_progress = [m.data["progress"] for m in live.on(TOPICS.status)
                         if m.data["phase"] == "plan"]
        assert plan_progress[-1] == 1.0
        assert status.retain and status.data["phase"] == "verify"
        assert status.data["progress"] == 1.0 and status.data["error"] is None
        assert retained_plan.retain
        assert retained_plan.data["waypoints"] == [[0, 0, 5], [10, 5, 8], [20, 20, 10]]
        assert retained_plan.data["length_m"] == 31.2
        assert retained_plan.data["candidates"] == ["mutation", "evolution"]
        assert "time" in retained_plan.data
        # An error lasts while its phase does; a later phase clears it.
        degraded = [m.data for m in live.on(TOPICS.status) if m.data["phase"] == "land"]
        assert degraded and all(d["error"] == "link degraded" for d in degraded)
        assert done.data["error"] is None
        # Every status names the run; a clean close says offline, not running, no error.
        assert {m.data["run"] for m in live.on(TOPICS.status)} == {run_id}
        assert closed.data["progress"] is None and closed.data["error"] is None
    run(scenario())


WILL_SCRIPT = """
import asyncio, sys
from gcs_planner.mission.model import MqttSettings
from gcs_planner.mqtt import MqttBridge

async def main():
    settings = MqttSettings(url=sys.argv[1], vehicle=sys.argv[2])
    async with MqttBridge(settings) as bridge:
        bridge.publish_status("fly", 0.5)
        await bridge.wait_connected()
        print("connected", flush=True)
        await asyncio.Event().wait()

asyncio.run(main())
"""


def test_last_will_says_offline_when_the_bridge_process_dies(broker: Mosquitto) -> None:
    async def scenario() -> None:
        process = await asyncio.create_subprocess_exec(
            sys.executable, "-c", WILL_SCRIPT, broker.url, VEHICLE, cwd=REPO,
            stdout=asyncio.subprocess.PIPE,
        )
        try:
            line = await asyncio.wait_for(process.stdout.readline(), 15)
            assert line.strip() == b"connected"
            async with Subscriber(broker.url, TOPICS.status) as sub:
                flying = await sub.wait_for(TOPICS.status)
                assert flying.data["phase"] == "fly" and flying.retain
                os.kill(process.pid, signal.SIGKILL)
                will = await sub.wait_for(TOPICS.status, lambda d: d["phase"] == "offline")
            async with Subscriber(broker.url, TOPICS.status) as late:
                retained = await late.wait_for(TOPICS.status)
        finally:
            if process.returncode is None:
                process.kill()
            await process.wait()
        # The broker's will, not a clean close: offline, of the same run.
        assert (will.data["phase"], will.data["progress"]) == ("offline", None)
        assert will.data["run"] == flying.data["run"]
        assert retained.retain and retained.data == will.data
    run(scenario())


def _refusal(status: dict) -> str:
    """The detail of a refused command's acknowledgement in a status ("" if none)."""
    ack = status.get("ack")
    return "" if not ack or ack["accepted"] else ack["detail"]


def test_commands_arrive_typed_and_malformed_or_retained_ones_are_dropped(
        broker: Mosquitto) -> None:
    async def scenario() -> None:
        async with aiomqtt.Client("127.0.0.1", broker.port) as operator, \
                Subscriber(broker.url, TOPICS.status) as sub:
            # A stale retained abort must not fire when the bridge (re)subscribes.
            await operator.publish(TOPICS.command, b'{"command": "abort"}', qos=1, retain=True)
            async with MqttBridge(settings(broker.url)) as bridge:
                await sub.wait_for(TOPICS.status, lambda d: "retained" in _refusal(d))
                await operator.publish(TOPICS.command, b"", qos=1, retain=True)  # clear it
                for payload in [b'{"command": "abort"}', b"\xff\x00not json",
                                b'{"command": "pause"}', b'{"command":"goto","goal":[1,2,3]}',
                                b'{"command": "goto", "goal": [1, 2]}', b'{"command":"resume"}',
                                b'{"command": "dance"}']:
                    await operator.publish(TOPICS.command, payload, qos=1)
                received = [await asyncio.wait_for(bridge.commands.get(), 5) for _ in range(4)]
                await sub.wait_for(TOPICS.status, lambda d: "'dance'" in _refusal(d))
                queued_after_all = bridge.commands.qsize()
                # An empty message (clearing a retained one) is neither a command nor an error.
                await operator.publish(TOPICS.command, b"", qos=1)
                await operator.publish(TOPICS.command, b'{"command": "pause"}', qos=1)
                last = await asyncio.wait_for(bridge.commands.get(), 5)
                ack_after_empty = bridge.status["ack"]
        assert received == [Abort(), Pause(), Goto((1.0, 2.0, 3.0)), Resume()]
        assert queued_after_all == 0
        assert last == Pause() and "'dance'" in ack_after_empty["detail"]
        assert all(m.data["error"] is None for m in sub.on(TOPICS.status))
        errors = [_refusal(m.data) for m in sub.on(TOPICS.status) if _refusal(m.data)]
        assert any("not valid UTF-8 JSON" in e for e in errors)
        assert any("three finite numbers" in e for e in errors)
    run(scenario())


def test_broker_down_at_start_and_killed_mid_flight_never_blocks_the_caller(
        tmp_path: Path) -> None:
    broker = Mosquitto(tmp_path)  # not started yet

    async def scenario() -> None:
        async with MqttBridge(settings(broker.url, telemetry_hz=10.0)) as bridge:
            stop, intervals, calls = asyncio.Event(), [], []
            caller = asyncio.create_task(
                publish_at_50_hz(bridge, stop, intervals, calls, status=False))
            bridge.publish_status("fly", 0.5)  # set once: seen after the restart only if re-sent
            bridge.publish_plan({"waypoints": [[0, 0, 5], [9, 9, 9]]})
            await asyncio.sleep(0.6)  # broker down at start: the caller flies on
            assert not bridge.connected and bridge.last_connection_error
            await asyncio.to_thread(broker.start)
            await asyncio.wait_for(bridge.wait_connected(), 5)
            async with Subscriber(broker.url, TOPICS.telemetry) as sub:
                await sub.wait_for(TOPICS.telemetry)
            await asyncio.to_thread(broker.kill)  # gone mid-flight, no DISCONNECT
            await asyncio.sleep(1.0)  # the outage
            await asyncio.to_thread(broker.start)  # same port, no retained state
            async with Subscriber(broker.url, TOPICS.telemetry, TOPICS.status, TOPICS.plan) as sub:
                status = await sub.wait_for(TOPICS.status)
                plan = await sub.wait_for(TOPICS.plan)
                resumed = await sub.wait_for(TOPICS.telemetry)
                resumed_next = await sub.wait_for(
                    TOPICS.telemetry, lambda d: d["number"] > resumed.data["number"])
            stop.set()
            await caller
            connections = bridge.connection_count

        assert connections == 2
        # The restarted broker had no retained state: both were published again on reconnect.
        assert (status.data["phase"], status.data["progress"]) == ("fly", 0.5)
        assert plan.data["waypoints"] == [[0, 0, 5], [9, 9, 9]]
        assert resumed_next.data["number"] > resumed.data["number"]  # the caller flew on
        assert max(intervals) < 0.02 + STALL_S, max(intervals)
        assert max(calls) < CALL_S, max(calls)
    try:
        run(scenario(), timeout_s=30)
    finally:
        broker.kill()


def test_a_frozen_broker_neither_blocks_the_caller_nor_holds_up_close(broker: Mosquitto) -> None:
    async def scenario() -> None:
        bridge = MqttBridge(settings(broker.url))
        async with bridge:
            await asyncio.wait_for(bridge.wait_connected(), 5)
            stop, intervals, calls = asyncio.Event(), [], []
            caller = asyncio.create_task(publish_at_50_hz(bridge, stop, intervals, calls))
            await asyncio.to_thread(broker.freeze)  # sockets open, no acknowledgements
            await asyncio.sleep(1.0)  # flying on while nothing answers
            stop.set()
            await caller
            assert bridge.connected  # not yet noticed (keepalive 10 s): close must still end
            started = time.monotonic()
        close_s = time.monotonic() - started
        assert close_s < CLOSE_TIMEOUT_S + 1.0, close_s
        assert max(intervals) < 0.02 + STALL_S, max(intervals)
    try:
        run(scenario())
    finally:
        broker.freeze(False)


async def fake_broker(reply: bytes, accepted: list[float],
                      arrived: asyncio.Event) -> asyncio.Server:
    """A TCP listener that reads the CONNECT, answers `reply` and hangs up."""
    loop = asyncio.get_running_loop()

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        accepted.append(loop.time())
        arrived.set()
        await reader.read(1024)
        writer.write(reply)
        await writer.drain()
        writer.close()

    return await asyncio.start_server(handle, "127.0.0.1", 0)


def test_refused_connections_are_retried_with_capped_exponential_backoff() -> None:
    async def scenario() -> None:
        accepted, arrived = [], asyncio.Event()
        not_authorised = bytes([0x20, 0x02, 0x00, 0x05])  # CONNACK, return code 5
        server = await fake_broker(not_authorised, accepted, arrived)
        port = server.sockets[0].getsockname()[1]
        async with server, MqttBridge(settings(f"mqtt://127.0.0.1:{port}")) as bridge:
            while len(accepted) < 6:
                arrived.clear()
                await asyncio.wait_for(arrived.wait(), 5)
            error = bridge.last_connection_error
        intervals = np.diff(accepted)
        for interval, expected in zip(intervals, [0.1, 0.2, 0.4, 0.4, 0.4], strict=True):
            assert expected * 0.9 <= interval <= expected + BACKOFF_SLACK_S, intervals
        assert error and "authori" in error.lower()
    run(scenario())


def test_garbage_from_the_broker_port_costs_retries_not_the_caller() -> None:
    async def scenario() -> None:
        accepted, arrived = [], asyncio.Event()
        garbage = bytes(np.random.default_rng(7).integers(0, 256, 300, dtype=np.uint8))
        server = await fake_broker(garbage, accepted, arrived)
        port = server.sockets[0].getsockname()[1]
        stop, intervals, calls = asyncio.Event(), [], []
        quick = settings(f"mqtt://127.0.0.1:{port}", keepalive_s=1)  # CONNACK timeout 1 s
        async with server, MqttBridge(quick) as bridge:
            caller = asyncio.create_task(publish_at_50_hz(bridge, stop, intervals, calls))
            while len(accepted) < 3:
                arrived.clear()
                await asyncio.wait_for(arrived.wait(), 5)
            stop.set()
            await caller
            assert not bridge.connected and bridge.last_connection_error
        assert max(intervals) < 0.02 + STALL_S, max(intervals)
    run(scenario())
