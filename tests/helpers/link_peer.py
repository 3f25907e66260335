"""A small autopilot-side MAVLink peer for the link tests, built on pymavlink's own parser (not on
the link code it tests), over an in-memory transport on virtual time or over plain asyncio
sockets. It answers heartbeats, commands, SET_MODE, the mission protocol (as the MAVLink guide
describes it, with ArduPilot's legacy requests, home at seq 0 and frame 3 readback when
flavor="ardupilot") and parameters; faults are opt-in.
tests/test_link_peer.py checks the peer itself against pymavlink's reference framing."""

from __future__ import annotations

import asyncio
from collections import defaultdict, deque
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.link import MavlinkConnection
from gcs_planner.link.clock import VehicleClock, run_virtual
from gcs_planner.link.transport import MemoryTransport

PX4_LOITER = (4 << 16) | (3 << 24)
T = TypeVar("T")


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, peer: FakeVehicle) -> None:
        self.peer = peer

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        if self.peer.remote is None or self.peer.learn_remote:
            self.peer.remote = addr
        self.peer.feed(data)


class FakeVehicle:
    def __init__(
        self,
        flavor: str = "px4",
        system_id: int = 1,
        component_id: int = 1,
        heartbeat_period_s: float = 0.05,
    ) -> None:
        """heartbeat_period_s: loop seconds."""
        self.flavor = flavor
        self.mav = mavlink.MAVLink(None, system_id, component_id)
        self.mav.robust_parsing = True
        self.heartbeat_period_s = heartbeat_period_s
        self.heartbeats = True
        self.armed = False
        self.custom_mode = PX4_LOITER if flavor == "px4" else 0
        self.received: list[mavlink.MAVLink_message] = []
        self.arrival_times: list[float] = []
        """Loop time at which each message of `received` arrived."""
        self.arrivals: dict[str, list[float]] = defaultdict(list)
        # Scripted COMMAND_ACK results per command, one entry per received command: a tuple of
        # results to send in order (() sends nothing: a lost ack). Default: ACCEPTED.
        self.command_script: dict[int, deque[tuple[int, ...]]] = defaultdict(deque)
        self.refusal_text: str | None = None
        self.on_command: dict[int, object] = {}  # command -> callable(msg), run on each receipt
        self.missions: dict[int, list[mavlink.MAVLink_message]] = {0: [], 1: []}
        self.home = (47.3977419, 8.5455938, 488.0)
        self.legacy_requests = flavor == "ardupilot"
        self.drop_requests = 0  # lose this many of our next MISSION_REQUEST(_INT)s
        self.duplicate_requests = False
        self.params: dict[str, tuple[float, int]] = {
            "GF_MAX_VER_DIST": (0.0, 9),
            "FENCE_ALT_MAX": (100.0, 9),
        }
        self.remote: tuple | None = None
        self.learn_remote = False
        self._to_gcs: Callable[[bytes], None] | None = None
        self._arrival = asyncio.Event()
        self._incoming: list | None = None
        self._incoming_type = 0
        self._writer = None
        self._udp = None
        self._server = None
        self._tasks: list[asyncio.Task] = []

    # --- links -----------------------------------------------------------------------------
    def attach(self, transport: MemoryTransport) -> None:
        """Talk to a GCS over its in-memory transport (no socket)."""
        transport.to_peer = self.feed
        self.send_into(transport.feed)

    def send_into(self, to_gcs: Callable[[bytes], None]) -> None:
        """Send (only) into a GCS's in-memory transport, e.g. as a second system on its link."""
        self._to_gcs = to_gcs
        self._start()

    async def connect_udp(self, gcs_port: int) -> None:
        """Send to a GCS listening on udpin://127.0.0.1:gcs_port."""
        loop = asyncio.get_running_loop()
        self.remote = ("127.0.0.1", gcs_port)
        self._udp, _ = await loop.create_datagram_endpoint(
            lambda: _Datagrams(self), local_addr=("127.0.0.1", 0)
        )
        self._start()

    async def listen_udp(self) -> int:
        """Bind a port for a GCS using udpout://; reply to whoever sends."""
        loop = asyncio.get_running_loop()
        self._udp, _ = await loop.create_datagram_endpoint(
            lambda: _Datagrams(self), local_addr=("127.0.0.1", 0)
        )
        self._start()
        return self._udp.get_extra_info("sockname")[1]

    async def listen_tcp(self, port: int = 0) -> int:
        """Accept a GCS using tcpout://."""

        async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            self._writer = writer
            while data := await reader.read(4096):
                self.feed(data)

        self._server = await asyncio.start_server(client, "127.0.0.1", port)
        self._start()
        return self._server.sockets[0].getsockname()[1]

    async def drop_tcp(self) -> None:
        """Close the server and the client connection (the peer vanishes)."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _start(self) -> None:
        if not self._tasks:
            self._tasks.append(asyncio.create_task(self._beat()))

    async def close(self) -> None:
        self._to_gcs = None
        for task in self._tasks:
            task.cancel()
        await self.drop_tcp()
        if self._udp is not None:
            self._udp.close()

    async def __aenter__(self) -> FakeVehicle:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def write(self, data: bytes) -> None:
        if self._to_gcs is not None:
            self._to_gcs(data)
        elif self._writer is not None:
            self._writer.write(data)
        elif self._udp is not None and self.remote is not None:
            self._udp.sendto(data, self.remote)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.write(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    async def _beat(self) -> None:
        while True:
            if self.heartbeats:
                self.send(self.heartbeat())
            await asyncio.sleep(self.heartbeat_period_s)

    def heartbeat(self) -> mavlink.MAVLink_message:
        autopilot = (
            mavlink.MAV_AUTOPILOT_PX4
            if self.flavor == "px4"
            else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode, status, 3
        )

    async def wait_for(self, kind: str, count: int, timeout: float = 3.0) -> None:
        """Wait until `count` messages of `kind` have arrived in total."""

        async def arrived() -> None:
            while len(self.arrivals[kind]) < count:
                self._arrival.clear()
                await self._arrival.wait()

        await asyncio.wait_for(arrived(), timeout)

    # --- protocol --------------------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            now = asyncio.get_running_loop().time()
            self.received.append(msg)
            self.arrival_times.append(now)
            self.arrivals[kind].append(now)
            self._arrival.set()
            handler = getattr(self, f"_on_{kind.lower()}", None)
            if handler is not None:
                handler(msg)

    def _ack(self, msg, result: int) -> None:
        self.send(
            mavlink.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, msg) -> None:
        if msg.command in self.on_command:
            self.on_command[msg.command](msg)
        script = self.command_script[msg.command]
        results = script.popleft() if script else (mavlink.MAV_RESULT_ACCEPTED,)
        for result in results:
            if (
                result != mavlink.MAV_RESULT_ACCEPTED
                and result != mavlink.MAV_RESULT_IN_PROGRESS
                and self.refusal_text
            ):
                self.send(mavlink.MAVLink_statustext_message(3, self.refusal_text.encode(), 0, 0))
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._apply(msg)
            self._ack(msg, result)

    _on_command_int = _on_command_long

    def _apply(self, msg) -> None:
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            if self.flavor == "px4":
                self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            else:
                self.custom_mode = int(msg.param2)

    def _on_set_mode(self, msg) -> None:
        self.custom_mode = msg.custom_mode

    def _request(self, seq: int) -> None:
        if self.drop_requests > 0:
            self.drop_requests -= 1
            return
        kind = (
            mavlink.MAVLink_mission_request_message
            if self.legacy_requests
            else mavlink.MAVLink_mission_request_int_message
        )
        for _ in range(2 if self.duplicate_requests else 1):
            self.send(kind(255, 190, seq, self._incoming_type))

    def _on_mission_count(self, msg) -> None:
        self._incoming = [None] * msg.count
        self._incoming_type = msg.mission_type
        if msg.count == 0:
            self.missions[msg.mission_type] = []
            self.send(mavlink.MAVLink_mission_ack_message(255, 190, 0, msg.mission_type))
        else:
            self._request(0)

    def _on_mission_item_int(self, msg) -> None:
        if self._incoming is None:
            return
        expected = self._incoming.index(None) if None in self._incoming else len(self._incoming)
        if msg.seq != expected:
            return  # a duplicate: the GCS resends on its timeout if our request was lost
        if self.flavor == "ardupilot" and msg.frame == mavlink.MAV_FRAME_LOCAL_NED:
            self._incoming = None
            self.send(
                mavlink.MAVLink_mission_ack_message(
                    255, 190, mavlink.MAV_MISSION_UNSUPPORTED_FRAME, msg.mission_type
                )
            )
            return
        self._incoming[msg.seq] = msg
        if None in self._incoming:
            self._request(msg.seq + 1)
        else:
            self.missions[msg.mission_type] = self._incoming
            self._incoming = None
            self.send(mavlink.MAVLink_mission_ack_message(255, 190, 0, msg.mission_type))

    def _on_mission_request_list(self, msg) -> None:
        self.send(
            mavlink.MAVLink_mission_count_message(
                255, 190, len(self.missions[msg.mission_type]), msg.mission_type
            )
        )

    def _on_mission_request_int(self, msg) -> None:
        items = self.missions[msg.mission_type]
        if msg.seq >= len(items):
            return
        item = items[msg.seq]
        frame, x, y, z = item.frame, item.x, item.y, item.z
        if self.flavor == "ardupilot" and msg.mission_type == 0:
            if msg.seq == 0:
                x, y, z = round(self.home[0] * 1e7), round(self.home[1] * 1e7), self.home[2]
                frame = mavlink.MAV_FRAME_GLOBAL
            elif frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
                frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        if msg.mission_type == 1 and self.flavor == "ardupilot":
            z = 0.0
        self.send(
            mavlink.MAVLink_mission_item_int_message(
                255,
                190,
                item.seq,
                frame,
                item.command,
                0,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                x,
                y,
                z,
                msg.mission_type,
            )
        )

    def _on_mission_ack(self, msg) -> None:
        pass

    def _on_mission_clear_all(self, msg) -> None:
        self.missions[msg.mission_type] = []
        self.send(mavlink.MAVLink_mission_ack_message(255, 190, 0, msg.mission_type))

    def _on_mission_set_current(self, msg) -> None:
        self.send(mavlink.MAVLink_mission_current_message(msg.seq, len(self.missions[0]), 2, 0))

    def _param_value(self, name: str) -> None:
        value, kind = self.params[name]
        self.send(
            mavlink.MAVLink_param_value_message(
                name.encode(), value, kind, len(self.params), list(self.params).index(name)
            )
        )

    def _on_param_request_read(self, msg) -> None:
        if msg.param_id in self.params:
            self._param_value(msg.param_id)

    def _on_param_set(self, msg) -> None:
        if msg.param_id in self.params:
            self.params[msg.param_id] = (min(msg.param_value, 500.0), msg.param_type)  # clamps
            self._param_value(msg.param_id)


async def connected(
    flavor: str = "px4", *, speedup: float = 1.0, wait: bool = True, **conn_options: Any
) -> tuple[MavlinkConnection, FakeVehicle]:
    """A GCS connection and a FakeVehicle joined in memory (its heartbeat seen, unless not
    `wait`). The vehicle's clock runs `speedup` times faster than the loop's; it beats at 1 Hz."""
    transport = MemoryTransport(name="vehicle")
    conn = MavlinkConnection(transport=transport, clock=VehicleClock(speedup), **conn_options)
    vehicle = FakeVehicle(flavor, heartbeat_period_s=1.0 / speedup)
    vehicle.attach(transport)
    await conn.open()
    if wait:
        await conn.wait_heartbeat(5)
    return conn, vehicle


def in_virtual_time(scenario: Coroutine[Any, Any, T], timeout_s: float = 600.0) -> T:
    """Run a scenario on a VirtualTimeLoop, failing after timeout_s of virtual (loop) time."""
    return run_virtual(asyncio.wait_for(scenario, timeout_s))


def in_wall_time(scenario: Coroutine[Any, Any, T], timeout_s: float = 25.0) -> T:
    """Run a scenario over real sockets on a normal loop, failing after timeout_s."""
    return asyncio.run(asyncio.wait_for(scenario, timeout_s))
