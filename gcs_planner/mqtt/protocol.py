"""What travels over MQTT: the topics, typed commands parsed from JSON, and JSON payloads built
from dicts.

Pure: no sockets, no asyncio. Payload schemas are documented in gcs_planner/mqtt/__init__.py.
"""

from __future__ import annotations

import enum
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from ..mission.zones import ZONE_ID_PATTERN, ZoneSettings

MAX_COMMAND_BYTES = 16384
"""A zone of MAX_ZONE_VERTICES WGS84 corners at full precision is about 4 KB."""


@dataclass(frozen=True)
class Topics:
    """PREFIX/VEHICLE/{telemetry,status,plan,command}."""

    telemetry: str
    status: str
    plan: str
    command: str

    @classmethod
    def of(cls, prefix: str, vehicle: str) -> Topics:
        base = f"{prefix}/{vehicle}" if prefix else vehicle
        return cls(f"{base}/telemetry", f"{base}/status", f"{base}/plan", f"{base}/command")


@dataclass(frozen=True, slots=True)
class Abort:
    """Stop the flight: hold, then return to launch."""


@dataclass(frozen=True, slots=True)
class Pause:
    """Hold position until Resume."""


@dataclass(frozen=True, slots=True)
class Resume:
    """Continue the paused flight."""


@dataclass(frozen=True, slots=True)
class GeoGoal:
    """A goal on Earth: WGS84 degrees and metres above the ground there."""

    lat_deg: float
    lon_deg: float
    height_m: float


@dataclass(frozen=True, slots=True)
class Goto:
    """Replan from the current position to a new goal (map-frame metres, ENU, or on Earth)."""

    goal: tuple[float, float, float] | GeoGoal


@dataclass(frozen=True, slots=True)
class Zone:
    """Keep out of a new zone (replanned from motion where it meets the path)."""

    settings: ZoneSettings


@dataclass(frozen=True, slots=True)
class ClearZone:
    """Drop a zone given before (in the mission or by `zone`)."""

    id: str


Command = Abort | Pause | Resume | Goto | Zone | ClearZone

_SIMPLE_COMMANDS: dict[str, Command] = {"abort": Abort(), "pause": Pause(), "resume": Resume()}


def command_name(command: Command) -> str:
    """The command's name on the wire: abort, pause, resume, goto, zone, clear_zone."""
    return "clear_zone" if isinstance(command, ClearZone) else type(command).__name__.lower()


class CommandError(ValueError):
    """A command payload that is not one of the accepted forms; the message is one line."""


def parse_command(payload: bytes | bytearray | str) -> Command:
    """`{"command": "abort" | "pause" | "resume"}`, `{"command": "goto", "goal": [x, y, z]}` or
    `{"command": "goto", "lat_deg": .., "lon_deg": .., "height_m": ..}`,
    `{"command": "zone", "id": .., "polygon" | "polygon_wgs84" | "circle": .., "floor_m": ..,
    "ceiling_m": ..}` (mission.zones.ZoneSettings) or `{"command": "clear_zone", "id": ..}`.

    Strict, since a command moves a vehicle: UTF-8 JSON (no NaN/Infinity literals, no key
    given twice), exactly these keys, the names in lower case; anything else raises
    CommandError (one line). Whether a goal is inside the map is for the flight to check.
    """
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandError(f"command too long ({len(payload)} bytes, at most {MAX_COMMAND_BYTES})")
    try:
        data = json.loads(payload, object_pairs_hook=_unique_keys, parse_constant=_no_constant)
    except _DuplicateKey as exc:
        raise CommandError(f"key {str(exc)[:40]!r} given twice") from None
    except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        raise CommandError("command is not valid UTF-8 JSON") from None
    if not isinstance(data, dict):
        raise CommandError('command must be a JSON object such as {"command": "abort"}')
    name = data.get("command")
    if not isinstance(name, str):
        raise CommandError('command object has no "command" string')
    if name == "zone":
        return _zone(data)
    if name == "clear_zone":
        if set(data) != {"command", "id"} or not isinstance(data["id"], str) \
                or not re.match(ZONE_ID_PATTERN, data["id"]):
            raise CommandError('clear_zone needs exactly "id": the zone\'s id')
        return ClearZone(data["id"])
    if name not in _SIMPLE_COMMANDS and name != "goto":
        raise CommandError(f"unknown command {name[:40]!r} (expected abort, pause, resume, "
                           "goto, zone or clear_zone)")
    allowed = {"command"}
    if name == "goto":
        allowed |= set(_GEO_KEYS) if any(k in data for k in _GEO_KEYS) else {"goal"}
    extra = sorted(set(data) - allowed)
    if extra:
        raise CommandError(f"{name} takes no {extra[0][:40]!r} (only {', '.join(sorted(allowed))})")
    if name == "goto" and "goal" in allowed:
        return Goto(_point3(data.get("goal")))
    if name == "goto":
        return Goto(_geo_goal(data))
    return _SIMPLE_COMMANDS[name]


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    data: dict[str, Any] = {}
    for key, value in pairs:
        if key in data:
            raise _DuplicateKey(key)
        data[key] = value
    return data


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


