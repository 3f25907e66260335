"""The mission micro-service: the state machine under a fake clock (loss, duplication, reordering,
legacy requests, ACK errors, exhausted retries), missions_equal, and the async driver against the
pymavlink peer for both flavors, in memory on virtual time (timeouts in vehicle time)."""

from __future__ import annotations

import asyncio
import math

import pytest
from helpers.link_peer import FakeVehicle, connected, in_virtual_time
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.link import (
    ARDUPILOT,
    FENCE,
    MISSION,
    PX4,
    MissionItem,
    MissionTransfer,
    MissionTransferError,
    clear_mission,
    download_mission,
    fence_polygon,
    mission_differences,
    missions_equal,
    set_current_item,
    upload_mission,
)
from gcs_planner.link.clock import REPLY_FLOOR_S

pytestmark = pytest.mark.timeout(30)

WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
REL_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def sample_items(n: int = 4, mission_type: int = MISSION) -> list[MissionItem]:
    items = [MissionItem.at(0, TAKEOFF, 47.3977, 8.5456, 10.0, mission_type=mission_type)]
    for seq in range(1, n):
        items.append(
            MissionItem.at(
                seq,
                WAYPOINT,
                47.3977 + 1e-4 * seq,
                8.5456 - 1e-4 * seq,
                10.0 + seq,
                params=(0, 0.5, 0, math.nan),
                mission_type=mission_type,
            )
        )
    return items


class Harness:
    """A MissionTransfer with a fake clock and a recording sender."""

    def __init__(self, **options) -> None:
        self.now = 0.0
        self.sent: list[mavlink.MAVLink_message] = []
        self.transfer = MissionTransfer(
            self.sent.append, lambda: self.now, target_system=1, target_component=1, **options
        )

    def advance(self, seconds: float) -> None:
        self.now += seconds
        self.transfer.poll()

    def vehicle(self, msg: mavlink.MAVLink_message) -> None:
        self.transfer.handle(msg)
        self.transfer.poll()

    def kinds(self) -> list[str]:
        return [m.get_type() for m in self.sent]

    def item_seqs(self) -> list[int]:
        return [m.seq for m in self.sent if m.get_type() == "MISSION_ITEM_INT"]


def request_int(seq: int, mission_type: int = MISSION):
    return mavlink.MAVLink_mission_request_int_message(255, 190, seq, mission_type)


def request_legacy(seq: int, mission_type: int = MISSION):
    return mavlink.MAVLink_mission_request_message(255, 190, seq, mission_type)


def ack(result: int = mavlink.MAV_MISSION_ACCEPTED, mission_type: int = MISSION):
    return mavlink.MAVLink_mission_ack_message(255, 190, result, mission_type)


# --- upload ----------------------------------------------------------------------------------


def test_upload_answers_requests_and_finishes_on_ack() -> None:
    h = Harness()
    items = sample_items(3)
    h.transfer.upload(items)
    assert h.kinds() == ["MISSION_COUNT"] and h.sent[0].count == 3
    for seq in range(3):
        h.vehicle(request_int(seq))
    assert h.item_seqs() == [0, 1, 2]
    assert MissionItem.from_message(h.sent[2]) == items[1]
    assert not h.transfer.done
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None and h.transfer.resends == 0


def test_legacy_mission_request_is_answered_with_mission_item_int() -> None:
    h = Harness()
    h.transfer.upload(sample_items(2))
    h.vehicle(request_legacy(0))
    h.vehicle(request_int(1))  # PX4 switches to _INT after the first item
    h.vehicle(ack())
    assert h.kinds() == ["MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM_INT"]
    assert h.transfer.done and h.transfer.error is None


def test_duplicated_and_reordered_requests_get_the_item_asked_for() -> None:
    h = Harness()
    h.transfer.upload(sample_items(4))
    for seq in (0, 0, 2, 1, 1, 3, 2):
        h.vehicle(request_int(seq))
    assert h.item_seqs() == [0, 0, 2, 1, 1, 3, 2]
    assert all(m.seq == m.seq and m.mission_type == MISSION for m in h.sent[1:])
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None


