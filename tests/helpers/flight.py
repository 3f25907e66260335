"""Helpers shared by the end-to-end flight tests: a stub started on its own, an MQTT
watcher, and `fly` run as the real CLI in a subprocess."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import time
from pathlib import Path

import paho.mqtt.client as paho

from . import MISSIONS, REPO

SPEEDUP = "10"
"""Simulated time runs this much faster than wall time in the flight tests."""
PREFIX = "gcs/uav1"


class StubProcess:
    """`python -m sitl_stub` listening on TCP like ArduPilot SITL on 5760 (a free port here)."""

    def __init__(self, mission: str, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", "--mavlink", "tcpin://127.0.0.1:0",
             "--mission", str(MISSIONS / mission), "--speedup", SPEEDUP, *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        ready = self.proc.stdout.readline()
        if "ready" not in ready:
            self.close()
            raise RuntimeError(f"stub did not start: {ready!r}")
        listen = next(word for word in ready.split() if word.startswith("tcpin://"))
        self.url = listen.replace("tcpin://", "tcpout://")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


class Watcher:
    """A paho subscriber on PREFIX/#: collects every message, in order, in a thread."""

    def __init__(self, port: int, username: str | None = None,
                 password: str | None = None) -> None:
        self.messages: queue.Queue[tuple[str, dict]] = queue.Queue()
        self.seen: list[tuple[float, str, dict]] = []
        self.client = paho.Client(paho.CallbackAPIVersion.VERSION2)
        if username is not None:
            self.client.username_pw_set(username, password)
        self.client.on_message = self._on_message
        self.client.connect("127.0.0.1", port)
        self.client.subscribe(f"{PREFIX}/#", qos=1)
        self.client.loop_start()

    def _on_message(self, _client, _userdata, msg) -> None:
        try:
            payload = json.loads(msg.payload)
        except ValueError:
            payload = {"raw": msg.payload.decode(errors="replace")}
        self.seen.append((time.monotonic(), msg.topic, payload))
        self.messages.put((msg.topic, payload))

    def wait_for(self, topic: str, predicate, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                got_topic, payload = self.messages.get(timeout=0.2)
            except queue.Empty:
                continue
            if got_topic == f"{PREFIX}/{topic}" and predicate(payload):
                return payload
        raise AssertionError(f"no {topic} message matching within {timeout_s} s")

    def send(self, command: dict) -> None:
        self.client.publish(f"{PREFIX}/command", json.dumps(command), qos=1).wait_for_publish(5)

    def on(self, topic: str) -> list[dict]:
        return [p for _t, tp, p in self.seen if tp == f"{PREFIX}/{topic}"]

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


def start_fly(tmp_path: Path, broker_url: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs_planner", "fly", "--mission", str(MISSIONS / "env3.yaml"),
         "--speedup", "10", "--mqtt", broker_url, "--report", str(tmp_path / "report"), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)


def finish(proc: subprocess.Popen[str], timeout_s: float = 180.0) -> tuple[int, str]:
    out, _ = proc.communicate(timeout=timeout_s)
    return proc.returncode, out
