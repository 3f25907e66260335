"""MQTT payloads, commands, broker URLs and settings: pure, no broker."""

from __future__ import annotations

import enum
import json

import numpy as np
import pytest
from pydantic import ValidationError

from gcs_planner.errors import MissionError
from gcs_planner.mission.model import MqttSettings, load_mission, parse_broker_url
from gcs_planner.mqtt import (
    Abort,
    CommandError,
    GeoGoal,
    Goto,
    Pause,
    Resume,
    Topics,
    encode_json,
    parse_command,
    telemetry_sample,
)


@pytest.mark.parametrize(
    ("payload", "expected"),
    [
        (b'{"command": "abort"}', Abort()),
        (b'{"command": "pause"}', Pause()),
        (b' {"command":"resume"}\n', Resume()),
        ('{"command": "goto", "goal": [1, 2.5, -3e1]}', Goto((1.0, 2.5, -30.0))),
        (b'{"goal": [0, 0, 1e2], "command": "goto"}', Goto((0.0, 0.0, 100.0))),
        (b'{"command": "goto", "lat_deg": 60.17, "lon_deg": 24.95, "height_m": 30}',
         Goto(GeoGoal(60.17, 24.95, 30.0))),
    ],
)
def test_commands_parse_into_typed_values(payload: bytes | str, expected: object) -> None:
    command = parse_command(payload)
    assert command == expected
    assert type(command) is type(expected)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "not valid UTF-8 JSON"),
        (b"abort", "not valid UTF-8 JSON"),
        (b"\xff\xfe\x00garbage", "not valid UTF-8 JSON"),
        (b"[" * 4000, "not valid UTF-8 JSON"),
        (b'"abort"', "must be a JSON object"),
        (b"[1, 2, 3]", "must be a JSON object"),
        (b'{"cmd": "abort"}', 'no "command" string'),
        (b'{"command": 7}', 'no "command" string'),
        (b'{"command": "dance"}', "unknown command 'dance'"),
        (b'{"command": "goto"}', "three finite numbers"),
        (b'{"command": "goto", "goal": [1, 2]}', "three finite numbers"),
        (b'{"command": "goto", "goal": [1, 2, 3, 4]}', "three finite numbers"),
        (b'{"command": "goto", "goal": ["1", 2, 3]}', "three finite numbers"),
        (b'{"command": "goto", "goal": [true, 2, 3]}', "three finite numbers"),
        (b'{"command": "goto", "goal": [NaN, 2, 3]}', "not valid UTF-8 JSON"),
        (b'{"command": "goto", "goal": [1e999, 2, 3]}', "three finite numbers"),
        (b'{"command": "goto", "goal": {"x": 1, "y": 2, "z": 3}}', "three finite numbers"),
        (b'{"command": "goto", "lat_deg": 60.17, "lon_deg": 24.95}', "height_m"),
        (b'{"command": "goto", "lat_deg": 91, "lon_deg": 24.95, "height_m": 3}', "-90..90"),
        (b'{"command": "goto", "lat_deg": 60, "lon_deg": 24, "height_m": 3, "goal": [1, 2, 3]}',
         "takes no 'goal'"),
        (b'{"command": "abort", "pad": "' + b"x" * 20000 + b'"}', "too long"),
        (b'{"command": " Resume "}', "unknown command ' Resume '"),
        (b'{"command": "ABORT"}', "unknown command 'ABORT'"),
        (b'{"command": "abort", "id": 17}', "abort takes no 'id'"),
        (b'{"command": "pause", "goal": [1, 2, 3]}', "pause takes no 'goal'"),
        (b'{"command": "goto", "goal": [1, 2, 3], "speed": 9}', "goto takes no 'speed'"),
        (b'{"command": "pause", "command": "abort"}', "'command' given twice"),
        (b'{"command": "goto", "goal": [1, 2, 3], "goal": [4, 5, 6]}', "'goal' given twice"),
        (b'{"command": "goto", "goal": [Infinity, 2, 3]}', "not valid UTF-8 JSON"),
        (b'{"command": "goto", "goal": [' + b"9" * 400 + b', 2, 3]}', "three finite numbers"),
        (b'{"command": "goto", "goal": [null, 2, 3]}', "three finite numbers"),
        (b'{"command": "goto", "goal": [[1], 2, 3]}', "three finite numbers"),
        (b'{"command": "goto", "goal": "1,2,3"}', "three finite numbers"),
        (b'{"command": null}', 'no "command" string'),
        (b'{"command": "abort"} {"command": "abort"}', "not valid UTF-8 JSON"),
        ('{"command": "\ud800"}', "unknown command"),
    ],
)
def test_malformed_commands_raise_one_line_command_errors(payload: bytes, reason: str) -> None:
    with pytest.raises(CommandError, match=reason) as caught:
        parse_command(payload)
    assert "\n" not in str(caught.value)


