"""The mission micro-service: upload, download, clear and set-current, for missions and fences.

`MissionTransfer` is the protocol as a state machine with an injected `send` and `clock` and no
I/O: feed it messages with `handle`, call `poll` when its `deadline` passes. The async functions
below drive it over a MavlinkConnection. Both MISSION_REQUEST_INT and the legacy MISSION_REQUEST
are answered with MISSION_ITEM_INT (ArduPilot asks with the legacy one; PX4 for seq 0); any
requested seq is answered, so duplicated and reordered requests are fine. Every step times out
(1.5 s of vehicle time: `conn.clock` turns it into loop seconds, at least REPLY_FLOOR_S) and is
retried (RETRIES times) by resending the last message.

Fences: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION items (param1 = vertex count)
and MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION (param1 = radius) with mission_type FENCE, in a global
frame; both PX4 and ArduPilot store only lat/lon and param1 (ArduPilot reads back z = 0).
Neither takes a maximum altitude from fence items: set it as parameters, see
commands.fence_altitude_params.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError
from .clock import REPLY_FLOOR_S, LoopSeconds, VehicleSeconds
from .connection import ARDUPILOT, MavlinkConnection, Message

RETRIES = 10
"""Resends of one step before a transfer fails. At 20 % loss each way a try fails 36 % of the
time: QGroundControl's 5 retries lose one step in 450 (a 20-item round trip in 10), 10 in 77,000."""


MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
_TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
_GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
# The _INT frame variants mean the same datum; autopilots read back either (ArduPilot: 6 -> 3).
_SAME_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
PROTOCOL_MESSAGES = (
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_ACK",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_CURRENT",
)


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT. In global frames x, y are latitude, longitude in degrees * 1e7 and z
    is the altitude in metres (above home in frame 6 GLOBAL_RELATIVE_ALT_INT)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION

    @classmethod
    def at(
        cls,
        seq: int,
        command: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        *,
        frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        params: Sequence[float] = (),
        mission_type: int = MISSION,
        current: int = 0,
    ) -> MissionItem:
        """An item at a global position; params are param1..param4 (missing ones 0)."""
        param1, param2, param3, param4 = [float(v) for v in params] + [0.0] * (4 - len(params))
        return cls(
            seq,
            frame,
            command,
            current,
            1,
            param1,
            param2,
            param3,
            param4,
            round(lat_deg * 1e7),
            round(lon_deg * 1e7),
            float(alt_m),
            mission_type,
        )

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    def to_message(self, target_system: int, target_component: int) -> Message:
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    @classmethod
    def from_message(cls, msg: Message) -> MissionItem:
        """From MISSION_ITEM_INT, or the legacy float MISSION_ITEM (global x, y scaled to 1e7)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if msg.frame in _GLOBAL_FRAMES else 1e4
            x, y = round(x * scale), round(y * scale)
        return cls(
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            int(x),
            int(y),
            float(msg.z),
            getattr(msg, "mission_type", MISSION),
        )


class MissionTransferError(LinkError):
    """A mission transfer failed: refused (`result`: the MAV_MISSION_RESULT) or timed out (None)."""

    def __init__(self, message: str, result: int | None = None) -> None:
        super().__init__(message)
        self.result = result


def mission_result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"


class MissionTransfer:
    """One mission-protocol operation at a time; `done`, then `error` (None on success) and, after
    a download, `items`. `deadline` is the clock time at which `poll` must next be called."""

    def __init__(
        self,
        send: Callable[[Message], None],
        clock: Callable[[], float],
        *,
        target_system: int,
        target_component: int,
        timeout_s: float = 1.5,
        retries: int = RETRIES,
    ) -> None:
        self._send = send
        self._clock = clock
        self._system = target_system
        self._component = target_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.done = True
        self.error: MissionTransferError | None = None
        self.items: list[MissionItem] | None = None
        self.deadline = math.inf
        self.resends = 0
        """Messages sent again after a timeout (all operations so far)."""
        self._operation = ""
        self._type = MISSION
        self._last: Message | None = None
        self._timeouts = 0
        self._waiting_for = ""
        self._upload: list[MissionItem] = []
        self._requests: dict[int, int] = {}
        self._count = 0
        self._received: list[MissionItem] = []
        self._current_seq = 0

    # --- starting an operation -------------------------------------------------------------

    def upload(self, items: Iterable[MissionItem], mission_type: int = MISSION) -> None:
        items = list(items)
        if [item.seq for item in items] != list(range(len(items))):
            raise MissionTransferError("mission items must be numbered 0..N-1 in order")
        if any(item.mission_type != mission_type for item in items):
            raise MissionTransferError(f"all items must have mission_type {mission_type}")
        self._start("upload", mission_type)
        self._upload = items
        self._requests = {}
        self._transmit(
            mavlink.MAVLink_mission_count_message(
                self._system, self._component, len(items), mission_type
            ),
            "MISSION_REQUEST" if items else "MISSION_ACK",
        )

    def download(self, mission_type: int = MISSION) -> None:
        self._start("download", mission_type)
        self._received = []
        self._count = -1
        self._transmit(
            mavlink.MAVLink_mission_request_list_message(
                self._system, self._component, mission_type
            ),
            "MISSION_COUNT",
        )

    def clear(self, mission_type: int = MISSION) -> None:
        self._start("clear", mission_type)
        self._transmit(
            mavlink.MAVLink_mission_clear_all_message(self._system, self._component, mission_type),
            "MISSION_ACK",
        )

    def set_current(self, seq: int) -> None:
        self._start("set current", MISSION)
        self._current_seq = seq
        self._transmit(
            mavlink.MAVLink_mission_set_current_message(self._system, self._component, seq),
            f"MISSION_CURRENT with seq {seq}",
        )

    def _start(self, operation: str, mission_type: int) -> None:
        self._operation = operation
        self._type = mission_type
        self.done = False
        self.error = None
        self.items = None
        self._timeouts = 0

    # --- events ----------------------------------------------------------------------------

    def handle(self, msg: Message) -> None:
        """Feed a message from the vehicle (already filtered to our target and to us)."""
        if self.done:
            return
        kind = msg.get_type()
        if kind != "MISSION_CURRENT" and getattr(msg, "mission_type", MISSION) != self._type:
            return
        if kind == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self._fail(f"{self._name()} refused: {mission_result_name(msg.type)}", msg.type)
            return
        if self._operation == "upload":
            self._on_upload(kind, msg)
        elif self._operation == "download":
            self._on_download(kind, msg)
        elif self._operation == "clear" and kind == "MISSION_ACK":
            self._finish()
        elif (
            self._operation == "set current"
            and kind == "MISSION_CURRENT"
            and msg.seq == self._current_seq
        ):
            self._finish()

    def poll(self) -> None:
        """Resend the last message if the deadline passed; fail once retries are used up."""
        if self.done or self._clock() < self.deadline:
            return
        if self._timeouts >= self.retries:
            self._fail(f"{self._name()}: no {self._waiting_for} after {self.retries + 1} tries")
            return
        self._timeouts += 1
        self.resends += 1
        assert self._last is not None
        self._send(self._last)
        self.deadline = self._clock() + self.timeout_s

    # --- per operation ---------------------------------------------------------------------

    def _on_upload(self, kind: str, msg: Message) -> None:
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if not 0 <= seq < len(self._upload):
                return
            # However often an item is asked for, answer: the vehicle gives up (with an error
            # ACK or silence, our timeout) if our replies do not reach it.
            if seq not in self._requests:
                self._timeouts = 0  # progress
            self._requests[seq] = self._requests.get(seq, 0) + 1
            waiting = (
                "MISSION_ACK" if len(self._requests) == len(self._upload) else "MISSION_REQUEST"
            )
            self._transmit(self._upload[seq].to_message(self._system, self._component), waiting)
        elif kind == "MISSION_ACK" and len(self._requests) == len(self._upload):
            self._finish()
        # An ACCEPTED ack before every item was asked for belongs to an earlier transfer: ignore.

    def _on_download(self, kind: str, msg: Message) -> None:
        if kind == "MISSION_COUNT" and self._count < 0:
            self._count = msg.count
            self._timeouts = 0
            self._request_next()
        elif (
            kind in ("MISSION_ITEM_INT", "MISSION_ITEM")
            and self._count >= 0
            and msg.seq == len(self._received)
        ):
            self._received.append(MissionItem.from_message(msg))
            self._timeouts = 0
            self._request_next()
        # Duplicates and items we did not ask for yet are ignored; timeouts re-request.

    def _request_next(self) -> None:
        seq = len(self._received)
        if seq < self._count:
            self._transmit(
                mavlink.MAVLink_mission_request_int_message(
                    self._system, self._component, seq, self._type
                ),
                f"MISSION_ITEM_INT {seq}",
            )
            return
        self._send(
            mavlink.MAVLink_mission_ack_message(
                self._system, self._component, mavlink.MAV_MISSION_ACCEPTED, self._type
            )
        )
        self.items = self._received
        self._finish()

    # --- helpers ---------------------------------------------------------------------------

    def _name(self) -> str:
        return f"{_TYPE_NAMES.get(self._type, 'mission')} {self._operation}"

    def _transmit(self, msg: Message, waiting_for: str) -> None:
        self._last = msg
        self._waiting_for = waiting_for
        self._send(msg)
        self.deadline = self._clock() + self.timeout_s

    def _finish(self) -> None:
        self.done = True
        self.deadline = math.inf

    def _fail(self, message: str, result: int | None = None) -> None:
        self.error = MissionTransferError(message, result)
        self._finish()


# --- async drivers over a connection ----------------------------------------------------------


async def _drive(
    conn: MavlinkConnection,
    start: Callable[[MissionTransfer], None],
    timeout_s: float,
    retries: int,
) -> MissionTransfer:
    system, component = conn.require_target()
    clock = conn.clock
    transfer = MissionTransfer(
        conn.send,
        clock.now,
        target_system=system,
        target_component=component,
        timeout_s=clock.loop_s(VehicleSeconds(timeout_s), REPLY_FLOOR_S),
        retries=retries,
    )

    def ours(msg: Message) -> bool:
        return conn.is_from_target(msg) and conn.is_for_us(msg)

    with conn.subscribe(*PROTOCOL_MESSAGES, maxsize=1024) as messages:
        start(transfer)
        while not transfer.done:
            # The transfer runs on clock.now: its deadline is loop time.
            msg = await messages.get(max(0.0, clock.left(LoopSeconds(transfer.deadline))), ours)
            if msg is not None:
                transfer.handle(msg)
            transfer.poll()
    if transfer.error is not None:
        raise transfer.error
    return transfer


async def upload_mission(
    conn: MavlinkConnection,
    items: Sequence[MissionItem],
    *,
    mission_type: int = MISSION,
    timeout_s: float = 1.5,
    retries: int = RETRIES,
) -> None:
    """Upload items (numbered 0..N-1; for ArduPilot missions item 0 is the home placeholder)."""
    await _drive(conn, lambda t: t.upload(items, mission_type), timeout_s, retries)


async def download_mission(
    conn: MavlinkConnection,
    *,
    mission_type: int = MISSION,
    timeout_s: float = 1.5,
    retries: int = RETRIES,
) -> list[MissionItem]:
    """Read the vehicle's items back."""
    transfer = await _drive(conn, lambda t: t.download(mission_type), timeout_s, retries)
    assert transfer.items is not None
    return transfer.items


