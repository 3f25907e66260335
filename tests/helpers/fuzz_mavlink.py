"""The MAVLink fuzzer of tests/test_fuzz_mavlink.py and bench/fuzz_bench.py: frames of every kind
from a seed (`FuzzFrames`), fed to the agent's link and to the stub (`fuzz_both`)."""

from __future__ import annotations

import asyncio
import logging
import math
import random
import struct
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs_planner.errors import GcsPlannerError
from gcs_planner.link import (
    MavlinkConnection,
    MissionItem,
    Telemetry,
    command_long,
    download_mission,
    upload_mission,
)
from gcs_planner.link.clock import VehicleClock, run_virtual
from gcs_planner.link.transport import MemoryTransport
from gcs_planner.link.watch import ForeignCommandWatch
from sitl_stub import Sitl, SitlConfig

SEED = 20261215
KINDS = ("random bytes", "bit flips", "truncated", "random payload v2", "random payload v1",
         "random msgid", "random signature", "random fields", "concatenated")
MSG_IDS = sorted(M.mavlink_map)
_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, 1e-30, 3.4e38)
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
               "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def _crc(body: bytes, crc_extra: int) -> bytes:
    crc = M.x25crc(body)
    crc.accumulate(bytes((crc_extra,)))
    return struct.pack("<H", crc.crc)


def raw_frame(rng: random.Random, msg_id: int, payload: bytes, v1: bool = False,
              signature: bytes = b"", good_crc: bool = True) -> bytes:
    """A frame with any payload, its CRC right (with the dialect's CRC_EXTRA) or random."""
    sysid, compid, seq = rng.randrange(256), rng.randrange(256), rng.randrange(256)
    if v1:
        body = bytes((len(payload), seq, sysid, compid, msg_id & 0xFF)) + payload
        marker = M.PROTOCOL_MARKER_V1
    else:
        flags = M.MAVLINK_IFLAG_SIGNED if signature else 0
        body = bytes((len(payload), flags, 0, seq, sysid, compid)) + \
            struct.pack("<I", msg_id)[:3] + payload
        marker = M.PROTOCOL_MARKER_V2
    kind = M.mavlink_map.get(msg_id)
    crc = _crc(body, kind.crc_extra) if kind is not None and good_crc else \
        rng.randbytes(2)
    return bytes((marker,)) + body + crc + signature


HANDLED = [M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{name}")] for name in (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "SET_MODE",
    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "PARAM_SET",
    "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_VALUE", "MISSION_COUNT", "MISSION_ITEM",
    "MISSION_ITEM_INT", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST",
    "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_CURRENT",
    "MISSION_ITEM_REACHED", "REQUEST_DATA_STREAM", "TIMESYNC", "STATUSTEXT",
    "GLOBAL_POSITION_INT", "ATTITUDE", "EXTENDED_SYS_STATE", "SYS_STATUS", "BATTERY_STATUS",
    "HOME_POSITION", "GPS_RAW_INT", "LOCAL_POSITION_NED", "AUTOPILOT_VERSION")]
"""What the stub's handlers or the agent's link take in: most random messages are these."""
COMMANDS = [M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
            M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_SET_MESSAGE_INTERVAL,
            M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
            M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_DO_SET_HOME,
            M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_DO_REPOSITION,
            M.MAV_CMD_DO_PAUSE_CONTINUE]


def random_message(rng: random.Random, target: int) -> Any:
    """A dialect message with random field values (mostly one that is handled), addressed to
    `target` when it has a target."""
    cls = rng.choice(HANDLED) if rng.random() < 0.8 else M.mavlink_map[rng.choice(MSG_IDS)]
    values = []
    for name, kind, length in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths, strict=True):
        def one(kind: str = kind) -> Any:
            if kind in ("float", "double"):
                return rng.choice(_FLOATS) if rng.random() < 0.5 else rng.gauss(0, 1000)
            if kind == "char":
                return rng.randbytes(1)
            low, high = _INT_RANGES[kind]
            return rng.choice((low, high, 0, 1)) if rng.random() < 0.3 else \
                rng.randint(low, high)
        if name == "target_system":
            values.append(target if rng.random() < 0.9 else rng.randrange(256))
        elif name == "target_component":
            values.append(rng.choice((0, 1)))
        elif name == "command" and rng.random() < 0.8:
            values.append(rng.choice(COMMANDS))
        elif name in ("param1", "param2") and rng.random() < 0.3:
            values.append(float(rng.choice((0, 1, 21196, 4, 6, 1e9))))
        elif kind == "char":
            values.append(rng.randbytes(rng.randrange(length + 1)) if length else one())
        elif length:
            values.append([one() for _ in range(length)])
        else:
            values.append(one())
    return cls(*values)


