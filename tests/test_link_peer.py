"""The link tests' fake autopilot (helpers/link_peer.py) checked against pymavlink's reference
framing: what it parses and what it answers."""

from __future__ import annotations

import asyncio
import math

import pytest
from helpers.link_peer import FakeVehicle
from pymavlink.dialects.v20 import ardupilotmega as mavlink


def _pack(msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> bytes:
    return msg.pack(mav)


def test_peer_parses_what_pymavlink_packs_and_answers_with_valid_frames() -> None:
    async def scenario() -> list[str]:
        peer = FakeVehicle()
        sent: list[bytes] = []
        peer.write = sent.append  # type: ignore[method-assign]
        gcs = mavlink.MAVLink(None, 255, 190)
        peer.feed(
            _pack(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), gcs)
        )
        peer.feed(_pack(mavlink.MAVLink_mission_count_message(1, 1, 1, 0), gcs))
        reader = mavlink.MAVLink(None, 255, 190)
        return [reader.decode(bytearray(frame)).get_type() for frame in sent]

    types = asyncio.run(scenario())
    assert types == ["COMMAND_ACK", "MISSION_REQUEST_INT"]


def test_peer_ardupilot_flavor_uses_legacy_requests_and_reports_home_at_seq0() -> None:
    async def scenario() -> tuple[list, float]:
        peer = FakeVehicle("ardupilot")
        out: list[bytes] = []
        peer.write = out.append  # type: ignore[method-assign]
        gcs = mavlink.MAVLink(None, 255, 190)
        peer.feed(_pack(mavlink.MAVLink_mission_count_message(1, 1, 1, 0), gcs))
        peer.feed(
            _pack(
                mavlink.MAVLink_mission_item_int_message(
                    1, 1, 0, 6, 16, 0, 1, 0, 0, 0, math.nan, 1, 2, 10.0, 0
                ),
                gcs,
            )
        )
        peer.feed(_pack(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0), gcs))
        reader = mavlink.MAVLink(None, 255, 190)
        msgs = [reader.decode(bytearray(frame)) for frame in out]
        return [m.get_type() for m in msgs], msgs[-1].z

    types, home_alt = asyncio.run(scenario())
    assert types == ["MISSION_REQUEST", "MISSION_ACK", "MISSION_ITEM_INT"]
    assert home_alt == pytest.approx(488.0)
