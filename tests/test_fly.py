"""End to end: `gcs-planner fly` plans, starts the built-in SITL stub (a separate process that
talks MAVLink over loopback UDP) and flies; each stub flavor in each mode (env1/env3 are PX4,
env2/env4 ArduPilot). Every mission in both modes flies on virtual time in
test_flight_virtual.py; these are the same flights over real sockets, processes and clocks.

Targets (issue 5): offboard reaches the goal within 1 m with no collision, cross-track at
most 1.0 m and traverse time at most 1.15 x the plan's duration; mission mode reaches the
goal with no collision.
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS, REPO, run_cli, write_png
from helpers.flight import SPEEDUP, StubProcess

pytestmark = pytest.mark.e2e


def fly(tmp_path: Path, mission: str, *extra: str, timeout_s: float = 240.0):
    report = tmp_path / "report"
    result = run_cli("fly", "--mission", str(MISSIONS / mission), "--speedup", SPEEDUP,
                     "--report", str(report), *extra, timeout_s=timeout_s)
    return result, report


def read_report(report: Path) -> dict:
    return json.loads((report / "report.json").read_text())


@pytest.mark.parametrize("env", ["env3", "env4"])
def test_offboard_meets_tracking_targets(tmp_path: Path, env: str) -> None:
    result, report = fly(tmp_path, f"{env}.yaml", "--mode", "offboard")
    assert result.returncode == 0, result.stderr[-2000:]
    r = read_report(report)
    assert r["reached_goal"] and r["collisions"] == 0
    assert r["goal_error_m"] <= 1.0
    assert r["max_cross_track_m"] <= 1.0, r
    assert r["traverse_time_s"] <= 1.15 * r["planned_duration_s"], r
    assert r["flown_length_m"] >= 0.95 * r["planned_length_m"]
    assert r["energy_wh"] > 0
    rows = list(csv.DictReader((report / "flight.csv").open()))
    assert len(rows) > 100
    assert {"OFFBOARD", "GUIDED"} & {row["mode"] for row in rows}
    assert (report / "flight.png").stat().st_size > 10_000


@pytest.mark.parametrize("env", ["env1", "env2"])
def test_mission_mode_reaches_goal(tmp_path: Path, env: str) -> None:
    result, report = fly(tmp_path, f"{env}.yaml", "--mode", "mission")
    assert result.returncode == 0, result.stderr[-2000:]
    r = read_report(report)
    assert r["reached_goal"] and r["collisions"] == 0, r
    # The autopilot flies the straight legs between the thinned waypoints (each verified):
    # it stays close to the planned path, corners included.
    assert r["max_cross_track_m"] <= 3.0, r
    assert "mission uploaded and verified" in result.stdout + result.stderr
    modes = {row["mode"] for row in csv.DictReader((report / "flight.csv").open())}
    assert modes & {"AUTO.MISSION", "AUTO"}


@pytest.mark.parametrize("mission, mode", [("delft.yaml", "offboard"),
                                           ("helsinki.yaml", "mission")])
def test_a_real_place_flies_keeping_its_clearance_from_the_source(tmp_path: Path, mission: str,
                                                                  mode: str) -> None:
    """Delft's lidar (the built-in SITL is handed the grid) offboard, Helsinki's OSM as a
    mission: the goal reached, the flown track's clearance measured against the source itself,
    and flight.csv on Earth."""
    result, report = fly(tmp_path, mission, "--mode", mode)
    assert result.returncode == 0, result.stderr[-2000:]
    r = read_report(report)
    assert r["reached_goal"] and r["collisions"] == 0, r
    assert r["source_clearance_m"] >= 2.0 - r["max_cross_track_m"], r
    rows = list(csv.DictReader((report / "flight.csv").open()))
    lat = np.array([float(row["lat_deg"]) for row in rows])
    assert np.all(np.abs(lat - {"delft.yaml": 52.01, "helsinki.yaml": 60.17}[mission]) < 0.01)


def test_fly_over_tcp_to_a_separately_started_stub(tmp_path: Path) -> None:
    stub = StubProcess("env2.yaml")
    try:
        result, report = fly(tmp_path, "env2.yaml", "--connect", stub.url)
        assert result.returncode == 0, result.stderr[-2000:]
        assert read_report(report)["reached_goal"]
        assert "ardupilot" in result.stdout + result.stderr
    finally:
        stub.close()


def test_vehicle_far_from_start_is_refused(tmp_path: Path) -> None:
    """The stub boots 100 m east of the mission's start: the agent must not fly it."""
    stub = StubProcess("env3.yaml", "--spawn", "450,10")
    try:
        result, report = fly(tmp_path, "env3.yaml", "--connect", stub.url, timeout_s=120)
    finally:
        stub.close()
    assert result.returncode == 5, result.stderr[-2000:]
    last = result.stderr.strip().splitlines()[-1]
    assert "100.0 m from the mission's start" in last, last
    assert "Traceback" not in result.stderr
    assert not (report / "report.json").exists()