@dataclass
class FuzzFrames:
    """Fuzz cases from a seed, some mutated from `valid` (frames seen on a real link)."""

    seed: int
    source: tuple[int, int] = (255, 190)
    """System and component the random-field messages come from (a GCS's for the stub, the
    vehicle's for the agent: each side ignores what seems to be its own echo)."""
    target: int = 1
    valid: list[bytes] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self.codec = M.MAVLink(None, *self.source)
        if not self.valid:
            self.valid = [bytes(self._random_fields()) for _ in range(32)]

    def _random_fields(self) -> bytes:
        while True:
            try:
                return bytes(random_message(self.rng, self.target).pack(self.codec))
            except Exception:  # pymavlink cannot pack some values (e.g. an oversized string)
                continue

    def case(self) -> tuple[str, bytes]:
        rng = self.rng
        kind = rng.choice(KINDS + ("random fields",) * 3)  # the handlers' turn, mostly
        if kind == "random bytes":
            return kind, rng.randbytes(rng.randrange(1, 300))
        if kind == "bit flips":
            data = bytearray(rng.choice(self.valid))
            for _ in range(rng.randrange(1, 9)):
                bit = rng.randrange(len(data) * 8)
                data[bit // 8] ^= 1 << (bit % 8)
            return kind, bytes(data)
        if kind == "truncated":
            data = rng.choice(self.valid)
            return kind, data[:rng.randrange(len(data))]
        if kind == "random payload v2":
            return kind, raw_frame(rng, rng.choice(MSG_IDS), rng.randbytes(rng.randrange(256)))
        if kind == "random payload v1":
            msg_id = rng.choice([i for i in MSG_IDS if i < 256])
            return kind, raw_frame(rng, msg_id, rng.randbytes(rng.randrange(256)), v1=True)
        if kind == "random msgid":
            return kind, raw_frame(rng, rng.randrange(1 << 24), rng.randbytes(rng.randrange(256)),
                                   good_crc=rng.random() < 0.5)
        if kind == "random signature":
            return kind, raw_frame(rng, rng.choice(MSG_IDS), rng.randbytes(rng.randrange(64)),
                                   signature=rng.randbytes(13))
        if kind == "random fields":
            return kind, self._random_fields()
        parts = [self.case()[1] for _ in range(rng.randrange(2, 5))]
        parts.insert(rng.randrange(len(parts) + 1), rng.choice(self.valid))
        return kind, b"".join(parts)

    def cases(self, count: int) -> Iterator[tuple[str, bytes]]:
        for _ in range(count):
            yield self.case()


@dataclass
class FuzzResult:
    cases: int = 0
    crashes: list[str] = field(default_factory=list)
    hangs: list[str] = field(default_factory=list)
    slowest_s: float = 0.0
    exchange_ok: bool = False
    by_kind: dict[str, int] = field(default_factory=dict)


class _Failures(logging.Handler):
    """Errors the link logs (a listener that raised) are crashes too."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record.getMessage())


MISSION = [MissionItem(seq=i, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                       command=M.MAV_CMD_NAV_WAYPOINT, x=int((-0.31 + 1e-4 * i) * 1e7),
                       y=int(-78.44 * 1e7), z=10.0) for i in range(5)]


def fuzz_both(seed: int, cases: int, hang_s: float = 1.0,
              wall: Callable[[], float] | None = None) -> FuzzResult:
    """Feed `cases` fuzz cases to the agent's link and as many to the stub (virtual time),
    then check the legitimate exchange. `hang_s`: loop seconds a case may take."""
    import time

    wall = wall or time.perf_counter
    result = FuzzResult()
    failures = _Failures()
    logging.getLogger("gcs_planner").addHandler(failures)

    async def scenario() -> None:
        sitl = Sitl(SitlConfig(urls=(), flavor="px4", speedup=10.0))
        transport = MemoryTransport(name="sitl")
        transport.to_peer = sitl.attach_memory_link(transport.feed)
        to_stub = sitl.attach_memory_link(lambda frame: None, name="fuzzer")
        loop = asyncio.get_running_loop()
        # An exception in a callback (a frame handed over by the loop) is a crash too.
        loop.set_exception_handler(lambda _loop, context: result.crashes.append(
            f"in the loop: {context.get('message')} {context.get('exception')!r}"))
        async with sitl, MavlinkConnection(transport=transport,
                                           clock=VehicleClock(10.0)) as conn:
            await conn.wait_heartbeat(5)
            with Telemetry(conn):
                watch = ForeignCommandWatch(conn, lambda text: None)
                to_agent = FuzzFrames(seed, source=(1, 1), target=255).cases(cases // 2)
                to_vehicle = FuzzFrames(seed + 1, source=(255, 190)).cases(cases - cases // 2)
                for n in range(cases):
                    side = "agent" if n % 2 else "stub"
                    kind, data = next(to_agent if side == "agent" else to_vehicle)
                    result.by_kind[kind] = result.by_kind.get(kind, 0) + 1
                    started = wall()
                    try:
                        if side == "agent":
                            transport.feed(data)  # as if from the vehicle
                            await asyncio.sleep(0)
                        else:
                            to_stub(data)  # parsed and handled right here
                    except Exception as exc:
                        result.crashes.append(f"{side} {kind} {data.hex()}: {exc!r}")
                    took = wall() - started
                    result.slowest_s = max(result.slowest_s, took)
                    if took > hang_s:
                        result.hangs.append(f"{side} {kind} {data.hex()}: {took:.1f} s")
                    result.cases += 1
                    if n % 200 == 199:
                        await asyncio.sleep(0.01)  # let both sides run (virtual time)
                watch.close()
                reader_alive = all(not t.done() for t in conn._tasks)
                # Whatever the fuzz started (an upload from some random system) times out.
                await asyncio.sleep(1.5)
                try:
                    ack = await command_long(conn, M.MAV_CMD_REQUEST_MESSAGE,
                                             M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                    await upload_mission(conn, MISSION)
                    back = await download_mission(conn)
                except GcsPlannerError as exc:
                    result.crashes.append(f"legitimate exchange failed: {exc}")
                    return
                result.exchange_ok = reader_alive and ack.result == M.MAV_RESULT_ACCEPTED and \
                    [(i.x, i.y) for i in back] == [(i.x, i.y) for i in MISSION]

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # NaN arithmetic is a bug too
            run_virtual(scenario())
    except Exception as exc:  # the stub's loop died: surfaced when it stops
        result.crashes.append(f"stopping: {exc!r}")
    finally:
        logging.getLogger("gcs_planner").removeHandler(failures)
    result.crashes += [f"logged: {text}" for text in failures.records]
    return result
