"""MQTT bridge: telemetry, retained status and plan out; typed commands in.

Topics (T = PREFIX/VEHICLE, from MqttSettings.prefix and .vehicle):
  T/telemetry  QoS 0, not retained, at most telemetry_hz of the event loop's clock, latest sample
               only, only new samples (callers publish every sample):
               the dict given to publish_telemetry, plus "time" (Unix s) if absent;
               telemetry_sample() builds the documented schema.
  T/status     QoS 1, retained: {"phase": str, "progress": 0..1, "error": str | null, "time": s};
               last will (unclean disconnect) {"phase": "offline"}; a clean close publishes
               phase "offline" with the last progress and error.
  T/plan       QoS 1, retained: the dict given to publish_plan, plus "time" if absent.
  T/command    subscribed QoS 1: {"command": "abort"|"pause"|"resume"} or
               {"command": "goto", "goal": [x, y, z]} -> Abort(), Pause(), Resume(),
               Goto(goal) on MqttBridge.commands; strict (protocol.parse_command): anything
               else, and retained commands, are dropped and reported as the status error.

Logging in (login.py): the URL's user, a password from a private file or the
GCS_PLANNER_MQTT_PASSWORD environment variable, TLS (mqtts://) with an optional CA file and
client certificate and key.
Settings and broker URLs are the mission model's (gcs_planner.mission.model.MqttSettings).
"""

from .bridge import MqttBridge
from .protocol import (
    Abort,
    Command,
    CommandError,
    Goto,
    Pause,
    Resume,
    Topics,
    encode_json,
    parse_command,
    telemetry_sample,
    to_json_value,
)

__all__ = [
    "Abort",
    "Command",
    "CommandError",
    "Goto",
    "MqttBridge",
    "Pause",
    "Resume",
    "Topics",
    "encode_json",
    "parse_command",
    "telemetry_sample",
    "to_json_value",
]