async def clear_mission(
    conn: MavlinkConnection,
    *,
    mission_type: int = MISSION,
    timeout_s: float = 1.5,
    retries: int = RETRIES,
) -> None:
    await _drive(conn, lambda t: t.clear(mission_type), timeout_s, retries)


async def set_current_item(
    conn: MavlinkConnection, seq: int, *, timeout_s: float = 1.5, retries: int = RETRIES
) -> None:
    """MISSION_SET_CURRENT, confirmed by MISSION_CURRENT."""
    await _drive(conn, lambda t: t.set_current(seq), timeout_s, retries)


# --- comparing and building --------------------------------------------------------------------


def _has_location(command: int) -> bool:
    # NAV commands (< 96) and fence/rally points carry a position; DO/CONDITION commands do not,
    # and autopilots read their frame back as they like.
    return command < 96 or 5000 <= command < 5200


def _params(item: MissionItem) -> tuple[float, float, float, float]:
    return item.param1, item.param2, item.param3, item.param4


_ARDUPILOT_KEPT_PARAMS = {
    mavlink.MAV_CMD_NAV_WAYPOINT: (0,),
    mavlink.MAV_CMD_NAV_TAKEOFF: (0, 1, 2),
    mavlink.MAV_CMD_NAV_LAND: (0, 1, 2),
}
"""Params ArduPilot Copter stores per command (0-based); of the rest it reads back its own
values (seen on its SITL, 4.7-dev: NAV_WAYPOINT's acceptance radius and yaw read back 0, the
takeoff's NaN yaw 0 and the landing's 1). Commands not listed keep all four."""


