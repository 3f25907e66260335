"""`fly --mqtt` against a real Mosquitto: telemetry, status and plan are published; abort,
goto and a broker that dies mid-flight behave as issue 5 says. The agent runs as the real
CLI in a subprocess, flying the built-in SITL stub."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS
from helpers.flight import PREFIX, Watcher, finish, start_fly
from helpers.mqtt_broker import Mosquitto

from gcs_planner.mission import load_mission
from gcs_planner.plan.world import load_world, require_free

pytestmark = pytest.mark.e2e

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
    assert "goto: replanned to 300, 60, 30 in motion" in out, out[-2000:]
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


def test_a_scripted_abort_waits_for_this_run_and_is_acknowledged(tmp_path: Path,
                                                                 broker: Mosquitto) -> None:
    """Issue 19's lost abort: a script that fired "the moment the status said progress 0.6" read
    an earlier run's retained status (progress 1.0) and published before this run's agent had
    subscribed, to nobody. The status now says which run and phase it is; the documented
    condition (phase fly) waits for this run, and the abort is acknowledged."""
    earlier = {"phase": "done", "progress": 1.0, "error": None, "time": 1.0, "run": "earlier"}
    seed = Watcher(broker.port)
    seed.client.publish(f"{PREFIX}/status", json.dumps(earlier), qos=1,
                        retain=True).wait_for_publish(5)
    seed.close()
    watcher = Watcher(broker.port)
    try:
        assert watcher.wait_for("status", lambda p: True, 5) == earlier  # what a script sees first
        proc = start_fly(tmp_path, broker.url)
        flying = watcher.wait_for(
            "status", lambda p: p["phase"] == "fly" and p["progress"] >= 0.6, 120)
        watcher.send({"command": "abort"})
        acked = watcher.wait_for("status", lambda p: (p.get("ack") or {}).get("command")
                                 == "abort", 30)
        code, out = finish(proc)
    finally:
        watcher.close()
    assert flying["run"] != "earlier"
    assert acked["run"] == flying["run"] and acked["ack"]["accepted"], acked
    assert "return" in acked["ack"]["detail"]
    assert code == 5 and "command: Abort()" in out, out[-2000:]
    first = [p for p in watcher.on("status") if p.get("run") == flying["run"]][0]
    assert first["phase"] in ("starting", "plan") and first["error"] is None