def test_lost_count_is_resent_after_the_timeout() -> None:
    h = Harness(timeout_s=1.5)
    h.transfer.upload(sample_items(2))
    h.advance(1.49)
    assert h.kinds() == ["MISSION_COUNT"]
    h.advance(0.02)
    assert h.kinds() == ["MISSION_COUNT", "MISSION_COUNT"]
    h.vehicle(request_int(0))
    h.vehicle(request_int(1))
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None and h.transfer.resends == 1


def test_lost_request_makes_us_resend_the_last_item() -> None:
    h = Harness(timeout_s=1.5)
    h.transfer.upload(sample_items(3))
    h.vehicle(request_int(0))
    h.vehicle(request_int(1))
    h.advance(1.6)  # the request for seq 2 was lost
    assert h.item_seqs() == [0, 1, 1]
    h.vehicle(request_int(2))
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None


def test_lost_ack_makes_us_resend_the_last_item_until_it_comes() -> None:
    h = Harness(timeout_s=1.5)
    h.transfer.upload(sample_items(2))
    h.vehicle(request_int(0))
    h.vehicle(request_int(1))
    h.advance(1.6)
    h.advance(1.6)
    assert h.item_seqs() == [0, 1, 1, 1]
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None


def test_retries_exhausted_is_an_error() -> None:
    h = Harness(timeout_s=1.5, retries=5)
    h.transfer.upload(sample_items(2))
    for _ in range(6):
        h.advance(1.6)
    assert h.kinds() == ["MISSION_COUNT"] * 6
    assert h.transfer.done
    assert isinstance(h.transfer.error, MissionTransferError)
    assert str(h.transfer.error) == "mission upload: no MISSION_REQUEST after 6 tries"
    assert h.transfer.error.result is None


def test_progress_resets_the_retry_budget() -> None:
    h = Harness(timeout_s=1.0, retries=2)
    h.transfer.upload(sample_items(3))
    for seq in range(3):
        h.advance(1.1)
        h.advance(1.1)  # two timeouts at every step, but each step makes progress
        h.vehicle(request_int(seq))
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None and h.transfer.resends == 6


@pytest.mark.parametrize(
    "result, name",
    [
        (mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "MAV_MISSION_UNSUPPORTED_FRAME"),
        (mavlink.MAV_MISSION_NO_SPACE, "MAV_MISSION_NO_SPACE"),
        (mavlink.MAV_MISSION_INVALID_PARAM7, "MAV_MISSION_INVALID_PARAM7"),
        (mavlink.MAV_MISSION_DENIED, "MAV_MISSION_DENIED"),
    ],
)
def test_ack_errors_become_typed_errors(result: int, name: str) -> None:
    h = Harness()
    h.transfer.upload(sample_items(3))
    h.vehicle(request_int(0))
    h.vehicle(ack(result))
    assert h.transfer.done
    assert h.transfer.error.result == result
    assert str(h.transfer.error) == f"mission upload refused: {name}"


def test_stale_accepted_ack_and_other_mission_types_are_ignored() -> None:
    h = Harness()
    h.transfer.upload(sample_items(2))
    h.vehicle(ack())  # left over from an earlier transfer: nothing was requested yet
    h.vehicle(request_int(0, FENCE))
    h.vehicle(ack(mavlink.MAV_MISSION_ERROR, FENCE))
    assert not h.transfer.done and h.kinds() == ["MISSION_COUNT"]
    h.vehicle(request_int(0))
    h.vehicle(request_int(1))
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None


def test_every_repeated_request_is_answered() -> None:
    h = Harness(retries=2)
    h.transfer.upload(sample_items(2))
    for _ in range(10):
        h.vehicle(request_int(0))
    h.vehicle(request_int(1))
    h.vehicle(ack())
    assert h.item_seqs() == [0] * 10 + [1]
    assert h.transfer.done and h.transfer.error is None


def test_items_must_be_numbered_and_typed() -> None:
    h = Harness()
    items = sample_items(3)
    with pytest.raises(MissionTransferError, match="numbered 0..N-1"):
        h.transfer.upload([items[0], items[2]])
    with pytest.raises(MissionTransferError, match="mission_type 1"):
        h.transfer.upload(items, FENCE)
    assert h.sent == []


