"""MQTT as a site deploys it: a Mosquitto with a password file, an ACL keeping the agent under its
prefix and a TLS listener requiring client certificates (made here with openssl). The bridge
and the live view's feed log in with a password from a private file or the environment; bad
files are one line before anything flies; a refused login never stops a flight."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import re
import subprocess
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from helpers import MISSIONS, run_cli
from helpers.mqtt_broker import (
    MOSQUITTO,
    MOSQUITTO_PASSWD,
    OPENSSL,
    Certificates,
    Mosquitto,
    make_certificates,
)

from gcs_planner.errors import LinkError, MissionError
from gcs_planner.mission.model import MQTT_PASSWORD_ENV, MqttSettings, parse_broker_url
from gcs_planner.mqtt import Abort, MqttBridge, Topics
from gcs_planner.mqtt.login import BrokerLogin, broker_login, settings_login
from gcs_planner.web import LiveState
from gcs_planner.web.mqtt_feed import MqttFeed

pytestmark = pytest.mark.skipif(
    not (MOSQUITTO.exists() and MOSQUITTO_PASSWD.exists() and OPENSSL),
    reason="needs mosquitto, mosquitto_passwd and openssl")

AGENT, AGENT_PASSWORD = "agent", "agent-s3cret"
OPERATOR, OPERATOR_PASSWORD = "operator", "op-s3cret"
VEHICLE = "uav1"
TOPICS = Topics.of("gcs", VEHICLE)
ACL = f"""\
# the agent: its own topics only (it publishes telemetry/status/plan, reads its commands)
user {AGENT}
topic readwrite gcs/{VEHICLE}/#