def test_link_that_never_answers_is_a_one_line_error() -> None:
    start = time.monotonic()
    result = run_cli("fly", "--mission", str(MISSIONS / "env3.yaml"), "--connect",
                     "udpout://127.0.0.1:9", timeout_s=90)
    assert result.returncode == 4, result.stderr
    lines = result.stderr.strip().splitlines()
    assert lines[-1].startswith("gcs-planner fly: error: no heartbeat"), lines
    assert "Traceback" not in result.stderr
    assert time.monotonic() - start < 60


def test_compare_candidates_flies_every_route(tmp_path: Path) -> None:
    result, report = fly(tmp_path, "env4.yaml", "--compare-candidates", timeout_s=400)
    assert result.returncode == 0, result.stderr[-2000:]
    lines = result.stdout.strip().splitlines()
    header = next(line for line in lines if line.startswith("environment"))
    assert header.split()[1:] == ["candidate", "origin", "length_m", "climb_m", "planned_s",
                                  "flown_s"]
    rows = [line.split() for line in lines if line.startswith("env4")]
    assert 2 <= len(rows) <= 3
    for row in rows:
        r = read_report(report / row[1])
        assert r["reached_goal"] and r["collisions"] == 0
        assert abs(r["traverse_time_s"] - float(row[-1])) < 0.06


def test_take_off_next_to_a_wall_is_refused(tmp_path: Path) -> None:
    """A start 1.5 m from a 20 m wall: the vertical climb would pass within the 2 m
    clearance, so nothing is flown (the start itself, above the wall, is free)."""
    image = np.full((60, 80), 255, dtype=np.uint8)
    image[:, 40:43] = 255 - int(255 * 20 / 60)  # a 20 m wall, columns 40-42 (x 40..42 m)
    write_png(tmp_path / "wall.png", image)
    mission = tmp_path / "wall.yaml"
    mission.write_text("map: {image: wall.png}\nstart: [38.5, 30, 25]\ngoal: [70, 30, 5]\n")
    result = run_cli("fly", "--mission", str(mission), "--speedup", SPEEDUP, timeout_s=120)
    assert result.returncode == 5, result.stderr[-2000:]
    last = result.stderr.strip().splitlines()[-1]
    assert "take-off climb at the start" in last and "clearance" in last, last


def test_vehicle_vanishing_mid_flight_is_a_link_error_with_a_report(tmp_path: Path) -> None:
    """The autopilot process dies while the path is being followed: `fly` ends with exit 4
    and one line naming the lost link, and still writes the report of what was flown."""
    stub = StubProcess("env3.yaml")
    report = tmp_path / "report"
    fly_proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_planner", "fly", "--mission", str(MISSIONS / "env3.yaml"),
         "--speedup", SPEEDUP, "--connect", stub.url, "--report", str(report)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    try:
        for line in fly_proc.stdout:
            if "following the path" in line:
                break
        time.sleep(1.0)  # let it fly a little (10 s of simulated time)
        stub.proc.kill()
        out, _ = fly_proc.communicate(timeout=60)
    finally:
        stub.close()
        if fly_proc.poll() is None:
            fly_proc.kill()
    assert fly_proc.returncode == 4, out[-2000:]
    last = out.strip().splitlines()[-1]
    assert "lost" in last and "Traceback" not in out, last
    r = read_report(report)
    assert not r["reached_goal"] and r["samples"] > 10


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_signal_mid_flight_lands_reports_and_stops_the_builtin_sitl(
        tmp_path: Path, sig: signal.Signals, code: int) -> None:
    """A service manager stopping the ground station (SIGTERM), or its terminal going away
    (SIGHUP): the vehicle stops on the verified path and lands on a verified spot, the report
    is written, the built-in SITL is stopped with us (no orphan), exit 128 + the signal."""
    report = tmp_path / "report"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_planner", "fly", "--mission", str(MISSIONS / "env3.yaml"),
         "--speedup", SPEEDUP, "--report", str(report)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    try:
        for line in proc.stdout:
            if "following the path" in line:
                break
        time.sleep(1.0)  # fly a little (10 s of simulated time)
        stubs = _children(proc.pid)
        assert stubs, "the built-in SITL should be running as our child"
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, out[-2000:]
    assert "interrupted: stopping on the verified path" in out and "Traceback" not in out
    assert "the column below is clear: landing here" in out or "back over the start" in out
    r = read_report(report)
    assert not r["reached_goal"] and r["collisions"] == 0
    z = np.loadtxt(report / "flight.csv", delimiter=",", skiprows=1, usecols=(3,))
    assert z[-1] < 1.0  # landed
    assert not [pid for pid in stubs if Path(f"/proc/{pid}").exists()]


def _children(pid: int) -> list[int]:
    """Process ids whose parent is pid (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found