def test_empty_upload_is_a_clear_by_count_zero() -> None:
    h = Harness()
    h.transfer.upload([])
    assert h.sent[0].count == 0
    h.vehicle(ack())
    assert h.transfer.done and h.transfer.error is None


# --- download, clear, set current -----------------------------------------------------------


def item_message(item: MissionItem):
    msg = item.to_message(255, 190)
    return msg


def test_download_requests_each_item_and_acks() -> None:
    h = Harness()
    items = sample_items(3)
    h.transfer.download()
    assert h.kinds() == ["MISSION_REQUEST_LIST"]
    h.vehicle(mavlink.MAVLink_mission_count_message(255, 190, 3, MISSION))
    h.vehicle(mavlink.MAVLink_mission_count_message(255, 190, 3, MISSION))  # duplicate: ignored
    h.vehicle(item_message(items[0]))
    h.vehicle(item_message(items[0]))  # duplicate: ignored
    h.vehicle(item_message(items[2]))  # not asked yet: ignored
    h.vehicle(item_message(items[1]))
    h.advance(1.6)  # item 2 reply lost: asked again
    h.vehicle(item_message(items[2]))
    requested = [m.seq for m in h.sent if m.get_type() == "MISSION_REQUEST_INT"]
    assert requested == [0, 1, 2, 2]
    assert h.kinds()[-1] == "MISSION_ACK" and h.sent[-1].type == mavlink.MAV_MISSION_ACCEPTED
    assert h.transfer.done and h.transfer.error is None
    assert h.transfer.items == items


def test_download_accepts_legacy_float_items() -> None:
    h = Harness()
    h.transfer.download()
    h.vehicle(mavlink.MAVLink_mission_count_message(255, 190, 1, MISSION))
    h.vehicle(
        mavlink.MAVLink_mission_item_message(
            255, 190, 0, 3, WAYPOINT, 0, 1, 0, 0, 0, 0, 47.5, 8.25, 12.5, MISSION
        )
    )
    item = h.transfer.items[0]
    assert (item.x, item.y, item.z, item.frame) == (475000000, 82500000, 12.5, 3)


def test_download_of_nothing_and_its_timeout() -> None:
    h = Harness()
    h.transfer.download(FENCE)
    h.vehicle(mavlink.MAVLink_mission_count_message(255, 190, 0, FENCE))
    assert h.transfer.done and h.transfer.items == [] and h.kinds()[-1] == "MISSION_ACK"
    h = Harness(retries=1)
    h.transfer.download()
    h.advance(1.6)
    h.advance(1.6)
    assert str(h.transfer.error) == "mission download: no MISSION_COUNT after 2 tries"


def test_clear_and_set_current() -> None:
    h = Harness()
    h.transfer.clear(FENCE)
    assert h.sent[-1].get_type() == "MISSION_CLEAR_ALL" and h.sent[-1].mission_type == FENCE
    h.vehicle(ack(mission_type=FENCE))
    assert h.transfer.done and h.transfer.error is None
    h.transfer.set_current(2)
    h.vehicle(mavlink.MAVLink_mission_current_message(0, 4, 2, 0))  # not yet
    assert not h.transfer.done
    h.advance(1.6)
    assert [m.get_type() for m in h.sent[-2:]] == ["MISSION_SET_CURRENT"] * 2
    h.vehicle(mavlink.MAVLink_mission_current_message(2, 4, 2, 0))
    assert h.transfer.done and h.transfer.error is None


# --- missions_equal --------------------------------------------------------------------------


def test_missions_equal_tolerances_and_frame_equivalence() -> None:
    up = sample_items(3)
    assert missions_equal(up, list(up), PX4)
    from dataclasses import replace

    frame3 = [replace(i, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT) for i in up]
    assert missions_equal(up, frame3, ARDUPILOT) and missions_equal(up, frame3, PX4)
    assert missions_equal(up, [replace(up[0], x=up[0].x + 1), *up[1:]], PX4)
    assert not missions_equal(up, [replace(up[0], x=up[0].x + 2), *up[1:]], PX4)
    assert missions_equal(up, [*up[:2], replace(up[2], z=up[2].z + 0.009)], PX4)
    assert not missions_equal(up, [*up[:2], replace(up[2], z=up[2].z + 0.02)], PX4)
    assert not missions_equal(up, [*up[:2], replace(up[2], param4=0.0)], PX4)  # NaN vs 0
    assert not missions_equal(
        up, [*up[:2], replace(up[2], frame=mavlink.MAV_FRAME_GLOBAL_INT)], PX4
    )
    assert not missions_equal(up, [*up[:2], replace(up[2], command=TAKEOFF)], PX4)
    assert mission_differences(up, up[:2], PX4) == ["3 items uploaded, 2 read back"]


