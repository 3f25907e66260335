"""`fly --mqtt` against a real Mosquitto: telemetry, status and plan are published; abort,
goto and a broker that dies mid-flight behave as issue 5 says. The agent runs as the real
CLI in a subprocess, flying the built-in SITL stub."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import paho.mqtt.client as paho
import pytest
from conftest import MISSIONS, REPO
from mqtt_broker import Mosquitto

from gcs_planner.mission import load_mission
from gcs_planner.world import load_world, require_free

PREFIX = "gcs/uav1"


class Watcher:
    """A paho subscriber on PREFIX/#: collects every message, in order, in a thread."""

    def __init__(self, port: int) -> None:
        self.messages: queue.Queue[tuple[str, dict]] = queue.Queue()
        self.seen: list[tuple[float, str, dict]] = []
        self.client = paho.Client(paho.CallbackAPIVersion.VERSION2)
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


def test_subscriber_sees_telemetry_status_and_plan(tmp_path: Path, broker: Mosquitto) -> None:
    watcher = Watcher(broker.port)
    try:
        code, out = finish(start_fly(tmp_path, broker.url))
        assert code == 0, out[-2000:]
        telemetry = watcher.on("telemetry")
        # ~5 Hz of wall time over a flight of several seconds.
        assert len(telemetry) >= 10
        sample = telemetry[-1]
        assert set(sample) >= {"local", "global", "velocity", "yaw_deg", "battery", "mode", "armed"}
        phases = [p["phase"] for p in watcher.on("status")]
        for phase in ("plan", "connect", "takeoff", "fly", "land", "done"):
            assert phase in phases, phases
        plans = watcher.on("plan")
        assert plans and len(plans[-1]["waypoints"]) > 10
    finally:
        watcher.close()
    # Retained: a subscriber arriving after the flight still gets the plan and final status.
    late = Watcher(broker.port)
    try:
        late.wait_for("plan", lambda p: "waypoints" in p, 5)
        time.sleep(0.5)  # the retained status comes with the plan; give it time to land
        assert late.on("plan")[-1]["chosen"]
        assert late.on("status")[-1]["phase"] in ("done", "offline")
    finally:
        late.close()


def test_abort_returns_and_lands(tmp_path: Path, broker: Mosquitto) -> None:
    watcher = Watcher(broker.port)
    try:
        proc = start_fly(tmp_path, broker.url)
        watcher.wait_for("status", lambda p: p["phase"] == "fly" and p["progress"] > 0.2, 120)
        watcher.send({"command": "abort"})
        code, out = finish(proc)
    finally:
        watcher.close()
    assert code == 5, out[-2000:]
    assert "abort" in out
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert not report["reached_goal"] and report["collisions"] == 0
    flown = np.loadtxt(tmp_path / "report" / "flight.csv", delimiter=",", skiprows=1,
                       usecols=(1, 2, 3))
    # It came back (return to launch: the start, in the south-east) and landed there.
    assert np.linalg.norm(flown[-1, :2] - [550.0, 10.0]) < 3.0
    assert flown[-1, 2] < 1.0


def test_goto_replans_to_the_new_goal(tmp_path: Path, broker: Mosquitto) -> None:
    new_goal = (300.0, 60.0, 30.0)
    world = load_world(load_mission(MISSIONS / "env3.yaml"))
    require_free(world, "test goal", new_goal)
    watcher = Watcher(broker.port)
    try:
        proc = start_fly(tmp_path, broker.url)
        watcher.wait_for("status", lambda p: p["phase"] == "fly" and p["progress"] > 0.1, 120)
        watcher.send({"command": "goto", "goal": list(new_goal)})
        code, out = finish(proc)
        plans = watcher.on("plan")
    finally:
        watcher.close()
    assert code == 0, out[-2000:]
    assert "replanning" in out
    assert len(plans) >= 2 and np.allclose(plans[-1]["waypoints"][-1], new_goal, atol=0.01)
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["reached_goal"] and report["collisions"] == 0


def test_broker_killed_mid_flight_does_not_stop_it(tmp_path: Path, broker: Mosquitto) -> None:
    watcher = Watcher(broker.port)
    try:
        proc = start_fly(tmp_path, broker.url)
        watcher.wait_for("status", lambda p: p["phase"] == "fly", 120)
        broker.kill()
        code, out = finish(proc)
    finally:
        watcher.close()
    assert code == 0, out[-2000:]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["reached_goal"] and report["collisions"] == 0
    assert report["max_cross_track_m"] <= 1.0