_GEO_KEYS = ("lat_deg", "lon_deg", "height_m")


def _geo_goal(data: dict[str, Any]) -> GeoGoal:
    values = [data.get(k) for k in _GEO_KEYS]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
           for v in values):
        lat, lon, height = (float(v) for v in values)  # type: ignore[arg-type]
        if -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0:
            return GeoGoal(lat, lon, height)
    raise CommandError('goto on Earth needs "lat_deg" (-90..90), "lon_deg" (-180..180) and '
                       '"height_m" (above the ground there): finite numbers')


def _zone(data: dict[str, Any]) -> Zone:
    fields = {k: v for k, v in data.items() if k != "command"}
    try:
        return Zone(ZoneSettings.model_validate(fields))
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(p) for p in error["loc"] if isinstance(p, (str, int)))
        what = "unknown key" if error["type"] == "extra_forbidden" else \
            error["msg"].removeprefix("Value error, ")
        raise CommandError(f"zone: {where + ': ' if where else ''}{what}"[:300]) from None


def _point3(value: object) -> tuple[float, float, float]:
    if isinstance(value, list) and len(value) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        try:
            point = (float(value[0]), float(value[1]), float(value[2]))
        except OverflowError:  # an integer beyond any float
            point = (math.inf, 0.0, 0.0)
        if all(math.isfinite(v) for v in point):
            return point
    raise CommandError('goto needs "goal": [x, y, z], three finite numbers in map metres')


def to_json_value(value: Any) -> Any:
    """Plain JSON types from numpy scalars/arrays, tuples, enums; non-finite floats become null."""
    if value is None or isinstance(value, (str, bool, int)):
        return value
    if isinstance(value, float):  # includes numpy.float64
        return value if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return to_json_value(value.item())
    if isinstance(value, np.ndarray):
        return to_json_value(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    if isinstance(value, enum.Enum):
        return value.name
    return str(value)  # last resort: a payload must never make the bridge fail


def encode_json(value: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON of to_json_value(value)."""
    return json.dumps(to_json_value(value), separators=(",", ":"), allow_nan=False).encode()


def telemetry_sample(
    *,
    position_m: Sequence[float],
    velocity_m_s: Sequence[float],
    yaw_deg: float,
    lat_deg: float | None = None,
    lon_deg: float | None = None,
    alt_m: float | None = None,
    battery_remaining: float | None = None,
    battery_voltage_v: float | None = None,
    mode: str = "",
    armed: bool = False,
    time_s: float | None = None,
) -> dict[str, Any]:
    """The telemetry dict in the documented schema; position and velocity are map-frame ENU.

    time_s None: MqttBridge.publish_telemetry stamps the sample with the time of the call.
    """
    x, y, z = position_m
    vx, vy, vz = velocity_m_s
    sample: dict[str, Any] = {
        "local": {"x_m": x, "y_m": y, "z_m": z},
        "global": {"lat_deg": lat_deg, "lon_deg": lon_deg, "alt_m": alt_m},
        "velocity": {"x_m_s": vx, "y_m_s": vy, "z_m_s": vz},
        "yaw_deg": yaw_deg,
        "battery": {"remaining": battery_remaining, "voltage_v": battery_voltage_v},
        "mode": mode,
        "armed": bool(armed),
    }
    if time_s is not None:
        sample["time"] = time_s
    return sample