def test_ardupilot_home_at_seq0_is_a_placeholder_only_for_ardupilot() -> None:
    from dataclasses import replace

    up = sample_items(3)
    back = [
        replace(up[0], x=1, y=2, z=488.0, frame=mavlink.MAV_FRAME_GLOBAL, command=WAYPOINT),
        *up[1:],
    ]
    assert missions_equal(up, back, ARDUPILOT)
    problems = mission_differences(up, back, PX4)
    assert len(problems) == 1 and problems[0].startswith(
        "item 0: command, lat/lon, altitude, frame"
    )


def test_fence_and_do_items_compare_what_autopilots_keep() -> None:
    from dataclasses import replace

    fence = fence_polygon([(47.0, 8.0), (47.0, 8.01), (47.01, 8.01), (47.01, 8.0)])
    assert [i.param1 for i in fence] == [4.0] * 4 and all(i.mission_type == FENCE for i in fence)
    assert fence[2].x == 470100000 and fence[2].y == 80100000
    assert missions_equal(fence, [replace(i, z=0.0, frame=5) for i in fence], ARDUPILOT)
    assert not missions_equal(fence, [replace(i, y=i.y + 5) for i in fence], PX4)
    speed = MissionItem(
        1,
        mavlink.MAV_FRAME_MISSION,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        param1=1,
        param2=5.0,
        param3=-1,
    )
    assert missions_equal([speed], [replace(speed, frame=mavlink.MAV_FRAME_GLOBAL)], PX4)
    with pytest.raises(MissionTransferError, match="at least 3 vertices"):
        fence_polygon([(47.0, 8.0), (47.0, 8.01)])


# --- the async driver against the peer, in memory on virtual time ---------------------------


def sent_times(vehicle: FakeVehicle, kind: str) -> list[float]:
    return list(vehicle.arrivals[kind])


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_upload_and_read_back(flavor: str) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(flavor)
        async with conn, vehicle:
            loop = asyncio.get_running_loop()
            items = sample_items(6)
            vehicle.duplicate_requests = True
            started = loop.time()
            await upload_mission(conn, items)
            assert loop.time() == started  # nothing lost: no timeout ran
            kinds = {m.get_type() for m in vehicle.received}
            assert ("MISSION_ITEM" in kinds) is False  # always the _INT form
            assert len(vehicle.arrivals["MISSION_ITEM_INT"]) == 2 * len(items)  # each asked twice
            back = await download_mission(conn)
            assert missions_equal(items, back, conn.flavor)
            if flavor == "ardupilot":
                assert back[0].z == pytest.approx(488.0) and back[1].frame == 3
            await set_current_item(conn, 2)
            await clear_mission(conn)
            assert await download_mission(conn) == []

    in_virtual_time(scenario())


def test_upload_survives_lost_requests_resending_after_each_timeout() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot", speedup=2.0)
        async with conn, vehicle:
            loop = asyncio.get_running_loop()
            vehicle.drop_requests = 3  # the first three requests never reach us
            items = sample_items(4)
            started = loop.time()
            await upload_mission(conn, items, timeout_s=1.5)
            assert loop.time() - started == pytest.approx(3 * 0.75)  # 1.5 s of vehicle time each
            counts = sent_times(vehicle, "MISSION_COUNT")
            assert [b - a for a, b in zip(counts, counts[1:], strict=False)] == [
                pytest.approx(0.75)
            ] * 3
            assert missions_equal(items, await download_mission(conn), ARDUPILOT)

    in_virtual_time(scenario())


def test_refused_upload_raises_with_the_result_name() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot")
        async with conn, vehicle:
            local = [MissionItem(0, mavlink.MAV_FRAME_LOCAL_NED, WAYPOINT, x=10, y=20, z=-5)]
            with pytest.raises(MissionTransferError) as info:
                await upload_mission(conn, local)
            assert info.value.result == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
            assert str(info.value) == "mission upload refused: MAV_MISSION_UNSUPPORTED_FRAME"

    in_virtual_time(scenario())


