"""An intruder's frames (issue 11): the hostile messages and a sender that packs them with a codec
of its choosing, for tests/test_hostile_frames.py and tests/test_signing.py."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

NAN, INF = math.nan, math.inf
PARAM = {"px4": "MPC_XY_VEL_MAX", "ardupilot": "WPNAV_SPEED"}
"""A parameter of each flavor an intruder tries to set to inf."""
LAND_MODE = {"px4": (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6),
             "ardupilot": (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9, 0)}


def hostile_messages(target: int, flavor: str) -> list[Any]:
    """The issue's hostile frames: force-arm, MISSION_COUNT 65535, NaN / 1e30 setpoints,
    PARAM_SET inf and NaN, DO_SET_MODE (land), MISSION_CLEAR_ALL."""
    comp = M.MAV_COMP_ID_AUTOPILOT1
    positions_only = 0b110111111000
    velocities_only = 0b110111000111
    return [
        M.MAVLink_command_long_message(target, comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                       1, 21196, 0, 0, 0, 0, 0),
        M.MAVLink_mission_count_message(target, comp, 65535, M.MAV_MISSION_TYPE_MISSION),
        M.MAVLink_set_position_target_local_ned_message(
            0, target, comp, M.MAV_FRAME_LOCAL_NED, positions_only, NAN, NAN, NAN,
            0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(
            0, target, comp, M.MAV_FRAME_LOCAL_NED, velocities_only, 0, 0, 0,
            1e30, -1e30, 1e30, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_global_int_message(
            0, target, comp, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, positions_only,
            int(-0.3 * 1e7), int(-78.4 * 1e7), NAN, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(target, comp, PARAM[flavor].encode(), INF,
                                    M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_set_message(target, comp, PARAM[flavor].encode(), NAN,
                                    M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_command_long_message(target, comp, M.MAV_CMD_DO_SET_MODE, 0,
                                       *LAND_MODE[flavor], 0, 0, 0, 0),
        M.MAVLink_mission_clear_all_message(target, comp, M.MAV_MISSION_TYPE_MISSION),
    ]


class HostileSender:
    """Packs the hostile messages with a codec (its ids, its key or none) and feeds them to
    `feed` (a memory link's input, or a UDP socket's sendto)."""

    def __init__(self, feed: Callable[[bytes], None], target: int, flavor: str) -> None:
        self.feed = feed
        self.messages = hostile_messages(target, flavor)

    def sent_frames(self, codec: M.MAVLink) -> list[bytes]:
        return [bytes(msg.pack(codec)) for msg in self.messages]

    def send_all(self, codec: M.MAVLink) -> int:
        frames = self.sent_frames(codec)
        for frame in frames:
            self.feed(frame)
        return len(frames)
