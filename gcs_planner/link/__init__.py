"""The asyncio MAVLink link: transports, connection, telemetry, modes, commands, missions, offboard.

Only pymavlink's generated codec is used; nothing here blocks the event loop.
"""

from .commands import (CommandError, arm, change_speed, command_int, command_long, disarm,
                       fence_altitude_params, get_param, land, request_message, return_to_launch,
                       set_message_interval, set_param, start_mission, takeoff, wait_armed)
from .connection import ARDUPILOT, GENERIC, PX4, MavlinkConnection, Subscription
from .mission import (FENCE, MISSION, MissionItem, MissionTransfer, MissionTransferError,
                      clear_mission, download_mission, fence_polygon, mission_differences,
                      missions_equal, set_current_item, upload_mission)
from .modes import custom_mode, mode_name, resolve_mode, set_mode
from .offboard import OffboardStreamer, PositionNed, VelocityBody, VelocityNed, setpoint_message
from .telemetry import DEFAULT_RATES_HZ, Telemetry, request_intervals
from .transport import Transport, make_transport
from .urls import LinkUrl, parse_url

__all__ = [
    "ARDUPILOT", "GENERIC", "PX4", "FENCE", "MISSION", "DEFAULT_RATES_HZ",
    "CommandError", "LinkUrl", "MavlinkConnection", "MissionItem", "MissionTransfer",
    "MissionTransferError", "OffboardStreamer", "PositionNed", "Subscription", "Telemetry",
    "Transport", "VelocityBody", "VelocityNed",
    "arm", "change_speed", "clear_mission", "command_int", "command_long", "custom_mode", "disarm",
    "download_mission", "fence_altitude_params", "fence_polygon", "get_param", "land",
    "make_transport", "mission_differences", "missions_equal", "mode_name", "parse_url",
    "request_intervals", "request_message", "resolve_mode", "return_to_launch", "set_current_item",
    "set_message_interval", "set_mode", "set_param", "setpoint_message", "start_mission", "takeoff",
    "upload_mission", "wait_armed",
]