class Mode(enum.Enum):
    OFFBOARD = 6


def test_encode_json_turns_numpy_tuples_enums_and_non_finite_into_plain_json() -> None:
    payload = {
        "f32": np.float32(1.5), "i64": np.int64(7), "flag": np.bool_(True),
        "array": np.arange(6, dtype=np.float64).reshape(2, 3), "tuple": (1, np.int8(2)),
        "nan": float("nan"), "inf": np.float64("inf"), "mode": Mode.OFFBOARD,
        "nested": {3: [np.float16(0.5), None, "s"]},
    }
    decoded = json.loads(encode_json(payload))
    assert decoded == {
        "f32": 1.5, "i64": 7, "flag": True, "array": [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]],
        "tuple": [1, 2], "nan": None, "inf": None, "mode": "OFFBOARD",
        "nested": {"3": [0.5, None, "s"]},
    }
    assert type(decoded["i64"]) is int and type(decoded["flag"]) is bool


def test_telemetry_sample_has_the_documented_schema() -> None:
    sample = telemetry_sample(
        position_m=np.array([1.0, 2.0, 3.0]), velocity_m_s=(0.5, -0.5, np.float32(0.25)),
        yaw_deg=np.float64(90.0), lat_deg=-0.31, lon_deg=-78.44, alt_m=2510.0,
        battery_remaining=0.8, battery_voltage_v=15.2, mode="OFFBOARD", armed=np.bool_(True),
        time_s=12.5,
    )
    assert json.loads(encode_json(sample)) == {
        "time": 12.5,
        "local": {"x_m": 1.0, "y_m": 2.0, "z_m": 3.0},
        "global": {"lat_deg": -0.31, "lon_deg": -78.44, "alt_m": 2510.0},
        "velocity": {"x_m_s": 0.5, "y_m_s": -0.5, "z_m_s": 0.25},
        "yaw_deg": 90.0,
        "battery": {"remaining": 0.8, "voltage_v": 15.2},
        "mode": "OFFBOARD",
        "armed": True,
    }
    assert "time" not in telemetry_sample(position_m=(0, 0, 0), velocity_m_s=(0, 0, 0), yaw_deg=0)


@pytest.mark.parametrize(
    ("url", "host", "port", "tls", "user"),
    [
        ("mqtt://broker.local", "broker.local", 1883, False, None),
        ("mqtt://127.0.0.1:18830/", "127.0.0.1", 18830, False, None),
        ("mqtts://pi%40lot@example.org", "example.org", 8883, True, "pi@lot"),
        ("mqtt://[::1]:1884", "::1", 1884, False, None),
    ],
)
def test_broker_urls_parse(url: str, host: str, port: int, tls: bool, user: str | None) -> None:
    address = parse_broker_url(url)
    assert MqttSettings(url=url).address == address
    assert (address.host, address.port, address.tls) == (host, port, tls)
    assert address.username == user


@pytest.mark.parametrize(
    "url", ["http://h:1883", "mqtt://", "mqtt://h:0", "mqtt://h:70000", "mqtt://h:x",
            "mqtt://h/topic", "h:1883", "mqtt://h?q=1", "mqtt://u:pw@h", "mqtts://u:@h"],
)
def test_bad_broker_urls_are_rejected(url: str) -> None:
    with pytest.raises(ValueError):
        parse_broker_url(url)


def test_topics_follow_prefix_and_vehicle() -> None:
    topics = Topics.of("fleet/gcs", "uav7")
    assert (topics.telemetry, topics.status, topics.plan, topics.command) == (
        "fleet/gcs/uav7/telemetry", "fleet/gcs/uav7/status", "fleet/gcs/uav7/plan",
        "fleet/gcs/uav7/command")
    assert Topics.of("", "uav7").status == "uav7/status"


@pytest.mark.parametrize(
    "fields",
    [{"vehicle": "a/b"}, {"vehicle": ""}, {"vehicle": "uav+"}, {"prefix": "gcs/#"},
     {"prefix": "/gcs"}, {"prefix": "a//b"}, {"telemetry_hz": 0},
     {"reconnect_min_s": 2.0, "reconnect_max_s": 1.0}, {"keepalive_s": 0}],
)
def test_mqtt_settings_reject_bad_topics_rates_and_backoff(fields: dict) -> None:
    with pytest.raises(ValidationError):
        MqttSettings(**fields)


def test_bad_mqtt_url_in_a_mission_is_a_one_line_error_without_the_password(tmp_path) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text(
        "map: {image: map.png}\nstart: [1, 1, 5]\ngoal: [5, 5, 5]\n"
        "mqtt: {url: 'mqtt://pilot:hunter2@example.org'}\n"
    )
    with pytest.raises(MissionError) as caught:
        load_mission(mission)
    message = str(caught.value)
    assert "mqtt.url" in message and "no password in the URL" in message
    assert "hunter2" not in message and "\n" not in message