def _kept_params(item: MissionItem, flavor: str | None) -> tuple[int, ...]:
    if flavor == ARDUPILOT and item.mission_type == MISSION:
        return _ARDUPILOT_KEPT_PARAMS.get(item.command, (0, 1, 2, 3))
    return (0, 1, 2, 3)


def _same_param(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return float(np.float32(a)) == float(np.float32(b))


def mission_differences(
    uploaded: Sequence[MissionItem], read_back: Sequence[MissionItem], flavor: str | None
) -> list[str]:
    """What differs between an upload and its read-back, as the autopilot means it (empty: the
    same mission). Frames 3/6, 0/5, 10/11 are the same; ArduPilot's mission item 0 (home) is a
    placeholder and it keeps only some params (_ARDUPILOT_KEPT_PARAMS); lat/lon must match to
    1e-7 deg, altitudes to 1 cm, params to float32 precision. Fence items compare command,
    params and lat/lon only (ArduPilot drops their altitude and frame)."""
    if len(uploaded) != len(read_back):
        return [f"{len(uploaded)} items uploaded, {len(read_back)} read back"]
    problems: list[str] = []
    for up, back in zip(uploaded, read_back, strict=True):
        if up.seq == 0 and up.mission_type == MISSION and flavor == ARDUPILOT:
            continue
        fence = up.mission_type == FENCE
        checks = [
            ("command", up.command == back.command),
            ("autocontinue", up.autocontinue == back.autocontinue or fence),
            ("params", all(_same_param(_params(up)[k], _params(back)[k])
                           for k in _kept_params(up, flavor))),
            ("lat/lon", abs(up.x - back.x) <= 1 and abs(up.y - back.y) <= 1),
        ]
        if not fence:
            checks.append(("altitude", abs(up.z - back.z) <= 0.01))
            if _has_location(up.command):
                checks.append(
                    (
                        "frame",
                        _SAME_FRAME.get(up.frame, up.frame)
                        == _SAME_FRAME.get(back.frame, back.frame),
                    )
                )
        bad = [name for name, ok in checks if not ok]
        if bad:
            problems.append(f"item {up.seq}: {', '.join(bad)} differ ({up} vs {back})")
    return problems


def missions_equal(
    uploaded: Sequence[MissionItem], read_back: Sequence[MissionItem], flavor: str | None
) -> bool:
    return not mission_differences(uploaded, read_back, flavor)


def fence_polygon(
    vertices_deg: Sequence[tuple[float, float]], *, inclusion: bool = True, first_seq: int = 0
) -> list[MissionItem]:
    """FENCE items for one polygon given as (lat_deg, lon_deg) vertices (at least 3)."""
    if len(vertices_deg) < 3:
        raise MissionTransferError(
            f"a fence polygon needs at least 3 vertices, got {len(vertices_deg)}"
        )
    command = (
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        if inclusion
        else mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    )
    return [
        MissionItem.at(
            first_seq + i,
            command,
            lat,
            lon,
            0.0,
            frame=mavlink.MAV_FRAME_GLOBAL,
            params=(len(vertices_deg),),
            mission_type=FENCE,
        )
        for i, (lat, lon) in enumerate(vertices_deg)
    ]


def fence_circle(
    lat_deg: float, lon_deg: float, radius_m: float, *, inclusion: bool = True,
    first_seq: int = 0
) -> list[MissionItem]:
    """One FENCE item for a circle (param1 = radius in metres, > 0)."""
    if not (math.isfinite(radius_m) and radius_m > 0.0):
        raise MissionTransferError(f"a fence circle needs a radius above 0 m, got {radius_m:g}")
    command = (
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
        if inclusion
        else mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    )
    return [
        MissionItem.at(first_seq, command, lat_deg, lon_deg, 0.0,
                       frame=mavlink.MAV_FRAME_GLOBAL, params=(float(radius_m),),
                       mission_type=FENCE)
    ]