# the operator and the live view: everything under gcs/
user {OPERATOR}
topic readwrite gcs/#
"""


def secret_file(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    path.chmod(mode)
    return path


@pytest.fixture(scope="module")
def certificates(tmp_path_factory: pytest.TempPathFactory) -> Certificates:
    return make_certificates(tmp_path_factory.mktemp("certs"))


@pytest.fixture
def site_broker(tmp_path: Path, certificates: Certificates):
    server = Mosquitto(tmp_path, users={AGENT: AGENT_PASSWORD, OPERATOR: OPERATOR_PASSWORD},
                       acl=ACL, certificates=certificates)
    server.start()
    yield server
    server.kill()


def settings(url: str, **fields: Any) -> MqttSettings:
    return MqttSettings(url=url, vehicle=VEHICLE, reconnect_min_s=0.1, reconnect_max_s=0.4,
                        **fields)


def run(scenario: Any, timeout_s: float = 20.0) -> Any:
    return asyncio.run(asyncio.wait_for(scenario, timeout_s))


def operator(broker: Mosquitto) -> aiomqtt.Client:
    return aiomqtt.Client("127.0.0.1", broker.port, username=OPERATOR, password=OPERATOR_PASSWORD)


async def next_json(client: aiomqtt.Client, predicate=lambda topic, data: True) -> tuple[str, Any]:
    async for message in client.messages:
        data = json.loads(message.payload)
        if predicate(str(message.topic), data):
            return str(message.topic), data
    raise AssertionError("subscription ended")


# --- bad files: one line, exit 2, before anything connects -------------------------------------


def test_bad_password_and_tls_files_are_one_line_mission_errors(
        tmp_path: Path, certificates: Certificates) -> None:
    user = parse_broker_url("mqtts://agent@127.0.0.1:8883")
    encrypted_key = tmp_path / "encrypted.key"
    subprocess.run([OPENSSL, "genpkey", "-algorithm", "EC", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-aes256", "-pass", "pass:x", "-out",
                    str(encrypted_key)], check=True, capture_output=True)
    encrypted_key.chmod(0o600)
    other_key = tmp_path / "other.key"
    subprocess.run([OPENSSL, "genpkey", "-algorithm", "EC", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-out", str(other_key)], check=True,
                   capture_output=True)
    other_key.chmod(0o600)
    not_pem = secret_file(tmp_path / "not.pem", "-----BEGIN CERTIFICATE-----\nnope\n")
    cases: list[tuple[dict, str]] = [
        ({"password_file": tmp_path / "missing"}, "cannot read it (No such file"),
        ({"password_file": secret_file(tmp_path / "shared", "pw\n", 0o644)},
         "readable by others (mode 0644)"),
        ({"password_file": secret_file(tmp_path / "empty", "")}, "one line"),
        ({"password_file": secret_file(tmp_path / "two", "a\nb\n")}, "one line"),
        ({"password_file": secret_file(tmp_path / "long", "x" * 5000)}, "longer than 4096"),
        ({"password_file": tmp_path}, "not a regular file"),
        ({"password_file": Path("/dev/zero")}, "not a regular file"),
        ({"ca_file": tmp_path / "missing.crt"}, "MQTT CA file"),
        ({"ca_file": not_pem}, "no PEM certificate"),
        ({"ca_file": certificates.ca, "cert_file": not_pem, "key_file": certificates.client_key},
         "not a PEM certificate and its matching key"),
        ({"cert_file": certificates.client_cert, "key_file": other_key},
         "not a PEM certificate and its matching key"),
        ({"cert_file": certificates.client_cert, "key_file": encrypted_key}, "encrypted"),
        ({"cert_file": certificates.client_cert,
          "key_file": secret_file(tmp_path / "open.key", certificates.client_key.read_text(),
                                  0o640)}, "readable by others"),
    ]
    for files, reason in cases:
        with pytest.raises(MissionError, match=re.escape(reason)) as caught:
            broker_login(user, **files)
        assert "\n" not in str(caught.value), files
    with pytest.raises(MissionError, match="names no user"):
        broker_login(parse_broker_url("mqtt://127.0.0.1"),
                     password_file=secret_file(tmp_path / "pw", "x\n"))
    with pytest.raises(MissionError, match="need an mqtts:// broker URL"):
        broker_login(parse_broker_url("mqtt://127.0.0.1"), ca_file=certificates.ca)
    # Right files: the password's newline is not part of it; the environment is the fallback.
    good = broker_login(user, password_file=secret_file(tmp_path / "good", "pw d\n"),
                        ca_file=certificates.ca, cert_file=certificates.client_cert,
                        key_file=certificates.client_key, environ={MQTT_PASSWORD_ENV: "env"})
    assert good.password == "pw d" and good.tls is not None
    assert broker_login(user, environ={MQTT_PASSWORD_ENV: "env"}).password == "env"
    assert broker_login(parse_broker_url("mqtt://h"), environ={MQTT_PASSWORD_ENV: "e"}).password \
        is None  # no user, no password sent


def test_fly_and_web_refuse_bad_login_files_in_one_line_exit_2(tmp_path: Path) -> None:
    shared = secret_file(tmp_path / "pw", "hunter2\n", 0o644)
    fly = run_cli("fly", "--mission", str(MISSIONS / "env3.yaml"), "--mqtt",
                  "mqtt://agent@127.0.0.1:1", "--mqtt-password-file", str(shared), timeout_s=60)
    web = run_cli("web", "--mqtt", "mqtts://127.0.0.1:1", "--mqtt-ca", str(tmp_path / "no.crt"),
                  "--listen", "127.0.0.1:0", timeout_s=60)
    in_url = run_cli("web", "--mqtt", "mqtt://agent:hunter2@127.0.0.1:1", timeout_s=60)
    for result, says in ((fly, "readable by others"), (web, "MQTT CA file"),
                         (in_url, "no password in the URL")):
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and says in result.stderr, result.stderr
        assert "Traceback" not in result.stderr and "hunter2" not in result.stderr
    assert "plan:" not in fly.stdout  # refused before planning


def test_a_mission_names_its_login_files_relative_to_itself(tmp_path: Path) -> None:
    from gcs_planner.mission import load_mission

    (tmp_path / "site").mkdir()
    secret_file(tmp_path / "site" / "mqtt.pw", "pw\n")
    mission = tmp_path / "m.yaml"
    mission.write_text("map: {image: map.png}\nstart: [1, 1, 5]\ngoal: [5, 5, 5]\n"
                       "mqtt: {url: 'mqtt://agent@127.0.0.1', password_file: site/mqtt.pw}\n")
    loaded = load_mission(mission).mqtt
    assert loaded is not None and loaded.password_file == tmp_path / "site" / "mqtt.pw"
    assert settings_login(loaded).password == "pw"
    with pytest.raises(ValueError, match="needs TLS"):
        MqttSettings(url="mqtt://h", ca_file=Path("ca.crt"))
    with pytest.raises(ValueError, match="key_file needs cert_file"):
        MqttSettings(url="mqtts://h", key_file=Path("k.key"))


# --- a site's broker -----------------------------------------------------------------------------


def test_right_credentials_publish_and_take_commands_wrong_ones_are_reported(
        site_broker: Mosquitto, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    password = secret_file(tmp_path / "agent.pw", AGENT_PASSWORD + "\n")
    wrong = secret_file(tmp_path / "wrong.pw", "guess\n")
    url = f"mqtt://{AGENT}@127.0.0.1:{site_broker.port}"

    async def scenario() -> tuple[dict, Any, str | None, bool, int]:
        async with operator(site_broker) as op:
            await op.subscribe(TOPICS.status, qos=1)
            async with MqttBridge(settings(url, password_file=password)) as bridge:
                await asyncio.wait_for(bridge.wait_connected(), 5)
                bridge.publish_status("fly", 0.25)
                _, status = await next_json(op, lambda _t, d: d["phase"] == "fly")
                await op.publish(TOPICS.command, b'{"command": "abort"}', qos=1)
                command = await asyncio.wait_for(bridge.commands.get(), 5)
            with caplog.at_level(logging.WARNING, logger="gcs_planner.mqtt.bridge"):
                async with MqttBridge(settings(url, password_file=wrong)) as refused:
                    await asyncio.sleep(1.0)  # several attempts at 0.1 .. 0.4 s
                    refused.publish_status("fly", 0.5)  # the caller is never held up
                    return (status, command, refused.last_connection_error, refused.connected,
                            refused.connection_count)

    status, command, error, connected, connections = run(scenario())
    assert status["progress"] == 0.25 and command == Abort()
    assert not connected and connections == 0
    assert error and error.startswith("login refused") and "user name and password" in error
    warnings = [r.getMessage() for r in caplog.records if "login refused" in r.getMessage()]
    assert len(warnings) == 1, warnings  # said once, retries quiet
    assert "the flight goes on" in warnings[0] and "guess" not in warnings[0]


def test_tls_with_a_client_certificate_and_the_password_from_the_environment(
        site_broker: Mosquitto, certificates: Certificates,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(MQTT_PASSWORD_ENV, AGENT_PASSWORD)
    url = f"mqtts://{AGENT}@127.0.0.1:{site_broker.tls_port}"
    with_cert = settings(url, ca_file=certificates.ca, cert_file=certificates.client_cert,
                         key_file=certificates.client_key)
    # keepalive 1 s: also the CONNACK timeout; under TLS 1.3 a missing client certificate is
    # refused after the handshake, so the client may only notice by that timeout.
    without_cert = settings(url, ca_file=certificates.ca, keepalive_s=1)
    untrusted = settings(url, keepalive_s=1)  # the system's CAs do not know the test CA

    async def scenario() -> tuple[dict, str | None, str | None]:
        async with operator(site_broker) as op:
            await op.subscribe(TOPICS.plan, qos=1)
            async with MqttBridge(with_cert) as bridge:
                await asyncio.wait_for(bridge.wait_connected(), 5)
                bridge.publish_plan({"waypoints": [[0, 0, 5], [1, 2, 3]]})
                _, plan = await next_json(op)
        errors = []
        for refused_settings in (without_cert, untrusted):
            async with MqttBridge(refused_settings) as refused:
                while refused.last_connection_error is None:
                    await asyncio.sleep(0.05)
                assert not refused.connected
                errors.append(refused.last_connection_error)
        return plan, *errors

    plan, without_cert_error, untrusted_error = run(scenario())
    assert plan["waypoints"] == [[0, 0, 5], [1, 2, 3]]
    assert without_cert_error, without_cert_error  # the broker requires a client certificate
    assert untrusted_error and "CERTIFICATE_VERIFY_FAILED" in untrusted_error


def published_topics(broker: Mosquitto, client_id: str) -> tuple[list[str], list[str]]:
    """The topics the broker received from `client_id`, and those it denied (from its log)."""
    received, denied = [], []
    pattern = re.compile(rf"(Received|Denied) PUBLISH from {re.escape(client_id)} \(.*?'(.*?)'")
    for line in broker.log_lines():
        if found := pattern.search(line):
            (received if found[1] == "Received" else denied).append(found[2])
    return received, denied


def test_the_acl_denies_the_agent_outside_its_prefix_and_the_bridge_never_tries(
        site_broker: Mosquitto, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(MQTT_PASSWORD_ENV, AGENT_PASSWORD)
    url = f"mqtt://{AGENT}@127.0.0.1:{site_broker.port}"

    async def scenario() -> tuple[list[str], str]:
        seen: list[str] = []
        async with operator(site_broker) as op:
            await op.subscribe("#", qos=1)

            async def collect() -> None:
                async for message in op.messages:
                    seen.append(str(message.topic))

            collector = asyncio.create_task(collect())
            # The agent's credentials in another client: the broker drops what is outside.
            async with aiomqtt.Client("127.0.0.1", site_broker.port, username=AGENT,
                                      password=AGENT_PASSWORD, identifier="intruder") as rogue:
                for topic in ("gcs/uav2/command", "other/site", f"gcs/{VEHICLE}/status"):
                    await rogue.publish(topic, b'{"phase": "rogue"}', qos=1)
            # The bridge through a whole session: status, plan, telemetry, a bad command, close.
            bridge = MqttBridge(settings(url))
            async with bridge:
                await asyncio.wait_for(bridge.wait_connected(), 5)
                bridge.publish_status("fly", 0.5)
                bridge.publish_plan({"waypoints": [[0, 0, 1]]})
                bridge.publish_telemetry({"local": {"x_m": 1.0}})
                await op.publish(TOPICS.command, b'{"command": "dance"}', qos=1)
                while "dance" not in (bridge.status["ack"] or {}).get("detail", ""):
                    await asyncio.sleep(0.05)
            await asyncio.sleep(0.3)
            collector.cancel()
        return seen, bridge._client_id

    seen, client_id = run(scenario())
    received, denied = published_topics(site_broker, "intruder")
    assert sorted(denied) == ["gcs/uav2/command", "other/site"] and received == [TOPICS.status]
    assert "other/site" not in seen and "gcs/uav2/command" not in seen
    received, denied = published_topics(site_broker, client_id)
    assert denied == []
    assert set(received) == {TOPICS.status, TOPICS.plan, TOPICS.telemetry}, received


def test_the_live_view_feed_logs_in_and_a_refused_login_is_exit_4(
        site_broker: Mosquitto, certificates: Certificates, tmp_path: Path) -> None:
    password = secret_file(tmp_path / "op.pw", OPERATOR_PASSWORD + "\n")
    tls = parse_broker_url(f"mqtts://{OPERATOR}@127.0.0.1:{site_broker.tls_port}")
    login = broker_login(tls, password_file=password, ca_file=certificates.ca,
                         cert_file=certificates.client_cert, key_file=certificates.client_key)
    refused = BrokerLogin(parse_broker_url(f"mqtt://{OPERATOR}@127.0.0.1:{site_broker.port}"),
                          "wrong")

    async def scenario() -> tuple[Any, str]:
        state = LiveState()
        async with MqttFeed(state, login, "gcs", lambda line: None), \
                MqttBridge(settings(f"mqtt://{AGENT}@127.0.0.1:{site_broker.port}"),
                           BrokerLogin(parse_broker_url(
                               f"mqtt://{AGENT}@127.0.0.1:{site_broker.port}"),
                               AGENT_PASSWORD)) as bridge:
            bridge.publish_status("fly", 0.75)
            while not state.vehicles() or state.vehicles()[0]["progress"] != 0.75:
                await asyncio.sleep(0.05)
            shown = state.vehicles()[0]
        with pytest.raises(LinkError) as caught:
            async with MqttFeed(LiveState(), refused, "gcs", lambda line: None):
                pass
        return shown, str(caught.value)

    shown, error = run(scenario())
    assert shown["id"] == VEHICLE and shown["phase"] == "fly"
    assert error.startswith(f"MQTT broker mqtt://{OPERATOR}@127.0.0.1:{site_broker.port} "
                            "login refused") and LinkError.exit_code == 4


# --- whole flights (the CLI in a subprocess, the stub at speedup 10) ---------------------------


def fuzzed_commands(count: int, seed: int = 11) -> list[bytes]:
    """Payloads the parser refuses: mutated valid commands and random bytes (fixed seed)."""
    import random

    from gcs_planner.mqtt import CommandError, parse_command

    rng = random.Random(seed)
    valid = [b'{"command": "abort"}', b'{"command": "goto", "goal": [300, 60, 30]}']
    found: list[bytes] = [b'{"command": "ABORT"}', b'{"command": "abort", "id": 1}',
                          b'{"command": "goto", "goal": [1e999, 0, 0]}',
                          b'{"command": "goto", "goal": [' + b"9" * 400 + b', 0, 30]}',
                          b'{"command": "pause", "command": "abort"}']
    while len(found) < count:
        payload = bytearray(rng.choice(valid))
        for _ in range(rng.randint(1, 4)):
            at = rng.randrange(len(payload) + 1)
            payload[at:at + rng.randint(0, 3)] = bytes(rng.randrange(256)
                                                      for _ in range(rng.randint(0, 3)))
        if rng.random() < 0.2:
            payload = bytearray(rng.randbytes(rng.randint(1, 64)))
        try:
            parse_command(bytes(payload))
        except CommandError:
            found.append(bytes(payload))
    return found


@pytest.mark.e2e
def test_wrong_credentials_are_reported_once_and_the_flight_still_flies(
        site_broker: Mosquitto, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from helpers.flight import finish, start_fly

    monkeypatch.setenv(MQTT_PASSWORD_ENV, "not-the-password")
    code, out = finish(start_fly(tmp_path, f"mqtt://{AGENT}@127.0.0.1:{site_broker.port}"))
    assert code == 0, out[-2000:]
    assert out.count("login refused") == 1, out[-3000:]
    assert "the flight goes on" in out and "not-the-password" not in out
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["reached_goal"] and report["collisions"] == 0


@pytest.mark.e2e
def _refusal(status: dict) -> str:
    """The reason a status's acknowledgement gives for a refused command ("" if none)."""
    ack = status.get("ack") or {}
    return "" if ack.get("accepted", True) else ack.get("detail", "")


