"""Vehicle side of the MAVLink mission protocol, for the mission, fence and rally types.

Upload: MISSION_COUNT -> the vehicle requests each seq (MISSION_REQUEST or MISSION_REQUEST_INT
per flavor), re-requests after `retry_s` without the item, gives up after `max_retries`
(MISSION_ACK OPERATION_CANCELLED: an abandoned transfer ends after retry_s x (max_retries + 1),
9 s with the MAVLink guide's 1.5 s and 5; meanwhile another sender's COUNT is DENIED, a new
COUNT from the same sender restarts it); a COUNT beyond CAPACITY gets NO_SPACE; duplicated or
early items are ignored, a repeated last item after completion gets the ACK again.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then
every request is answered statelessly (so duplicates and reordering need no special case).
Times are simulated seconds passed in by the autopilot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .flavors import Flavor

Send = Callable[[Any, Any], None]

MISSION, FENCE, RALLY = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                         mavlink.MAV_MISSION_TYPE_RALLY)
MISSION_TYPES = (MISSION, FENCE, RALLY)

GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                 mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
ACCEPTED_FRAMES = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
_TO_INT_FRAME = {mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_TO_FLOAT_FRAME = {v: k for k, v in _TO_INT_FRAME.items()}
MAX_ALTITUDE_M = 1e5
"""Largest |altitude| of a global item (100 km): beyond, the item is refused."""
CAPACITY = 2000
"""Items each list can hold: PX4's NUM_MISSIONS_SUPPORTED on a flight controller with an SD
card (ArduPilot's depends on the board's storage, some hundreds to thousands). A bigger
MISSION_COUNT is answered MAV_MISSION_NO_SPACE."""


@dataclass(frozen=True)
class Item:
    """A stored mission item. x, y: degrees in global frames, metres in local ones, raw
    param5/param6 otherwise (MISSION_ITEM_INT scales them by 1e7, 1e4 and 1)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = MISSION

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES


def int_scale(frame: int) -> float:
    """How MISSION_ITEM_INT / COMMAND_INT scale x and y in this frame."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame == mavlink.MAV_FRAME_MISSION:
        return 1.0
    return 1e4


def item_from_message(msg: Any) -> Item:
    """Item of a MISSION_ITEM or MISSION_ITEM_INT."""
    scale = int_scale(msg.frame) if msg.get_type() == "MISSION_ITEM_INT" else 1.0
    return Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                msg.param2, msg.param3, msg.param4, msg.x / scale, msg.y / scale, msg.z,
                getattr(msg, "mission_type", MISSION))


def item_message(mav: mavlink.MAVLink, item: Item, as_int: bool, target: tuple[int, int],
                 keep_float_frames: bool) -> Any:
    """MISSION_ITEM_INT (as_int) or MISSION_ITEM for a stored item, frames adapted to the
    message kind unless `keep_float_frames` (ArduPilot reports GLOBAL_RELATIVE_ALT = 3)."""
    frame = item.frame
    if as_int and not keep_float_frames:
        frame = _TO_INT_FRAME.get(frame, frame)
    elif not as_int or keep_float_frames:
        frame = _TO_FLOAT_FRAME.get(frame, frame)
    args = (item.seq, frame, item.command, item.current, item.autocontinue, item.param1,
            item.param2, item.param3, item.param4)
    if as_int:
        scale = int_scale(frame)
        return mav.mission_item_int_encode(
            *target, *args, int(round(item.x * scale)), int(round(item.y * scale)), item.z,
            item.mission_type)
    return mav.mission_item_encode(*target, *args, item.x, item.y, item.z, item.mission_type)


def _source(msg: Any, origin: Any) -> tuple[Any, int, int]:
    return (origin, msg.get_srcSystem(), msg.get_srcComponent())


@dataclass
class _Upload:
    source: tuple[Any, int, int]
    mission_type: int
    items: list[Item]
    count: int
    next_seq: int = 0
    use_int: bool = False
    requested_at: float = 0.0
    retries: int = 0


class MissionServer:
    """Stores the three item lists and runs transfers with any number of ground stations."""

    def __init__(self, flavor: Flavor, mav: mavlink.MAVLink, send: Send,
                 home_item: Callable[[], Item],
                 on_changed: Callable[[int], None],
                 retry_s: float = 1.5, max_retries: int = 5) -> None:
        self.flavor = flavor
        self.mav = mav
        self.send = send
        self.home_item = home_item
        self.on_changed = on_changed
        self.retry_s = retry_s
        self.max_retries = max_retries
        self.lists: dict[int, list[Item]] = {t: [] for t in MISSION_TYPES}
        self._upload: _Upload | None = None
        self._finished: tuple[tuple[Any, int, int], int, int] | None = None
        """(source, mission_type, count) of the last completed upload, to re-ACK its end."""

    # -- stored items ---------------------------------------------------------------
    def items(self, mission_type: int = MISSION) -> list[Item]:
        """Items as a ground station reads them back (ArduPilot: home at seq 0)."""
        stored = self.lists[mission_type]
        if mission_type == MISSION and self.flavor.home_at_seq0:
            return [self.home_item()] + stored[1:]
        return stored

    def clear(self, mission_type: int) -> None:
        self.lists[mission_type] = []
        self.on_changed(mission_type)

    # -- messages ---------------------------------------------------------------------
    def handle(self, msg: Any, origin: Any, now: float) -> bool:
        """Process a mission-protocol message; False if it is not one."""
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            self._on_count(msg, origin, now)
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self._on_item(msg, origin, now)
        elif kind == "MISSION_REQUEST_LIST":
            mission_type = getattr(msg, "mission_type", MISSION)
            if mission_type in MISSION_TYPES:
                self.send(self.mav.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), len(self.items(mission_type)),
                    mission_type), origin)
            else:
                self._ack(msg, origin, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            mission_type = getattr(msg, "mission_type", MISSION)
            items = self.items(mission_type) if mission_type in MISSION_TYPES else []
            if 0 <= msg.seq < len(items):
                self.send(item_message(
                    self.mav, items[msg.seq], kind == "MISSION_REQUEST_INT",
                    (msg.get_srcSystem(), msg.get_srcComponent()),
                    keep_float_frames=self.flavor.float_frames_on_readback), origin)
            else:
                self._ack(msg, origin, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
        elif kind == "MISSION_CLEAR_ALL":
            mission_type = getattr(msg, "mission_type", MISSION)
            types = MISSION_TYPES if mission_type == mavlink.MAV_MISSION_TYPE_ALL else (
                (mission_type,) if mission_type in MISSION_TYPES else ())
            for t in types:
                self.clear(t)
            result = mavlink.MAV_MISSION_ACCEPTED if types else mavlink.MAV_MISSION_UNSUPPORTED
            self._ack(msg, origin, result, mission_type)
        elif kind == "MISSION_ACK":
            self._on_ack(msg, origin, now)  # else the end of a download: nothing to do
        else:
            return False
        return True

    def update(self, now: float) -> None:
        """Re-request a missing item, or give up after the retries."""
        up = self._upload
        if up is None or now - up.requested_at < self.retry_s:
            return
        up.retries += 1
        if up.retries > self.max_retries:
            self._upload = None
            origin, sysid, compid = up.source
            self.send(self.mav.mission_ack_encode(
                sysid, compid, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type), origin)
            return
        self._request(up, now)

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    # -- upload -----------------------------------------------------------------------
    def _ack(self, msg: Any, origin: Any, result: int, mission_type: int) -> None:
        self.send(self.mav.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type), origin)

    def _request(self, up: _Upload, now: float) -> None:
        origin, sysid, compid = up.source
        if up.use_int:
            msg = self.mav.mission_request_int_encode(sysid, compid, up.next_seq, up.mission_type)
        else:
            msg = self.mav.mission_request_encode(sysid, compid, up.next_seq, up.mission_type)
        up.requested_at = now
        self.send(msg, origin)

    def _on_count(self, msg: Any, origin: Any, now: float) -> None:
        mission_type = getattr(msg, "mission_type", MISSION)
        source = _source(msg, origin)
        if mission_type not in MISSION_TYPES:
            self._ack(msg, origin, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if msg.count > CAPACITY:  # refused, and an upload under way goes on
            self._ack(msg, origin, mavlink.MAV_MISSION_NO_SPACE, mission_type)
            return
        active = self._upload
        if active is not None and active.source != source:
            self._ack(msg, origin, mavlink.MAV_MISSION_DENIED, mission_type)  # one at a time
            return
        if active is not None and active.mission_type == mission_type and \
                active.count == msg.count and active.next_seq == 0:
            self._request(active, now)  # a duplicated COUNT: ask again, do not restart
            return
        self._finished = None
        if msg.count == 0:
            self._upload = None
            self.clear(mission_type)
            self._ack(msg, origin, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        self._upload = _Upload(source, mission_type, [], msg.count)
        self._request(self._upload, now)

    def _on_ack(self, msg: Any, origin: Any, now: float) -> None:
        """During an upload: the GCS cancels, or (as PX4 expects from MAVSDK) refuses the
        legacy MISSION_REQUEST, asking for MISSION_REQUEST_INT instead."""
        up = self._upload
        if up is None or up.source != _source(msg, origin) or \
                getattr(msg, "mission_type", MISSION) != up.mission_type:
            return
        if msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
            self._upload = None
        elif msg.type == mavlink.MAV_MISSION_UNSUPPORTED and not self.flavor.legacy_requests_only:
            up.use_int = not up.use_int
            self._request(up, now)

    def _on_item(self, msg: Any, origin: Any, now: float) -> None:
        source = _source(msg, origin)
        up = self._upload
        mission_type = getattr(msg, "mission_type", MISSION)
        if up is None or up.source != source or up.mission_type != mission_type:
            done = self._finished
            if done is not None and done[0] == source and done[1] == mission_type \
                    and msg.seq == done[2] - 1:
                self._ack(msg, origin, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        if msg.seq != up.next_seq:
            return  # duplicate or early: the re-request timer recovers the right one
        item = item_from_message(msg)
        error = self._check(item, mission_type)
        if error is not None:
            self._upload = None
            self._ack(msg, origin, error, mission_type)
            return
        up.items.append(item)
        up.next_seq += 1
        up.retries = 0
        if not self.flavor.legacy_requests_only:
            up.use_int = msg.get_type() == "MISSION_ITEM_INT"
        if up.next_seq < up.count:
            self._request(up, now)
            return
        self._upload = None
        items = [self.flavor.stored_item(replace(it, current=0)) for it in up.items]
        self.lists[mission_type] = items
        self._finished = (source, mission_type, up.count)
        self._ack(msg, origin, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        self.on_changed(mission_type)

    def _check(self, item: Item, mission_type: int) -> int | None:
        if mission_type == MISSION and item.seq == 0 and self.flavor.home_at_seq0:
            return None  # replaced by home whatever it is
        if item.frame not in ACCEPTED_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if item.is_global and not all(math.isfinite(v) for v in (item.x, item.y)):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if item.is_global and not (-90.0 <= item.x <= 90.0 and -180.0 <= item.y <= 180.0):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if item.is_global and not (math.isfinite(item.z) and abs(item.z) <= MAX_ALTITUDE_M):
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if mission_type == FENCE and item.command not in (
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT):
            return mavlink.MAV_MISSION_UNSUPPORTED
        if mission_type == RALLY and item.command != mavlink.MAV_CMD_NAV_RALLY_POINT:
            return mavlink.MAV_MISSION_UNSUPPORTED
        return None
