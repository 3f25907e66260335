"""MQTT bridge: telemetry, retained status and plan out; typed commands in.

Topics (T = PREFIX/VEHICLE, from MqttSettings.prefix and .vehicle):
  T/telemetry  QoS 0, not retained, at most telemetry_hz of the event loop's clock, latest sample
               only, only new samples (callers publish every sample):
               the dict given to publish_telemetry, plus "time" (Unix s) if absent;
               telemetry_sample() builds the documented schema.
  T/status     QoS 1, retained, on change (progress at most 4 a second): {"phase": str,
               "progress": 0..1 | null, "error": str | null, "time": s, "run": str,
               "ack": null | {"command": str | null, "accepted": bool, "detail": str,
               "time": s}}; `run` names this agent's run (a retained status of an earlier
               run has another); an error lasts while its phase does; `ack` answers the latest
               command; last will (unclean disconnect) and a clean close: phase "offline",
               progress and error null.
  T/plan       QoS 1, retained: the dict given to publish_plan, plus "time" if absent.
  T/command    subscribed QoS 1: {"command": "abort"|"pause"|"resume"} or
               {"command": "goto", "goal": [x, y, z]}, {"command": "zone", "id": ..,
               "polygon": [[x, y], ...], ...} or {"command": "clear_zone", "id": ..} ->
               Abort(), Pause(), Resume(), Goto(goal), Zone(settings), ClearZone(id) on
               MqttBridge.commands (docs/mqtt.md); strict (protocol.parse_command): anything
               else, and retained commands, are refused in the status's `ack`; the flight
               answers the others there (carried out, or refused with the reason).

Logging in (login.py): the URL's user, a password from a private file or the
GCS_PLANNER_MQTT_PASSWORD environment variable, TLS (mqtts://) with an optional CA file and
client certificate and key.
Settings and broker URLs are the mission model's (gcs_planner.mission.model.MqttSettings).
"""

from .bridge import MqttBridge
from .protocol import (
    Abort,
    ClearZone,
    Command,
    CommandError,
    GeoGoal,
    Goto,
    Pause,
    Resume,
    Topics,
    Zone,
    command_name,
    encode_json,
    parse_command,
    telemetry_sample,
    to_json_value,
)

__all__ = [
    "Abort",
    "ClearZone",
    "Command",
    "CommandError",
    "GeoGoal",
    "Goto",
    "MqttBridge",
    "Pause",
    "Resume",
    "Topics",
    "Zone",
    "command_name",
    "encode_json",
    "parse_command",
    "telemetry_sample",
    "to_json_value",
]