@pytest.mark.e2e  # a `fly` process, its broker killed and restarted: the slow tier
def test_broker_down_at_start_fuzzed_commands_and_a_broker_killed_mid_flight(
        site_broker: Mosquitto, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The flight starts with the broker down, meets 200 malformed commands once it is up, loses
    it mid-flight and gets it back: it flies on throughout, obeys none of them, and its status
    comes back on the restarted broker (which kept no retained state)."""
    import time

    from helpers.flight import Watcher, finish, start_fly

    monkeypatch.setenv(MQTT_PASSWORD_ENV, AGENT_PASSWORD)
    site_broker.kill()  # down at start
    proc = start_fly(tmp_path, f"mqtt://{AGENT}@127.0.0.1:{site_broker.port}")
    watchers: list[Watcher] = []
    try:
        time.sleep(3.0)  # planning and connecting to the vehicle without a broker
        site_broker.start()
        watchers.append(Watcher(site_broker.port, OPERATOR, OPERATOR_PASSWORD))
        watchers[0].wait_for("status", lambda p: p.get("phase") == "fly", 120)
        payloads = fuzzed_commands(200)
        for payload in payloads:
            watchers[0].client.publish("gcs/uav1/command", payload, qos=1)
        for _ in range(10):  # a flood beyond the bridge's 64-message queue is dropped: retry
            watchers[0].send({"command": "last-of-the-fuzz"})
            with contextlib.suppress(AssertionError):
                watchers[0].wait_for("status", lambda p: "last-of-the-fuzz" in _refusal(p), 1.0)
                break
        else:
            raise AssertionError("the bridge answers no more commands")
        site_broker.kill()  # mid-flight, no DISCONNECT
        time.sleep(1.5)
        site_broker.start()
        watchers.append(Watcher(site_broker.port, OPERATOR, OPERATOR_PASSWORD))
        resumed = watchers[1].wait_for("status", lambda p: p.get("phase") in ("fly", "land"), 60)
        code, out = finish(proc)
    finally:
        for watcher in watchers:
            watcher.close()
        if proc.poll() is None:
            proc.kill()
    assert code == 0, out[-2000:]
    assert "command:" not in out  # not one of them reached the flight
    errors = {_refusal(p) for p in watchers[0].on("status") if _refusal(p)}
    assert len(errors) >= 3, errors  # answered on the status topic, in several ways
    assert resumed["progress"] > 0
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["reached_goal"] and report["collisions"] == 0
    assert report["max_cross_track_m"] <= 1.0


def test_check_refuses_the_login_and_key_files_fly_would_refuse(tmp_path: Path) -> None:
    """`check` says what `fly` would say about a mission's secret files, before planning."""
    text = (MISSIONS / "env3.yaml").read_text().replace("image: env3.png",
                                                        f"image: {MISSIONS / 'env3.png'}")
    secret_file(tmp_path / "pw", "hunter2\n", 0o644)
    secret_file(tmp_path / "key", "ab" * 32 + "\n", 0o644)
    cases = {"mqtt.yaml": (text + "\nmqtt:\n  url: mqtt://agent@127.0.0.1:1\n"
                                  "  password_file: pw\n", "readable by others"),
             "key.yaml": (text.replace("\nlink:\n", "\nlink:\n  signing_key_file: key\n"),
                          "group or others may read it")}
    for name, (content, says) in cases.items():
        (tmp_path / name).write_text(content)
        result = run_cli("check", "--mission", str(tmp_path / name), timeout_s=60)
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and says in result.stderr, result.stderr
        assert "hunter2" not in result.stderr and "ab" * 32 not in result.stderr