@pytest.mark.parametrize("speedup, step_s", [(4.0, 1.5 / 4), (20.0, REPLY_FLOOR_S)])
def test_silent_vehicle_times_out_with_retries(speedup: float, step_s: float) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("px4", speedup=speedup)
        async with conn, vehicle:
            loop = asyncio.get_running_loop()
            vehicle.drop_requests = 100
            started = loop.time()
            with pytest.raises(MissionTransferError, match="no MISSION_REQUEST after 3 tries"):
                await upload_mission(conn, sample_items(2), timeout_s=1.5, retries=2)
            assert loop.time() - started == pytest.approx(3 * step_s)
            counts = sent_times(vehicle, "MISSION_COUNT")
            assert [t - started for t in counts] == [pytest.approx(k * step_s) for k in range(3)]

    in_virtual_time(scenario())


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_fence_upload_and_read_back(flavor: str) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(flavor)
        async with conn, vehicle:
            fence = fence_polygon([(47.0, 8.0), (47.0, 8.01), (47.01, 8.01)])
            await upload_mission(conn, fence, mission_type=FENCE)
            back = await download_mission(conn, mission_type=FENCE)
            assert missions_equal(fence, back, conn.flavor)
            assert vehicle.missions[MISSION] == []  # a separate store

    in_virtual_time(scenario())


def test_ardupilot_readback_as_its_sitl_returns_it_is_the_same_mission() -> None:
    """Items and their read-back as the real ArduPilot Copter SITL (4.7-dev) returned them for
    env2's mission: frame 6 -> 3, NaN yaw -> 0 (takeoff, waypoints) or 1 (land), the waypoint's
    acceptance radius -> 0, altitudes cut to the centimetre, speed in float32."""
    nan = float("nan")
    land, change_speed = mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_CHANGE_SPEED
    up = [MissionItem(0, 0, WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, -353596560, 1491663302, 0.0),
          MissionItem(1, 6, TAKEOFF, 0, 1, 0.0, 0.0, 0.0, nan, -353596560, 1491663302, 5.0),
          MissionItem(2, 2, change_speed, 0, 1, 1.0, 8.00189184502325, -1.0, 0.0, 0, 0, 0.0),
          MissionItem(3, 6, WAYPOINT, 0, 1, 0.0, 1.0, 0.0, nan, -353609494, 1491687910,
                      56.09810525361573),
          MissionItem(4, 6, land, 0, 1, 0.0, 0.0, 0.0, nan, -353628102, 1491723814, 0.0)]
    back = [MissionItem(0, 0, WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0),
            MissionItem(1, 3, TAKEOFF, 0, 1, 0.0, 0.0, 0.0, 0.0, -353596560, 1491663302, 5.0),
            MissionItem(2, 0, change_speed, 0, 1, 1.0, 8.00189208984375, -1.0, 0.0, 0, 0, 0.0),
            MissionItem(3, 3, WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, -353609494, 1491687910,
                        56.09000015258789),
            MissionItem(4, 3, land, 0, 1, 0.0, 0.0, 0.0, 1.0, -353628102, 1491723814, 0.0)]
    assert mission_differences(up, back, ARDUPILOT) == []
    # PX4 keeps every param: the same read-back from PX4 would be a different mission.
    assert [p.split(":")[0] for p in mission_differences(up, back, PX4)][1:] == [
        "item 1", "item 3", "item 4"]
    # What ArduPilot does keep still has to match: a waypoint's delay, a speed, a place.
    from dataclasses import replace

    assert mission_differences(up, [*back[:3], replace(back[3], param1=5.0), back[4]],
                               ARDUPILOT)[0].startswith("item 3: params")
    assert mission_differences(up, [*back[:2], replace(back[2], param2=6.0), *back[3:]],
                               ARDUPILOT)[0].startswith("item 2: params")
    assert mission_differences(up, [*back[:3], replace(back[3], x=back[3].x + 3), back[4]],
                               ARDUPILOT)[0].startswith("item 3: lat/lon")
