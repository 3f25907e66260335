"""The MAVSDK backend of `fly` (`--backend mavsdk`): the verified plan flown through MAVSDK v4's
MissionRaw, Offboard, Action and Telemetry plugins instead of our pymavlink link.

End to end as a user runs it: `python -m gcs_planner fly ... --backend mavsdk` in a fresh
interpreter, against the built-in SITL stub (a separate process talking MAVLink over loopback
UDP), or a stub started separately on TCP (as ArduPilot SITL listens on 5760). Both flavors,
both modes. The backend tops MAVSDK's wall-clock heartbeat up to 1 Hz of simulated time, so the
stub runs at the same speedup as the pymavlink fly tests.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import MISSIONS, run_cli
from helpers.flight import SPEEDUP as STUB_SPEEDUP
from helpers.flight import StubProcess, Watcher, finish, start_fly
from helpers.mqtt_broker import Mosquitto
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.core.controller import VelocityCommand
from gcs_planner.flight.mavsdk_backend import (
    body_setpoint,
    from_raw_item,
    ned_setpoint,
    position_fields,
    to_raw_item,
)
from gcs_planner.flight.vehicles import free_udp_port
from gcs_planner.link.connection import ARDUPILOT
from gcs_planner.link.mission import MissionItem, mission_differences

SPEEDUP = "10"
FLAVOR = {"env1": "px4", "env2": "ardupilot", "env3": "px4", "env4": "ardupilot"}


def fly(tmp_path: Path, mission: Path, *extra: str, speedup: str = SPEEDUP,
        timeout_s: float = 150.0):
    report = tmp_path / "report"
    result = run_cli("fly", "--mission", str(mission), "--backend", "mavsdk", "--speedup",
                     speedup, "--report", str(report), *extra, timeout_s=timeout_s)
    # The console wraps long lines: compare words, not layout.
    return result, report, " ".join((result.stdout + result.stderr).split())


@pytest.mark.e2e
@pytest.mark.parametrize("env, mode", [("env3", "offboard"), ("env3", "mission"),
                                       ("env2", "mission"), ("env4", "offboard")])
def test_mavsdk_flies_the_plan_on_the_builtin_sitl(tmp_path: Path, env: str, mode: str) -> None:
    result, report, text = fly(tmp_path, MISSIONS / f"{env}.yaml", "--mode", mode)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"connected (MAVSDK): {FLAVOR[env]} autopilot" in text
    assert f"{mode} flight on {FLAVOR[env]}: goal reached" in text
    r = json.loads((report / "report.json").read_text())
    assert r["reached_goal"] and r["collisions"] == 0, r
    assert r["energy_wh"] > 0
    rows = list(csv.DictReader((report / "flight.csv").open()))
    modes = {row["mode"] for row in rows}
    t = [float(row["t_s"]) for row in rows]
    assert all(b > a for a, b in zip(t[:-1], t[1:], strict=True)), "vehicle time must increase"
    # Samples are stamped with vehicle time: the recorded span matches the flown traverse.
    assert t[-1] - t[0] >= r["traverse_time_s"]
    if mode == "offboard":
        # MAVSDK reports ArduPilot's GUIDED as OFFBOARD too.
        assert "OFFBOARD" in modes, modes
        assert r["goal_error_m"] <= 1.0
        assert r["max_cross_track_m"] <= 1.0, r
        assert r["traverse_time_s"] <= 1.15 * r["planned_duration_s"], r
    else:
        assert "MISSION" in modes, modes
        assert "mission uploaded and verified" in text


@pytest.mark.e2e
def test_mavsdk_over_tcp_refuses_a_vehicle_far_from_the_start(tmp_path: Path) -> None:
    """A stub started on its own (TCP server) boots 100 m east of the start: no flight."""
    stub = StubProcess("env3.yaml", "--spawn", "450,10")
    try:
        result, report, text = fly(tmp_path, MISSIONS / "env3.yaml", "--connect", stub.url,
                                   speedup=STUB_SPEEDUP, timeout_s=90)
    finally:
        stub.close()
    assert result.returncode == 5, text[-2000:]
    assert "connected (MAVSDK): px4 autopilot" in text
    last = result.stderr.strip().splitlines()[-1]
    assert "100.0 m from the mission's start" in last, last
    assert "Traceback" not in result.stderr
    assert not (report / "report.json").exists()


@pytest.mark.e2e
def test_mavsdk_mission_survives_loss_duplication_and_reordering(tmp_path: Path) -> None:
    """10 % loss, 5 % duplication and 5 % reordering each way, over UDP (as PX4 SITL sends to
    the ground station): the upload, read back, start and flight still work."""
    port = free_udp_port()
    stub = StubProcess("env3.yaml", "--mavlink", f"udpout://127.0.0.1:{port}", "--loss", "0.1",
                       "--duplicate", "0.05", "--reorder", "0.05", "--seed", "2")
    try:
        result, report, text = fly(tmp_path, MISSIONS / "env3.yaml", "--mode", "mission",
                                   "--connect", f"udpin://127.0.0.1:{port}",
                                   speedup=STUB_SPEEDUP)
    finally:
        stub.close()
    assert result.returncode == 0, text[-2000:]
    assert "mission uploaded and verified" in text
    r = json.loads((report / "report.json").read_text())
    assert r["reached_goal"] and r["collisions"] == 0, r
    # Duplicated and reordered positions are not recorded twice or backwards.
    t = [float(row["t_s"]) for row in csv.DictReader((report / "flight.csv").open())]
    assert all(b > a for a, b in zip(t[:-1], t[1:], strict=True))
    assert r["flown_length_m"] <= 1.02 * r["planned_length_m"], r


@pytest.mark.e2e
def test_mavsdk_flight_is_mirrored_on_mqtt(tmp_path: Path) -> None:
    broker = Mosquitto(tmp_path)
    broker.start()
    watcher = Watcher(broker.port)
    try:
        code, out = finish(start_fly(tmp_path, broker.url, "--backend", "mavsdk"))
        assert code == 0, out[-2000:]
        assert "connected (MAVSDK)" in out
        telemetry = watcher.on("telemetry")
        assert len(telemetry) >= 10
        assert set(telemetry[-1]) >= {"local", "global", "velocity", "yaw_deg", "battery",
                                      "mode", "armed"}
        assert "OFFBOARD" in {sample["mode"] for sample in telemetry}
        phases = [p["phase"] for p in watcher.on("status")]
        for phase in ("connect", "preflight", "takeoff", "fly", "land", "done"):
            assert phase in phases, phases
        assert watcher.on("plan")
    finally:
        watcher.close()
        broker.kill()


@pytest.mark.e2e
def test_mavsdk_obeys_mqtt_abort_and_pause_like_the_pymavlink_backend(tmp_path: Path) -> None:
    """The sequencer's commands reach the vehicle through MAVSDK too: pause holds in mission
    mode, resume continues, abort returns to launch and lands there."""
    broker = Mosquitto(tmp_path)
    broker.start()
    watcher = Watcher(broker.port)
    try:
        proc = start_fly(tmp_path, broker.url, "--backend", "mavsdk", "--mode", "mission")
        watcher.wait_for("status", lambda p: p["phase"] == "fly" and p["progress"] > 0.2, 120)
        watcher.send({"command": "pause"})
        held = watcher.wait_for("telemetry", lambda p: p["mode"] == "HOLD", 30)
        watcher.send({"command": "resume"})
        watcher.wait_for("telemetry", lambda p: p["mode"] == "MISSION", 30)
        watcher.send({"command": "abort"})
        code, out = finish(proc)
    finally:
        watcher.close()
        broker.kill()
    assert code == 5, out[-2000:]
    assert "connected (MAVSDK)" in out and "abort" in out and held
    flown = np.loadtxt(tmp_path / "report" / "flight.csv", delimiter=",", skiprows=1,
                       usecols=(1, 2, 3))
    assert np.linalg.norm(flown[-1, :2] - [550.0, 10.0]) < 3.0 and flown[-1, 2] < 1.0


@pytest.mark.e2e
def test_mavsdk_plans_from_where_the_vehicle_is(tmp_path: Path) -> None:
    data = yaml.safe_load((MISSIONS / "env3.yaml").read_text())
    data["map"]["image"] = str(MISSIONS / data["map"]["image"])
    data["start"] = "vehicle"
    mission = tmp_path / "from_vehicle.yaml"
    mission.write_text(yaml.safe_dump(data))
    result, report, text = fly(tmp_path, mission, timeout_s=150)
    assert result.returncode == 0, text[-2000:]
    rows = list(csv.DictReader((report / "flight.csv").open()))
    # The stub boots at the map origin (no start to spawn under): the path starts there.
    assert np.hypot(float(rows[0]["x"]), float(rows[0]["y"])) < 2.0


@pytest.mark.e2e
def test_mavsdk_without_an_autopilot_is_a_one_line_link_error(tmp_path: Path) -> None:
    data = yaml.safe_load((MISSIONS / "env3.yaml").read_text())
    data["map"]["image"] = str(MISSIONS / data["map"]["image"])
    data["link"]["connect_timeout_s"] = 2.0
    mission = tmp_path / "env3_quick.yaml"
    mission.write_text(yaml.safe_dump(data))
    start = time.monotonic()
    result, _, _ = fly(tmp_path, mission, "--connect", "udpout://127.0.0.1:9", timeout_s=60)
    assert result.returncode == 4, result.stderr[-2000:]
    last = result.stderr.strip().splitlines()[-1]
    assert last == "gcs-planner fly: error: no autopilot on udpout://127.0.0.1:9 within 2 s", last
    assert "Traceback" not in result.stderr
    assert time.monotonic() - start < 30


# --- the pure conversions at MAVSDK's edge -------------------------------------------------------

def test_mission_items_survive_the_round_trip_through_mavsdk_items() -> None:
    items = [MissionItem.at(0, mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0,
                            frame=mavlink.MAV_FRAME_GLOBAL),
             MissionItem.at(1, mavlink.MAV_CMD_NAV_TAKEOFF, -0.3142, -78.4437, 5.0,
                            params=(0, 0, 0, math.nan)),
             MissionItem(2, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                         param1=1.0, param2=7.5, param3=-1.0),
             MissionItem.at(3, mavlink.MAV_CMD_NAV_WAYPOINT, -0.3140123, -78.4431234, 37.25,
                            params=(0, 1.0, 0, math.nan))]
    raw = [to_raw_item(item) for item in items]
    assert [r.current for r in raw] == [1, 0, 0, 0]  # MAVSDK wants exactly one current item
    assert isinstance(raw[0], RawItem)
    back = [from_raw_item(r) for r in raw]
    assert mission_differences(items, back, ARDUPILOT) == []
    for sent, got in zip(items, back, strict=True):
        assert (got.seq, got.frame, got.command, got.x, got.y, got.z, got.mission_type) == \
            (sent.seq, sent.frame, sent.command, sent.x, sent.y, sent.z, sent.mission_type)
    moved = [from_raw_item(r) for r in raw]
    moved[3] = MissionItem(**{**moved[3].__dict__, "z": 38.25})
    assert mission_differences(items, moved, ARDUPILOT)  # a changed altitude is caught


def test_setpoints_use_mavsdk_frames_and_units() -> None:
    # Map frame: flying north-east, climbing, turning counter-clockwise at 0.5 rad/s,
    # heading north (map yaw pi/2).
    cmd = VelocityCommand(east_m_s=1.0, north_m_s=2.0, up_m_s=0.5, forward_m_s=3.0,
                          left_m_s=0.25, yaw_rate_rad_s=0.5, yaw_ref_rad=math.pi / 2,
                          s_ref_m=0.0, cross_track_m=0.0, done=False)
    body = body_setpoint(cmd)
    assert (body.forward_m_s, body.right_m_s, body.down_m_s) == (3.0, -0.25, -0.5)
    assert body.yawspeed_deg_s == pytest.approx(-math.degrees(0.5))  # clockwise positive, deg/s
    ned = ned_setpoint(cmd)
    assert (ned.north_m_s, ned.east_m_s, ned.down_m_s) == (2.0, 1.0, -0.5)
    assert ned.yaw_deg == pytest.approx(0.0, abs=1e-9)  # map north is NED yaw 0
    east = ned_setpoint(VelocityCommand(0, 0, 0, 0, 0, 0, 0.0, 0, 0, False))
    assert east.yaw_deg == pytest.approx(90.0)


def test_positions_come_with_the_vehicle_clock_and_bad_ones_are_dropped() -> None:
    good = json.dumps({"message_id": 33, "time_boot_ms": 81250, "lat": -3142000,
                       "lon": -784437000, "alt": 2512500, "relative_alt": 12500,
                       "vx": 150, "vy": -20, "vz": -50, "hdg": 9000})
    t, lat, lon, alt_rel, alt_amsl, v = position_fields(good)
    assert (t, lat, lon, alt_rel, alt_amsl) == (81.25, -0.3142, -78.4437, 12.5, 2512.5)
    assert v == (-0.2, 1.5, 0.5)  # map ENU from NED cm/s: east = vy, north = vx, up = -vz
    estimator_not_ready = json.loads(good) | {"lat": 0, "lon": 0}
    for bad in ("", "{", "[]", json.dumps({"lat": 1}), json.dumps(estimator_not_ready),
                good.replace("81250", '"soon"')):
        assert position_fields(bad) is None, bad
