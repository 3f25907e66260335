"""MQTT bridge: telemetry, retained status and plan out; typed commands in.

Topics (T = PREFIX/VEHICLE, from MqttSettings.prefix and .vehicle):
  T/telemetry  QoS 0, not retained, at most telemetry_hz, latest sample only, only new samples:
               the dict given to publish_telemetry, plus "time" (Unix s) if absent;
               telemetry_sample() builds the documented schema.
  T/status     QoS 1, retained: {"phase": str, "progress": 0..1, "error": str | null, "time": s};
               last will (unclean disconnect) {"phase": "offline"}; a clean close publishes
               phase "offline" with the last progress and error.
  T/plan       QoS 1, retained: the dict given to publish_plan, plus "time" if absent.
  T/command    subscribed QoS 1: {"command": "abort"|"pause"|"resume"} or
               {"command": "goto", "goal": [x, y, z]} -> Abort(), Pause(), Resume(),
               Goto(goal) on MqttBridge.commands; malformed or retained ones are dropped and
               reported as the status error.

Only `address` (standard library) is imported eagerly: the mission model validates with it, and
importing the mission model must not pull in numpy or aiomqtt.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from .address import BrokerAddress, Topics, parse_broker_url

if TYPE_CHECKING:
    from .bridge import MqttBridge
    from .protocol import (
        Abort,
        Command,
        CommandError,
        Goto,
        Pause,
        Resume,
        encode_json,
        parse_command,
        telemetry_sample,
        to_json_value,
    )

_LAZY = {
    "MqttBridge": ".bridge",
    **dict.fromkeys(
        ["Abort", "Command", "CommandError", "Goto", "Pause", "Resume", "encode_json",
         "parse_command", "telemetry_sample", "to_json_value"], ".protocol"),
}

__all__ = [  # noqa: RUF022 - eager names first, then the lazy ones
    "BrokerAddress", "Topics", "parse_broker_url",
    "MqttBridge", "Abort", "Command", "CommandError", "Goto", "Pause", "Resume", "encode_json",
    "parse_command", "telemetry_sample", "to_json_value",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
